"""Files and formats: atomic writes and JSON (``fileio``), the configuration types as JSON
(``configio``), orbax checkpoints (``checkpoint``) and progress bars (``progress``).

The bottom layer (:mod:`jgppn.layers`): it imports nothing else from ``jgppn``.
"""
