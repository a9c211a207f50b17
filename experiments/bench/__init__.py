"""Throughput and timing measurements (``python -m experiments.bench.<name>``); what they
found is in ``PERFORMANCE.md`` beside them.

Imports :mod:`jgppn` and its own package only.
"""
