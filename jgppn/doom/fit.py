"""The 3D run on disk: :func:`fit_doom` over a ``jgppn.doom`` dataset directory, held on the
device or streamed from its shards (:func:`stream_epoch`), on the shared driver
:func:`jgppn.train.run.run_epochs` (history.jsonl, orbax checkpoints, resume, summary.json); the
run record's config (:func:`config_to_dict`, :func:`config_from_dict`)."""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.io import configio
from jgppn.io.fileio import write_json
from jgppn.train.engine import HParams, TrainState, check_hparams
from jgppn.train.run import RunError, open_run_dir, progress_summary, run_epochs

from .splits import DoomSplit, doom_split, empty_arrays, load_doom_data
from .stream import prefetch, stream_blocks
from .training import (
    METRICS,
    PAPER_HPARAMS,
    DoomTask,
    DoomTrainConfig,
    EpochMetrics,
    check_data_matches,
    evaluate_batched,
    jit_finish_epoch,
    jit_init_state,
    jit_train_epoch,
    jit_train_steps,
    num_params,
)


def config_to_dict(config: DoomTrainConfig) -> dict:
    """JSON-ready dict (tuples become lists) with its format version
    (:func:`jgppn.io.configio.to_record`)."""
    return configio.to_record(config)


def config_from_dict(raw: dict) -> DoomTrainConfig:
    """The inverse of :func:`config_to_dict`, also of dicts stored before the format entry
    or a field existed (defaults filled in); unknown fields are a :class:`RunError`."""
    return configio.from_record(DoomTrainConfig, raw, error=RunError)


def normalised_config_dict(raw: dict) -> dict:
    """A stored config dict with the defaults of fields added since it was written."""
    return config_to_dict(config_from_dict(raw))


def _device_block(mechanism, arrays) -> DoomSplit:
    return doom_split(mechanism, arrays["images"], arrays["mazes"], arrays["goal_maps"],
                      arrays["actions"])


def stream_evaluate(config: DoomTrainConfig, params, directory, split: str,
                    block_mazes: int) -> np.ndarray:
    """Means of the :data:`METRICS` over a split read block by block from disk."""
    sums, n = np.zeros(len(METRICS)), 0
    for arrays in prefetch(stream_blocks(directory, split, block_mazes, 1, None)):
        block = _device_block(config.planner.mechanism, arrays)
        count = block.mazes.shape[0]
        sums += evaluate_batched(config, params, block) * count
        n += count
    return sums / max(n, 1)


def stream_epoch(config: DoomTrainConfig, state: TrainState, hparams: HParams, directory,
                 block_mazes: int, on_batches=None) -> tuple[TrainState, EpochMetrics]:
    """One epoch streamed from disk: the same state transition as :func:`run_epoch` (the
    shuffle differs: a numpy generator seeded by the state's key). ``on_batches(done)``, when
    given, is called on the host after each block with the batches done so far."""
    key = jax.random.wrap_key_data(state.key)
    key, shuffle_key = jax.random.split(key)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(shuffle_key)))
    params, opt_state, sums, count = state.params, state.opt_state, 0.0, 0
    b = config.batch_size
    for arrays in prefetch(stream_blocks(directory, "train", block_mazes, b, rng)):
        block = _device_block(config.planner.mechanism, arrays)
        order = jnp.arange(block.mazes.shape[0], dtype=jnp.int32).reshape(-1, b)
        params, opt_state, per_batch = jit_train_steps(config, params, opt_state, hparams,
                                                       block, order)
        sums = sums + np.asarray(per_batch).sum(axis=0)  # waits for the block
        count += per_batch.shape[0]
        if on_batches is not None:
            on_batches(count)
    train = jnp.asarray(sums / max(count, 1), jnp.float32)
    val = jnp.asarray(stream_evaluate(config, params, directory, "valid", block_mazes),
                      jnp.float32)
    return jit_finish_epoch(state, params, opt_state, key, train, val)


def _sample(config: DoomTrainConfig, data_config: dict) -> DoomSplit:
    arrays = empty_arrays(data_config)
    s, h, o = data_config["size"], data_config["image_size"], arrays["goal_maps"].shape[1]
    return DoomSplit(jnp.zeros((1, 4, s, s, 3, h, h), jnp.uint8),
                     jnp.zeros((1, s, s), jnp.uint8), jnp.zeros((1, o, s, s), jnp.uint8),
                     jnp.zeros((1, o, s, s), jnp.uint8), jnp.zeros((1, o, s, s), jnp.int32))


