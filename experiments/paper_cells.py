"""Paper-scale cells: single training runs at exactly the paper's 2D settings.

    python -m experiments.paper_cells --list
    python -m experiments.paper_cells --cells gppn-news-k20-f11 [--runs-dir runs/paper-cells]
    python -m experiments.paper_cells --next          # the first cell not finished yet

Every cell is 15x15 mazes unless it names another size (``-m28``: the 28x28 mazes of the
varying-maze-size table, trained for its 100 epochs), 25k/5k/5k (dataset seed 0; Table 4's
cells name another training size, with that size's splits: 10k/2k/2k, 100k/10k/10k),
l_h 150, l_q 600, batch 32, RMSprop at the original's settings (lr 1e-3 unless the cell
says otherwise, decay 0.99, eps 1e-6, gradient norm 40), at the (K, F) the cell names; the
epoch budget is the cell's. Each cell is one ``experiments.train`` run directory under
``--runs-dir`` (checkpoints, resumable: rerun the same command after an interruption). After
every epoch its ``config.json`` and ``history.jsonl`` are copied to
``results_cpu/paper-cells/<cell>/`` and, once it finishes, its ``summary.json``, so a
session can commit each finished cell and a later one continues the list; ``device.json``
beside them names what ran it, host CPU included (cells without one ran on this project's
2-core CPUs; a cell from ``experiments.gpu_check`` is copied here with its own).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import sys

from jgppn.io.fileio import atomic_open, read_json, read_jsonl
from jgppn.models import PlannerConfig
from jgppn.train.run import fit, training_hours
from jgppn.train.training import HParams, TrainConfig
from jgppn.worlds.data import build_dataset, load_dataset, save_dataset
from jgppn.worlds.mazes import MIN_SIZE

SIZE, TRAIN, VALID, TEST = 15, 25000, 5000, 5000
# Table 4's dataset sizes: training mazes -> (validation, test) mazes
SPLITS = {10000: (2000, 2000), TRAIN: (VALID, TEST), 100000: (10000, 10000)}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One paper-scale run: the model, kernel, (K, F), epoch budget and what differs."""

    model: str
    mechanism: str
    k: int
    f: int
    epochs: int
    why: str
    lr: float = 1e-3
    seed: int = 0
    data_seed: int = 0
    l_h: int = 150
    l_q: int = 600
    # or "authors": made by their generator (experiments.studies.authors_dataset)
    data: str = "jgppn"
    train: int = TRAIN  # training mazes, one of SPLITS (Table 4)
    tag: str = ""  # the name's last part, telling this cell from one of the same settings
    # but another epoch budget (e.g. "e30": 30 epochs where the first run had 8)
    size: int = SIZE  # maze side (the name says "-m28" where it is not 15)

    def __post_init__(self):
        if self.train not in SPLITS:
            raise ValueError(f"train={self.train}: Table 4's sizes are {sorted(SPLITS)}")
        if isinstance(self.size, bool) or not isinstance(self.size, int) or (
                self.size < MIN_SIZE):
            raise ValueError(f"size={self.size!r}: a maze side is an integer >= {MIN_SIZE}")

    @property
    def sizes(self) -> tuple[int, int, int]:
        """(training, validation, test) mazes."""
        return (self.train, *SPLITS[self.train])

    @property
    def name(self) -> str:
        name = f"{self.model}-{self.mechanism}-k{self.k}-f{self.f}"
        if self.lr != 1e-3:
            name += f"-lr{self.lr:g}"
        if self.seed:
            name += f"-seed{self.seed}"
        if self.data_seed:
            name += f"-data{self.data_seed}"
        if (self.l_h, self.l_q) != (150, 600):
            name += f"-lh{self.l_h}-lq{self.l_q}"
        if self.data != "jgppn":
            name += f"-{self.data}data"
        if self.train != TRAIN:
            name += f"-n{self.train // 1000}k"
        if self.size != SIZE:
            name += f"-m{self.size}"
        if self.tag:
            name += f"-{self.tag}"
        return name

    def train_config(self) -> TrainConfig:
        """The run's configuration; the maze size is not in it but in the dataset
        (:func:`dataset_for`), which :func:`jgppn.train.run.fit` records."""
        planner = PlannerConfig(model=self.model, mechanism=self.mechanism, k=self.k,
                                f=self.f, l_h=self.l_h, l_q=self.l_q)
        return TrainConfig(planner=planner, epochs=self.epochs, batch_size=32,
                           optimizer="rmsprop")

    def hparams(self) -> HParams:
        return HParams(learning_rate=self.lr)


