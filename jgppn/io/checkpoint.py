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
    # The handler named up front lets ``item_metadata`` read a step's shapes before restoring.
    return ocp.CheckpointManager(path, options=options,
                                 item_handlers=ocp.StandardCheckpointHandler())


def save(mgr: ocp.CheckpointManager, step: int, state) -> None:
    """Save ``state`` (any pytree of arrays) as ``step`` and wait until it is on disk."""
    mgr.save(step, args=ocp.args.StandardSave(state))
    mgr.wait_until_finished()


def latest_step(mgr: ocp.CheckpointManager) -> int | None:
    return mgr.latest_step()


def _check_matches(mgr: ocp.CheckpointManager, step: int, abstract) -> None:
    """Compare the stored arrays' names, shapes and dtypes with ``abstract``'s, before reading.

    A mismatch found by orbax itself surfaces only after it has started reading every array
    in the background, and its abandoned reads are not cancelled cleanly; the stored
    metadata answers the same question without touching the arrays.
    """
    try:
        stored = mgr.item_metadata(step)
        stored = {leaf.name: (tuple(leaf.shape), str(leaf.dtype))
                  for leaf in jax.tree.leaves(getattr(stored, "tree", stored))}
    except Exception as err:  # a damaged _METADATA or manifest: any of json's, orbax's errors
        raise CheckpointError(f"{mgr.directory}: checkpoint {step} cannot be restored: its "
                              f"metadata is unreadable ({type(err).__name__}: "
                              f"{str(err)[:200]})") from None
    # orbax's own names for the leaves ("params.lstm.w_ih", "opt_state.1.0.nu.c0.bias").
    wanted = {name: (tuple(x.shape), str(x.dtype))
              for name, x in ocp.tree.to_flat_dict(abstract, sep=".").items()}
    if stored == wanted:
        return
    missing = sorted(set(wanted) - set(stored))
    extra = sorted(set(stored) - set(wanted))
    differ = sorted(n for n in set(wanted) & set(stored) if wanted[n] != stored[n])
    detail = "; ".join(
        part for part in (
            f"not in the checkpoint: {missing[:3]}" if missing else "",
            f"not in the model: {extra[:3]}" if extra else "",
            ", ".join(f"{n}: stored {stored[n][0]} {stored[n][1]}, model {wanted[n][0]} "
                      f"{wanted[n][1]}" for n in differ[:3])) if part)
    raise CheckpointError(f"{mgr.directory}: checkpoint {step} cannot be restored into this "
                          f"model ({detail})")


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
    _check_matches(mgr, step, abstract)
    try:
        return mgr.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as err:  # orbax raises many types for damaged or mismatched files
        raise CheckpointError(f"{mgr.directory}: checkpoint {step} cannot be restored into "
                              f"this model ({type(err).__name__}: {str(err)[:300]})") from None
