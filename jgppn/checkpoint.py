"""Orbax checkpoints of training states: absolute paths, atomic saves, typed restores."""

from __future__ import annotations

import os
import warnings

import jax

with warnings.catch_warnings():  # jax 0.12 deprecates a sharding class orbax still imports
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    import orbax.checkpoint as ocp


class CheckpointError(ValueError):
    """A checkpoint directory that cannot be restored; the message names it."""


def manager(directory: str | os.PathLike, max_to_keep: int = 2) -> ocp.CheckpointManager:
    """A checkpoint manager over ``directory`` (made absolute: orbax needs that).

    Orbax writes each step to a temporary directory and renames it when complete, so a
    killed save leaves the previous checkpoint intact.
    """
    path = os.path.abspath(os.fspath(directory))
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                           cleanup_tmp_directories=True)
    return ocp.CheckpointManager(path, options=options)


def save(mgr: ocp.CheckpointManager, step: int, state) -> None:
    """Save ``state`` (any pytree of arrays) as ``step`` and wait until it is on disk."""
    mgr.save(step, args=ocp.args.StandardSave(state))
    mgr.wait_until_finished()


def latest_step(mgr: ocp.CheckpointManager) -> int | None:
    return mgr.latest_step()


def restore(mgr: ocp.CheckpointManager, template, step: int | None = None,
            keep_sharding: bool = False):
    """Restore into the structure of ``template`` (a state or its ``jax.eval_shape``).

    Restoring into an abstract target keeps optax's NamedTuple states as they are.
    ``keep_sharding``: every array is restored with the sharding of ``template``'s (global
    arrays over a mesh of devices, as a sweep's stacked state).
    """
    step = mgr.latest_step() if step is None else step
    if step is None:
        raise CheckpointError(f"{mgr.directory}: no checkpoint to restore")

    def abstract_leaf(x):
        sharding = x.sharding if keep_sharding else None
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)

    abstract = jax.tree.map(abstract_leaf, template)
    try:
        return mgr.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as err:  # orbax raises many types for damaged or mismatched files
        raise CheckpointError(f"{mgr.directory}: checkpoint {step} cannot be restored into "
                              f"this model ({type(err).__name__}: {str(err)[:300]})") from None