# Most important first (the paper-scale issue's order): Table 6's GPPN at its best (K, F) per
# kernel, VIN's best NEWS cell for the paper's 30 epochs and its seeds, Table 9's learning
# rates, VIN's K at F=5, then Hyper-VIN (Table 10's halved sizes), the rest of Table 6,
# GPPN's seeds and learning rates, and the rest of Table 10.
CELLS = (
    Cell("gppn", "news", 20, 11, 8, "Table 6 GPPN NEWS at the paper's best (K, F)"),
    Cell("vin", "news", 20, 5, 30, "Table 2/6 VIN NEWS at the paper's best (K, F)"),
    Cell("gppn", "moore", 30, 9, 8,
         "Table 6 GPPN Moore at the paper's best (K, F): F 7 and 9 tie at 98.8, 9 is bold"),
    Cell("gppn", "diffdrive", 30, 9, 8, "Table 6 GPPN DiffDrive at the paper's best (K, F)"),
    Cell("vin", "news", 20, 5, 30, "VIN NEWS seed 1", seed=1),
    Cell("vin", "news", 20, 5, 30, "VIN NEWS seed 2", seed=2),
    Cell("vin", "news", 20, 5, 30, "VIN NEWS on a dataset from the authors' generator",
         data="authors"),
    Cell("vin", "news", 20, 5, 30, "Table 9 VIN lr 5e-3", lr=5e-3),
    Cell("vin", "news", 20, 5, 30, "Table 9 VIN lr 1e-2", lr=1e-2),
    Cell("vin", "news", 5, 5, 30, "Table 3 VIN K=5 at F=5"),
    Cell("vin", "news", 10, 5, 30, "Table 3 VIN K=10 at F=5"),
    Cell("hypervin", "news", 20, 3, 30, "Table 10 Hyper-VIN (l_h 75, l_q 300, F 3)",
         l_h=75, l_q=300),
    Cell("vin", "moore", 30, 5, 30, "Table 6 VIN Moore at the paper's best (K, F)"),
    Cell("vin", "diffdrive", 30, 3, 30, "Table 6 VIN DiffDrive at the paper's best (K, F)"),
    # GPPN DiffDrive for the paper's 30 epochs: after 8 it is below VIN's 30 (Table 2's
    # comparison is at 30 each)
    Cell("gppn", "diffdrive", 30, 9, 30, "Table 2 GPPN DiffDrive for the paper's 30 epochs",
         tag="e30"),
    # GPPN NEWS and Moore for the paper's 30 epochs likewise, so that every kernel compares
    # with VIN's 30; fresh runs from epoch 0 (the 8-epoch cells' checkpoints were not kept,
    # only their histories in results_cpu/paper-cells/)
    Cell("gppn", "news", 20, 11, 30, "Table 2 GPPN NEWS for the paper's 30 epochs", tag="e30"),
    Cell("gppn", "moore", 30, 9, 30, "Table 2 GPPN Moore for the paper's 30 epochs",
         tag="e30"),
    # the varying-maze-size table at 28x28 (25k/5k/5k, its 100 epochs), NEWS at K = 56 (its
    # appendix figure's K for m = 28) and each model's best F at 15x15 (VIN 5, GPPN 11)
    Cell("vin", "news", 56, 5, 100, "Maze-size table VIN NEWS 28x28, K=56", size=28),
    Cell("gppn", "news", 56, 11, 100, "Maze-size table GPPN NEWS 28x28, K=56", size=28),
    # GPPN's seed spread (Table 5) and learning rates (Table 9), each at the 8 epochs of the
    # seed-0, lr 1e-3 cell it is compared with
    Cell("gppn", "news", 20, 11, 8, "Table 5 GPPN NEWS seed 1", seed=1),
    Cell("gppn", "news", 20, 11, 8, "Table 5 GPPN NEWS seed 2", seed=2),
    Cell("gppn", "news", 20, 11, 8, "Table 9 GPPN lr 5e-3", lr=5e-3),
    Cell("gppn", "news", 20, 11, 8, "Table 9 GPPN lr 1e-2", lr=1e-2),
    # Table 10's other rows at its halved widths (l_h 75, l_q 300), for its full 30 epochs,
    # so that Hyper-VIN is compared with GPPN and VIN at the same widths, and Hyper-VIN's
    # seeds for the run-to-run spread it reports over 7 runs
    Cell("vin", "news", 20, 3, 30, "Table 10 VIN (l_h 75, l_q 300, F 3)", l_h=75, l_q=300),
    Cell("gppn", "news", 20, 11, 30, "Table 10 GPPN (l_h 75, l_q 300, F 11)", l_h=75,
         l_q=300),
    Cell("hypervin", "news", 20, 3, 30, "Table 10 Hyper-VIN seed 1", l_h=75, l_q=300, seed=1),
    Cell("hypervin", "news", 20, 3, 30, "Table 10 Hyper-VIN seed 2", l_h=75, l_q=300, seed=2),
    # Table 4's other dataset sizes at each model's best NEWS (K, F). VIN and GPPN at 10k both
    # get the paper's 30 epochs on the same 10k/2k/2k split (SPLITS), so the two compare like
    # for like; GPPN at 100k keeps 8 epochs (800k mazes seen)
    Cell("vin", "news", 20, 5, 30, "Table 4 VIN NEWS, 10k mazes", train=10000),
    Cell("gppn", "news", 20, 11, 30, "Table 4 GPPN NEWS, 10k mazes, 30 epochs as VIN's",
         train=10000),
    Cell("vin", "news", 20, 5, 30, "Table 4 VIN NEWS, 100k mazes", train=100000),
    Cell("gppn", "news", 20, 11, 8, "Table 4 GPPN NEWS, 100k mazes", train=100000),
    # Table 1's VIN drop at large F (92.7 at F=7, 86.8 at F=9), at F=9's best K, beside the
    # K=10 F=5 cell
    Cell("vin", "news", 10, 9, 30, "Table 1 VIN NEWS at F=9 (its best K)"),
    # lowest priority, queued for an accelerator (experiments.gpu_check): the rest of the
    # varying-maze-size table's sweep at 28x28 over K in {14, 28, 56}, 100 epochs each, at
    # each model's best F per kernel at 15x15 (Table 6's cells above), NEWS first
    *(Cell(model, mechanism, k, f, 100,
           f"Maze-size table {model.upper()} {mechanism} 28x28, K={k}", size=28)
      for mechanism, best_f in (("news", {"vin": 5, "gppn": 11}),
                                ("moore", {"vin": 5, "gppn": 9}),
                                ("diffdrive", {"vin": 3, "gppn": 9}))
      for k in (14, 28, 56) for model, f in best_f.items()
      if (mechanism, k) != ("news", 56)),  # NEWS at K = 56: the two cells above
)
CELLS_BY_NAME = {cell.name: cell for cell in CELLS}
assert len(CELLS_BY_NAME) == len(CELLS), "cell names must be unique"


