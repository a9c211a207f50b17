"""3D (ViZDoom) maze datasets: compressed, resumable shards of first-person views.

A dataset directory holds

- ``mazes.npz``: the 2D dataset (``jgppn.worlds.data`` layout: mazes, goals, optimal actions of the
  train / valid / test splits), written first;
- ``{split}-{k:05d}.npz``: shard ``k`` of a split, ``np.savez_compressed`` with
  ``images`` uint8 [n, 4, S, S, 3, H, W] (see ``jgppn.doom.render``), ``mazes`` uint8
  [n, S, S], ``goal_maps`` uint8 [n, O, S, S], ``actions`` uint8 [n, O, S, S] (the label: the
  optimal action index at every state, random tie-breaking), ``index`` int64 [n] (position in
  the split) and ``wall_texture`` (one name per maze);
- ``manifest.json``: the build configuration and every shard's file, range and state.

Every file is written atomically, so a shard that exists is complete: an interrupted build
re-run with the same arguments skips the shards it has and renders the rest.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence

import numpy as np

from .render_pool import RenderPool
from .wad import WALL_TEXTURES, atomic_file

FORMAT = "jgppn-doom-v1"
SPLITS = ("train", "valid", "test")
MANIFEST = "manifest.json"
MAZES_FILE = "mazes.npz"


def shard_name(split: str, index: int) -> str:
    """File name of shard ``index`` of ``split``: ``train-00000.npz``."""
    return f"{split}-{index:05d}.npz"


def _write_json(path: str, obj) -> None:
    with atomic_file(path) as handle:
        handle.write((json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def _read_json(path: str):
    with open(path) as handle:
        return json.load(handle)


# ---------------------------------------------------------------------------- 2D mazes

def _make_split_mazes(seed: int, mechanism: str, size: int, counts: dict[str, int]):
    """The 2D splits as a ``jgppn.worlds.data.Dataset`` (mazes, goal maps, optimal actions).

    A thin wrapper of ``jgppn.worlds.data.build_dataset`` (splits without duplicates, optimal-action
    labels with random tie-breaking), the single place to change the maze source.
    """
    from jgppn.worlds.data import build_dataset

    dataset = build_dataset(seed, mechanism, size, counts["train"], counts["valid"],
                            counts["test"], progress=False)
    return dataset


def _load_or_make_mazes(directory: str, config: dict):
    """The 2D dataset of a build: read ``mazes.npz`` if present, else make and write it."""
    from jgppn.worlds.data import load_dataset, save_dataset

    path = os.path.join(directory, MAZES_FILE)
    counts = {split: config["num"][split] for split in SPLITS}
    if os.path.exists(path):
        dataset = load_dataset(path, config["mechanism"], config["size"])
        found = {split: len(dataset.split(split)) for split in SPLITS}
        if found != counts:
            raise ValueError(f"{path}: split sizes {found}, expected {counts}")
        return dataset
    dataset = _make_split_mazes(config["seed"], config["mechanism"], config["size"], counts)
    save_dataset(dataset, path)
    return dataset


def wall_textures_for(config: dict, split: str, num: int) -> list[str]:
    """One wall texture name per maze: fixed, or drawn per maze from ``WALL_TEXTURES``."""
    if config["textures"] == "fixed":
        return [WALL_TEXTURES[0]] * num
    rng = np.random.default_rng([config["seed"], SPLITS.index(split)])
    return [WALL_TEXTURES[k] for k in rng.integers(len(WALL_TEXTURES), size=num)]


# ---------------------------------------------------------------------------- building

def _plan(config: dict) -> dict[str, list[dict]]:
    """Shards per split: ``[{"file", "start", "count"}]``."""
    plan = {}
    for split in SPLITS:
        num, step = config["num"][split], config["shard_size"]
        plan[split] = [
            {"file": shard_name(split, k), "start": start, "count": min(step, num - start)}
            for k, start in enumerate(range(0, num, step))
        ]
    return plan


def _check_manifest(directory: str, config: dict) -> None:
    path = os.path.join(directory, MANIFEST)
    if os.path.exists(path):
        old = _read_json(path).get("config")
        if old != config:
            raise ValueError(f"{path} was built with another configuration:\n  {old}\n"
                             f"not\n  {config}\n(use another --out directory)")


def _shard_ok(path: str, mazes: np.ndarray) -> bool:
    """A shard file exists and holds these mazes (atomic writes: existing = complete)."""
    if not os.path.exists(path):
        return False
    with np.load(path) as shard:
        if not np.array_equal(shard["mazes"], mazes):
            raise ValueError(f"{path} holds other mazes than this build's; remove it")
    return True


def _save_shard(path: str, **arrays) -> None:
    with atomic_file(path) as handle:
        np.savez_compressed(handle, **arrays)


def _finish_shard(directory: str, manifest: dict, entry: dict, part, names, wait) -> None:
    """Wait for a shard's images, write it, then record it in the manifest."""
    lo, hi = entry["start"], entry["start"] + entry["count"]
    _save_shard(os.path.join(directory, entry["file"]), images=wait(),
                mazes=part.mazes.astype(np.uint8), goal_maps=part.goal_maps.astype(np.uint8),
                actions=part.actions.astype(np.uint8), index=np.arange(lo, hi, dtype=np.int64),
                wall_texture=np.array(names))
    entry["complete"] = True
    _write_json(os.path.join(directory, MANIFEST), manifest)


