"""Doom maps (pure) and ViZDoom rendering (skipped without vizdoom) of 2D mazes."""

from __future__ import annotations

import os
import struct

import numpy as np
import pytest

from jgppn.doom import wad
from jgppn.doom.render import area_resize, area_weights, view_states

# 1 = free, 0 = wall. Cell (1, 1) looks east down a 2-cell corridor, north at a wall.
MAZE5 = np.array(
    [
        [0, 0, 0, 0, 0],
        [0, 1, 1, 1, 0],
        [0, 1, 0, 1, 0],
        [0, 1, 0, 0, 0],
        [0, 0, 0, 0, 0],
    ],
    np.uint8,
)
# Even size: free cells on the last row and column touch the grid's edge; (1, 3)-(2, 4) and
# (3, 3)-(4, 4) touch only diagonally.
MAZE6 = np.array(
    [
        [0, 0, 0, 0, 0, 0],
        [0, 1, 1, 1, 0, 1],
        [0, 1, 0, 0, 1, 1],
        [0, 1, 0, 1, 0, 1],
        [0, 1, 1, 0, 1, 1],
        [1, 1, 0, 1, 1, 1],
    ],
    np.uint8,
)


def _count_free_wall_edges(maze: np.ndarray) -> int:
    """By hand: free cells next to a wall or the grid's edge, counted along rows and columns."""
    padded = np.pad(maze.astype(int), 1)
    return int(np.abs(np.diff(padded, axis=0)).sum() + np.abs(np.diff(padded, axis=1)).sum())


def _blocks(text: str, kind: str) -> list[dict]:
    return [fields for k, fields in wad.parse_udmf(text)[1] if k == kind]


# ------------------------------------------------------------------------------ pure tests

@pytest.mark.parametrize("maze", [MAZE5, MAZE6], ids=["5x5", "6x6"])
@pytest.mark.parametrize("enclose", [0, 1])
def test_udmf_is_valid(maze, enclose):
    text = wad.maze_to_udmf(maze, enclose=enclose)
    assert wad.validate_udmf(text, maze, enclose=enclose) == []
    lines = _blocks(text, "linedef")
    assert len(lines) == _count_free_wall_edges(maze) + 4 * (enclose > 0)
    assert len(_blocks(text, "sidedef")) == len(lines)
    assert len(_blocks(text, "sector")) == 1
    vertices = {(v["x"], v["y"]) for v in _blocks(text, "vertex")}
    assert len(vertices) == len(_blocks(text, "vertex"))  # shared, deduplicated


def test_diagonal_cells_share_a_vertex():
    maze = np.zeros((5, 5), np.uint8)
    maze[1, 1] = maze[2, 2] = 1  # touch only at grid corner (2, 2)
    text = wad.maze_to_udmf(maze, enclose=0)
    assert wad.validate_udmf(text, maze, enclose=0) == []
    assert len(_blocks(text, "linedef")) == 8
    assert len(_blocks(text, "vertex")) == 7  # 4 + 4 corners, one shared


def test_lines_run_clockwise_around_a_free_cell():
    maze = np.zeros((3, 3), np.uint8)
    maze[1, 1] = 1
    edges = wad.boundary_edges(maze)
    corners = [wad.corner_xy(*a, 3) for a, _ in edges]
    # North-up coordinates: clockwise = negative signed area (shoelace).
    area = sum(x1 * y2 - x2 * y1 for (x1, y1), (x2, y2) in
               zip(corners, corners[1:] + corners[:1], strict=True)) / 2
    assert area == -(64 * 64)


