"""SymPlan's 2D-navigation table (Zhao et al., ICLR 2023), beside the published numbers.

VIN, GPPN, ConvGPPN, SymVIN and SymGPPN are trained by one protocol, each over vmapped seeds.

    python -m experiments.studies.symplan --preset cpu [--until-epoch N] [--out results_cpu]
    python -m experiments.studies.symplan --preset paper --size 28      # SymPlan's protocol
    python -m experiments.studies.symplan --preset cpu --generalise     # 15 -> 28/49/99
    python -m experiments.studies.symplan --preset cpu --generalise --test-sizes 15,28 \
        --test-mazes 50                                               # sizes, mazes per size

Each planner is one sweep (:func:`jgppn.sweeps.sweep.run_sweep`: its seeds stacked on a run
axis, checkpointed after every epoch) in ``OUT/symplan/<preset>/m<size>/<planner>/``.
``--until-epoch N`` stops every planner after epoch N (a rerun continues from there), so a
CPU budget advances all five planners together; ``--budget-minutes M`` pauses the study at
the first epoch end after M minutes; the table labels a planner that has not
finished "N of 30 epochs" and reports its validation metrics at its latest epoch. Then
``table.md`` / ``table.json`` and ``curves.png`` (validation %Success per epoch, mean over
seeds) are written beside the planners' folders. ``--generalise`` tests the planners as
trained so far on fresh larger mazes, K fixed and K = √2·M (``generalisation.md``; each
result is kept with the epoch it tested, so a planner trained further is tested again).

**The protocol** (:data:`PROTOCOL`; SymPlan's text, its code where the text is silent):
10k/2k/2k maps per size, K = 30, F = 3/5/5 for sizes 15/28/50, 30 epochs, batch 32, RMSprop
lr 1e-3 (eps 1e-6, decay 0.99), gradient norm clipped to 5, 3 seeds, l_h 150, l_q 40, D4,
the plain 1×1 readout, cross-entropy over all cells as they train, %Success and %Optimal as
they measure them (every reachable start state; jgppn's metrics are the same definitions).

**Where our data differ from theirs.** The generator is the GPPN authors' recursive
backtracker with decimation d ~ U[0, 1] per maze and a uniform free goal, which SymPlan's
code also uses, but: (1) their valid and test maps are drawn first and a training map equal
to one of them is redrawn, while jgppn's splits are drawn independently (duplicates are
possible; at 15×15 with decimation they are rare); (2) their action order is
[N, W, S, E] and ours [N, E, W, S] (a relabelling; every planner here learns its own
readout); (3) their labels break ties between optimal actions uniformly at random, as ours
do; (4) even sizes (28, 50) have no wall border on the bottom and right side in both
generators (the rooms sit at odd indices), which is why SymPlan's code ships 15/27/49 maps:
``--size`` takes any size, and the paper preset defaults to SymPlan's names 15/28/50.

Presets: ``paper`` (the protocol above); ``cpu``: the protocol at 15×15 on 2k/500/500 maps,
with SymVIN's and SymGPPN's l_q divided by |G| (5 regular D4 fields = 40 channels, the
channel width of VIN and ConvGPPN; SymPlan's code has this as its ``divide_by_size`` option)
so that a 2-core CPU can train all five; ``smoke``: 7×7, seconds, for the tests.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

import numpy as np

from experiments.studies.staged_cli import parse_study, study_parser, train_stage
from jgppn.cli.flags import int_list
from jgppn.io.fileio import atomic_open, read_json, read_jsonl, write_json
from jgppn.models import PlannerConfig
from jgppn.sweeps import staged
from jgppn.sweeps.sweep import group_checkpoint_epoch, restore_group_params
from jgppn.sweeps.sweep_spec import DataSpec, SweepSpec
from jgppn.train.training import TrainConfig

PLANNERS = ("vin", "gppn", "convgppn", "symvin", "symgppn")
NAMES = {"vin": "VIN", "gppn": "GPPN", "convgppn": "ConvGPPN", "symvin": "SymVIN",
         "symgppn": "SymGPPN"}
# Table 1 of the SymPlan submission: averaged test success rate (%), 10k maps, 2D navigation.
PUBLISHED = {15: {"vin": 66.97, "gppn": 96.36, "convgppn": 99.75, "symvin": 98.99,
                  "symgppn": 99.98},
             28: {"vin": 67.57, "gppn": 95.77, "convgppn": 99.09, "symvin": 98.14,
                  "symgppn": 99.86},
             50: {"vin": 57.92, "gppn": 91.84, "convgppn": 97.21, "symvin": 86.20,
                  "symgppn": 99.49}}
KERNEL = {15: 3, 28: 5, 50: 5}  # F by maze size


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The training protocol of one preset (see the module docstring)."""

    train_size: int = 10000
    valid_size: int = 2000
    test_size: int = 2000
    k: int = 30
    epochs: int = 30
    batch_size: int = 32
    learning_rate: float = 1e-3
    max_grad_norm: float = 5.0
    seeds: int = 3
    l_h: int = 150
    l_q: int = 40
    group: str = "d4"
    divide_by_group: bool = False  # SymVIN/SymGPPN l_q = l_q / |G| (SymPlan's divide_by_size)
    sizes: tuple[int, ...] = (15, 28, 50)
    test_mazes: int = 1000  # per size in the generalisation test
    eval_batch_size: int = 100
    planners: tuple[str, ...] = PLANNERS  # the table's planners, in training order

    def kernel(self, size: int) -> int:
        """F at maze side ``size``: SymPlan's 3/5/5 for 15/28/50, 5 above 15 otherwise."""
        return KERNEL.get(size, 3 if size <= 15 else 5)

    def planner(self, model: str, size: int) -> PlannerConfig:
        l_q = self.l_q
        if self.divide_by_group and model in ("symvin", "symgppn"):
            l_q = max(1, l_q // (8 if self.group == "d4" else 4))
        return PlannerConfig(model=model, mechanism="news", k=self.k, f=self.kernel(size),
                             l_h=self.l_h, l_q=l_q, group=self.group)


PROTOCOL = Protocol()
PRESETS = {
    "paper": PROTOCOL,
    "cpu": dataclasses.replace(PROTOCOL, train_size=2000, valid_size=500, test_size=500,
                               divide_by_group=True, sizes=(15,), test_mazes=200),
    "smoke": dataclasses.replace(PROTOCOL, train_size=32, valid_size=16, test_size=16, k=3,
                                 epochs=2, batch_size=16, seeds=2, l_h=4, l_q=8,
                                 divide_by_group=True, sizes=(7,), test_mazes=8,
                                 eval_batch_size=16),
}


def spec_for(protocol: Protocol, model: str, size: int, data_dir: str) -> SweepSpec:
    """One planner's sweep: all its seeds as one group."""
    train = TrainConfig(planner=protocol.planner(model, size), epochs=protocol.epochs,
                        batch_size=protocol.batch_size, optimizer="rmsprop",
                        eval_batch_size=protocol.eval_batch_size)
    return SweepSpec(name=f"symplan-{model}-m{size}", base=train,
                     grid={"seed": list(range(protocol.seeds)),
                           "learning_rate": [protocol.learning_rate],
                           "max_grad_norm": [protocol.max_grad_norm]},
                     data=DataSpec(size=size, train_size=protocol.train_size,
                                   valid_size=protocol.valid_size,
                                   test_size=protocol.test_size, dir=data_dir))


def train_planners(protocol: Protocol, size: int, root: str, data_dir: str,
                   until_epoch: int | None, chunk="auto", progress: bool = True,
                   stop=None) -> None:
    """Train (or continue) every planner up to ``until_epoch`` (None: to the end).
    ``stop()``, if given, is asked after every epoch: True pauses the study there (the
    device check's time budget)."""
    staged.train_cells(((spec_for(protocol, model, size, data_dir), os.path.join(root, model))
                        for model in protocol.planners), protocol.epochs, until_epoch, stop, chunk,
                       progress)


def _mean_std(values) -> tuple[float, float | None]:
    values = [100 * v for v in values if v is not None and math.isfinite(v)]
    if not values:
        return float("nan"), None
    return float(np.mean(values)), (float(np.std(values, ddof=1)) if len(values) > 1 else None)


def _group_dir(protocol: Protocol, model: str, size: int, root: str) -> str:
    """The sweep-group folder of one planner's cell (the data folder does not enter it)."""
    return staged.group_dir(os.path.join(root, model), spec_for(protocol, model, size, "data"))


def planner_status(protocol: Protocol, model: str, size: int, root: str) -> dict | None:
    """How far a planner got and its metrics: test metrics once finished, else the latest
    epoch's validation metrics; None before its first epoch."""
    group_dir = _group_dir(protocol, model, size, root)
    history_path = os.path.join(group_dir, "history.jsonl")
    if not os.path.exists(history_path):
        return None
    history = read_jsonl(history_path)
    last = history[-1]
    status = {"model": model, "epochs": last["epoch"], "of": protocol.epochs,
              "seeds": len(last["val_opt"]),
              "val_suc_curve": [float(np.mean(r["val_suc"])) for r in history],
              "val_opt_curve": [float(np.mean(r["val_opt"])) for r in history],
              "train_hours": sum(r.get("wall_seconds", 0.0) for r in history) / 3600}
    result_path = os.path.join(group_dir, "result.json")
    if os.path.exists(result_path):
        runs = read_json(result_path)["runs"]
        status.update(split="test", suc=_mean_std([r["test_suc"] for r in runs]),
                      opt=_mean_std([r["test_opt"] for r in runs]))
    else:
        status.update(split="validation", suc=_mean_std(last["val_suc"]),
                      opt=_mean_std(last["val_opt"]))
    return status


def _pm(pair) -> str:
    mean, std = pair
    if not math.isfinite(mean):
        return "--"
    return f"{mean:.1f}" + (f" ± {std:.1f}" if std is not None else "")


def table_markdown(protocol: Protocol, preset: str, size: int, rows: list[dict]) -> str:
    published = PUBLISHED.get(size, {})
    lines = [f"# SymPlan's 2D navigation at {size}x{size}: `{preset}` preset", "",
             f"{protocol.train_size}/{protocol.valid_size}/{protocol.test_size} maps, K "
             f"{protocol.k}, F {protocol.kernel(size)}, batch {protocol.batch_size}, RMSprop lr "
             f"{protocol.learning_rate:g}, clip {protocol.max_grad_norm:g}, l_h {protocol.l_h}, "
             f"l_q {protocol.l_q}" + (" (SymVIN/SymGPPN: l_q / |G| fields)"
                                      if protocol.divide_by_group else "")
             + f", group {protocol.group}, {protocol.seeds} seeds (mean ± std).", "",
             "| planner | epochs | split | %Success | %Optimal | SymPlan test %Success |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        epochs = staged.epochs_label(row["epochs"], row["of"])
        paper = published.get(row["model"])
        lines.append(f"| {NAMES[row['model']]} | {epochs} | {row['split']} | {_pm(row['suc'])} "
                     f"| {_pm(row['opt'])} | {paper if paper is not None else '--'} |")
    return "\n".join(lines) + "\n"


def plot_curves(path: str, rows: list[dict], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for row in rows:
        curve = 100 * np.asarray(row["val_suc_curve"])
        ax.plot(np.arange(1, len(curve) + 1), curve, marker="o", label=NAMES[row["model"]])
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation %Success (mean over seeds)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def write_table(protocol: Protocol, preset: str, size: int, root: str) -> str:
    rows = [s for s in (planner_status(protocol, m, size, root) for m in protocol.planners) if s]
    text = table_markdown(protocol, preset, size, rows)
    with atomic_open(os.path.join(root, "table.md"), "w") as handle:
        handle.write(text)
    write_json(os.path.join(root, "table.json"), {"preset": preset, "size": size,
                                                  "protocol": dataclasses.asdict(protocol),
                                                  "planners": rows})
    if rows:
        plot_curves(os.path.join(root, "curves.png"), rows,
                    f"SymPlan protocol, {size}x{size} ({preset} preset)")
    return text


def generalisation_ks(k: int, size: int) -> tuple[tuple[str, int], ...]:
    """(mode, K) at test size ``size``: K as trained, and SymPlan's K = round(√2·M)."""
    return (("fixed", k), ("sqrt2-m", max(1, round(math.sqrt(2) * size))))


def generalise(protocol: Protocol, train_size: int, test_sizes, root: str, data_dir: str,
               mazes: int | None = None) -> str:
    """Test every planner trained at ``train_size`` (its selected parameters, each seed) on
    ``mazes`` fresh mazes (default ``protocol.test_mazes``) of each test size, with K fixed
    and with K = √2·M; a table, ``generalisation.md`` beside the planners' folders.

    Each (size, K) result is cached in the planner's group folder together with the epoch
    of the checkpoint it tested (the latest) and the number of mazes: a planner trained
    further since, or a different maze count, is tested again (a cache without them, written
    before they were recorded, is tested again too). A row is labelled with its checkpoint's
    epoch, "N of 30 epochs" before the last, as in the training table."""
    import jax

    from jgppn.sweeps.sweep import load_or_build_dataset
    from jgppn.train.training import jit_evaluate, split_arrays

    mazes = protocol.test_mazes if mazes is None else mazes
    if mazes < 1:
        raise ValueError(f"mazes must be at least 1, got {mazes}")
    lines = [f"# Size generalisation: trained on {train_size}x{train_size}, "
             f"{mazes} fresh test mazes per size", "",
             "| planner | trained | test size | K | %Success | %Optimal |",
             "|---|---|---|---|---|---|"]
    for model in protocol.planners:
        status = planner_status(protocol, model, train_size, root)
        gdir = _group_dir(protocol, model, train_size, root)
        # the epoch of the checkpoint tested, not the history's last line: a study training
        # meanwhile writes its history before that epoch's checkpoint
        epoch = group_checkpoint_epoch(gdir)
        if status is None or epoch is None:
            continue
        spec = spec_for(protocol, model, train_size, data_dir)
        trained = staged.epochs_label(epoch, status["of"], finished=status["split"] == "test"
                                      and epoch == status["epochs"])
        params = None
        for m in test_sizes:
            for mode, k in generalisation_ks(protocol.k, m):
                path = os.path.join(gdir, f"generalisation-{m}x{m}-k{k}.json")
                cached = read_json(path) if os.path.exists(path) else None
                if (isinstance(cached, dict) and cached.get("epoch") == epoch
                        and cached.get("mazes") == mazes):
                    results = cached["runs"]
                else:
                    params = restore_group_params(gdir, epoch) if params is None else params
                    data_spec = dataclasses.replace(spec.data, size=m,
                                                    train_size=protocol.batch_size,
                                                    valid_size=1, test_size=mazes)
                    test = split_arrays("news", load_or_build_dataset(
                        spec.replace(data=data_spec), "news", m, progress=False).test)
                    config = spec.train_config(spec.groups()[0])
                    config = dataclasses.replace(config, planner=dataclasses.replace(
                        config.planner, k=k))  # the same weights at any size and K
                    results = []
                    for i in range(protocol.seeds):
                        one = jax.tree.map(lambda x, i=i: x[i], params)
                        _, opt, suc, _ = jit_evaluate(config, one, test)
                        results.append({"test_opt": float(opt), "test_suc": float(suc)})
                    write_json(path, {"epoch": epoch, "mazes": mazes,
                                      "runs": results})
                lines.append(f"| {NAMES[model]} | {trained} | {m} | {k} ({mode}) | "
                             f"{_pm(_mean_std([r['test_suc'] for r in results]))} | "
                             f"{_pm(_mean_std([r['test_opt'] for r in results]))} |")
    text = "\n".join(lines) + "\n"
    with atomic_open(os.path.join(root, "generalisation.md"), "w") as handle:
        handle.write(text)
    return text


def _test_sizes(parser, text: str | None, preset: str) -> tuple[int, ...]:
    if text is None:
        return (9, 11) if preset == "smoke" else (15, 28, 49, 99)
    try:
        return int_list("--test-sizes", text, minimum=5)
    except ValueError as err:
        parser.error(f"{err} (mazes are at least 5x5)")


def main(argv=None) -> int:
    parser = study_parser("python -m experiments.studies.symplan", __doc__.split("\n")[0],
                          PRESETS)
    parser.add_argument("--generalise", action="store_true",
                        help="test the trained planners on larger mazes instead of training")
    parser.add_argument("--test-sizes",
                        help="--generalise: comma-separated maze sizes (default 15,28,49,99; "
                             "smoke preset 9,11)")
    parser.add_argument("--test-mazes", type=int,
                        help="--generalise: fresh mazes per size (default: the preset's, "
                             "cpu 200, paper 1000)")
    args = parse_study(parser, argv)
    protocol = PRESETS[args.preset]
    size = args.size or protocol.sizes[0]
    if size < 5:
        parser.error(f"--size {size}: mazes are at least 5x5")
    root = os.path.join(args.out, "symplan", args.preset, f"m{size}")
    if args.generalise:
        sizes = _test_sizes(parser, args.test_sizes, args.preset)
        if args.test_mazes is not None and args.test_mazes < 1:
            parser.error(f"--test-mazes {args.test_mazes}: give at least 1")
        print(generalise(protocol, size, sizes, root, args.data_dir, args.test_mazes))
        return 0
    code = train_stage(lambda: train_planners(protocol, size, root, args.data_dir,
                                              args.until_epoch, args.chunk, not args.quiet,
                                              args.stop),
                       args)
    if code == 0:
        print(write_table(protocol, args.preset, size, root))
    return code


if __name__ == "__main__":
    sys.exit(main())
