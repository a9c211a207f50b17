"""Sweeps: many training runs vmapped along a run axis. ``sweep_spec`` (the specification),
``sweep_values`` and ``sweep_flat`` (its settings and flat file layout), ``sweep_programs``
(the run-axis programs and device placement), ``sweep`` (running and resuming a sweep),
``sweep_summary`` (statistics over seeds) and ``staged`` (studies advanced to an epoch budget
and resumed).

May import :mod:`jgppn.train` and the layers below it, not :mod:`jgppn.doom` or
:mod:`jgppn.weights` (:mod:`jgppn.layers`).
"""
