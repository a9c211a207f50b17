"""The ``jgppn`` command: ``commands`` (``jgppn data | train | evaluate | sweep``, also
``python -m jgppn``) and ``cli`` (the flags and dataset handling its commands share).

The names of ``cli`` also import from this package (``from jgppn.cli import
add_training_flags``, as when ``jgppn.cli`` was that module); they are loaded on first use,
so importing ``jgppn.cli.commands`` does not import the training stack.

The top layer (:mod:`jgppn.layers`): it may import every other subpackage.
"""

import importlib


def __getattr__(name: str):
    if name.startswith("__"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    shared = importlib.import_module("jgppn.cli.cli")
    try:
        return getattr(shared, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
