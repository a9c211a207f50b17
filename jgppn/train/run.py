"""A training run on disk: the per-epoch driver behind ``experiments.train``.

It runs the same compiled epoch as :func:`jgppn.train.training.make_train`, one epoch per call, so
that it can show progress, append ``history.jsonl`` and save an orbax checkpoint after every
epoch, and resume a killed run to the same result. A run directory holds:

- ``config.json``: the training configuration, hyperparameters, seed and data path;
- ``history.jsonl``: one line per finished epoch: its metrics, ``wall_seconds``,
  ``cpu_seconds`` (this process's CPU time in the epoch, all threads) and
  ``train_mazes_per_second`` (``train_spl`` / ``val_spl`` only in rows written since SPL was
  added, ``cpu_seconds`` only since it was; older rows load and resume without them);
- ``checkpoints/``: orbax checkpoints of the whole training state (the last two epochs);
- ``summary.json``: best epoch, validation / test %Opt, %Suc and SPL of the selected model,
  parameter count, training mazes/s and compile seconds (written at the end).
"""

from __future__ import annotations

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.io import checkpoint, configio
from jgppn.io.fileio import append_jsonl, atomic_open, read_json, read_jsonl, write_json
from jgppn.io.progress import BatchProgress
from jgppn.train.memory import check_fits
from jgppn.train.training import (
    THRESHOLDS,
    HParams,
    TrainConfig,
    check_data_matches,
    check_hparams,
    epochs_to_reach,
    jit_init_state,
    jit_run_epoch,
    jit_selected_model_metrics,
    num_params,
    prepare_data,
)
from jgppn.worlds.data import Dataset

# The sink of the in-epoch bar of every run of the process (programs are cached by it).
_BATCHES = BatchProgress()


class RunError(ValueError):
    """A run directory that cannot be used as asked; the message says why."""


def config_to_dict(config: TrainConfig) -> dict:
    """``config`` as JSON types, with its format version (:func:`jgppn.io.configio.to_record`):
    ``{"format": 1, "planner": {...}, "epochs": ..., ...}``."""
    return configio.to_record(config)


def config_from_dict(raw: dict) -> TrainConfig:
    """The inverse of :func:`config_to_dict`, also of the dicts stored before the format
    entry or a field existed (missing fields take their defaults); unknown fields are a
    :class:`RunError` naming them."""
    return configio.from_record(TrainConfig, raw, error=RunError)


def _float_row(metrics) -> dict:
    """An epoch's metrics (a NamedTuple or a dict of scalars) as JSON numbers."""
    items = metrics._asdict() if hasattr(metrics, "_asdict") else metrics
    return {name: (bool(v) if name == "diverged" else float(v)) for name, v in items.items()}


class EpochClock:
    """Times one epoch from its creation: :meth:`fields` gives the history row's timing
    entries, ``wall_seconds`` (elapsed), ``cpu_seconds`` (this process's CPU time, summed over
    its threads) and ``train_mazes_per_second`` (``mazes`` over the wall time). CPU over wall
    seconds is the cores the run had; below the machine's idle figure, other work shared it."""

    def __init__(self):
        self._wall, self._cpu = time.perf_counter(), time.process_time()

    def fields(self, mazes: int) -> dict:
        wall = time.perf_counter() - self._wall
        return {"wall_seconds": wall, "cpu_seconds": time.process_time() - self._cpu,
                "train_mazes_per_second": mazes / wall}


def open_run_dir(run_dir: str, record: dict, compare: tuple[str, ...], resume: bool,
                 normalise: dict | None = None) -> None:
    """Claim ``run_dir`` for the run described by ``record`` (written to ``config.json``).

    A directory that already holds a run is refused unless ``resume``, and then only if its
    ``compare`` entries equal ``record``'s, so nothing written before is overwritten.
    ``normalise[name]`` (optional) maps the stored entry before comparing, e.g. to fill in the
    defaults of fields added since the run was started.
    """
    config_path = os.path.join(run_dir, "config.json")
    if not os.path.exists(config_path):
        write_json(config_path, record)
        return
    if not resume:
        raise RunError(f"{run_dir} already holds a run; pass resume (--resume) to continue "
                       "it, or choose another output directory")
    before = read_json(config_path)
    for name, fn in (normalise or {}).items():
        if name in before:
            before[name] = fn(before[name])
    for name in compare:
        if before.get(name) != record[name]:
            raise RunError(f"{run_dir} was started with {name}={before.get(name)!r}, "
                           f"now {record[name]!r}: resume needs the same settings")


