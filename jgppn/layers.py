"""The layers of the package, bottom first: a module imports only from layers below its own.

Each row holds subpackages of ``jgppn`` at one level; a subpackage may import from itself
and from any row above it in this table, never from its own row's other subpackages or
from a row below. ``tests/test_import_graph.py`` checks every static import (function-level
ones included) against this table and checks that the import graph has no cycles.

The root modules sit outside the table: ``jgppn`` (the public names, imported lazily) and
``jgppn.__main__`` (the ``jgppn`` command) are above every layer, and this module, which
imports nothing, is below every layer. No subpackage imports the root.
"""

LAYERS: tuple[tuple[str, ...], ...] = (
    ("io",),  # atomic files, JSON, dataclass configs, orbax checkpoints, progress lines
    ("worlds",),  # mechanisms, maze generation, exact planning, metrics, datasets
    ("models",),  # the planners (VIN, GPPN, Hyper-VIN) as Flax modules
    ("train",),  # the training engine, the 2D task, training runs on disk
    ("doom", "sweeps", "weights"),  # 3D mazes; sweeps; shipped and converted weights
    ("analysis",),  # evaluation, diagnostics, plots, the paper's tables
    ("cli",),  # the ``jgppn`` command
)

RANK = {package: rank for rank, row in enumerate(LAYERS) for package in row}
