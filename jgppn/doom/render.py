"""First-person ViZDoom views of 2D mazes at every cell and orientation.

Image layout: ``render_views`` returns ``uint8 [4, S, S, 3, H, W]``: orientation (N, E, W, S),
row y, column x, RGB channel, image row, image column. ``render_mazes`` stacks mazes in front:
``[N, 4, S, S, 3, H, W]``.

Camera: at the cell centre, eye 41 map units above the floor (the Doom player's view
height), 90° horizontal field of view, looking level towards N/E/W/S (Doom angles
90/0/180/270). Each view is rendered at 160×120 (ViZDoom's smallest mode) and area-resized to
``H × W`` (default 64×64; the 4:3 frame is squeezed, nothing is cropped).

Wall cells (``wall_views``):

- ``"inside"`` (default, the paper's 4·S² images): the camera stands inside the solid wall
  block. One-sided walls are invisible from behind, so it sees through its own block (and any
  wall blocks behind it) into the corridors beyond, or onto the inward-facing enclosure square
  around the grid (``wad.maze_to_udmf(enclose=1)``), which stops the view from reaching the
  void, whose pixels the engine would leave stale. Deterministic.
- ``"black"``: wall-cell views are all zeros and are not rendered (faster, but it hands the
  model the maze layout for free).

Determinism: HUD, weapon, crosshair, messages, particles, decals and effect sprites are off,
the maps have no things but the player and no animated textures, and every view is taken at
rest after exact turns by multiples of 90° (checked against the ANGLE game variable), so the
images depend only on the maze, not on the order the views are visited in.

Parallel rendering (``RenderPool``, ``render_mazes``) lives in :mod:`jgppn.doom.render_pool`,
which builds on this module.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Sequence

import numpy as np

from .wad import DEFAULT_CELL_SIZE, MapStyle, cell_center, map_name, maze_to_udmf, write_wad

ORIENTATION_ANGLES = (90.0, 0.0, 180.0, 270.0)
"""Doom angle (degrees, counter-clockwise from east) of the orientations [N, E, W, S]."""

SCREEN_HEIGHT, SCREEN_WIDTH = 120, 160
_START_TICS = 10  # ViZDoom ignores turn input for the first ~7 tics of an episode.
_ANGLE_TOLERANCE = 1e-3  # degrees; one Doom turn unit is 360/65536 ≈ 0.0055°
_MAX_TRIES = 4


def area_weights(size_in: int, size_out: int) -> np.ndarray:
    """``float32 [size_out, size_in]``: each row averages the input pixels it covers (area)."""
    edges = np.arange(size_out + 1) * (size_in / size_out)
    lo, hi = edges[:-1, None], edges[1:, None]
    pixels = np.arange(size_in)[None, :]
    overlap = np.clip(np.minimum(hi, pixels + 1) - np.maximum(lo, pixels), 0.0, None)
    return (overlap / overlap.sum(axis=1, keepdims=True)).astype(np.float32)


def _integer_area_weights(size_in: int, size_out: int) -> tuple[int, np.ndarray]:
    """Block length ``b`` and integer weights ``[size_out/g, b]`` (rows sum to ``b``) of an
    exact area resize, ``g = gcd(size_in, size_out)``: output ``k`` of a block is
    ``sum(w[k] * block) / b``."""
    groups = math.gcd(size_in, size_out)
    block_in, block_out = size_in // groups, size_out // groups
    weights = np.rint(area_weights(block_in, block_out) * block_in).astype(np.int64)
    return block_in, weights


def _resize_axis(values: np.ndarray, size_out: int, axis: int) -> np.ndarray:
    """Unnormalised integer area resize of one axis (divide by the block length after).

    The axis splits (as a view) into blocks; each output is a small integer combination of
    the 2-3 input slices it overlaps, several times faster than a dense matrix product.
    """
    block, weights = _integer_area_weights(values.shape[axis], size_out)
    shape = values.shape
    blocks = values.reshape(*shape[:axis], -1, block, *shape[axis + 1:])
    out = np.empty((*shape[:axis], blocks.shape[axis], len(weights), *shape[axis + 1:]),
                   values.dtype)
    lead = (slice(None),) * (axis + 1)
    scratch = np.empty_like(out[lead + (0,)])
    for k, row in enumerate(weights):
        target, first = out[lead + (k,)], True
        for weight in np.unique(row[row > 0]):
            taps = np.nonzero(row == weight)[0]
            term = blocks[lead + (taps[0],)]
            if len(taps) > 1 or weight != 1:
                np.copyto(scratch, term)
                for t in taps[1:]:
                    np.add(scratch, blocks[lead + (t,)], out=scratch)
                if weight != 1:
                    np.multiply(scratch, values.dtype.type(weight), out=scratch)
                term = scratch
            if first:
                np.copyto(target, term)
                first = False
            else:
                np.add(target, term, out=target)
    return out.reshape(*shape[:axis], size_out, *shape[axis + 1:])


def resize_dtype(shape_in: tuple[int, int], shape_out: tuple[int, int]) -> np.dtype:
    """Unsigned integer dtype wide enough for ``area_resize`` between these (h, w) shapes."""
    scale = (_integer_area_weights(shape_in[0], shape_out[0])[0]
             * _integer_area_weights(shape_in[1], shape_out[1])[0])
    return np.dtype(np.uint16 if 255 * scale < 2**16 else np.uint64)


def area_resize(planes: np.ndarray, height: int, width: int) -> np.ndarray:
    """Area (box-filter) resize of images ``[N, C, h, w]`` (0-255) → ``uint8 [N, C, H, W]``.

    Exact integer arithmetic, rounded half up. Pass ``resize_dtype``'s dtype (e.g. uint16
    frames) to skip a conversion.
    """
    h, w = planes.shape[-2:]
    dtype = resize_dtype((h, w), (height, width))
    scale = _integer_area_weights(h, height)[0] * _integer_area_weights(w, width)[0]
    sums = _resize_axis(_resize_axis(planes.astype(dtype, copy=False), width, 3), height, 2)
    return ((sums + dtype.type(scale // 2)) // dtype.type(scale)).astype(np.uint8)


def view_states(maze, wall_views: str = "inside") -> list[tuple[int, int, int]]:
    """The ``(orientation, y, x)`` states to render, row-major then orientation."""
    free = np.asarray(maze) != 0
    return [
        (o, int(y), int(x))
        for y in range(free.shape[0])
        for x in range(free.shape[1])
        if wall_views == "inside" or free[y, x]
        for o in range(4)
    ]


def _angle_delta(current: float, target: float) -> float:
    """Signed TURN_LEFT_RIGHT_DELTA (degrees, positive turns right) from current to target."""
    return (current - target + 180.0) % 360.0 - 180.0


def _vizdoom_dir() -> str:
    import vizdoom

    return os.path.dirname(vizdoom.__file__)


class DoomRenderer:
    """A headless ViZDoom game that renders all views of mazes (use as a context manager).

    ``image_size``: output height = width in pixels; ``cell_size``: map units per cell;
    ``wall_views``: "inside" or "black" (see the module docstring); ``style``: textures,
    heights and light of the maps.
    """

    def __init__(
        self,
        image_size: int = 64,
        *,
        cell_size: int = DEFAULT_CELL_SIZE,
        wall_views: str = "inside",
        style: MapStyle | None = None,
    ):
        if wall_views not in ("inside", "black"):
            raise ValueError(f"wall_views must be 'inside' or 'black', not {wall_views!r}")
        self.image_size = int(image_size)
        self.cell_size = cell_size
        self.wall_views = wall_views
        self.style = style or MapStyle()
        self._workdir = tempfile.mkdtemp(prefix="jgppn-doom-")
        self._game = None
        self._wad_index = 0

    # -- lifecycle -------------------------------------------------------------------------

    def __enter__(self) -> DoomRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the game and remove the temporary working directory."""
        self._stop_game()
        if self._workdir is not None:
            shutil.rmtree(self._workdir, ignore_errors=True)
            self._workdir = None

    def _stop_game(self) -> None:
        if self._game is not None:
            self._game.close()
            self._game = None

    def _start_game(self, wad_path: str, first_map: str, depth: bool = False) -> None:
        """(Re)start ViZDoom on a PWAD, from the working directory (it writes files there)."""
        import vizdoom as vzd

        self._stop_game()
        game = vzd.DoomGame()
        game.set_doom_game_path(os.path.join(_vizdoom_dir(), "freedoom2.wad"))
        game.set_doom_scenario_path(wad_path)
        game.set_doom_map(first_map)
        game.set_doom_config_path(os.path.join(self._workdir, "_vizdoom.ini"))
        game.set_screen_resolution(vzd.ScreenResolution.RES_160X120)
        game.set_screen_format(vzd.ScreenFormat.CRCGCB)
        game.set_window_visible(False)
        game.set_sound_enabled(False)
        game.set_console_enabled(False)
        for setter in ("hud", "minimal_hud", "weapon", "crosshair", "messages", "particles",
                       "decals", "effects_sprites", "corpses", "screen_flashes"):
            getattr(game, f"set_render_{setter}")(False)
        game.set_available_buttons([vzd.Button.TURN_LEFT_RIGHT_DELTA])
        game.set_available_game_variables(
            [vzd.GameVariable.ANGLE, vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y]
        )
        game.set_episode_timeout(0)
        game.set_mode(vzd.Mode.PLAYER)
        game.set_depth_buffer_enabled(depth)
        cwd = os.getcwd()
        try:
            os.chdir(self._workdir)
            game.init()
        finally:
            os.chdir(cwd)
        self._game = game

    # -- rendering -------------------------------------------------------------------------

    def _tic(self, turn: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance one tic turning by ``turn`` degrees; (frame [3, 120, 160], variables)."""
        self._game.make_action([float(turn)], 1)
        state = self._game.get_state()
        return state.screen_buffer, np.asarray(state.game_variables, np.float64)

    def _place(self, x: float, y: float, angle: float, current: float) -> tuple[np.ndarray, float]:
        """Warp to (x, y) facing ``angle``; (frame, angle reached). Retries until exact."""
        for _ in range(_MAX_TRIES):
            self._game.send_game_command(f"warp {x:.3f} {y:.3f}")
            frame, (current, px, py) = self._tic(_angle_delta(current, angle))
            if abs(_angle_delta(current, angle)) < _ANGLE_TOLERANCE and px == x and py == y:
                return frame, current
        raise RuntimeError(f"camera did not reach ({x}, {y}, {angle}°): at {px}, {py}, {current}°")

    def _render_map(self, name: str, maze: np.ndarray, states) -> np.ndarray:
        """Frames ``[len(states), 3, 120, 160]`` of loaded map ``name``, in state order."""
        self._game.set_doom_map(name)
        self._game.new_episode()
        self._game.make_action([0.0], _START_TICS)
        current = self._angle()
        size = maze.shape[0]
        image = (self.image_size, self.image_size)
        dtype = resize_dtype((SCREEN_HEIGHT, SCREEN_WIDTH), image)
        frames = np.empty((len(states), 3, SCREEN_HEIGHT, SCREEN_WIDTH), dtype)
        for k, (o, y, x) in enumerate(states):
            cx, cy = cell_center(y, x, size, self.cell_size)
            frames[k], current = self._place(cx, cy, ORIENTATION_ANGLES[o], current)
        return frames

    def _views(self, maze: np.ndarray, states, frames: np.ndarray) -> np.ndarray:
        """Assemble resized frames into ``uint8 [4, S, S, 3, H, W]`` (unrendered = zeros)."""
        size, image = maze.shape[0], self.image_size
        views = np.zeros((4, size, size, 3, image, image), np.uint8)
        if states:
            o, y, x = np.array(states, int).T
            views[o, y, x] = area_resize(frames, image, image)
        return views

    def render_batch(
        self,
        mazes,
        wall_textures: Sequence[str | None] | None = None,
        orders: Sequence[Sequence[tuple[int, int, int]]] | None = None,
    ) -> np.ndarray:
        """All views of mazes ``[N, S, S]`` → ``uint8 [N, 4, S, S, 3, H, W]``.

        One PWAD with N maps and one game start for the whole batch. ``wall_textures``: one
        texture name per maze (None = the style's). ``orders``: per maze, the order in which to
        visit the ``(orientation, y, x)`` states (default row-major; for determinism tests).
        """
        mazes = np.asarray(mazes)
        if mazes.ndim != 3:
            raise ValueError(f"mazes must be [N, S, S], got {mazes.shape}")
        textures = list(wall_textures) if wall_textures is not None else [None] * len(mazes)
        names = [map_name(k) for k in range(len(mazes))]
        maps = {
            name: maze_to_udmf(maze, self.cell_size, self.style, texture)
            for name, maze, texture in zip(names, mazes, textures, strict=True)
        }
        self._start_game(self._write_wad(maps), names[0])
        out = []
        for k, (name, maze) in enumerate(zip(names, mazes, strict=True)):
            states = view_states(maze, self.wall_views)
            if orders is not None:
                states = self._check_order(orders[k], states)
            frames = self._render_map(name, maze, states)
            out.append(self._views(maze, states, frames))
        return np.stack(out)

    def _write_wad(self, maps: dict[str, str]) -> str:
        self._wad_index += 1
        path = os.path.join(self._workdir, f"mazes{self._wad_index}.wad")
        write_wad(path, maps)
        return path

    def full_view(self, maze, y: int, x: int, orientation: int,
                  wall_texture: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One view at full resolution, for inspection and tests: (RGB ``uint8 [3, 120,
        160]``, ViZDoom's depth buffer ``uint8 [120, 160]``, larger = farther)."""
        maze = np.asarray(maze)
        text = maze_to_udmf(maze, self.cell_size, self.style, wall_texture)
        self._start_game(self._write_wad({"MZ00000": text}), "MZ00000", depth=True)
        self._render_map("MZ00000", maze, [])
        cx, cy = cell_center(y, x, maze.shape[0], self.cell_size)
        frame, _ = self._place(cx, cy, ORIENTATION_ANGLES[orientation], self._angle())
        depth = np.array(self._game.get_state().depth_buffer, np.uint8)
        self._stop_game()
        return np.array(frame, np.uint8), depth

    def _angle(self) -> float:
        return float(self._game.get_state().game_variables[0])

    @staticmethod
    def _check_order(order, states) -> list[tuple[int, int, int]]:
        order = [tuple(int(v) for v in s) for s in order]
        if sorted(order) != sorted(states):
            raise ValueError("an order must be a permutation of the states to render")
        return order

    def render_views(self, maze, wall_texture: str | None = None, order=None) -> np.ndarray:
        """All views of one maze ``[S, S]`` → ``uint8 [4, S, S, 3, H, W]``."""
        orders = None if order is None else [order]
        return self.render_batch(np.asarray(maze)[None], [wall_texture], orders)[0]