def restore_or_reset(mgr, state, history_path: str, resume: bool, *, epoch_of=None,
                     keep_sharding: bool = False, write: bool = True):
    """``(state, rows)``: the last checkpoint of ``mgr`` and the history rows up to it when
    resuming (later rows are dropped from the file), else ``state`` and a removed history.

    ``epoch_of(state)`` is the epochs done of a restored state (default ``int(state.epoch)``;
    a sweep's stacked state has one per run); ``keep_sharding`` restores every array with the
    sharding of ``state``'s (a sweep's global arrays); ``write`` False reads the history but
    leaves the file to another process (all but the main one of a multi-process sweep).
    """
    if resume and checkpoint.latest_step(mgr) is not None:
        state = checkpoint.restore(mgr, state, keep_sharding=keep_sharding)
        done = int(state.epoch) if epoch_of is None else epoch_of(state)
        rows = [r for r in read_jsonl(history_path) if r["epoch"] <= done] if os.path.exists(
            history_path) else []
        if write:
            with atomic_open(history_path, "w") as handle:  # drop epochs after the checkpoint
                handle.writelines(json.dumps(r) + "\n" for r in rows)
        return state, rows
    if write and os.path.exists(history_path):
        os.remove(history_path)
    return state, []


def run_epochs(run_dir: str, state, compile_epoch, *, epochs: int, num_batches: int,
               batch_size: int, desc: str, resume: bool, progress: bool, on_epoch=None,
               stop=None, postfix=(("loss", "train_loss"), ("val_opt", "val_opt")),
               fresh_after_restore: bool = False):
    """The epoch loop on disk shared by every run: resume, progress, history, checkpoints.

    ``state`` is a fresh :class:`jgppn.train.engine.TrainState` (the template a checkpoint is
    restored into when ``resume``). ``compile_epoch(state, on_batches)`` returns ``(epoch_fn,
    compile_seconds)``, ``epoch_fn(state) -> (state, metrics)`` (a NamedTuple or dict of
    scalars, with ``diverged``); ``on_batches`` is the in-epoch bar's sink (None without
    ``progress``). After each epoch a row (the metrics and :class:`EpochClock`'s timing
    entries) is appended to ``history.jsonl`` and the state checkpointed
    (orbax, the last two epochs), then ``on_epoch(epoch, row)`` is called. ``stop()``, asked
    before each epoch after the first, ends the loop early when true (a time budget).
    ``postfix``: (label, row key) pairs the epoch bar shows. ``fresh_after_restore`` copies a
    restored state through the host (restored arrays are committed to a device, and jit
    would compile anew for the difference).

    Returns ``(state, rows, compile_seconds)``: rows of every epoch done, earlier ones included.
    """
    history_path = os.path.join(run_dir, "history.jsonl")
    mgr = checkpoint.manager(os.path.join(run_dir, "checkpoints"))
    state, rows = restore_or_reset(mgr, state, history_path, resume)
    if fresh_after_restore:
        state = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), state)
    batches = _BATCHES if progress else None
    epoch_fn, compile_seconds = compile_epoch(state, batches)
    mazes = num_batches * batch_size
    from jgppn.io.progress import bar as progress_bar

    bar = progress_bar(epochs, initial=int(state.epoch), unit="epoch", desc=desc,
                       disable=not progress)
    first = True
    while int(state.epoch) < epochs and not bool(state.diverged):
        if stop is not None and not first and stop():
            break
        first = False
        if batches is not None:
            batches.start(num_batches, mazes, f"epoch {int(state.epoch) + 1}")
        clock = EpochClock()
        try:
            state, metrics = epoch_fn(state)
            jax.block_until_ready(state)
        finally:
            if batches is not None:
                batches.close()
        row = {"epoch": int(state.epoch), **_float_row(metrics), **clock.fields(mazes)}
        append_jsonl(history_path, row)
        checkpoint.save(mgr, int(state.epoch), state)
        rows.append(row)
        bar.set_postfix(**{label: f"{row[key]:.3f}" for label, key in postfix})
        bar.update(1)
        if on_epoch is not None:
            on_epoch(int(state.epoch), row)
    bar.close()
    mgr.close()
    return state, rows, compile_seconds


def training_hours(rows: list[dict]) -> float:
    """Hours spent in epochs, from a run's ``history.jsonl`` rows: the sum of their
    ``wall_seconds`` (each epoch's training and validation as :func:`run_epochs` timed it;
    compiling is not in it)."""
    return sum(r["wall_seconds"] for r in rows) / 3600


def training_mazes_per_second(rows: list[dict], mazes_per_epoch: int) -> float | None:
    """Training mazes per second over a run's ``history.jsonl`` rows: ``mazes_per_epoch``
    (summed over the runs a sweep trains at once) times the epochs, over their summed
    ``wall_seconds``; None before the first epoch."""
    walls = [r["wall_seconds"] for r in rows]
    return mazes_per_epoch * len(walls) / sum(walls) if walls else None


def cores_used(rows: list[dict]) -> float | None:
    """CPU seconds over wall seconds, summed over the rows that have ``cpu_seconds`` (rows
    written before it was recorded have not); None when none has. Wall seconds that other
    processes took from the run show as fewer cores than the machine's idle figure."""
    timed = [r for r in rows if "cpu_seconds" in r]
    if not timed:
        return None
    return sum(r["cpu_seconds"] for r in timed) / sum(r["wall_seconds"] for r in timed)