def test_validator_finds_broken_maps():
    text = wad.maze_to_udmf(MAZE5, enclose=0)
    head, first, rest = text.partition("linedef{v1=")
    v1, _, tail = rest.partition(";v2=")
    v2, _, tail = tail.partition(";")
    flipped = head + first + v2 + ";v2=" + v1 + ";" + tail
    assert any("front side faces wall" in p for p in wad.validate_udmf(flipped, MAZE5, enclose=0))
    # The same map checked against another maze: lines between two free / two wall cells.
    other = MAZE5.copy()
    other[2, 2] = 1
    assert any("two free" in p for p in wad.validate_udmf(text, other, enclose=0))
    assert any("0 lines" in p for p in wad.validate_udmf(text, other, enclose=0))
    other = MAZE5.copy()
    other[1, 2] = 0
    assert any("two wall" in p for p in wad.validate_udmf(text, other, enclose=0))
    dropped = text.replace("blocking=true;", "", 1)
    assert any("not blocking" in p for p in wad.validate_udmf(dropped, MAZE5, enclose=0))
    assert any("enclosure" in p for p in wad.validate_udmf(text, MAZE5, enclose=1))


def test_parser_reads_comments_strings_and_numbers():
    text = 'namespace = "zdoom"; // a comment\n/* block\ncomment */ thing { x = -1.5; ' \
           'type = 1; skill1 = true; comment = "a \\"q\\" b"; }'
    globals_, blocks = wad.parse_udmf(text)
    assert globals_ == {"namespace": "zdoom"}
    assert blocks == [("thing", {"x": -1.5, "type": 1.0, "skill1": True,
                                 "comment": 'a "q" b'})]


def test_player_start_and_textures():
    text = wad.maze_to_udmf(MAZE6, wall_texture="BROWN1")
    (thing,) = _blocks(text, "thing")
    assert thing["type"] == 1 and all(thing[f"skill{k}"] is True for k in range(1, 6))
    assert (thing["x"], thing["y"]) == wad.cell_center(1, 1, 6)
    assert {s["texturemiddle"] for s in _blocks(text, "sidedef")} == {"BROWN1"}
    with pytest.raises(ValueError, match="free cell"):
        wad.maze_to_udmf(np.zeros((5, 5)))


def test_wad_header_and_directory_parse_back(tmp_path):
    maps = {wad.map_name(0): wad.maze_to_udmf(MAZE5), wad.map_name(1): wad.maze_to_udmf(MAZE6)}
    path = tmp_path / "mazes.wad"
    wad.write_wad(path, maps)
    blob = path.read_bytes()
    magic, count, table = struct.unpack_from("<4sii", blob)
    assert magic == b"PWAD" and count == 6 and table + 16 * count == len(blob)
    lumps = wad.read_wad(path)
    names = ["MZ00000", "TEXTMAP", "ENDMAP", "MZ00001", "TEXTMAP", "ENDMAP"]
    assert [name for name, _ in lumps] == names
    assert lumps[1][1].decode() == maps["MZ00000"] and lumps[4][1].decode() == maps["MZ00001"]
    assert lumps[0][1] == lumps[2][1] == b""
    with pytest.raises(ValueError, match="invalid map name"):
        wad.write_wad(path, {"mz1": "x"})


def test_atomic_write_leaves_no_temp_file(tmp_path):
    path = tmp_path / "a.wad"
    wad.write_wad(path, {"MZ00000": wad.maze_to_udmf(MAZE5)})
    before = path.read_bytes()
    with pytest.raises(RuntimeError), wad.atomic_file(path) as handle:
        handle.write(b"half a file")
        raise RuntimeError("interrupted")
    assert os.listdir(tmp_path) == ["a.wad"] and path.read_bytes() == before


@pytest.mark.parametrize("size", [64, 32, 7])
def test_area_resize_matches_dense_average(size):
    frames = np.random.default_rng(0).integers(0, 256, (3, 3, 120, 160), dtype=np.uint8)
    ref = area_weights(120, size) @ frames.astype(float) @ area_weights(160, size).T
    out = area_resize(frames, size, size)
    assert out.shape == (3, 3, size, size) and out.dtype == np.uint8
    assert np.abs(out - np.rint(ref)).max() <= 1
    assert np.all(area_resize(np.full((1, 3, 120, 160), 77, np.uint8), 64, 64) == 77)


# ------------------------------------------------------------------------- ViZDoom tests

