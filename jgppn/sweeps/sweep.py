"""Sweeps: many training runs stacked along a run axis, laid over every device.

Two entry points:

- :func:`sweep_train` ``(config, data, seeds, hparams)``: the whole training of every run as
  one pure, jit-compiled program, ``train`` of :mod:`jgppn.train.training` mapped over a leading
  run axis (seeds and float hyperparameters), for notebooks.
- :func:`run_sweep` ``(spec, out_dir)``: the on-disk driver behind ``experiments.sweep``. For
  each group of a :class:`~jgppn.sweeps.sweep_spec.SweepSpec` it compiles one per-epoch program
  over all the group's runs, shows progress, checkpoints the stacked state with orbax after
  every epoch (a killed sweep resumes mid-group), writes each finished group's results
  atomically (skipped on resume), and at the end a results file with a row per run and a
  summary per configuration (mean ± std over seeds).

**Equivalence.** Run ``i`` computes exactly what ``make_train(config, data)(key(seed_i),
hparams_i)`` computes (same init, shuffles, updates, selection), so results equal the
standalone run's to float tolerance (differences of about 1e-7 come from XLA fusing the
batched program differently).

**Divergence.** Runs are independent: a run whose loss or parameters turn non-finite is
marked ``diverged`` (its best-by-validation model is the last one before) while the others go
on unchanged. A group stops early only once all its runs have diverged.

**Devices.** The run axis is sharded over a 1-D :class:`~jax.sharding.Mesh` of all devices
(``jax.devices()``: every local GPU, or every device of every process after
``jax.distributed.initialize``); the data is replicated. The per-run program is wrapped in
:func:`jax.shard_map`, so each device trains its own block of runs with no communication.
The run count is padded to a multiple of the device count with copies of run 0, dropped from
every result. Multi-process sweeps are plain JAX multi-controller programs: every process
runs the same driver, builds the same global arrays, and process 0 alone writes results
(``out_dir`` must be on a file system all processes share: orbax writes each process's
shards, and every process reads finished groups back on resume). A checkpointed group
resumes on the same number of devices (the padded run count is part of its shapes).

**Within a device** (``chunk``): ``None`` vmaps all of its runs at once (one wide program: the
right choice on accelerators); an integer ``c`` maps over them ``c`` at a time with
:func:`jax.lax.map` (``c = 1``: one after another, each exactly the single-run computation).
``"auto"`` picks ``None`` on GPU/TPU and 1 on CPU: there, per-run weights turn every matmul
into a batched one with small batches, which XLA:CPU runs slower than separate matmuls
(``experiments.bench.bench_sweep``; measured in experiments/bench/PERFORMANCE.md).

**Structural settings** (model, mechanism, maze size, K, F, l_h, l_q) change shapes, so each
combination is its own group and its own compiled program; programs are cached by
configuration, so repeated groups (or a resumed sweep in the same process) compile once.
Alternatives, and what they would cost:

- *F by zero-masked kernels padded to the largest F*: every run then pays the largest F's
  convolution cost (F=3 next to F=11 is 13x the recurrent-conv FLOPs), and the weight
  initialisation (fan-in) and gradient clipping norm would differ from a standalone F run
  unless masked with care, breaking run-for-run equality with standalone training.
- *K by freezing the state after K steps*: every run pays the largest K's forward and
  backward steps (K=5 next to K=30 is 6x), and activations for backprop scale with the
  largest K; again only worth it when compile time dominates (very short runs, many K).
- *One program per group* (chosen): a compile per group (seconds to tens of seconds on CPU,
  reported per group as ``compile_seconds``), no wasted FLOPs, exact standalone equality.

**Files** of ``out_dir``: ``spec.json``; ``groups/<group>/`` with ``history.jsonl`` (per epoch,
per-run lists), ``checkpoints/`` (orbax, stacked state) and ``result.json`` (rows and
curves, written when the group is done); ``results.jsonl`` (a row per run),
``summary.json`` and ``summary.md`` (one row per configuration).

The run-axis programs and their placement live in :mod:`jgppn.sweeps.sweep_programs`, the summary
in :mod:`jgppn.sweeps.sweep_summary`; their names import from here too.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping

import jax
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from jgppn.io import checkpoint
from jgppn.io.fileio import append_jsonl, atomic_open, read_json, write_json
from jgppn.io.progress import BatchProgress
from jgppn.sweeps.sweep_programs import (  # noqa: F401  (Programs, padded_count, sweep_train: re-exported)
    AXIS,
    Programs,
    epoch_program,
    global_arrays,
    is_main,
    pad_index,
    padded_count,
    programs,
    resolve_chunk,
    run_blocks,
    run_mesh,
    stack_hparams,
    sweep_train,
    sync,
    to_host,
)
from jgppn.sweeps.sweep_spec import Group, SweepSpec, SweepSpecError, run_hparams
from jgppn.sweeps.sweep_summary import (  # noqa: F401  (CONFIG_KEYS, SUMMARY_METRICS: re-exported)
    CONFIG_KEYS,
    REACH_KEYS,
    SUMMARY_METRICS,
    summarize,
    summary_markdown,
)
from jgppn.train.run import EpochClock, restore_or_reset, training_mazes_per_second
from jgppn.train.training import (
    check_data_matches,
    epochs_to_reach,
    num_params,
    prepare_data,
)
from jgppn.worlds.data import Dataset, build_dataset, load_dataset, save_dataset

EPOCH_METRICS = ("train_loss", "train_opt", "train_suc", "train_spl", "val_loss", "val_opt",
                 "val_suc", "val_spl", "diverged")
# Per-epoch metrics added after sweeps were run: history rows written before them lack them
# and read back as NaN (results rows: None, left out of the summary statistics).
LATER_EPOCH_METRICS = ("train_spl", "val_spl")


class SweepError(ValueError):
    """A sweep directory that cannot be used as asked; the message says why."""


# ----------------------------------------------------------------------------- datasets

def dataset_path(spec: SweepSpec, mechanism: str, size: int) -> str:
    """Where ``spec``'s dataset for ``(mechanism, size)`` is read (or cached once built).

    The cache name is the one ``jgppn.cli.cli`` uses, so single runs and sweeps share files.
    """
    if spec.data.path is not None:
        return os.path.abspath(spec.data.path.format(mechanism=mechanism, size=size))
    name = (f"{mechanism}_{size}x{size}_{spec.data.train_size}_{spec.data.valid_size}_"
            f"{spec.data.test_size}_seed{spec.data.seed}.npz")
    return os.path.abspath(os.path.join(spec.data.dir, name))


def load_or_build_dataset(spec: SweepSpec, mechanism: str, size: int,
                          progress: bool = True) -> Dataset:
    """``spec``'s dataset: read from ``spec.data.path``, or from the cache, or built (and cached
    by process 0; every process builds the same one from the same seed)."""
    path = dataset_path(spec, mechanism, size)
    if spec.data.path is not None or os.path.exists(path):
        return load_dataset(path, mechanism=mechanism, size=size)
    dataset = build_dataset(spec.data.seed, mechanism, size, spec.data.train_size,
                            spec.data.valid_size, spec.data.test_size,
                            progress=progress and is_main())
    if is_main():
        save_dataset(dataset, path)
    return dataset


def group_checkpoint_epoch(gdir: str | os.PathLike) -> int | None:
    """The epoch of a sweep group's latest checkpoint (its step), read from the folder names
    without restoring anything; None without a checkpoint."""
    path = os.path.join(gdir, "checkpoints")
    if not os.path.isdir(path):
        return None
    steps = [int(name) for name in os.listdir(path) if name.isdigit()]
    return max(steps) if steps else None


def restore_group_params(gdir: str | os.PathLike, epoch: int | None = None):
    """The selected parameters of a sweep group (each run's best validation %Optimal so far)
    at the checkpoint of ``epoch`` (default the latest): a pytree whose leaves are stacked
    over the group's padded runs, index ``i`` being run ``i`` of its ``group.json``. A
    ``CheckpointError`` naming the folder if it has no checkpoint, or none of that epoch."""
    import logging

    path = os.path.join(gdir, "checkpoints")
    if not os.path.isdir(path):
        raise checkpoint.CheckpointError(f"{gdir}: no checkpoints folder to restore from")
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.ERROR)  # orbax's restore notices, for this call only
    mgr = checkpoint.manager(path)
    try:
        step = checkpoint.latest_step(mgr) if epoch is None else epoch
        if step is None:
            raise checkpoint.CheckpointError(f"{gdir}: no checkpoint to restore")
        if step not in mgr.all_steps():
            raise checkpoint.CheckpointError(f"{gdir}: no checkpoint of epoch {step} "
                                             f"(it has {sorted(mgr.all_steps())})")
        return mgr.restore(step)["best_params"]
    finally:
        mgr.close()
        absl.setLevel(level)


# ----------------------------------------------------------------------------- the driver

@dataclasses.dataclass
class SweepResult:
    """What :func:`run_sweep` returns: a row per run, the summary, per-group curves."""

    rows: list[dict]
    summary: list[dict]
    histories: dict[str, dict[str, np.ndarray]]  # group name -> metric -> [runs, epochs]
    groups_run: list[str]  # groups trained (wholly or partly) in this call
    groups_skipped: list[str]  # groups whose results were already on disk


def _check_spec_file(out_dir: str, spec: SweepSpec, resume: bool) -> None:
    path = os.path.join(out_dir, "spec.json")
    if os.path.exists(path):
        if not resume:
            raise SweepError(f"{out_dir} already holds a sweep; pass resume (--resume) to "
                             "continue it, or choose another output directory")
        before = read_json(path)
        try:  # a flat (format 1) file, or one from before keys were added, as it reads now
            before = SweepSpec.from_dict(before).dotted_dict()
        except SweepSpecError:
            pass  # compared as it is: the difference is reported below
        now = spec.dotted_dict()
        changed = [f"{k}: {before.get(k)!r} -> {now.get(k)!r}"
                   for k in sorted(set(before) | set(now)) if before.get(k) != now.get(k)]
        if changed:
            raise SweepError(f"{out_dir} was started with a different spec ("
                             f"{'; '.join(changed)}); resume needs the same spec")


def run_sweep(spec: SweepSpec, out_dir: str | os.PathLike, resume: bool = False,
              datasets: Mapping | Callable | None = None, devices=None, chunk="auto",
              progress: bool = True, on_epoch: Callable | None = None,
              on_group: Callable | None = None) -> SweepResult:
    """Run every group of ``spec`` into ``out_dir``; see the module doc for the files.

    ``datasets`` maps ``(mechanism, size)`` to a :class:`Dataset` (or is a callable of
    those two); by default they are read or built as :func:`load_or_build_dataset` says.
    ``resume=True`` continues a sweep of the same spec: finished groups are read back, a
    group with a checkpoint continues from its last epoch. ``on_group(group, skipped)`` is
    called before each group, ``on_epoch(group, epoch, row)`` after each epoch's files are
    written (both for tests and progress hooks). All processes of a multi-process run call
    this with the same arguments; process 0 writes the result files.
    """
    if not isinstance(spec, SweepSpec):
        raise SweepSpecError(f"expected a SweepSpec, got {type(spec).__name__}")
    out_dir = os.path.abspath(os.fspath(out_dir))
    mesh = run_mesh(devices)
    chunk = resolve_chunk(chunk, mesh)
    _check_spec_file(out_dir, spec, resume)
    sync("jgppn-sweep-spec-checked")
    if is_main():
        os.makedirs(out_dir, exist_ok=True)
        write_json(os.path.join(out_dir, "spec.json"), spec.to_dict())

    groups = spec.groups()
    from jgppn.io.progress import bar as progress_bar

    show = progress and is_main()
    bar = progress_bar(len(groups), unit="group", desc=spec.name, disable=not show)
    rows, histories, ran, skipped = [], {}, [], []
    loaded_key, data = None, None
    for group in groups:
        gdir = os.path.join(out_dir, "groups", group.name)
        result_path = os.path.join(gdir, "result.json")
        if os.path.exists(result_path):
            if on_group is not None:
                on_group(group, True)
            result = read_json(result_path)
            skipped.append(group.name)
        else:
            if on_group is not None:
                on_group(group, False)
            if loaded_key != (group.mechanism, group.size):
                data = _group_data(spec, group, datasets, progress)
                loaded_key = (group.mechanism, group.size)
            result = _run_group(spec, group, data, gdir, mesh, chunk, show, on_epoch,
                                _BATCHES if progress else None)
            ran.append(group.name)
        rows.extend(result["runs"])
        histories[group.name] = {k: np.asarray(v) for k, v in result["history"].items()}
        bar.update(1)
    bar.close()

    summary = summarize(rows)
    if is_main():
        with atomic_open(os.path.join(out_dir, "results.jsonl"), "w") as handle:
            handle.writelines(json.dumps(r) + "\n" for r in rows)
        write_json(os.path.join(out_dir, "summary.json"), summary)
        with atomic_open(os.path.join(out_dir, "summary.md"), "w") as handle:
            handle.write(summary_markdown(summary, f"Sweep {spec.name}"))
    sync("jgppn-sweep-done")
    return SweepResult(rows, summary, histories, ran, skipped)


def _group_data(spec: SweepSpec, group: Group, datasets, progress: bool):
    if datasets is None:
        dataset = load_or_build_dataset(spec, group.mechanism, group.size, progress)
        where = dataset_path(spec, group.mechanism, group.size)
    elif callable(datasets):
        dataset, where = datasets(group.mechanism, group.size), "dataset"
    else:
        if (group.mechanism, group.size) not in datasets:
            raise SweepError(f"no dataset given for mechanism {group.mechanism!r}, size "
                             f"{group.size}")
        dataset, where = datasets[(group.mechanism, group.size)], "dataset"
    check_data_matches(spec.train_config(group), dataset, where)
    if dataset.size != group.size:
        raise SweepError(f"{where}: mazes are {dataset.size}x{dataset.size}, the group wants "
                         f"{group.size}x{group.size}")
    return {"arrays": prepare_data(dataset),
            "sizes": (len(dataset.train), len(dataset.valid), len(dataset.test))}


_COMPILED: dict = {}
# The sink of every sweep's in-epoch bar: one object, so that programs compiled with it are
# shared by all groups and sweeps of the process (they are cached by it).
_BATCHES = BatchProgress()


def _compiled_epoch(config, mesh, chunk, on_batches, state, hp, arrays):
    """The compiled epoch program and its compile seconds (0 when already compiled)."""
    key = (config, mesh, chunk, on_batches, tuple((x.shape, x.dtype) for x in jax.tree.leaves(
        (state, hp, arrays))))
    if key not in _COMPILED:
        start = time.perf_counter()
        compiled = epoch_program(config, mesh, chunk, on_batches).lower(
            (state, hp), arrays).compile()
        _COMPILED[key] = (compiled, time.perf_counter() - start)
        return _COMPILED[key]
    return _COMPILED[key][0], 0.0


def _metrics_row(epoch: int, metrics, keep: int, clock: EpochClock, mazes: int) -> dict:
    host = to_host(metrics._asdict())
    row = {"epoch": epoch}
    for name in EPOCH_METRICS:
        values = host[name][:keep]
        row[name] = [bool(v) for v in values] if name == "diverged" else [float(v)
                                                                           for v in values]
    row.update(clock.fields(mazes * keep))
    return row


def _epoch_values(row: dict, name: str, num: int) -> list:
    """``row[name]`` of a history row ([runs]); NaNs for a metric added since it was written
    (:data:`LATER_EPOCH_METRICS`)."""
    if name not in row and name in LATER_EPOCH_METRICS:
        return [float("nan")] * num
    return row[name]


def _run_group(spec: SweepSpec, group: Group, data: dict, gdir: str, mesh: Mesh,
               chunk: int | None, show: bool, on_epoch,
               batches: BatchProgress | None = None) -> dict:
    """Train (or resume) one group into ``gdir``; its result. ``batches``: the sink of the
    in-epoch bar (None: the epoch compiles without a callback; every process compiles the
    same program, only ``show`` draws the bar)."""
    config = spec.train_config(group)
    runs = spec.runs()
    num = len(runs)
    index = pad_index(num, mesh)
    seeds = np.array([r["seed"] for r in runs], np.int32)[index]
    hp = stack_hparams([run_hparams(runs[i]) for i in index], len(index))
    progs = programs(config, mesh, chunk)
    arrays = global_arrays(to_host(data["arrays"]), mesh, P())
    run_args = global_arrays((seeds, hp), mesh, P(AXIS))
    hp_global = run_args[1]

    state = progs.init(run_args, arrays)
    history_path = os.path.join(gdir, "history.jsonl")
    group_path = os.path.join(gdir, "group.json")
    mgr = checkpoint.manager(os.path.join(gdir, "checkpoints"))
    if checkpoint.latest_step(mgr) is not None:
        before = read_json(group_path) if os.path.exists(group_path) else {}
        if before.get("padded_runs", len(index)) != len(index):
            raise SweepError(f"{gdir}: checkpointed with {before['padded_runs']} padded runs "
                             f"on {before.get('devices')} devices; now {len(index)} on "
                             f"{mesh.size}: resume a group on the same number of devices")
    if is_main():
        os.makedirs(gdir, exist_ok=True)
    # A group with a checkpoint always continues (the spec was checked by run_sweep).
    state, rows = restore_or_reset(mgr, state, history_path, resume=True,
                                   epoch_of=lambda s: int(to_host(s.epoch)[0]),
                                   keep_sharding=True, write=is_main())
    if is_main():
        write_json(group_path, {"group": group.as_dict(), "runs": runs, "devices": mesh.size,
                                "padded_runs": len(index)})

    epoch_fn, compile_seconds = _compiled_epoch(config, mesh, chunk, batches, state,
                                                hp_global, arrays)
    n_train = data["sizes"][0]
    num_batches = n_train // config.batch_size
    mazes = num_batches * config.batch_size
    blocks = run_blocks(len(index), mesh, chunk)
    streams = sum(d.process_index == jax.process_index() for d in mesh.devices.flat)
    from jgppn.io.progress import bar as progress_bar

    bar = progress_bar(config.epochs, initial=int(to_host(state.epoch)[0]), unit="epoch",
               desc=group.name, leave=False, disable=not show)
    while True:
        host = to_host((state.epoch, state.diverged))
        epoch, diverged = int(host[0][0]), host[1][:num]
        if epoch >= config.epochs or diverged.all():
            break
        if batches is not None:
            batches.start(num_batches, mazes * num, f"epoch {epoch + 1} ({num} runs)",
                          blocks=blocks, streams=streams, disable=not show)
        clock = EpochClock()
        try:
            state, metrics = epoch_fn((state, hp_global), arrays)
            jax.block_until_ready(state)
        finally:
            if batches is not None:
                batches.close()
        row = _metrics_row(epoch + 1, metrics, num, clock, mazes)
        if is_main():
            append_jsonl(history_path, row)
        checkpoint.save(mgr, epoch + 1, state)
        rows.append(row)
        bar.set_postfix(val_opt=f"{np.mean(row['val_opt']):.3f}",
                        diverged=sum(row["diverged"]))
        bar.update(1)
        if on_epoch is not None:
            on_epoch(group, epoch + 1, row)
    bar.close()
    mgr.close()

    final = to_host(progs.final((state, hp_global), arrays))
    host_state = to_host({"best_epoch": state.best_epoch, "diverged": state.diverged,
                          "epoch": state.epoch})
    curves = {name: np.array([_epoch_values(r, name, num) for r in rows]).T.reshape(
        num, len(rows)) for name in EPOCH_METRICS}
    reach = np.asarray(epochs_to_reach(curves["val_opt"])) if rows else -np.ones((num, 4),
                                                                               np.int32)
    n_params = num_params(config, data["arrays"].train)
    out_rows = []
    for i, run in enumerate(runs):
        row = {"group": group.name, **group.as_dict(), **run, "run": i,
               "optimizer": config.optimizer, "epochs": config.epochs,
               "batch_size": config.batch_size, "train_size": n_train,
               "epochs_done": int(host_state["epoch"][i]),
               "diverged": bool(host_state["diverged"][i]),
               "best_epoch": int(host_state["best_epoch"][i]),
               **{k: float(v[i]) for k, v in final.items()},
               "final_train_opt": float(curves["train_opt"][i, -1]) if rows else None,
               "final_val_opt": float(curves["val_opt"][i, -1]) if rows else None,
               **{k: int(reach[i, j]) for j, k in enumerate(REACH_KEYS)},
               "num_params": n_params}
        out_rows.append(row)
    result = {"group": group.as_dict(), "runs": out_rows,
              "history": {k: v.tolist() for k, v in curves.items()},
              "compile_seconds": compile_seconds, "devices": mesh.size,
              "padded_runs": len(index), "chunk": chunk,
              "train_mazes_per_second": training_mazes_per_second(rows, mazes * num)}
    if is_main():
        write_json(os.path.join(gdir, "result.json"), result)
    sync(f"jgppn-sweep-group-{group.name}")
    return result