def progress_summary(state, rows: list[dict], mazes_per_epoch: int) -> dict:
    """The summary entries every run shares: epochs done, divergence, best epoch, the
    epochs to 50/75/90/95 % validation %Opt (-1: not reached) and training mazes/s."""
    val_curve = np.array([r["val_opt"] for r in rows], np.float32)
    reach = (np.asarray(epochs_to_reach(val_curve)) if rows
             else -np.ones(len(THRESHOLDS), int))
    return {
        "epochs_done": int(state.epoch), "diverged": bool(state.diverged),
        "best_epoch": int(state.best_epoch),
        "epochs_to_reach": {f"{int(t * 100)}": int(e)
                            for t, e in zip(THRESHOLDS, reach, strict=True)},
        "train_mazes_per_second": training_mazes_per_second(rows, mazes_per_epoch),
        "epoch_seconds_mean": (float(np.mean([r["wall_seconds"] for r in rows])) if rows
                               else None),
    }


def fit(config: TrainConfig, dataset: Dataset, seed: int, run_dir: str | os.PathLike,
        hparams: HParams = HParams(), resume: bool = False, progress: bool = True,
        data_path: str | None = None, on_epoch=None, stop=None) -> dict:
    """Train ``config`` on ``dataset`` into ``run_dir``; returns the summary.

    ``resume=True`` continues from the last checkpoint of the same configuration. Without it
    an existing run directory is refused, so nothing written before is overwritten.
    ``on_epoch(epoch, row)`` is called after each epoch's files are written. ``stop()``, when
    given, is asked before each epoch after the first: True ends training there (a time budget);
    the summary covers the epochs done, and ``resume=True`` continues the run later.
    ``progress`` shows an epoch bar and, during each epoch, a bar of its batches (mazes/s,
    time left); False compiles the epoch without any callback.
    """
    run_dir = os.path.abspath(os.fspath(run_dir))
    check_data_matches(config, dataset, data_path or "dataset")
    hp = check_hparams(hparams)
    record = {"config": config_to_dict(config),
              "hparams": {k: float(v) for k, v in hparams._asdict().items()},
              "seed": int(seed), "data": data_path, "mechanism": dataset.mechanism,
              "size": dataset.size}
    open_run_dir(run_dir, record, ("config", "hparams", "seed", "mechanism", "size"), resume,
                 normalise={"config": lambda raw: config_to_dict(config_from_dict(raw))})

    data = prepare_data(dataset)
    state = jit_init_state(config, jax.random.key(seed), hp, data.train)

    def compile_epoch(state, on_batches):
        start = time.perf_counter()
        compiled = jit_run_epoch.lower(config, state, hp, data, on_batches=on_batches).compile()
        # refuse a program too big for the device before it runs (StepMemoryError)
        check_fits(compiled, "the training epoch", remat=config.planner.remat)
        return (lambda s: compiled(s, hp, data)), time.perf_counter() - start

    num_batches = len(dataset.train) // config.batch_size
    state, rows, compile_seconds = run_epochs(
        run_dir, state, compile_epoch, epochs=config.epochs, num_batches=num_batches,
        batch_size=config.batch_size, desc=f"{config.planner.model} {dataset.mechanism}",
        resume=resume, progress=progress, on_epoch=on_epoch, stop=stop)

    final = {k: float(v) for k, v in jit_selected_model_metrics(config, state, data).items()}
    learning = progress_summary(state, rows, num_batches * config.batch_size)
    summary = {
        "model": config.planner.model, "mechanism": dataset.mechanism, "size": dataset.size,
        "k": config.planner.k, "f": config.planner.f, "seed": int(seed),
        "learning_rate": record["hparams"]["learning_rate"],
        "epochs_done": learning["epochs_done"], "diverged": learning["diverged"],
        "best_epoch": learning["best_epoch"], **final,
        "epochs_to_reach": learning["epochs_to_reach"],
        "num_params": num_params(config, data.train),
        "train_mazes_per_second": learning["train_mazes_per_second"],
        "compile_seconds": compile_seconds,
        "train_size": len(dataset.train), "valid_size": len(dataset.valid),
        "test_size": len(dataset.test),
    }
    write_json(os.path.join(run_dir, "summary.json"), summary)
    return summary


def load_run(run_dir: str | os.PathLike):
    """``(record, config)`` of a run directory: its config.json and TrainConfig."""
    run_dir = os.path.abspath(os.fspath(run_dir))
    config_path = os.path.join(run_dir, "config.json")
    if not os.path.exists(config_path):
        raise RunError(f"{run_dir}: not a run directory (no config.json)")
    record = read_json(config_path)
    return record, config_from_dict(record["config"])


def restore_best_params(run_dir: str | os.PathLike, config: TrainConfig, record: dict,
                        sample):
    """The selected (best-by-validation) parameters of a run's latest checkpoint."""
    run_dir = os.path.abspath(os.fspath(run_dir))
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    if not os.path.isdir(ckpt_dir):
        raise checkpoint.CheckpointError(f"{ckpt_dir}: no checkpoints in this run directory")
    hp = check_hparams(HParams(**record["hparams"]))
    template = jit_init_state(config, jax.random.key(0), hp, sample)
    mgr = checkpoint.manager(ckpt_dir)
    try:
        state = checkpoint.restore(mgr, template)
    finally:
        mgr.close()
    return state.best_params, int(state.best_epoch)