@pytest.fixture(scope="module")
def renderer():
    pytest.importorskip("vizdoom", reason="vizdoom not installed (pip install vizdoom)")
    from jgppn.doom.render import DoomRenderer

    with DoomRenderer(image_size=32) as r:
        yield r


@pytest.fixture(scope="module")
def views5(renderer):
    return renderer.render_views(MAZE5)


def test_renders_all_views(views5):
    assert views5.shape == (4, 5, 5, 3, 32, 32) and views5.dtype == np.uint8
    assert views5.reshape(100, -1).std(axis=1).min() > 5  # every view is a picture
    assert views5.reshape(100, -1).mean(axis=1).min() > 20  # none is black


def test_corridor_differs_from_wall(renderer, views5):
    north, east, west = (views5[o, 1, 1].astype(float) for o in (0, 1, 2))
    # From (1, 1), N and W: a wall half a cell away fills the view; E: a corridor 2.5 deep.
    assert np.abs(north - east).mean() > 3 * np.abs(north - west).mean()
    # The same, by depth: the view's centre is 2.5 cells away facing E, 0.5 facing N or W.
    depth = {o: renderer.full_view(MAZE5, 1, 1, o)[1][50:70, 70:90].mean() for o in (0, 1, 2)}
    assert depth[1] > 3 * depth[0] and abs(depth[0] - depth[2]) < 0.1 * depth[0]
    rgb, _ = renderer.full_view(MAZE5, 1, 1, 1)
    assert rgb.shape == (3, 120, 160)


def test_rendering_is_deterministic(renderer, views5):
    states = view_states(MAZE5)
    order = [states[i] for i in np.random.default_rng(1).permutation(len(states))]
    assert np.array_equal(renderer.render_views(MAZE5, order=order), views5)
    assert np.array_equal(renderer.render_views(MAZE5, order=states[::-1]), views5)


def test_black_wall_views(renderer, views5):
    from jgppn.doom.render import DoomRenderer

    with DoomRenderer(image_size=32, wall_views="black") as black:
        views = black.render_views(MAZE5)
    free = MAZE5.astype(bool)
    assert not views[:, ~free].any()
    assert np.array_equal(views[:, free], views5[:, free])


def test_render_mazes_in_a_pinned_worker(renderer, views5):
    from jgppn.doom.render_pool import render_mazes

    mazes = np.stack([MAZE6[:5, :5] | MAZE5, MAZE5])
    out = render_mazes(mazes, image_size=32, workers=1, chunk_size=1)
    assert out.shape == (2, 4, 5, 5, 3, 32, 32)
    assert np.array_equal(out[1], views5)
    assert not np.array_equal(out[0], views5)


def test_build_and_resume_dataset(tmp_path, renderer):
    from jgppn.doom.dataset import build_doom_dataset, load_doom_shards, load_doom_split

    args = dict(mechanism="news", size=7, num_train=3, num_valid=1, num_test=1, seed=0,
                image_size=16, shard_size=2, workers=1, progress=False)
    build_doom_dataset(tmp_path, **args)
    first = load_doom_split(tmp_path, "train")
    assert first["images"].shape == (3, 4, 7, 7, 3, 16, 16)
    assert first["actions"].shape == (3, 1, 7, 7) and first["goal_maps"].shape == (3, 1, 7, 7)
    assert [len(s["mazes"]) for s in load_doom_shards(tmp_path, "train", ["mazes"])] == [2, 1]
    (tmp_path / "train-00001.npz").unlink()
    stamp = os.path.getmtime(tmp_path / "train-00000.npz")
    manifest = build_doom_dataset(tmp_path, **args)
    assert all(e["complete"] for shards in manifest["shards"].values() for e in shards)
    assert os.path.getmtime(tmp_path / "train-00000.npz") == stamp  # skipped
    again = load_doom_split(tmp_path, "train")
    assert all(np.array_equal(first[k], again[k]) for k in first)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    with pytest.raises(ValueError, match="another configuration"):
        build_doom_dataset(tmp_path, **dict(args, seed=1))
