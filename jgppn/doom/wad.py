"""Doom maps of 2D mazes: UDMF ``TEXTMAP`` text, PWAD packing and a map validator.

Pure python/numpy; no ViZDoom needed.

Geometry. A maze is an ``[S, S]`` 0/1 grid (1 = free, 0 = wall), row ``y`` downwards, column
``x`` rightwards, border included. Cell ``(y, x)`` is the square
``X in [x*c, (x+1)*c]``, ``Y in [(S-1-y)*c, (S-y)*c]`` in Doom map units (``c`` = cell size,
Doom's Y axis points north, so maze row 0 is the northmost). Grid corner ``(i, j)``
(``i, j in [0, S]``) is the vertex ``(j*c, (S-i)*c)``. Cell centres are
``((x+0.5)*c, (S-1-y+0.5)*c)``; Doom angles 90/0/180/270 face the maze orientations N/E/W/S.

All free cells form sector 0. Every edge between a free cell and a wall cell (or the outside of
the grid, which counts as wall) is one unit-length, one-sided, blocking linedef whose front
(right-hand) side faces the free cell, i.e. the lines run clockwise around the free region.
Free cells touching only at a corner just share a vertex. Wall cells have no geometry of
their own: they are the void behind one-sided lines.

Enclosure (``enclose = m`` cells, default 1; 0 = none): four more one-sided lines, a square
``m`` cells outside the grid, facing inwards. Free cells never see it (the free region is
closed); it only gives a camera *inside a wall block* (which sees through the backs of
one-sided lines) something to look at instead of the void, whose pixels the engine leaves
undrawn (stale from the previous frame, i.e. not deterministic).
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from jgppn.io.fileio import atomic_open

DEFAULT_CELL_SIZE = 64
"""Map units per maze cell (the Doom player is 56 high with a radius of 16)."""

WALL_TEXTURES = (
    "STARTAN2",
    "BROWN1",
    "GRAY1",
    "STONE2",
    "BRICK7",
    "METAL",
    "CEMENT1",
    "TEKGREN1",
)
"""Doom 2 wall texture names (present in freedoom2) for a per-maze wall texture choice."""

_MAP_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,7}$")

# (dy, dx) of a free cell's neighbour and the grid corners (i, j) its edge runs between, in
# clockwise order (front side = right-hand side = the free cell).
_EDGES = (
    ((-1, 0), (0, 0), (0, 1)),  # north edge, west -> east
    ((0, 1), (0, 1), (1, 1)),  # east edge, north -> south
    ((1, 0), (1, 1), (1, 0)),  # south edge, east -> west
    ((0, -1), (1, 0), (0, 0)),  # west edge, south -> north
)


def map_name(index: int, prefix: str = "MZ") -> str:
    """The WAD map name of maze ``index``: ``MZ00000``, ``MZ00001``, ..."""
    name = f"{prefix}{index:05d}"
    if not _MAP_NAME.match(name):
        raise ValueError(f"invalid map name {name!r}")
    return name


def cell_center(y: int, x: int, size: int, cell_size: float = DEFAULT_CELL_SIZE):
    """Doom map coordinates ``(X, Y)`` of the centre of cell ``(y, x)`` in an S×S maze."""
    return ((x + 0.5) * cell_size, (size - 1 - y + 0.5) * cell_size)


def corner_xy(i: int, j: int, size: int, cell_size: float = DEFAULT_CELL_SIZE):
    """Doom map coordinates ``(X, Y)`` of grid corner ``(i, j)`` (row and column boundary)."""
    return (j * cell_size, (size - i) * cell_size)


def _as_maze(maze) -> np.ndarray:
    """A square 0/1 grid as a bool array ``[S, S]`` (True = free)."""
    grid = np.asarray(maze)
    if grid.ndim != 2 or grid.shape[0] != grid.shape[1]:
        raise ValueError(f"a maze must be a square 2D grid, got shape {grid.shape}")
    return grid != 0


def boundary_edges(maze) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """The free/wall edges of a maze as clockwise corner pairs ``((i1, j1), (i2, j2))``.

    Cells outside the grid count as walls. The front (right-hand) side faces the free cell.
    """
    free = _as_maze(maze)
    size = free.shape[0]
    padded = np.zeros((size + 2, size + 2), bool)
    padded[1:-1, 1:-1] = free
    edges = []
    for y, x in zip(*np.nonzero(free), strict=True):
        for (dy, dx), (i1, j1), (i2, j2) in _EDGES:
            if not padded[y + 1 + dy, x + 1 + dx]:
                edges.append(((int(y) + i1, int(x) + j1), (int(y) + i2, int(x) + j2)))
    return edges


def enclosure_edges(size: int, margin: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """The 4 clockwise corner pairs of a square ``margin`` cells around the grid (inward)."""
    if margin <= 0:
        return []
    lo, hi = -margin, size + margin
    corners = [(lo, lo), (lo, hi), (hi, hi), (hi, lo)]
    return [(corners[k], corners[(k + 1) % 4]) for k in range(4)]


@dataclass(frozen=True)
class MapStyle:
    """Textures, heights (map units) and light of a generated map."""

    wall_texture: str = "STARTAN2"
    floor_texture: str = "FLOOR0_1"
    ceiling_texture: str = "CEIL1_1"
    floor_height: int = 0
    ceiling_height: int = 128
    light_level: int = 192


def _block(kind: str, fields: Mapping[str, object]) -> str:
    """One UDMF block ``kind { key = value; ... }``."""

    def fmt(value: object) -> str:
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, str):
            return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(value, float):
            return f"{value:.3f}"
        return str(int(value))

    body = "".join(f"{key}={fmt(value)};" for key, value in fields.items())
    return f"{kind}{{{body}}}\n"


def maze_to_udmf(
    maze,
    cell_size: int = DEFAULT_CELL_SIZE,
    style: MapStyle | None = None,
    wall_texture: str | None = None,
    enclose: int = 1,
) -> str:
    """A UDMF ``TEXTMAP`` (namespace "zdoom") for an ``[S, S]`` 0/1 maze.

    ``wall_texture`` overrides ``style.wall_texture`` (e.g. one of ``WALL_TEXTURES`` chosen per
    maze); ``enclose``: margin in cells of the enclosing square (0 = none; see the module
    docstring). The player-1 start stands at the first free cell (row-major), facing north.
    """
    free = _as_maze(maze)
    if not free.any():
        raise ValueError("a maze needs at least one free cell")
    style = style or MapStyle()
    texture = wall_texture or style.wall_texture
    size = free.shape[0]
    edges = boundary_edges(free) + enclosure_edges(size, enclose)

    vertex_ids: dict[tuple[int, int], int] = {}
    for edge in edges:
        for corner in edge:
            vertex_ids.setdefault(corner, len(vertex_ids))

    y0, x0 = (int(v[0]) for v in np.nonzero(free))
    px, py = cell_center(y0, x0, size, cell_size)
    skills = {f"skill{k}": True for k in range(1, 6)}
    parts = ['namespace="zdoom";\n']
    parts.append(
        _block(
            "thing",
            {"x": float(px), "y": float(py), "angle": 90, "type": 1, **skills,
             "single": True, "coop": True, "dm": True},
        )
    )
    for i, j in vertex_ids:
        vx, vy = corner_xy(i, j, size, cell_size)
        parts.append(_block("vertex", {"x": float(vx), "y": float(vy)}))
    for k, (a, b) in enumerate(edges):
        parts.append(
            _block("linedef", {"v1": vertex_ids[a], "v2": vertex_ids[b], "sidefront": k,
                               "blocking": True})
        )
    for _ in edges:
        parts.append(_block("sidedef", {"sector": 0, "texturemiddle": texture}))
    parts.append(
        _block(
            "sector",
            {"texturefloor": style.floor_texture, "textureceiling": style.ceiling_texture,
             "heightfloor": style.floor_height, "heightceiling": style.ceiling_height,
             "lightlevel": style.light_level},
        )
    )
    return "".join(parts)


# --------------------------------------------------------------------------------------------
# Parsing and validation


_TOKEN = re.compile(
    r'\s+|//[^\n]*|/\*.*?\*/|(?P<str>"(?:[^"\\]|\\.)*")|(?P<num>[+-]?[0-9][0-9.eExX+-]*)'
    r"|(?P<id>[A-Za-z_][A-Za-z0-9_]*)|(?P<punct>[={};])",
    re.DOTALL,
)


def _tokens(text: str) -> Iterator[str | float | bool]:
    """UDMF tokens: strings (unquoted, prefixed by '"'), numbers, identifiers, punctuation."""
    pos = 0
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            raise ValueError(f"UDMF syntax error at offset {pos}: {text[pos:pos + 20]!r}")
        pos = match.end()
        if match.group("str") is not None:
            raw = match.group("str")[1:-1]
            yield '"' + re.sub(r"\\(.)", r"\1", raw)
        elif match.group("num") is not None:
            yield float(match.group("num"))
        elif match.group("id") is not None:
            word = match.group("id")
            yield {"true": True, "false": False}.get(word.lower(), word)
        elif match.group("punct") is not None:
            yield match.group("punct")


def parse_udmf(text: str) -> tuple[dict[str, object], list[tuple[str, dict[str, object]]]]:
    """Parse UDMF text into (global assignments, [(block kind, {key: value})]) in file order.

    Values are ``float`` (numbers), ``bool`` or ``str``. A minimal parser for the subset of UDMF
    that ``maze_to_udmf`` writes (and ordinary hand-written maps).
    """
    tokens = list(_tokens(text))
    globals_: dict[str, object] = {}
    blocks: list[tuple[str, dict[str, object]]] = []
    pos = 0

    def expect(symbol: str) -> None:
        nonlocal pos
        if pos >= len(tokens) or tokens[pos] != symbol:
            found = tokens[pos] if pos < len(tokens) else "end of text"
            raise ValueError(f"UDMF: expected {symbol!r}, found {found!r}")
        pos += 1

    def value(token: object) -> object:
        return token[1:] if isinstance(token, str) and token.startswith('"') else token

    while pos < len(tokens):
        name = tokens[pos]
        if not isinstance(name, str) or name in "={};":
            raise ValueError(f"UDMF: expected an identifier, found {name!r}")
        pos += 1
        if pos < len(tokens) and tokens[pos] == "=":
            pos += 1
            globals_[name.lower()] = value(tokens[pos])
            pos += 1
            expect(";")
            continue
        expect("{")
        fields: dict[str, object] = {}
        while pos < len(tokens) and tokens[pos] != "}":
            key = tokens[pos]
            pos += 1
            expect("=")
            fields[str(key).lower()] = value(tokens[pos])
            pos += 1
            expect(";")
        expect("}")
        blocks.append((name.lower(), fields))
    return globals_, blocks


def _corner(xy: tuple[float, float], size: int, cell_size: float) -> tuple[int, int] | None:
    """Grid corner ``(i, j)`` of a vertex, or None if it is not on the grid lattice."""
    j, i = xy[0] / cell_size, size - xy[1] / cell_size
    if i != round(i) or j != round(j):
        return None
    return int(round(i)), int(round(j))


def _line_cells(a: tuple[int, int], b: tuple[int, int]):
    """(front cell, back cell) of a unit axis-aligned line from corner ``a`` to ``b``."""
    (i1, j1), (i2, j2) = a, b
    if i1 == i2 and abs(j2 - j1) == 1:  # horizontal: eastwards -> front is south (row i1)
        x = min(j1, j2)
        return ((i1, x), (i1 - 1, x)) if j2 > j1 else ((i1 - 1, x), (i1, x))
    if j1 == j2 and abs(i2 - i1) == 1:  # vertical: southwards -> front is west (col j1 - 1)
        y = min(i1, i2)
        return ((y, j1 - 1), (y, j1)) if i2 > i1 else ((y, j1), (y, j1 - 1))
    return None


def validate_udmf(
    text: str, maze, *, cell_size: float = DEFAULT_CELL_SIZE, enclose: int = 1
) -> list[str]:
    """Check a TEXTMAP against its maze; returns a list of problems (empty = valid).

    Checks: namespace, deduplicated vertices, every free/wall (or free/outside) edge has exactly
    one one-sided blocking line whose front side faces the free cell, no line between two free
    or two wall cells, one sector, a player-1 start with all skill flags on a free cell, and
    (``enclose`` > 0) the 4 inward-facing enclosure lines, exactly.
    """
    free = _as_maze(maze)
    size = free.shape[0]
    globals_, blocks = parse_udmf(text)
    problems: list[str] = []
    if str(globals_.get("namespace", "")).lower() != "zdoom":
        problems.append(f"namespace is {globals_.get('namespace')!r}, not 'zdoom'")

    def of(kind: str) -> list[dict[str, object]]:
        return [fields for k, fields in blocks if k == kind]

    vertices = [(float(v["x"]), float(v["y"])) for v in of("vertex")]
    sides, lines, sectors, things = of("sidedef"), of("linedef"), of("sector"), of("thing")
    if len(set(vertices)) != len(vertices):
        problems.append("duplicate vertices")
    if len(sectors) != 1:
        problems.append(f"{len(sectors)} sectors, expected 1")

    def is_free(cell: tuple[int, int]) -> bool:
        y, x = cell
        return 0 <= y < size and 0 <= x < size and bool(free[y, x])

    covered: dict[tuple[tuple[int, int], tuple[int, int]], int] = {}
    ring = enclosure_edges(size, enclose)
    for k, line in enumerate(lines):
        v1, v2 = int(line.get("v1", -1)), int(line.get("v2", -1))
        if not (0 <= v1 < len(vertices) and 0 <= v2 < len(vertices)):
            problems.append(f"line {k}: bad vertex index")
            continue
        a, b = _corner(vertices[v1], size, cell_size), _corner(vertices[v2], size, cell_size)
        if (a, b) in ring:
            ring.remove((a, b))
            continue
        cells = _line_cells(a, b) if a is not None and b is not None else None
        if cells is None:
            problems.append(f"line {k}: not a unit grid edge")
            continue
        front, back = cells
        if is_free(front) == is_free(back):
            kind = "free" if is_free(front) else "wall"
            problems.append(f"line {k}: between two {kind} cells {front}, {back}")
        elif not is_free(front):
            problems.append(f"line {k}: front side faces wall cell {front}, not free {back}")
        if "sideback" in line and int(line["sideback"]) >= 0:
            problems.append(f"line {k}: two-sided")
        if line.get("blocking") is not True:
            problems.append(f"line {k}: not blocking")
        front_side = int(line.get("sidefront", -1))
        if not 0 <= front_side < len(sides):
            problems.append(f"line {k}: bad sidefront")
        elif int(sides[front_side].get("sector", -1)) != 0:
            problems.append(f"line {k}: front side not in sector 0")
        edge = tuple(sorted((front, back)))
        covered[edge] = covered.get(edge, 0) + 1

    for (a, b) in boundary_edges(free):
        front, back = _line_cells(a, b)
        count = covered.get(tuple(sorted((front, back))), 0)
        if count != 1:
            problems.append(f"edge {front}|{back}: {count} lines, expected 1")

    if ring:
        problems.append(f"enclosure lines missing or reversed: {ring}")
    starts = [t for t in things if int(t.get("type", 0)) == 1]
    if len(starts) != 1:
        problems.append(f"{len(starts)} player-1 starts, expected 1")
    for t in starts:
        if not all(t.get(f"skill{s}") is True for s in range(1, 6)):
            problems.append("player start lacks skill flags")
        cell = (int(size - float(t["y"]) // cell_size - 1), int(float(t["x"]) // cell_size))
        if not is_free(cell):
            problems.append(f"player start in non-free cell {cell}")
    return problems


# --------------------------------------------------------------------------------------------
# WAD files


def atomic_file(path: str | os.PathLike):
    """Open a temporary binary file next to ``path``; on success it replaces ``path``
    (jgppn.io.fileio.atomic_open: on error ``path`` is left untouched)."""
    return atomic_open(path, "wb")


def pack_wad(lumps: list[tuple[str, bytes]]) -> bytes:
    """A PWAD image: 12-byte header, lump data, then 16-byte directory entries."""
    data = bytearray()
    directory = bytearray()
    offset = 12
    for name, payload in lumps:
        raw = name.encode("ascii")
        if len(raw) > 8:
            raise ValueError(f"lump name {name!r} longer than 8 characters")
        directory += struct.pack("<ii8s", offset if payload else 0, len(payload), raw)
        data += payload
        offset += len(payload)
    return struct.pack("<4sii", b"PWAD", len(lumps), offset) + bytes(data) + bytes(directory)


def read_wad(path: str | os.PathLike) -> list[tuple[str, bytes]]:
    """The lumps ``[(name, data)]`` of a WAD file, in directory order."""
    with open(path, "rb") as handle:
        blob = handle.read()
    magic, count, table = struct.unpack_from("<4sii", blob, 0)
    if magic not in (b"PWAD", b"IWAD"):
        raise ValueError(f"{path}: not a WAD file")
    lumps = []
    for k in range(count):
        offset, length, raw = struct.unpack_from("<ii8s", blob, table + 16 * k)
        lumps.append((raw.rstrip(b"\0").decode("ascii"), blob[offset:offset + length]))
    return lumps


def write_wad(path: str | os.PathLike, maps: Mapping[str, str]) -> None:
    """Write a PWAD holding UDMF maps ``{name: TEXTMAP text}`` (lumps NAME, TEXTMAP, ENDMAP).

    Written atomically: a temporary file in the same directory, then ``os.replace``.
    """
    lumps: list[tuple[str, bytes]] = []
    for name, text in maps.items():
        if not _MAP_NAME.match(name):
            raise ValueError(f"invalid map name {name!r} (up to 8 of A-Z, 0-9, _)")
        lumps += [(name, b""), ("TEXTMAP", text.encode("ascii")), ("ENDMAP", b"")]
    with atomic_file(path) as handle:
        handle.write(pack_wad(lumps))
