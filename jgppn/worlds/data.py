"""Maze datasets: build, save, load and check them.

A dataset holds train / valid / test splits of one mechanism and maze size. No maze (grid
together with its goal) appears twice, within or across splits. Labels are optimal actions
with random tie-breaking (:func:`jgppn.worlds.planning.optimal_actions`).

Two file layouts (both ``.npz``):

- ``jgppn`` (default, compact): ``{split}_mazes`` uint8 [N, S, S], ``{split}_goals`` int16
  [N, 3] as ``(o, y, x)``, ``{split}_actions`` uint8 [N, O, S, S], plus ``format``,
  ``mechanism``, ``size``, ``meta`` (JSON).
- ``original`` (the authors' generator): ``arr_0`` ... ``arr_8`` = train mazes, goal maps,
  one-hot labels [N, A, O, S, S], then valid, then test; float 0/1.

Files are written atomically. A corrupt, truncated or inconsistent file raises
:class:`DatasetError` naming the file and the problem.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zipfile
import zlib
from dataclasses import dataclass, field

import jax
import numpy as np

from jgppn.io.fileio import atomic_open
from jgppn.worlds.mazes import check_size, decimation_range, generate_mazes_and_goals
from jgppn.worlds.mechanisms import Mechanism, get_mechanism, mechanism_for_shape
from jgppn.worlds.planning import (
    optimal_action_mask,
    optimal_actions,
    optimal_distances,
    unreachable_distance,
)

FORMAT = "jgppn-mazes-v1"
SPLITS = ("train", "valid", "test")


class DatasetError(ValueError):
    """A dataset file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class Split:
    """One split: mazes uint8 [N, S, S], goal maps uint8 [N, O, S, S], actions uint8
    [N, O, S, S] (the label's action index at every state)."""

    mazes: np.ndarray
    goal_maps: np.ndarray
    actions: np.ndarray
    num_actions: int

    def __len__(self) -> int:
        return int(self.mazes.shape[0])

    @property
    def labels(self) -> np.ndarray:
        """One-hot labels uint8 [N, A, O, S, S] (the original's layout)."""
        eye = np.eye(self.num_actions, dtype=np.uint8)
        return np.moveaxis(eye[self.actions], -1, 1)

    @property
    def goals(self) -> np.ndarray:
        """Goal states ``(o, y, x)`` int [N, 3]."""
        flat = self.goal_maps.reshape(len(self), -1).argmax(axis=1)
        return np.stack(np.unravel_index(flat, self.goal_maps.shape[1:]), axis=1)

    def take(self, index) -> Split:
        """The sub-split at ``index`` (a slice or an index array)."""
        return Split(self.mazes[index], self.goal_maps[index], self.actions[index],
                     self.num_actions)


@dataclass(frozen=True)
class Dataset:
    """Train / valid / test splits of one mechanism and maze size."""

    mechanism: str
    size: int
    train: Split
    valid: Split
    test: Split
    meta: dict = field(default_factory=dict)

    def split(self, name: str) -> Split:
        if name not in SPLITS:
            raise ValueError(f"unknown split {name!r}; expected one of {SPLITS}")
        return getattr(self, name)


# --------------------------------------------------------------------------------- building

def _unique_rows(mazes: np.ndarray, goals: np.ndarray, seen: set) -> np.ndarray:
    """Indices of mazes whose (grid, goal) pair is not in ``seen``; adds them to it."""
    keep = []
    for i in range(len(mazes)):
        key = mazes[i].tobytes() + goals[i].tobytes()
        if key not in seen:
            seen.add(key)
            keep.append(i)
    return np.asarray(keep, dtype=np.int64)