def dataset_file(cell: Cell) -> str:
    """The file name of a cell's dataset, e.g. ``news_15x15_25000_5000_5000_seed0.npz`` or
    ``news_28x28_...`` (the report reads the training size back from it)."""
    train, valid, test = cell.sizes
    side = f"{cell.size}x{cell.size}"
    name = f"{cell.mechanism}_{side}_{train}_{valid}_{test}_seed{cell.data_seed}.npz"
    return "authors_" + name if cell.data == "authors" else name


def train_size_of(path: str | None) -> int:
    """The training mazes in a dataset file's name (:func:`dataset_file`'s form); the main
    25k where the name does not say (records written without a dataset path)."""
    match = re.search(r"_(\d+)_\d+_\d+_seed\d+\.npz$", os.path.basename(path or ""))
    return int(match.group(1)) if match else TRAIN


def dataset_for(cell: Cell, data_dir: str, progress: bool):
    path = os.path.abspath(os.path.join(data_dir, dataset_file(cell)))
    if os.path.exists(path):
        return load_dataset(path, mechanism=cell.mechanism, size=cell.size), path
    if cell.data == "authors":
        raise ValueError(f"{path} not found: make it with python -m experiments.studies."
                         f"authors_dataset --repo THEIR_CHECKOUT --seed {cell.data_seed} "
                         f"--mechanism {cell.mechanism} --out {path}")
    dataset = build_dataset(cell.data_seed, cell.mechanism, cell.size, *cell.sizes,
                            progress=progress)
    save_dataset(dataset, path)
    return dataset, path


