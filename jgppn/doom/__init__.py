"""3D ViZDoom mazes: Doom maps of 2D mazes, first-person views, resumable datasets.

- ``wad``: UDMF TEXTMAP of a maze, PWAD packing, a map validator (pure python/numpy).
- ``render``: ``DoomRenderer`` (needs ``vizdoom``): images uint8 ``[4, S, S, 3, H, W]`` per
  maze (orientation N, E, W, S; row; column); ``render_pool``: ``RenderPool`` /
  ``render_mazes``, the same in parallel worker processes.
- ``dataset``: ``build_doom_dataset`` (also ``python -m jgppn.doom build``) and
  ``load_doom_shards`` / ``load_doom_split``.
- ``splits``, ``stream``: a dataset's splits on the device, or streamed from its shards.
- ``model``, ``training``: the 3D model (image encoder, design head, planner) and its task
  for the shared engine; ``fit``: the 3D run on disk (``fit_doom``).

Importing this package does not import vizdoom; rendering does. May import
:mod:`jgppn.train` and the layers below it, not :mod:`jgppn.sweeps` or :mod:`jgppn.weights`
(:mod:`jgppn.layers`).
"""

from .dataset import build_doom_dataset, load_doom_shards, load_doom_split, load_manifest
from .render import ORIENTATION_ANGLES, DoomRenderer, area_resize, view_states
from .render_pool import RenderPool, render_mazes
from .wad import (
    DEFAULT_CELL_SIZE,
    WALL_TEXTURES,
    MapStyle,
    boundary_edges,
    map_name,
    maze_to_udmf,
    parse_udmf,
    read_wad,
    validate_udmf,
    write_wad,
)

__all__ = [
    "DEFAULT_CELL_SIZE", "ORIENTATION_ANGLES", "WALL_TEXTURES", "DoomRenderer", "MapStyle",
    "RenderPool", "area_resize", "boundary_edges", "build_doom_dataset", "load_doom_shards",
    "load_doom_split", "load_manifest", "map_name", "maze_to_udmf", "parse_udmf", "read_wad",
    "render_mazes", "validate_udmf", "view_states", "write_wad",
]
