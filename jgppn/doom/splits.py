"""3D splits on the device: a dataset directory's images, mazes, goal maps, actions and
optimal distances as :class:`DoomSplit` arrays (:func:`load_doom_data`, :func:`doom_split`)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.worlds.mechanisms import get_mechanism
from jgppn.worlds.planning import optimal_distances_unchecked


class DoomSplit(NamedTuple):
    """A split on the device: images uint8 [N,4,S,S,3,H,W], mazes uint8 [N,S,S], goal maps
    uint8 [N,O,S,S], actions uint8 [N,O,S,S], optimal distances int32 [N,O,S,S]."""

    images: jax.Array
    mazes: jax.Array
    goal_maps: jax.Array
    actions: jax.Array
    distances: jax.Array


class DoomData(NamedTuple):
    train: DoomSplit
    valid: DoomSplit
    test: DoomSplit


def optimal_distances_fixed(mechanism: str, mazes, goal_maps, chunk: int = 128) -> jax.Array:
    """Optimal distances int32 [N, O, S, S] in chunks of a fixed size (the last padded), so
    splits and blocks of every size share one compiled search."""
    mech = get_mechanism(mechanism)
    n = mazes.shape[0]
    if n == 0:
        return jnp.zeros(goal_maps.shape, jnp.int32)
    index = np.minimum(np.arange(-(-n // chunk) * chunk), n - 1)
    mazes, goal_maps = jnp.asarray(mazes)[index], jnp.asarray(goal_maps)[index]
    parts = [optimal_distances_unchecked(mech, mazes[i:i + chunk], goal_maps[i:i + chunk])
             for i in range(0, len(index), chunk)]
    return jnp.concatenate(parts)[:n]


def doom_split(mechanism: str, images, mazes, goal_maps, actions) -> DoomSplit:
    """Arrays of one split (numpy or jax) on the device, with optimal distances."""
    mazes, goal_maps, actions = (jnp.asarray(np.asarray(a, np.uint8))
                                 for a in (mazes, goal_maps, actions))
    images = jnp.asarray(images, jnp.uint8)
    if images.shape[0] != mazes.shape[0] or images.shape[2:4] != mazes.shape[1:]:
        raise ValueError(f"images {images.shape} do not match mazes {mazes.shape}")
    return DoomSplit(images, mazes, goal_maps, actions,
                     optimal_distances_fixed(mechanism, mazes, goal_maps))


def load_doom_data(directory, splits=("train", "valid", "test")) -> tuple[DoomData, dict]:
    """A ``jgppn.doom`` dataset directory as :class:`DoomData` (and its build config)."""
    from .dataset import load_doom_split, load_manifest

    config = load_manifest(directory)["config"]
    parts = {}
    for name in ("train", "valid", "test"):
        if name in splits:
            arrays = load_doom_split(directory, name,
                                     ("images", "mazes", "goal_maps", "actions"))
        else:
            arrays = {}
        if not arrays:
            arrays = empty_arrays(config)
        parts[name] = doom_split(config["mechanism"], arrays["images"], arrays["mazes"],
                                 arrays["goal_maps"], arrays["actions"])
        del arrays
    return DoomData(**parts), config


def empty_arrays(config: dict) -> dict:
    """Zero-maze arrays shaped for a dataset of build config ``config``."""
    s, h = config["size"], config["image_size"]
    o = get_mechanism(config["mechanism"]).num_orientations
    return {"images": np.zeros((0, 4, s, s, 3, h, h), np.uint8),
            "mazes": np.zeros((0, s, s), np.uint8),
            "goal_maps": np.zeros((0, o, s, s), np.uint8),
            "actions": np.zeros((0, o, s, s), np.uint8)}