def host_cpu(cpuinfo: str) -> str:
    """The host CPU as ``/proc/cpuinfo`` text names it, with its widest vector instruction set
    (``"AMD EPYC, avx512"``): XLA compiles for the host, so the same seed on another CPU or vector
    width rounds differently and, over a training run, takes another trajectory."""
    fields = dict(line.split(":", 1) for line in cpuinfo.splitlines() if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    flags = set(fields.get("flags", "").split())
    isa = next((name for name, flag in (("avx512", "avx512f"), ("avx2", "avx2"),
                                        ("avx", "avx"), ("sse2", "sse2")) if flag in flags),
               "unknown")
    return f"{fields.get('model name', 'unknown')}, {isa}"


def device_record() -> dict:
    """What ran the cell: JAX's backend, the first device's kind, the JAX version and the host
    CPU (:func:`host_cpu`; "unknown" where ``/proc/cpuinfo`` cannot be read)."""
    import jax

    try:
        with open("/proc/cpuinfo") as handle:
            cpu = host_cpu(handle.read())
    except OSError:
        cpu = "unknown"
    return {"backend": jax.default_backend(), "device_kind": jax.devices()[0].device_kind,
            "devices": jax.device_count(), "jax": jax.__version__, "host_cpu": cpu}


def publish(run_dir: str, results_dir: str) -> None:
    """Copy a run's config, history and (once written) summary to the results folder, with
    ``device.json`` (:func:`device_record`) saying what ran it."""
    os.makedirs(results_dir, exist_ok=True)
    for name in ("config.json", "history.jsonl", "summary.json"):
        src = os.path.join(run_dir, name)
        if os.path.exists(src):
            with open(src, "rb") as source, \
                    atomic_open(os.path.join(results_dir, name), "wb") as target:
                shutil.copyfileobj(source, target)
    device_path = os.path.join(results_dir, "device.json")
    record = device_record()
    if not os.path.exists(device_path) or read_json(device_path) != record:
        with atomic_open(device_path, "w") as handle:
            json.dump(record, handle, indent=1)
            handle.write("\n")


def cut_short(summary: dict, epochs: int) -> bool:
    """Whether a run's ``summary.json`` is of a run stopped before its ``epochs`` (a time
    budget: ``fit(..., stop=...)`` writes the summary of the epochs done) and not diverged;
    summaries written before ``epochs_done`` was recorded are of finished runs."""
    return not summary.get("diverged", False) and summary.get("epochs_done", epochs) < epochs


def is_finished(cell: Cell, results_root: str) -> bool:
    """A ``summary.json`` under ``results_root/<cell>/`` of a run that did all its epochs
    (or diverged): one a budget cut short resumes from its run directory."""
    path = os.path.join(results_root, cell.name, "summary.json")
    return os.path.exists(path) and not cut_short(read_json(path), cell.epochs)


def progress_of(cell: Cell, results_root: str) -> tuple[str, float | None]:
    """("done" | "n/N" epochs published so far | "todo", hours of training epochs so far)."""
    history = os.path.join(results_root, cell.name, "history.jsonl")
    if not os.path.exists(history):
        return "todo", None
    rows = read_jsonl(history)
    hours = training_hours(rows)
    if is_finished(cell, results_root):
        return "done", hours
    return f"{len(rows)}/{cell.epochs}", hours


def run_cell(cell: Cell, runs_dir: str, results_root: str, data_dir: str,
             progress: bool = True) -> dict:
    dataset, path = dataset_for(cell, data_dir, progress)
    run_dir = os.path.join(runs_dir, cell.name)
    results_dir = os.path.join(results_root, cell.name)
    resume = os.path.exists(os.path.join(run_dir, "config.json"))
    summary = fit(cell.train_config(), dataset, cell.seed, run_dir, cell.hparams(),
                  resume=resume, progress=progress, data_path=path,
                  on_epoch=lambda epoch, row: publish(run_dir, results_dir))
    publish(run_dir, results_dir)
    return summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.paper_cells",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--cells", help="comma-separated cell names (see --list)")
    parser.add_argument("--next", action="store_true", help="the first unfinished cell")
    parser.add_argument("--list", action="store_true", help="list the cells and stop")
    parser.add_argument("--runs-dir", default="runs/paper-cells")
    parser.add_argument("--results", default="results_cpu/paper-cells")
    parser.add_argument("--data-dir", default="data")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.list:
        for cell in CELLS:
            status, hours = progress_of(cell, args.results)
            spent = f"{hours:5.1f} h" if hours is not None else "     --"
            print(f"{status:6s} {cell.name:38s} {cell.epochs:3d} epochs {spent}  {cell.why}")
        return 0
    if args.next:
        todo = [c for c in CELLS if not is_finished(c, args.results)]
        cells = todo[:1]
    elif args.cells:
        unknown = [n for n in args.cells.split(",") if n not in CELLS_BY_NAME]
        if unknown:
            print(f"error: unknown cells {unknown}; see --list", file=sys.stderr)
            return 2
        cells = [CELLS_BY_NAME[n] for n in args.cells.split(",")]
    else:
        parser.error("give --cells, --next or --list")
    for cell in cells:
        try:
            summary = run_cell(cell, args.runs_dir, args.results, args.data_dir,
                               not args.quiet)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        print(json.dumps({"cell": cell.name, **summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
