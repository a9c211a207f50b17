"""The prepared device check: ``PYTHONPATH=. python -m experiments.gpu_check [--budget-s 540]``.

One command for a session that is lent an accelerator (15 minutes of device time in all), so
that the time goes to measuring, not debugging. It runs from a checkout on an image that has
JAX, flax, optax and orbax (tqdm and matplotlib optional), and measures, in this order:

1. ``environment``: JAX version, backend, devices, their memory.
2. ``train``: :func:`experiments.bench.bench_train.bench` rows (an epoch of training and the
   evaluation pass, after compilation) for VIN, GPPN and Hyper-VIN at the paper's sizes
   (15x15 NEWS, batch 32; VIN K=20 F=5, GPPN K=20 F=9, l_h 150 / l_q 600; Hyper-VIN K=20 F=3
   at Table 10's l_h 75 / l_q 300), each in float32 at the highest matmul precision, at JAX's
   default matmul precision (TF32 on recent NVIDIA GPUs) and in bfloat16, and for each
   planner implementation the build offers (patch matmuls and ``lax.conv``), with compile
   seconds, matmul TFLOP/s achieved, XLA's memory analysis of both programs and the device's
   peak memory, and GPPN once more with the drivers' in-epoch progress callback.
3. ``sweep``: a GPPN epoch of 1, 8 and 64 vmapped seeds (:mod:`jgppn.sweeps.sweep` programs) against
   the single run: the summed rate over the single run's (target: 8 seeds >= 4x).
4. ``paper_run``: paper-scale cells of :mod:`experiments.paper_cells`, one after another, at
   exactly each cell's settings, through :func:`jgppn.train.run.fit`, for as many epochs as the
   budget leaves (``--cells``; by default every cell not finished in
   ``results_cpu/paper-cells/``, in that module's order, each at its own maze size, the
   28x28 sweep over K in {14, 28, 56} last); the full run's time is extrapolated (and
   labelled so) for a cell the budget cut short.

5. ``symplan``: SymPlan's protocol (:mod:`experiments.studies.symplan`, the ``paper``
   preset: VIN, GPPN, ConvGPPN, SymVIN and SymGPPN, 3 vmapped seeds each, 30 epochs) at
   15x15, 28x28 and 50x50 in turn, one epoch of every planner at a time, for what the budget
   leaves; its sweeps resume from ``--runs-dir``, its tables go to ``--out/<device-name>/
   symplan/`` (the dry run: the ``smoke`` preset).

6. ``long_horizon``: DT-VIN's long-horizon study (:mod:`experiments.studies.long_horizon`,
   the ``paper`` preset: VIN, GPPN and DT-VIN, 3 vmapped seeds each, remat -1, DT-VIN with
   the highway loss) at 35x35 (K 30/100/300/600) and then 100x100 (up to K 5000), one epoch
   of every cell at a time, for what the budget leaves; its sweeps resume from
   ``--runs-dir``, its bucket tables go to ``--out/<device-name>/long-horizon/`` (the dry
   run: the ``smoke`` preset, one depth, one seed, one epoch).

Results go to ``--out/<device-name>/check.json`` and ``check.md``, rewritten after every row,
so a killed run still leaves what it measured; each cell's ``config.json``, ``history.jsonl``,
``device.json`` and (once it finishes) ``summary.json`` go to
``--out/<device-name>/paper-cells/<cell>/``, the layout of ``results_cpu/paper-cells/``
(checkpoints stay under ``--runs-dir``). A cell the budget cut short resumes from
``--runs-dir`` while the machine is still warm: ``--skip train,sweep --budget-s S`` gives the
cells the rest of the device time. Each step is skipped when the budget left is below its
estimate, and a timer ends the process at the budget whatever it is doing. ``--dry-run``
runs every code path at tiny sizes on the CPU (under a minute; what the tests run).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import re
import sys
import threading
import time

import jax
import numpy as np

from experiments.paper_cells import CELLS, CELLS_BY_NAME, Cell, is_finished, publish
from jgppn.io.fileio import atomic_open
from jgppn.models import PlannerConfig
from jgppn.train.run import fit
from jgppn.train.training import TrainConfig, prepare_data
from jgppn.worlds.data import build_dataset

PRECISIONS = ("float32", "tf32", "bfloat16")  # highest fp32 / JAX's default / bf16 compute


@dataclasses.dataclass(frozen=True)
class Sizes:
    """Every size the check uses; ``PAPER`` on the device, ``DRY`` for the CPU dry run."""

    maze: int
    batch: int
    bench_batches: int
    eval_mazes: int
    repeats: int
    planners: dict
    sweep_runs: tuple
    sweep_batches: int
    run: dict  # the paper run: dataset sizes, maze side, planner, epochs
    budget_s: float
    max_cells: int | None = None  # the paper run trains at most this many cells


PAPER = Sizes(
    maze=15, batch=32, bench_batches=24, eval_mazes=512, repeats=2,
    planners={"vin": dict(model="vin", k=20, f=5),
              "gppn": dict(model="gppn", k=20, f=9),
              "hypervin": dict(model="hypervin", k=20, f=3, l_h=75, l_q=300)},
    sweep_runs=(1, 8, 64), sweep_batches=4,
    run=dict(),  # the cell's own dataset sizes, maze side, planner and epochs
    budget_s=540.0)
DRY = Sizes(
    maze=7, batch=4, bench_batches=2, eval_mazes=8, repeats=1,
    planners={"vin": dict(model="vin", k=3, f=3, l_h=4, l_q=4),
              "gppn": dict(model="gppn", k=3, f=3, l_h=4),
              "hypervin": dict(model="hypervin", k=3, f=3, l_h=4, l_q=2)},
    sweep_runs=(1, 2), sweep_batches=1,
    run=dict(train=16, valid=8, test=8, maze=7, k=3, f=3, l_h=4, l_q=4, epochs=2,
             batch_size=4),
    budget_s=600.0, max_cells=2)  # two cells: the path from one cell to the next runs too


def device_name() -> str:
    """A file-name form of the first device's kind, e.g. ``nvidia-h100-80gb-hbm3``."""
    kind = jax.devices()[0].device_kind
    return re.sub(r"[^a-z0-9]+", "-", kind.lower()).strip("-") or jax.default_backend()


