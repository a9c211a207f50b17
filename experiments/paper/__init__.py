"""The paper's tables and figures, one module each (``python -m experiments.paper.<name>``,
all of them in order: ``python -m experiments.run_all``); ``tables`` holds that order.

Imports :mod:`jgppn` and ``experiments.paper``; not the commands at ``experiments/``'s root.
"""