def fit_doom(config: DoomTrainConfig, data_dir, seed: int, run_dir,
             hparams: HParams = PAPER_HPARAMS, resume: bool = False,
             progress: bool = True, stream_mazes: int | None = None, on_epoch=None,
             stop=None) -> dict:
    """Train ``config`` on the 3D dataset in ``data_dir`` into ``run_dir``; the summary.

    ``run_dir`` gets config.json, history.jsonl (one row per epoch), checkpoints/ (orbax, the
    last two epochs) and summary.json (:func:`jgppn.train.run.run_epochs`). ``resume=True``
    continues the last checkpoint of the same settings; without it an existing run is
    refused. ``stream_mazes`` (a multiple of the batch size): read the data from disk in
    blocks of that many mazes instead of holding it on the device. ``on_epoch(epoch, row)``
    is called after each epoch is on disk; ``stop()``, asked before each epoch after the
    first, ends training early when true. ``progress`` shows an epoch bar and, during each
    epoch, a bar of its batches (mazes/s, time left); False compiles the epoch without any
    callback.
    """
    from .dataset import load_manifest

    run_dir = os.path.abspath(os.fspath(run_dir))
    data_dir = os.path.abspath(os.fspath(data_dir))
    manifest = load_manifest(data_dir)
    data_config = manifest["config"]
    check_data_matches(config, data_config, data_config["num"]["train"],
                       data_config["num"]["valid"], data_dir)
    if stream_mazes is not None and (stream_mazes < config.batch_size
                                     or stream_mazes % config.batch_size):
        raise ValueError(f"stream_mazes must be a multiple of the batch size "
                         f"{config.batch_size}, got {stream_mazes}")
    hp = check_hparams(hparams)
    record = {"config": config_to_dict(config),
              "hparams": {k: float(v) for k, v in hparams._asdict().items()},
              "seed": int(seed), "data": data_dir, "data_config": data_config}
    open_run_dir(run_dir, record, ("config", "hparams", "seed", "data_config"), resume,
                 normalise={"config": normalised_config_dict})

    tic = time.perf_counter()
    data = None
    if stream_mazes is None:
        data, _ = load_doom_data(data_dir)
        sample = data.train
    else:
        sample = _sample(config, data_config)
    load_seconds = time.perf_counter() - tic
    # The per-epoch programs do not depend on the number of epochs: compile them for a
    # config with epochs=1, so runs of any length (and resumed cells) share them.
    program = dataclasses.replace(config, epochs=1)
    state = jit_init_state(program, jax.random.key(seed), hp, sample)

    def compile_epoch(state, on_batches):
        if data is None:
            return (lambda s: stream_epoch(program, s, hp, data_dir, stream_mazes,
                                           on_batches)), 0.0
        tic = time.perf_counter()
        compiled = jit_train_epoch.lower(program, state, hp, data.train,
                                         on_batches=on_batches).compile()

        def epoch_fn(s):
            params, opt_state, key, train = compiled(s, hp, data.train)
            val = jnp.asarray(evaluate_batched(program, params, data.valid), jnp.float32)
            return jit_finish_epoch(s, params, opt_state, key, train, val)

        return epoch_fn, time.perf_counter() - tic

    num_batches = data_config["num"]["train"] // config.batch_size
    state, rows, compile_seconds = run_epochs(
        run_dir, state, compile_epoch, epochs=config.epochs, num_batches=num_batches,
        batch_size=config.batch_size,
        desc=f"3d {config.planner.model} {config.planner.mechanism}", resume=resume,
        progress=progress, on_epoch=on_epoch, stop=stop,
        postfix=(("loss", "train_loss"), ("acc", "val_acc"), ("val_opt", "val_opt")),
        fresh_after_restore=True)

    tic = time.perf_counter()
    final = {}
    for prefix, split in DoomTask.final_splits:
        if data is not None:
            means = evaluate_batched(program, state.best_params, getattr(data, split))
        else:
            means = stream_evaluate(program, state.best_params, data_dir, split,
                                    stream_mazes)
        final.update({f"{prefix}_{name}": float(means[i]) for i, name in enumerate(METRICS)})
    final_seconds = time.perf_counter() - tic
    learning = progress_summary(state, rows, num_batches * config.batch_size)
    planner = config.planner
    summary = {
        "model": planner.model, "mechanism": planner.mechanism, "size": data_config["size"],
        "image_size": data_config["image_size"], "k": planner.k, "f": planner.f,
        "l_h": planner.l_h, "l_q": planner.l_q, "seed": int(seed),
        "learning_rate": record["hparams"]["learning_rate"],
        "design_weight": config.design_weight, "epochs": config.epochs,
        "epochs_done": learning["epochs_done"], "diverged": learning["diverged"],
        "best_epoch": learning["best_epoch"], **final,
        "epochs_to_reach": learning["epochs_to_reach"],
        "num_params": num_params(config, sample),
        "train_mazes_per_second": learning["train_mazes_per_second"],
        "epoch_seconds_mean": learning["epoch_seconds_mean"],
        "compile_seconds": compile_seconds, "load_seconds": load_seconds,
        "final_eval_seconds": final_seconds, "streamed": stream_mazes is not None,
        "train_size": data_config["num"]["train"], "valid_size": data_config["num"]["valid"],
        "test_size": data_config["num"]["test"],
    }
    write_json(os.path.join(run_dir, "summary.json"), summary)
    return summary