def implementations() -> tuple[str, ...]:
    """The planner forms the check compares (``PlannerConfig.impl``): the patch matmuls with
    hand-written backward passes (CPU's default) and ``lax.conv`` (the accelerators')."""
    return ("custom", "conv")


def precision_context(precision: str):
    """The matmul precision of a float32 row; bfloat16 rows keep JAX's default."""
    if precision == "float32":
        return jax.default_matmul_precision("highest")
    return contextlib.nullcontext()


def peak_bytes() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


class Recorder:
    """The check's results, written atomically to JSON and markdown after every change."""

    def __init__(self, out_dir: str, header: dict):
        self.out_dir = out_dir
        self.data = {**header, "sections": {}, "status": "running"}
        self.lock = threading.Lock()
        os.makedirs(out_dir, exist_ok=True)
        self.write()

    def add(self, section: str, row: dict) -> None:
        with self.lock:
            self.data["sections"].setdefault(section, []).append(row)
        self.write()
        print(f"[{section}] " + json.dumps(row, default=str), flush=True)

    def finish(self, status: str) -> None:
        with self.lock:
            self.data["status"] = status
            self.data["elapsed_s"] = round(time.time() - self.data["started_unix"], 1)
        self.write()

    def write(self) -> None:
        with self.lock:
            text = json.dumps(self.data, indent=1, default=str)
            with atomic_open(os.path.join(self.out_dir, "check.json"), "w") as handle:
                handle.write(text + "\n")
            with atomic_open(os.path.join(self.out_dir, "check.md"), "w") as handle:
                handle.write(markdown(self.data))