def build_doom_dataset(
    out: str | os.PathLike,
    mechanism: str = "news",
    size: int = 15,
    num_train: int = 1000,
    num_valid: int = 200,
    num_test: int = 200,
    *,
    seed: int = 0,
    image_size: int = 64,
    shard_size: int = 64,
    wall_views: str = "inside",
    textures: str = "fixed",
    workers: int | None = None,
    chunk_size: int = 8,
    progress: bool = True,
) -> dict:
    """Build (or finish) a 3D dataset in directory ``out``; returns the manifest.

    ``textures``: "fixed" (STARTAN2) or "random" (a wall texture per maze from
    ``WALL_TEXTURES``). Other arguments: see ``jgppn.doom.render``.
    """
    from jgppn.io.progress import bar as progress_bar

    if textures not in ("fixed", "random"):
        raise ValueError(f"textures must be 'fixed' or 'random', not {textures!r}")
    directory = os.fspath(out)
    os.makedirs(directory, exist_ok=True)
    config = {
        "format": FORMAT, "mechanism": mechanism, "size": int(size), "seed": int(seed),
        "num": {"train": int(num_train), "valid": int(num_valid), "test": int(num_test)},
        "image_size": int(image_size), "shard_size": int(shard_size),
        "wall_views": wall_views, "textures": textures,
    }
    _check_manifest(directory, config)
    manifest = {"config": config, "layout": "images [n, 4, S, S, 3, H, W] (orientation N,E,W,S)",
                "shards": {split: [dict(s, complete=False) for s in shards]
                           for split, shards in _plan(config).items()}}
    manifest_path = os.path.join(directory, MANIFEST)
    if not os.path.exists(manifest_path):  # first: it guards mazes.npz against other configs
        _write_json(manifest_path, manifest)
    dataset = _load_or_make_mazes(directory, config)
    todo = []
    for split in SPLITS:
        for entry in manifest["shards"][split]:
            lo, hi = entry["start"], entry["start"] + entry["count"]
            mazes = dataset.split(split).mazes[lo:hi]
            entry["complete"] = _shard_ok(os.path.join(directory, entry["file"]), mazes)
            if not entry["complete"]:
                todo.append((split, entry))
    _write_json(manifest_path, manifest)
    total = sum(entry["count"] for _, entry in todo)
    if not todo:
        return manifest
    bar = progress_bar(total, desc=f"doom {mechanism} {size}x{size}", unit="maze",
                       disable=not progress)
    with RenderPool(workers, image_size=image_size, wall_views=wall_views) as pool:
        # Keep the workers busy while the main process compresses the previous shard.
        chunk = max(1, min(chunk_size, -(-shard_size // pool.workers)))
        jobs = []
        for split, entry in todo:
            lo, hi = entry["start"], entry["start"] + entry["count"]
            part = dataset.split(split).take(slice(lo, hi))
            names = wall_textures_for(config, split, config["num"][split])[lo:hi]
            wait = pool.submit(part.mazes, chunk_size=chunk, wall_textures=names,
                               progress=bar.update)
            jobs.append((entry, part, names, wait))
            if len(jobs) > 1:
                _finish_shard(directory, manifest, *jobs.pop(0))
        for job in jobs:
            _finish_shard(directory, manifest, *job)
    bar.close()
    return manifest


# ---------------------------------------------------------------------------- loading

def load_manifest(directory: str | os.PathLike) -> dict:
    """The manifest of a 3D dataset directory."""
    path = os.path.join(os.fspath(directory), MANIFEST)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: not a jgppn 3D dataset (no manifest)")
    manifest = _read_json(path)
    if manifest.get("config", {}).get("format") != FORMAT:
        raise ValueError(f"{path}: unknown format {manifest.get('config', {}).get('format')}")
    return manifest


def load_doom_shards(
    directory: str | os.PathLike,
    split: str = "train",
    keys: Sequence[str] | None = None,
    allow_incomplete: bool = False,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield the shards of ``split`` in order, each ``{key: array}`` (all keys by default).

    Raises if a shard is missing, unless ``allow_incomplete`` (then missing ones are skipped).
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    directory = os.fspath(directory)
    for entry in load_manifest(directory)["shards"][split]:
        path = os.path.join(directory, entry["file"])
        if not os.path.exists(path):
            if allow_incomplete:
                continue
            raise FileNotFoundError(f"{path}: shard missing (build not finished?)")
        with np.load(path) as shard:
            yield {key: shard[key] for key in (keys or shard.files)}


def load_doom_split(directory: str | os.PathLike, split: str = "train",
                    keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """A whole split as arrays ``{key: [N, ...]}`` (images of 15×15 mazes: 11 MB a maze)."""
    parts = list(load_doom_shards(directory, split, keys))
    if not parts:
        return {}
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
