"""The run-axis programs of a sweep (:mod:`jgppn.sweeps.sweep`), and where their runs are placed.

A sweep stacks its runs along a leading axis, :data:`AXIS`, sharded over a 1-D mesh of every
device (:func:`run_mesh`), the run count padded to a multiple of the device count
(:func:`pad_index`). Each device maps the per-run function over its block: vmapped, or
``chunk`` runs at a time by :func:`jax.lax.map` (:func:`resolve_chunk`). :func:`programs`
holds a configuration's init, epoch, final-metrics and whole-training programs (cached per
shape); :func:`sweep_train` is the whole training of every run as one pure program.
:mod:`jgppn.sweeps.sweep` re-exports these names.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jgppn.train.training import (
    HParams,
    TrainConfig,
    TrainData,
    check_hparams,
    init_state,
    run_epoch,
    selected_model_metrics,
    train_run,
)

AXIS = "runs"


# ----------------------------------------------------------------------------- placement

def run_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"runs"`` over ``devices`` (default: all devices of all processes)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.array(devices), (AXIS,))


def resolve_chunk(chunk, mesh: Mesh) -> int | None:
    """``chunk`` with ``"auto"`` resolved: vmap everything off CPU, one run at a time on CPU."""
    if chunk == "auto":
        return 1 if mesh.devices.flat[0].platform == "cpu" else None
    if chunk is None or chunk == "all":
        return None
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be 'auto', 'all', None or an integer >= 1, got {chunk!r}")
    return chunk


def padded_count(num_runs: int, mesh: Mesh) -> int:
    """``num_runs`` rounded up to a multiple of the mesh's device count."""
    return math.ceil(num_runs / mesh.size) * mesh.size


def pad_index(num_runs: int, mesh: Mesh) -> np.ndarray:
    """Run indices padded with copies of run 0 to :func:`padded_count`."""
    return np.array(list(range(num_runs)) + [0] * (padded_count(num_runs, mesh) - num_runs))


def global_arrays(tree, mesh: Mesh, spec: P):
    """Host arrays (the same on every process) as global arrays sharded by ``spec``."""
    sharding = NamedSharding(mesh, spec)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def to_host(tree):
    """Numpy copies of (possibly multi-process) global arrays, whole on every process."""

    def one(x):
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return np.asarray(x)
        from jax.experimental import multihost_utils  # gathers the other processes' shards

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree.map(one, tree)


def sync(name: str) -> None:
    """Wait for every process at barrier ``name`` (nothing with one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def is_main() -> bool:
    """Whether this is process 0, the one that writes result files."""
    return jax.process_index() == 0


# ----------------------------------------------------------------------------- programs

def _over_runs(fn: Callable, chunk: int | None) -> Callable:
    """``fn(*run_args, data)`` for one run -> the same over a leading run axis of run_args."""

    def local(run_args, data):
        one = lambda args: fn(*args, data)  # noqa: E731
        n = jax.tree.leaves(run_args)[0].shape[0]
        if chunk is None or chunk >= n:
            return jax.vmap(one)(run_args)
        return jax.lax.map(one, run_args, batch_size=None if chunk == 1 else chunk)

    return local


def _sharded(fn: Callable, mesh: Mesh, chunk: int | None) -> Callable:
    """Jit of ``fn`` mapped over runs, the run axis sharded over ``mesh``, data replicated."""
    mapped = jax.shard_map(_over_runs(fn, chunk), mesh=mesh, in_specs=(P(AXIS), P()),
                           out_specs=P(AXIS), check_vma=False)
    return jax.jit(mapped)


def _train_one(config: TrainConfig, seed, hparams: HParams, data: TrainData):
    """One whole run, as :func:`jgppn.train.training.make_train`'s ``train`` computes it."""
    return train_run(config, jax.random.key(seed), hparams, data)


@dataclasses.dataclass(frozen=True)
class Programs:
    """The compiled-on-first-use programs of one group configuration."""

    init: Callable  # ((seeds, hparams), data) -> stacked TrainState
    epoch: Callable  # ((state, hparams), data) -> (state, EpochMetrics)
    final: Callable  # ((state, hparams), data) -> dict of selected-model metrics
    train: Callable  # ((seeds, hparams), data) -> (state, history)


@functools.lru_cache(maxsize=32)
def programs(config: TrainConfig, mesh: Mesh, chunk: int | None) -> Programs:
    """The run-axis programs of ``config`` on ``mesh`` (cached: one compile per shape)."""
    return Programs(
        init=_sharded(lambda seed, hp, data: init_state(config, jax.random.key(seed), hp,
                                                        data.train), mesh, chunk),
        epoch=_sharded(lambda state, hp, data: run_epoch(config, state, hp, data), mesh, chunk),
        final=_sharded(lambda state, hp, data: selected_model_metrics(config, state, data),
                       mesh, chunk),
        train=_sharded(functools.partial(_train_one, config), mesh, chunk))


@functools.lru_cache(maxsize=32)
def epoch_program(config: TrainConfig, mesh: Mesh, chunk: int | None,
                  on_batches: Callable | None = None) -> Callable:
    """:attr:`Programs.epoch` whose scan over batches calls ``on_batches(done)`` (see
    :func:`jgppn.train.training.scan_batches`: once per report point, device and block of runs,
    :func:`run_blocks`); ``None`` is ``programs(config, mesh, chunk).epoch`` itself."""
    if on_batches is None:
        return programs(config, mesh, chunk).epoch
    return _sharded(lambda state, hp, data: run_epoch(config, state, hp, data, on_batches),
                    mesh, chunk)


def run_blocks(padded_runs: int, mesh: Mesh, chunk: int | None) -> int:
    """How many blocks of runs each device trains one after another (``chunk`` runs at a time
    by ``lax.map``, the last block the remainder; 1 when it vmaps them all)."""
    local = padded_runs // mesh.size
    return 1 if chunk is None or chunk >= local else math.ceil(local / chunk)


def stack_hparams(hparams: HParams | list, num_runs: int) -> HParams:
    """HParams of float32 arrays [num_runs]: from stacked arrays, scalars, or a list."""
    if isinstance(hparams, list | tuple) and not isinstance(hparams, HParams):
        hparams = HParams(*(np.array(v, np.float32) for v in zip(*hparams, strict=True)))
    out = HParams(*(np.broadcast_to(np.asarray(v, np.float32), (num_runs,)).copy()
                    for v in hparams))
    check_hparams(out)
    return out


def sweep_train(config: TrainConfig, data: TrainData, seeds, hparams: HParams | None = None,
                devices=None, chunk="auto"):
    """Train ``len(seeds)`` runs at once: ``(state, history)`` with a leading run axis.

    ``hparams`` fields are scalars (shared) or arrays [runs]. Run ``i`` equals
    ``make_train(config, data)(jax.random.key(seeds[i]), hparams_i)`` to float tolerance.
    The run axis is sharded over ``devices`` (default all); see the module doc for
    ``chunk``. One pure program: nothing is written.
    """
    seeds = np.asarray(seeds, np.int32).reshape(-1)
    mesh = run_mesh(devices)
    hp = stack_hparams(HParams() if hparams is None else hparams, len(seeds))
    index = pad_index(len(seeds), mesh)
    progs = programs(config, mesh, resolve_chunk(chunk, mesh))
    run_args = global_arrays((seeds[index], jax.tree.map(lambda v: v[index], hp)), mesh, P(AXIS))
    out = progs.train(run_args, global_arrays(to_host(data), mesh, P()))
    if jax.process_count() > 1:
        out = to_host(out)
    return jax.tree.map(lambda x: x[: len(seeds)], out)