def _table(rows: list[dict]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    def cell(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(cell(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def markdown(data: dict) -> str:
    head = (f"# Device check: {data['device']}\n\n"
            f"Status: {data['status']}; budget {data['budget_s']:.0f} s"
            f"{'; dry run on CPU' if data['dry_run'] else ''}; started {data['started']}.\n")
    parts = [head]
    for name, rows in data["sections"].items():
        parts.append(f"## {name}\n\n{_table(rows)}\n")
    return "\n".join(parts)


class Budget:
    def __init__(self, seconds: float):
        self.seconds, self.start = seconds, time.perf_counter()

    def left(self) -> float:
        return self.seconds - (time.perf_counter() - self.start)


def check_environment(rec: Recorder) -> None:
    dev = jax.devices()[0]
    stats = dev.memory_stats() or {}
    rec.add("environment", {
        "jax": jax.__version__, "backend": jax.default_backend(), "devices": jax.device_count(),
        "device_kind": dev.device_kind, "memory_gib": round(stats.get("bytes_limit", 0) / 2**30, 1),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "python": sys.version.split()[0]})


def check_train(rec: Recorder, sizes: Sizes, budget: Budget, reserve: float) -> None:
    from experiments.bench.bench_train import bench

    dataset = build_dataset(0, "news", sizes.maze, sizes.bench_batches * sizes.batch,
                            sizes.batch, sizes.eval_mazes, progress=False)
    data = prepare_data(dataset)
    from jgppn.io.progress import BatchProgress

    for name, precision, impl, progress in train_variants(sizes):
        label = {"model": name, "precision": precision, "impl": impl,
                 "progress": progress}
        if budget.left() < reserve:
            rec.add("train", {**label, "skipped": "budget"})
            continue
        dtype = "bfloat16" if precision == "bfloat16" else "float32"
        planner = PlannerConfig(mechanism="news", dtype=dtype, impl=impl, **sizes.planners[name])
        config = TrainConfig(planner=planner, batch_size=sizes.batch,
                             eval_batch_size=sizes.batch)
        try:
            with precision_context(precision):
                r = bench(config, data, sizes.bench_batches, sizes.repeats,
                          on_batches=BatchProgress() if progress else None)
        except Exception as err:  # an out-of-memory or compile failure is a result too
            rec.add("train", {**label, "error": f"{type(err).__name__}: {err}"[:300]})
            continue
        peak = peak_bytes()
        rec.add("train", {
            **label, "k": planner.k, "f": planner.f, "l_h": planner.l_h,
            "train_mazes_s": round(r["train"], 1), "eval_mazes_s": round(r["eval"], 1),
            "compile_epoch_s": round(r["compile_train"], 1),
            "compile_eval_s": round(r["compile_eval"], 1),
            "train_tflop_s": round(r["train"] * r["flops_train"] / 1e12, 3),
            "eval_tflop_s": round(r["eval"] * r["flops_eval"] / 1e12, 3),
            "peak_gib": round(peak / 2**30, 2) if peak else None,
            "xla_train_mib": _mib(r.get("mem_train")), "xla_eval_mib": _mib(r.get("mem_eval"))})


def _mib(stats: dict | None) -> float | None:
    """The total of :func:`experiments.bench.bench_train.memory_stats` in MiB (None: no
    analysis)."""
    return None if not stats else round(stats["total"] / 2**20, 4)


def train_variants(sizes: Sizes) -> list[tuple[str, str, str, bool]]:
    """(model, precision, impl, progress) rows: on the device every model at every
    precision, the ``lax.conv`` form once per model at the default precision, and GPPN's
    default row once more with the drivers' in-epoch progress callback (a host callback: its
    cost on a GPU is a measurement to make); the dry run covers each model, precision,
    implementation and the callback once, in as few rows as that takes (every code path, a
    quarter of the rows): VIN runs the other implementation, the sweep VIN too."""
    impls = implementations()
    if sizes is DRY:
        return [("vin", "float32", impl, False) for impl in impls[1:]] + [
            ("gppn", "tf32", impls[0], True), ("hypervin", "bfloat16", impls[0], False)]
    rows = []  # most telling first, as the budget may stop the list: GPPN, VIN, Hyper-VIN
    for name in ("gppn", "vin", "hypervin"):
        rows += [(name, "tf32", impl, False) for impl in impls]
        if name == "gppn":
            rows.append((name, "tf32", impls[0], True))
        rows += [(name, precision, impls[0], False) for precision in ("float32", "bfloat16")]
    return rows


def check_sweep(rec: Recorder, sizes: Sizes, budget: Budget, reserve: float) -> None:
    from experiments.bench.bench_sweep import prepare
    from jgppn.sweeps.sweep import run_mesh

    mesh = run_mesh()
    n_train = sizes.batch * sizes.sweep_batches
    dataset = build_dataset(0, "news", sizes.maze, n_train, sizes.batch, sizes.batch,
                            progress=False)
    data = prepare_data(dataset)
    for name in ("vin",) if sizes is DRY else ("gppn", "vin"):  # dry: the cheaper compile
        planner = PlannerConfig(mechanism="news", **sizes.planners[name])
        config = TrainConfig(planner=planner, epochs=1, batch_size=sizes.batch,
                             eval_batch_size=sizes.batch)
        single = None
        for runs in sizes.sweep_runs:
            label = {"model": name, "runs": runs, "strategy": "vmap" if runs > 1 else "single"}
            if budget.left() < reserve:
                rec.add("sweep", {**label, "skipped": "budget"})
                continue
            try:
                call, compile_s = prepare(config, data, runs, None, mesh)
                call()
                best = min(_seconds(call) for _ in range(max(sizes.repeats, 2)))
            except Exception as err:
                rec.add("sweep", {**label, "error": f"{type(err).__name__}: {err}"[:300]})
                continue
            rate = runs * n_train / best
            single = rate if runs == 1 else single
            rec.add("sweep", {**label, "mazes_s_summed": round(rate, 1),
                              "mazes_s_per_run": round(rate / runs, 1),
                              "summed_over_single": round(rate / single, 2) if single else None,
                              "compile_s": round(compile_s, 1)})


def _seconds(call) -> float:
    tic = time.perf_counter()
    call()
    return time.perf_counter() - tic


def unfinished_cells(results_root: str) -> list[Cell]:
    """The paper cells not finished under ``results_root`` (no ``summary.json``, or one of a
    run a budget cut short: :func:`experiments.paper_cells.is_finished`), in
    :data:`experiments.paper_cells.CELLS` order (the 28x28 sweep last), less those on the
    authors' dataset (their generator needs a checkout and torch, which the device image
    lacks)."""
    return [c for c in CELLS if c.data == "jgppn" and not is_finished(c, results_root)]


def check_paper_run(rec: Recorder, sizes: Sizes, budget: Budget, out_dir: str,
                    runs_dir: str, cells: list[Cell]) -> None:
    """Train ``cells`` in turn at their settings (the dry run keeps each cell's model and
    kernel and shrinks the planner, the dataset and the epochs) while the budget lasts: a
    cell starts only while the budget holds 30 s more than the slowest epoch so far."""
    if not cells:
        rec.add("paper_run", {"skipped": "every paper cell is finished"})
    slowest = 0.0
    for cell in cells[:sizes.max_cells]:
        if budget.left() < 30 + 1.3 * slowest:
            rec.add("paper_run", {"cell": cell.name, "skipped": "budget"})
            continue
        walls = _train_cell(rec, sizes, budget, out_dir, runs_dir, cell)
        slowest = max([slowest, *walls])


def cell_settings(sizes: Sizes, cell: Cell) -> tuple[TrainConfig, tuple[int, int, int], int]:
    """The training configuration, (training, validation, test) mazes and maze side a cell
    runs with: the cell's own, less what ``sizes.run`` overrides (the dry run's small sizes)."""
    s = sizes.run
    base = cell.train_config()
    planner = dataclasses.replace(
        base.planner, **{key: s[key] for key in ("k", "f", "l_h", "l_q") if key in s})
    config = dataclasses.replace(base, planner=planner, epochs=s.get("epochs", cell.epochs),
                                 batch_size=s.get("batch_size", base.batch_size))
    counts = (s["train"], s["valid"], s["test"]) if "train" in s else cell.sizes
    return config, counts, s.get("maze", cell.size)


def _train_cell(rec: Recorder, sizes: Sizes, budget: Budget, out_dir: str, runs_dir: str,
                cell: Cell) -> list[float]:
    """One cell through :func:`jgppn.train.run.fit`, resumed from ``runs_dir`` when it holds the
    cell; adds its rows and returns the wall seconds of the epochs it ran."""
    config, counts, maze = cell_settings(sizes, cell)
    tic = time.perf_counter()
    dataset = build_dataset(cell.data_seed, cell.mechanism, maze, *counts,
                            progress=False)
    build_s = time.perf_counter() - tic
    run_dir = os.path.join(runs_dir, cell.name)
    results = os.path.join(out_dir, "paper-cells", cell.name)
    walls: list[float] = []

    def on_epoch(epoch, row):
        walls.append(row["wall_seconds"])
        publish(run_dir, results)
        rec.add("paper_run_epochs", {"cell": cell.name, "epoch": epoch,
                                     "val_opt": round(row["val_opt"], 4),
                                     "train_loss": round(row["train_loss"], 4),
                                     "wall_s": round(row["wall_seconds"], 1)})

    def stop() -> bool:  # leave room for one more epoch and the final evaluation
        return budget.left() < 1.3 * max(walls) + 20

    tic = time.perf_counter()
    summary = fit(config, dataset, cell.seed, run_dir, cell.hparams(), resume=os.path.exists(
        os.path.join(run_dir, "config.json")), progress=False, on_epoch=on_epoch, stop=stop)
    publish(run_dir, results)
    total = time.perf_counter() - tic
    done, epochs = summary["epochs_done"], config.epochs
    per_epoch = float(np.mean(walls)) if walls else float("nan")
    rec.add("paper_run", {
        "cell": cell.name, "epochs_done": done, "epochs": epochs,
        "dataset_build_s": round(build_s, 1),
        "compile_s": round(summary["compile_seconds"], 1), "epoch_s": round(per_epoch, 1),
        "wall_s": round(total, 1), "best_val_opt": summary.get("best_val_opt"),
        "test_opt": summary.get("test_opt"), "test_suc": summary.get("test_suc"),
        "full_run_s" + ("" if done == epochs else "_extrapolated"):
            round(total if done == epochs else
                  summary["compile_seconds"] + epochs * per_epoch, 1)})
    return walls


def _advance_study(rec: Recorder, section: str, folder: str, preset: str, protocol,
                   budget: Budget, out_dir: str, runs_dir: str, train, table, done) -> None:
    """Advance a staged study one epoch of every cell at a time, at each of the protocol's
    sizes, while the budget holds a minute more; its table and a row per size. ``train``,
    ``table(size, root)`` and ``done(size, root) -> {cell: epochs}`` are the study's."""
    data_dir = os.path.join(runs_dir, "data")
    for size in protocol.sizes:
        root = os.path.join(runs_dir, folder, preset, f"m{size}")
        for epoch in range(1, protocol.epochs + 1):
            if budget.left() < 60:
                break
            train(protocol, size, root, data_dir, epoch, progress=False,
                  stop=lambda: budget.left() < 60)
        text = table(size, root)
        os.makedirs(os.path.join(out_dir, folder), exist_ok=True)
        with atomic_open(os.path.join(out_dir, folder, f"m{size}.md"), "w") as handle:
            handle.write(text)
        rec.add(section, {"size": size, **{name: f"{n}/{protocol.epochs}" if n else "--"
                                           for name, n in done(size, root).items()}})


def check_symplan(rec: Recorder, dry_run: bool, budget: Budget, out_dir: str,
                  runs_dir: str) -> None:
    """SymPlan's table at each of its sizes (:mod:`experiments.studies.symplan`)."""
    from experiments.studies import symplan

    preset = "smoke" if dry_run else "paper"
    protocol = symplan.PRESETS[preset]
    if dry_run:  # one planner, one seed, one epoch: the path from training to the table
        protocol = dataclasses.replace(protocol, epochs=1, seeds=1, planners=("symgppn",))

    def done(size, root):
        statuses = [symplan.planner_status(protocol, m, size, root) for m in protocol.planners]
        return {m: st["epochs"] if st else 0
                for m, st in zip(protocol.planners, statuses, strict=True)}

    _advance_study(rec, "symplan", "symplan", preset, protocol, budget, out_dir, runs_dir,
                   symplan.train_planners,
                   lambda size, root: symplan.write_table(protocol, preset, size, root), done)


def check_long_horizon(rec: Recorder, dry_run: bool, budget: Budget, out_dir: str,
                       runs_dir: str) -> None:
    """The long-horizon study at each of its sizes (:mod:`experiments.studies.long_horizon`),
    with the bucket table."""
    from experiments.studies import long_horizon as lh

    preset = "smoke" if dry_run else "paper"
    protocol = lh.PRESETS[preset]
    if dry_run:  # one planner, depth, seed and epoch: the path from training to the table
        size = protocol.sizes[0]
        protocol = dataclasses.replace(protocol, epochs=1, seeds=1, planners=("dtvin",),
                                       depths=((size, protocol.ks(size)[:1]),))
    data_dir = os.path.join(runs_dir, "data")
    _advance_study(rec, "long_horizon", "long-horizon", preset, protocol, budget, out_dir,
                   runs_dir, lh.train_cells,
                   lambda size, root: lh.write_table(protocol, preset, size, root, data_dir),
                   lambda size, root: {lh.cell_name(m, k): lh.epochs_done(protocol, m, k, size,
                                                                          root)
                                       for m, k in lh.cells(protocol, size)})


def start_hard_stop(rec: Recorder, seconds: float, out_dir: str) -> threading.Timer:
    """A timer that, after ``seconds``, marks the results as stopped and ends the process with
    exit code 3: a step that overruns its estimate (a slow compile) cannot spend the budget."""

    def hard_stop():
        rec.finish("stopped at the budget")
        print(f"budget of {seconds:.0f} s reached; results in {out_dir}", flush=True)
        os._exit(3)

    timer = threading.Timer(seconds, hard_stop)
    timer.daemon = True
    timer.start()
    return timer


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.gpu_check",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--budget-s", type=float, default=None,
                        help="stop on its own within this many seconds (default 540; dry 600)")
    parser.add_argument("--out", default="results_gpu", help="results folder")
    parser.add_argument("--runs-dir", default="/tmp/jgppn-gpu-check-runs",
                        help="where the paper run keeps its checkpoints")
    parser.add_argument("--dry-run", action="store_true",
                        help="every code path at tiny sizes on the CPU")
    parser.add_argument("--skip", default="", help="comma list of sections to leave out")
    parser.add_argument("--cells", default=None,
                        help="comma list of paper cells for the paper run, in order (default: "
                             "those not finished in --cell-results; see python -m "
                             "experiments.paper_cells --list)")
    parser.add_argument("--cell-results", default="results_cpu/paper-cells",
                        help="the finished paper cells that the default --cells leaves out")
    args = parser.parse_args(argv)
    if args.cells is None:
        cells = unfinished_cells(args.cell_results)
    else:
        names = [n for n in args.cells.split(",") if n]
        unknown = [n for n in names if n not in CELLS_BY_NAME]
        if unknown or not names:
            parser.error(f"--cells: unknown cells {unknown or [args.cells]}; see python -m "
                         "experiments.paper_cells --list")
        cells = [CELLS_BY_NAME[n] for n in names]
        authors = [c.name for c in cells if c.data != "jgppn"]
        if authors:
            parser.error(f"--cells: {authors} train on a dataset from the authors' "
                         "generator, which the device image cannot run; pick cells on "
                         "jgppn's data")
    sizes = DRY if args.dry_run else PAPER
    budget_s = sizes.budget_s if args.budget_s is None else args.budget_s
    if budget_s <= 0:
        parser.error(f"--budget-s must be positive, got {budget_s}")
    skip = {s for s in args.skip.split(",") if s}
    unknown = skip - {"train", "sweep", "paper_run", "symplan", "long_horizon"}
    if unknown:
        parser.error(f"--skip: unknown sections {sorted(unknown)} (train, sweep, paper_run, "
                     "symplan, long_horizon)")
    if not args.dry_run and jax.default_backend() == "cpu":
        print("note: no accelerator found; measuring the CPU at the paper's sizes",
              file=sys.stderr)
    name = "cpu-dry-run" if args.dry_run else device_name()
    out_dir = os.path.join(args.out, name)
    rec = Recorder(out_dir, {"device": name, "dry_run": args.dry_run, "budget_s": budget_s,
                             "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
                             "started_unix": time.time()})
    budget = Budget(budget_s)

    timer = start_hard_stop(rec, budget_s, out_dir)
    check_environment(rec)
    # Each step's share: the bench rows stop at 40 % of the budget, the sweep at 60 %, and the
    # paper run takes the rest (a row starts only while its share is not spent).
    if "train" not in skip:
        check_train(rec, sizes, budget, reserve=0.6 * budget_s)
    if "sweep" not in skip:
        check_sweep(rec, sizes, budget, reserve=0.4 * budget_s)
    if "paper_run" not in skip:
        check_paper_run(rec, sizes, budget, out_dir, os.path.join(args.runs_dir, name), cells)
    if "symplan" not in skip:
        check_symplan(rec, args.dry_run, budget, out_dir, os.path.join(args.runs_dir, name))
    if "long_horizon" not in skip:
        check_long_horizon(rec, args.dry_run, budget, out_dir,
                           os.path.join(args.runs_dir, name))
    timer.cancel()
    rec.finish("finished")
    print(markdown(rec.data))
    print(f"results: {out_dir}/check.json, check.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