def build_dataset(seed: int, mechanism: str | Mechanism, size: int, num_train: int,
                  num_valid: int, num_test: int, decimation=(0.0, 1.0),
                  batch_size: int = 1024, progress: bool = True) -> Dataset:
    """Generate a de-duplicated dataset with labels, reproducibly from ``seed``."""
    mech = get_mechanism(mechanism)
    check_size(size)
    for name, n in (("train", num_train), ("valid", num_valid), ("test", num_test)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"number of {name} mazes must be an integer >= 0, got {n!r}")
    total = num_train + num_valid + num_test
    if total == 0:
        raise ValueError("a dataset needs at least one maze")
    decimation = decimation_range(decimation)
    start = time.perf_counter()
    key = jax.random.key(seed)
    seen: set = set()
    mazes, maps, actions = [], [], []
    have, batch_index, fruitless = 0, 0, 0
    bar = _progress(total, f"{mech.name} {size}x{size}", progress)
    while have < total:
        batch_key = jax.random.fold_in(key, batch_index)
        maze_key, label_key = jax.random.split(batch_key)
        batch_index += 1
        m, g, goals = generate_mazes_and_goals(maze_key, batch_size, size, mech, decimation)
        a = optimal_actions(label_key, mech, m, g)
        m, g, goals, a = (np.asarray(x) for x in (m, g, goals, a))
        keep = _unique_rows(m, goals, seen)[: total - have]
        fruitless = 0 if len(keep) else fruitless + 1
        if fruitless >= 20:
            raise ValueError(f"only {have} distinct {size}x{size} mazes found after "
                             f"{batch_index} batches; ask for fewer than {total}")
        mazes.append(m[keep])
        maps.append(g[keep])
        actions.append(a[keep].astype(np.uint8))
        have += len(keep)
        bar.update(len(keep))
    bar.close()
    mazes, maps, actions = (np.concatenate(x) for x in (mazes, maps, actions))
    order = np.random.default_rng(seed).permutation(total)
    mazes, maps, actions = mazes[order], maps[order], actions[order]
    bounds = np.cumsum([0, num_train, num_valid, num_test])
    splits = [Split(mazes[lo:hi], maps[lo:hi], actions[lo:hi], mech.num_actions)
              for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
    meta = {"seed": seed, "decimation": list(decimation), "build_seconds":
            round(time.perf_counter() - start, 3), "generator": "jgppn"}
    return Dataset(mech.name, size, *splits, meta=meta)


def _progress(total: int, desc: str, enabled: bool):
    from jgppn.io.progress import bar

    return bar(total, desc=desc, unit="maze", disable=not enabled, leave=False)


# ---------------------------------------------------------------------------------- writing

def save_dataset(dataset: Dataset, path: str | os.PathLike, layout: str = "jgppn") -> None:
    """Write ``dataset`` to ``path`` (``.npz``) atomically, in the ``jgppn`` or ``original``
    layout (the latter float64 0/1, as the authors' generator writes it)."""
    if layout == "jgppn":
        arrays = {"format": np.array(FORMAT), "mechanism": np.array(dataset.mechanism),
                  "size": np.array(dataset.size, np.int64),
                  "meta": np.array(json.dumps(dataset.meta))}
        for name in SPLITS:
            split = dataset.split(name)
            arrays[f"{name}_mazes"] = split.mazes.astype(np.uint8)
            arrays[f"{name}_goals"] = split.goals.astype(np.int16)
            arrays[f"{name}_actions"] = split.actions.astype(np.uint8)
    elif layout == "original":
        arrays = {}
        for i, name in enumerate(SPLITS):
            split = dataset.split(name)
            arrays[f"arr_{3 * i}"] = split.mazes.astype(np.float64)
            arrays[f"arr_{3 * i + 1}"] = split.goal_maps.astype(np.float64)
            arrays[f"arr_{3 * i + 2}"] = split.labels.astype(np.float64)
    else:
        raise ValueError(f"unknown dataset layout {layout!r}; expected 'jgppn' or 'original'")
    with atomic_open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


# ---------------------------------------------------------------------------------- reading

def load_dataset(path: str | os.PathLike, mechanism: str | Mechanism | None = None,
                 size: int | None = None) -> Dataset:
    """Read a dataset in either layout, checking it. ``mechanism`` / ``size``, if given, must
    match the file's, else :class:`DatasetError`."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            names = set(archive.files)
            arrays = {name: archive[name] for name in names}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as err:
        raise DatasetError(f"{path}: not a readable .npz dataset (corrupt or truncated?): "
                           f"{err}") from None
    if "format" in names:
        dataset = _from_jgppn_layout(path, arrays)
    elif {f"arr_{i}" for i in range(9)} <= names:
        dataset = _from_original_layout(path, arrays)
    else:
        raise DatasetError(f"{path}: neither layout: expected 'format' (jgppn) or "
                           f"arr_0..arr_8 (original), found {sorted(names)}")
    if mechanism is not None and get_mechanism(mechanism).name != dataset.mechanism:
        raise DatasetError(f"{path}: dataset is for mechanism {dataset.mechanism!r}, "
                           f"expected {get_mechanism(mechanism).name!r}")
    if size is not None and size != dataset.size:
        raise DatasetError(f"{path}: dataset mazes are {dataset.size}x{dataset.size}, "
                           f"expected {size}x{size}")
    return dataset


def _require(condition: bool, path: str, message: str) -> None:
    if not condition:
        raise DatasetError(f"{path}: {message}")


def _check_binary(path, name, array):
    _require(np.issubdtype(array.dtype, np.number) or array.dtype == bool, path,
             f"{name} has non-numeric dtype {array.dtype}")
    _require(bool(np.all((array == 0) | (array == 1))), path, f"{name} is not all 0/1")


def _from_jgppn_layout(path: str, arrays: dict) -> Dataset:
    _require(str(arrays["format"]) == FORMAT, path,
             f"unknown format {str(arrays['format'])!r} (this jgppn reads {FORMAT!r})")
    try:
        mech = get_mechanism(str(arrays["mechanism"]))
    except ValueError as err:
        raise DatasetError(f"{path}: {err}") from None
    size = int(arrays["size"])
    splits = []
    for name in SPLITS:
        keys = [f"{name}_{part}" for part in ("mazes", "goals", "actions")]
        missing = [k for k in keys if k not in arrays]
        _require(not missing, path, f"missing arrays {missing}")
        mazes, goals, actions = (arrays[k] for k in keys)
        n = mazes.shape[0] if mazes.ndim else -1
        _require(mazes.shape == (n, size, size), path,
                 f"{name} mazes have shape {mazes.shape}, expected [N, {size}, {size}]")
        _require(goals.shape == (n, 3), path, f"{name} goals have shape {goals.shape}, "
                 f"expected [{n}, 3]")
        expected = (n, mech.num_orientations, size, size)
        _require(actions.shape == expected, path,
                 f"{name} actions have shape {actions.shape}, expected {list(expected)}")
        _check_binary(path, f"{name} mazes", mazes)
        _require(bool(np.all(actions < mech.num_actions)), path,
                 f"{name} actions are not all in [0, {mech.num_actions})")
        low = np.array([0, 0, 0])
        high = np.array([mech.num_orientations, size, size])
        _require(bool(np.all((goals >= low) & (goals < high))), path,
                 f"{name} goals lie outside the {mech.num_orientations}x{size}x{size} states")
        goal_maps = np.zeros(expected, np.uint8)
        goal_maps[np.arange(n), goals[:, 0], goals[:, 1], goals[:, 2]] = 1
        splits.append(_checked_split(path, name, mech, mazes.astype(np.uint8), goal_maps,
                                     actions.astype(np.uint8)))
    meta = json.loads(str(arrays["meta"])) if "meta" in arrays else {}
    return Dataset(mech.name, size, *splits, meta=meta)


def _from_original_layout(path: str, arrays: dict) -> Dataset:
    labels = arrays["arr_2"]
    _require(labels.ndim == 5, path, f"arr_2 (train labels) has shape {labels.shape}, "
             "expected [N, A, O, S, S]")
    try:
        mech = mechanism_for_shape(labels.shape[1], labels.shape[2])
    except ValueError as err:
        raise DatasetError(f"{path}: arr_2 labels {labels.shape}: {err}") from None
    size = labels.shape[-1]
    splits = []
    for i, name in enumerate(SPLITS):
        mazes, goal_maps, labels = (arrays[f"arr_{3 * i + j}"] for j in range(3))
        n = mazes.shape[0] if mazes.ndim else -1
        _require(mazes.shape == (n, size, size), path, f"arr_{3 * i} ({name} mazes) has "
                 f"shape {mazes.shape}, expected [N, {size}, {size}]")
        expected = (n, mech.num_orientations, size, size)
        _require(goal_maps.shape == expected, path, f"arr_{3 * i + 1} ({name} goal maps) "
                 f"has shape {goal_maps.shape}, expected {list(expected)}")
        _require(labels.shape == (n, mech.num_actions, *expected[1:]), path,
                 f"arr_{3 * i + 2} ({name} labels) has shape {labels.shape}, expected "
                 f"{[n, mech.num_actions, *expected[1:]]}")
        for j, part in enumerate(("mazes", "goal maps", "labels")):
            _check_binary(path, f"arr_{3 * i + j} ({name} {part})",
                          (mazes, goal_maps, labels)[j])
        _require(bool(np.all(labels.sum(axis=1) == 1)), path,
                 f"arr_{3 * i + 2} ({name} labels) is not one-hot at every state")
        actions = labels.argmax(axis=1).astype(np.uint8)
        splits.append(_checked_split(path, name, mech, mazes.astype(np.uint8),
                                     goal_maps.astype(np.uint8), actions))
    return Dataset(mech.name, size, *splits, meta={"generator": "original"})


def _checked_split(path, name, mech, mazes, goal_maps, actions) -> Split:
    n = len(mazes)
    _check_binary(path, f"{name} goal maps", goal_maps)
    _require(bool(np.all(goal_maps.reshape(n, -1).sum(axis=1) == 1)), path,
             f"{name} goal maps do not have exactly one goal per maze")
    goal_cells = goal_maps.max(axis=1)
    _require(bool(np.all(mazes[goal_cells > 0] == 1)), path,
             f"{name} has a goal on a wall cell")
    return Split(mazes, goal_maps, actions, mech.num_actions)


# ------------------------------------------------------------------------------- statistics

def split_statistics(mechanism: str | Mechanism, split: Split) -> dict:
    """Summary numbers of a split: free fraction, path lengths, ties, label optimality."""
    mech = get_mechanism(mechanism)
    if len(split) == 0:
        return {"mazes": 0}
    mazes, maps = np.asarray(split.mazes), np.asarray(split.goal_maps)
    size = mazes.shape[-1]
    distances = np.asarray(optimal_distances(mech, mazes, maps))
    mask = np.asarray(optimal_action_mask(mech, mazes, maps, distances))
    big = unreachable_distance(mech.num_orientations, size)
    free = np.broadcast_to(mazes[:, None] > 0, distances.shape)
    reachable = free & (distances < big)
    chosen = np.take_along_axis(mask, split.actions[:, None].astype(np.int64), axis=1)[:, 0]
    interior = mazes[:, 1:-1, 1:-1]
    return {
        "mazes": len(split),
        "free_fraction_interior": float(interior.mean()),
        "reachable_fraction_of_free_states": float(reachable.sum() / free.sum()),
        "mean_optimal_distance": float(distances[reachable].mean()),
        "max_optimal_distance": int(distances[reachable].max()),
        "states_with_tied_optimal_actions": float(
            (mask.sum(axis=1) > 1)[reachable & (distances > 0)].mean()),
        "labels_optimal_fraction": float(chosen[reachable].mean()),
    }


# ------------------------------------------------------------------------ command line

def _build_command(args) -> int:
    dataset = build_dataset(args.seed, args.mechanism, args.size, args.train, args.valid,
                            args.test, decimation=tuple(args.decimation),
                            progress=not args.quiet)
    save_dataset(dataset, args.out, layout=args.layout)
    print(f"wrote {args.out}: {dataset.mechanism} {dataset.size}x{dataset.size}, "
          f"{len(dataset.train)}/{len(dataset.valid)}/{len(dataset.test)} mazes in "
          f"{dataset.meta['build_seconds']:.1f} s ({os.path.getsize(args.out) / 1e6:.1f} MB, "
          f"{args.layout} layout)")
    return 0


def _info_command(args) -> int:
    from jgppn.worlds.render_text import format_maze

    dataset = load_dataset(args.path)
    print(f"{args.path}: {dataset.mechanism} {dataset.size}x{dataset.size}  meta={dataset.meta}")
    for name in SPLITS:
        stats = split_statistics(dataset.mechanism, dataset.split(name))
        print(f"  {name:5s} " + "  ".join(
            f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in stats.items()))
    if len(dataset.train):
        split = dataset.train
        print("\ntrain maze 0 (# wall, G goal, arrows: label policy, orientation of the goal):")
        goal = split.goals[0]
        print(format_maze(split.mazes[0], goal, split.actions[0], dataset.mechanism,
                          orientation=int(goal[0])))
    return 0


def _convert_command(args) -> int:
    dataset = load_dataset(args.source)
    save_dataset(dataset, args.out, layout=args.layout)
    print(f"wrote {args.out} ({args.layout} layout)")
    return 0


def add_build_flags(parser, train: int = 25000, valid: int = 5000, test: int = 5000) -> None:
    """The flags of a dataset ``build`` command (``python -m jgppn.worlds.data build``, ``python -m
    jgppn.doom build``): ``--mechanism``, ``--size``, the split sizes and ``--seed``."""
    parser.add_argument("--mechanism", default="news", choices=["news", "moore", "diffdrive"])
    parser.add_argument("--size", type=int, default=15)
    parser.add_argument("--train", type=int, default=train)
    parser.add_argument("--valid", type=int, default=valid)
    parser.add_argument("--test", type=int, default=test)
    parser.add_argument("--seed", type=int, default=0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jgppn.worlds.data", description=__doc__.split(
        "\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    build = commands.add_parser("build", help="generate a dataset with labels")
    add_build_flags(build)
    build.add_argument("--decimation", type=float, nargs=2, default=(0.0, 1.0),
                       metavar=("LOW", "HIGH"), help="d ~ U(LOW, HIGH) per maze")
    build.add_argument("--layout", default="jgppn", choices=["jgppn", "original"])
    build.add_argument("--out", required=True)
    build.add_argument("--quiet", action="store_true", help="no progress bar")
    info = commands.add_parser("info", help="statistics and a picture of a dataset")
    info.add_argument("path")
    convert = commands.add_parser("convert", help="rewrite a dataset in another layout")
    convert.add_argument("source")
    convert.add_argument("out")
    convert.add_argument("--layout", default="jgppn", choices=["jgppn", "original"])
    args = parser.parse_args(argv)
    try:
        return {"build": _build_command, "info": _info_command,
                "convert": _convert_command}[args.command](args)
    except ValueError as err:  # DatasetError included: one clear line, no traceback
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
