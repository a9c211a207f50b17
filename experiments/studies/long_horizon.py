"""Long-horizon planning (DT-VIN's protocol): VIN, GPPN and DT-VIN at depths up to 600.

On 35x35 mazes (and on 100x100, to depth 5000) each planner trains over vmapped seeds and is
scored by shortest-path length.

    python -m experiments.studies.long_horizon --preset cpu [--until-epoch N] [--out results_cpu]
    python -m experiments.studies.long_horizon --preset paper --size 100 --until-epoch 1
    python -m experiments.studies.long_horizon --preset cpu --table-only

Each (planner, depth K) cell is one sweep (:func:`jgppn.sweeps.sweep.run_sweep`: its seeds
stacked on a run axis, checkpointed after every epoch) in
``OUT/long-horizon/<preset>/m<size>/<planner>-k<K>/``, trained depth by depth (every planner
at the smallest K first), with ``remat=-1`` (segments of round(√K) layers) and, for the
planners the preset names, the adaptive highway loss (J = ``highway_interval``).
``--until-epoch N`` stops every cell after epoch N (a rerun continues from there);
``--budget-minutes M`` pauses the study at the first epoch end, or before the next cell,
after M minutes (a budgeted run); the table labels a cell that has not finished "N of E
epochs".

**The table** (``table.md``, ``table.json``, ``success_by_length.png`` beside the cells):
each cell's selected parameters (each run's best epoch by validation %Optimal, the sweep's
selection; for an unfinished cell the best so far) are run on the test split, and every free
start state with a path to the goal, other than the goal, is put in a bucket by its
shortest-path length (:func:`jgppn.worlds.planning.optimal_distances`): 1-10, 11-30, 31-60,
61-100, 101-200 and >200 steps (at 100x100 also 201-500, 501-1000 and >1000). Per bucket,
%Success is the share of its states whose greedy path reaches the goal and %Optimal the share
that reaches it in exactly the shortest-path length (:func:`jgppn.analysis.diagnostics.
distance_bands`: the tests of :mod:`jgppn.worlds.metrics`, pooled over the split's mazes);
"all" pools every bucket. Mean ± sample std over seeds. A cell's bucket counts are cached in
its group folder per epoch reached (``buckets-e<N>.json``).

**Presets** (:data:`PRESETS`). ``paper``: DT-VIN's settings as far as the sources give them
(``shared/reference/successors.md`` §8): 35x35 and 100x100 NEWS mazes, 25000/5000/5000,
depths 30/100/300/600 (and 5000 at 100x100), 3 seeds, highway loss with J = 10 for DT-VIN,
F = 3. *Inferred* (not in the sources): 90 epochs at both sizes (the compute figures quote 90
epochs at 100x100), batch 32, RMSprop lr 1e-3 with gradient clip 40 (GPPN's protocol, the
project's default), l_h 150, l_q 10 (VIN's original width; DT-VIN's kernel holds l_q·F² numbers
per cell), the same F = 3 for all three planners, the highway loss for DT-VIN only (VIN and
GPPN as the 2018 baselines), depths 30/100/300/600/5000 at 100x100 (the depths the sources
list). ``cpu``: what a 2-core CPU can advance: 35x35 (100x100 at K 100 and 1000 with
``--size 100``), 1000/200/200 mazes, l_h 16, l_q 4, depths 30/100/600, 10 epochs, 3 seeds.
``smoke``: 9x9, seconds, for the tests.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

import numpy as np

from experiments.studies.staged_cli import parse_study, study_parser, train_stage
from jgppn.io.checkpoint import CheckpointError
from jgppn.io.fileio import atomic_open, read_json, read_jsonl, write_json
from jgppn.models import PlannerConfig
from jgppn.sweeps import staged
from jgppn.sweeps.sweep import group_checkpoint_epoch, restore_group_params
from jgppn.sweeps.sweep_spec import DataSpec, SweepSpec
from jgppn.train.training import TrainConfig

PLANNERS = ("vin", "gppn", "dtvin")
NAMES = {"vin": "VIN", "gppn": "GPPN", "dtvin": "DT-VIN"}
EDGES = (1, 11, 31, 61, 101, 201)  # buckets [lo, next lo); the last is open above
LONG_EDGES = EDGES + (501, 1001)  # 100x100 and larger


def bucket_edges(size: int) -> tuple[int, ...]:
    """The path-length buckets' lower edges at maze side ``size``."""
    return LONG_EDGES if size >= 100 else EDGES


def bucket_names(edges) -> list[str]:
    """``"1-10"``-style names of the buckets, the last ``">200"``."""
    names = [f"{lo}-{hi - 1}" for lo, hi in zip(edges, edges[1:], strict=False)]
    return names + [f">{edges[-1] - 1}"]


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The settings of one preset (see the module docstring); ``depths`` pairs each maze side
    with its depths K."""

    train_size: int = 25000
    valid_size: int = 5000
    test_size: int = 5000
    depths: tuple[tuple[int, tuple[int, ...]], ...] = ((35, (30, 100, 300, 600)),
                                                       (100, (30, 100, 300, 600, 5000)))
    epochs: int = 90
    batch_size: int = 32
    learning_rate: float = 1e-3
    max_grad_norm: float = 40.0
    seeds: int = 3
    f: int = 3
    l_h: int = 150
    l_q: int = 10
    remat: int = -1
    highway: tuple[str, ...] = ("dtvin",)  # planners trained with the highway loss
    planners: tuple[str, ...] = PLANNERS  # the study's planners, in training order
    highway_interval: int = 10
    eval_batch_size: int = 32

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(size for size, _ in self.depths)

    def ks(self, size: int) -> tuple[int, ...]:
        """The depths at maze side ``size``; a ValueError naming it if the preset has none."""
        for side, ks in self.depths:
            if side == size:
                return ks
        raise ValueError(f"maze size {size} is not in this preset (sizes {self.sizes})")

    def planner(self, model: str, k: int) -> PlannerConfig:
        return PlannerConfig(model=model, mechanism="news", k=k, f=self.f, l_h=self.l_h,
                             l_q=self.l_q, remat=self.remat)

    def train_config(self, model: str, k: int) -> TrainConfig:
        return TrainConfig(planner=self.planner(model, k), epochs=self.epochs,
                           batch_size=self.batch_size, optimizer="rmsprop",
                           eval_batch_size=self.eval_batch_size,
                           highway_loss=model in self.highway,
                           highway_interval=self.highway_interval)


PROTOCOL = Protocol()
PRESETS = {
    "paper": PROTOCOL,
    "cpu": dataclasses.replace(PROTOCOL, train_size=1000, valid_size=200, test_size=200,
                               depths=((35, (30, 100, 600)), (100, (100, 1000))), epochs=10,
                               l_h=16, l_q=4),
    "smoke": dataclasses.replace(PROTOCOL, train_size=32, valid_size=16, test_size=16,
                                 depths=((9, (4, 12)),), epochs=2, batch_size=16, seeds=2,
                                 l_h=4, l_q=2, highway_interval=2, eval_batch_size=16),
}


def cell_name(model: str, k: int) -> str:
    return f"{model}-k{k}"


def spec_for(protocol: Protocol, model: str, k: int, size: int, data_dir: str) -> SweepSpec:
    """One (planner, K) cell's sweep: all its seeds as one group."""
    return SweepSpec(name=f"long-horizon-{model}-k{k}-m{size}",
                     base=protocol.train_config(model, k),
                     grid={"seed": list(range(protocol.seeds)),
                           "learning_rate": [protocol.learning_rate],
                           "max_grad_norm": [protocol.max_grad_norm]},
                     data=DataSpec(size=size, train_size=protocol.train_size,
                                   valid_size=protocol.valid_size,
                                   test_size=protocol.test_size, dir=data_dir))


def cells(protocol: Protocol, size: int) -> list[tuple[str, int]]:
    """(planner, K) in training order: depth by depth, every planner at each."""
    return [(model, k) for k in protocol.ks(size) for model in protocol.planners]


def _group_dir(protocol: Protocol, model: str, k: int, size: int, root: str) -> str:
    return staged.group_dir(os.path.join(root, cell_name(model, k)),
                            spec_for(protocol, model, k, size, "data"))


def epochs_done(protocol: Protocol, model: str, k: int, size: int, root: str) -> int:
    """The epochs a cell has trained (0 before it starts)."""
    return staged.epochs_done(_group_dir(protocol, model, k, size, root))


def train_cells(protocol: Protocol, size: int, root: str, data_dir: str,
                until_epoch: int | None, chunk="auto", progress: bool = True,
                stop=None) -> None:
    """Train (or continue) every cell up to ``until_epoch`` (None: to the end). ``stop()``,
    if given, is asked after every epoch: True pauses the study there (a time budget)."""
    staged.train_cells(((spec_for(protocol, model, k, size, data_dir),
                         os.path.join(root, cell_name(model, k)))
                        for model, k in cells(protocol, size)),
                       protocol.epochs, until_epoch, stop, chunk, progress)


def bucket_counts(mazes, goal_maps, actions, distances, edges) -> dict:
    """Per bucket (int64 [len(edges)] each): ``states`` (free, with a path, not the goal),
    ``success`` (the greedy path under ``actions`` reaches the goal) and ``optimal`` (in
    exactly the shortest-path length), NEWS, pooled over the mazes."""
    from jgppn.analysis.diagnostics import distance_bands

    counts = distance_bands("news", mazes, goal_maps, actions, distances, edges)
    return {"states": counts["states"], "success": counts["path_success"],
            "optimal": counts["path_optimal"]}


def evaluate_cell(protocol: Protocol, model: str, k: int, size: int, root: str,
                  data_dir: str) -> dict | None:
    """How far a cell got, its validation curve and the test split's bucket counts per seed
    of its selected parameters at its latest checkpoint (cached per checkpoint epoch); None
    before its first epoch."""
    gdir = _group_dir(protocol, model, k, size, root)
    history_path = os.path.join(gdir, "history.jsonl")
    if not os.path.exists(history_path):
        return None
    history = read_jsonl(history_path)
    epochs = history[-1]["epoch"]
    status = {"model": model, "k": k, "epochs": epochs, "of": protocol.epochs,
              "finished": staged.finished(gdir),
              "best_val_opt": [float(max(r["val_opt"][i] for r in history))
                               for i in range(len(history[-1]["val_opt"]))],
              "train_hours": sum(r.get("wall_seconds", 0.0) for r in history) / 3600}
    # the buckets are of the checkpoint's epoch, not the history's last line: a study
    # training meanwhile writes its history before that epoch's checkpoint
    tested = group_checkpoint_epoch(gdir)
    if tested is None:
        raise CheckpointError(f"{gdir}: no checkpoint to evaluate")
    cache = os.path.join(gdir, f"buckets-e{tested}.json")
    if os.path.exists(cache):
        return {**status, **read_json(cache)}
    import jax
    import jax.numpy as jnp

    from jgppn.models import make_planner
    from jgppn.sweeps.sweep import load_or_build_dataset
    from jgppn.worlds.metrics import actions_from_logits
    from jgppn.worlds.planning import optimal_distances

    spec = spec_for(protocol, model, k, size, data_dir)
    test = load_or_build_dataset(spec, "news", size, progress=False).test
    config = spec.train_config(spec.groups()[0]).planner
    net = make_planner(config)
    forward = jax.jit(lambda p, m, g: actions_from_logits(net.apply({"params": p}, m, g)))
    params = restore_group_params(gdir, tested)
    edges = bucket_edges(size)
    per_seed = []
    for i in range(len(status["best_val_opt"])):
        one = jax.tree.map(lambda x, i=i: x[i], params)
        total = None
        for start in range(0, len(test.mazes), protocol.eval_batch_size):
            part = slice(start, start + protocol.eval_batch_size)
            mazes, goals = jnp.asarray(test.mazes[part]), jnp.asarray(test.goal_maps[part])
            counts = bucket_counts(mazes, goals, forward(one, mazes, goals),
                                   optimal_distances("news", mazes, goals), edges)
            total = counts if total is None else {n: total[n] + counts[n] for n in counts}
        per_seed.append(total)
    result = {"edges": list(edges), "split": "test",
              "states": [int(v) for v in per_seed[0]["states"]],
              "success": [[int(v) for v in c["success"]] for c in per_seed],
              "optimal": [[int(v) for v in c["optimal"]] for c in per_seed]}
    write_json(cache, result)
    return {**status, **result}


def _fractions(counts, states) -> np.ndarray:
    """[seeds, buckets + 1] percentages (the last column pools every bucket); NaN where a
    bucket has no state."""
    counts, states = np.asarray(counts, np.float64), np.asarray(states, np.float64)
    counts = np.concatenate([counts, counts.sum(axis=1, keepdims=True)], axis=1)
    states = np.append(states, states.sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(states > 0, 100 * counts / states, np.nan)


def _pm(values) -> str:
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return "--"
    text = f"{np.mean(values):.1f}"
    return text + (f" ± {np.std(values, ddof=1):.1f}" if len(values) > 1 else "")


def best_depths(rows: list[dict]) -> dict[str, int]:
    """Per planner, the K whose cell has the highest mean over seeds of each run's best
    validation %Optimal (DT-VIN's selection of the depth per method), among cells begun."""
    best: dict[str, tuple[float, int]] = {}
    for row in rows:
        score = float(np.mean(row["best_val_opt"]))
        if row["model"] not in best or score > best[row["model"]][0]:
            best[row["model"]] = (score, row["k"])
    return {model: k for model, (_, k) in best.items()}


def table_markdown(protocol: Protocol, preset: str, size: int, rows: list[dict],
                   pending=()) -> str:
    """The two bucket tables (%Success, %Optimal) of the evaluated cells ``rows``; the
    (planner, K) cells in ``pending``, not begun, as rows of "0 of E epochs"."""
    edges = bucket_edges(size)
    names = bucket_names(edges)
    highway = ", ".join(NAMES[m] for m in protocol.highway) or "none"
    lines = [f"# Long-horizon planning at {size}x{size}: `{preset}` preset", "",
             f"{protocol.train_size}/{protocol.valid_size}/{protocol.test_size} NEWS mazes, F "
             f"{protocol.f}, l_h {protocol.l_h}, l_q {protocol.l_q}, batch "
             f"{protocol.batch_size}, RMSprop lr {protocol.learning_rate:g}, clip "
             f"{protocol.max_grad_norm:g}, remat {protocol.remat}, highway loss (J "
             f"{protocol.highway_interval}) for {highway}, {protocol.seeds} seeds (mean ± std).",
             "Test split, each run's selected parameters (best validation %Optimal so far); "
             "start states bucketed by shortest-path length (steps).", ""]
    if rows:
        counts = " | ".join(f"{n}: {s}" for n, s in zip(names, rows[0]["states"],
                                                          strict=True))
        lines += [f"Start states per bucket: {counts}.", ""]
    header = "| planner | K | epochs | " + " | ".join(names) + " | all |"
    rule = "|---|---|---|" + "---|" * (len(names) + 1)
    for title, key in (("%Success", "success"), ("%Optimal", "optimal")):
        lines += [f"## {title} by shortest-path length", "", header, rule]
        for row in rows:
            cells_ = _fractions(row[key], row["states"])
            epochs = staged.epochs_label(row["epochs"], row["of"], row["finished"])
            lines.append(f"| {NAMES[row['model']]} | {row['k']} | {epochs} | "
                         + " | ".join(_pm(cells_[:, b]) for b in range(cells_.shape[1]))
                         + " |")
        for model, k in pending:
            lines.append(f"| {NAMES[model]} | {k} | 0 of {protocol.epochs} epochs | "
                         + " | ".join(["--"] * (len(names) + 1)) + " |")
        lines.append("")
    if rows:
        best = best_depths(rows)
        lines.append("Depth with the best validation %Optimal (among the cells begun): "
                     + ", ".join(f"{NAMES[m]} K {k}" for m, k in best.items()) + ".")
    return "\n".join(lines) + "\n"


def plot_buckets(path: str, rows: list[dict], size: int, title: str) -> None:
    """%Success per bucket, a panel per depth, a line per planner (mean over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = bucket_names(bucket_edges(size))
    ks = sorted({row["k"] for row in rows})
    fig, axes = plt.subplots(1, len(ks), figsize=(4.2 * len(ks), 3.6), squeeze=False)
    for ax, k in zip(axes[0], ks, strict=True):
        for row in (r for r in rows if r["k"] == k):
            values = _fractions(row["success"], row["states"])[:, :-1]
            finite = np.isfinite(values)  # an empty bucket stays NaN (no point drawn)
            mean = np.where(finite.any(axis=0), np.where(finite, values, 0).sum(axis=0)
                            / np.maximum(finite.sum(axis=0), 1), np.nan)
            epochs = staged.epochs_label(row["epochs"], row["of"], row["finished"])
            ax.plot(np.arange(len(names)), mean, marker="o",
                    label=f"{NAMES[row['model']]} ({epochs})")
        ax.set_xticks(np.arange(len(names)), names, rotation=45, fontsize=8)
        ax.set_ylim(-2, 102)
        ax.set_title(f"K = {k}", fontsize=10)
        ax.set_xlabel("shortest-path length (steps)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("test %Success")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def write_table(protocol: Protocol, preset: str, size: int, root: str,
                data_dir: str = "data") -> str:
    """Evaluate every begun cell, then write ``table.md``, ``table.json`` and
    ``success_by_length.png`` under ``root``; the markdown."""
    rows, pending = [], []
    for model, k in cells(protocol, size):
        row = evaluate_cell(protocol, model, k, size, root, data_dir)
        if row:
            rows.append(row)
        else:
            pending.append((model, k))
    text = table_markdown(protocol, preset, size, rows, pending)
    os.makedirs(root, exist_ok=True)
    with atomic_open(os.path.join(root, "table.md"), "w") as handle:
        handle.write(text)
    write_json(os.path.join(root, "table.json"),
               {"preset": preset, "size": size, "protocol": dataclasses.asdict(protocol),
                "buckets": bucket_names(bucket_edges(size)), "cells": rows,
                "not_begun": [cell_name(m, k) for m, k in pending]})
    if rows:
        plot_buckets(os.path.join(root, "success_by_length.png"), rows, size,
                     f"Long horizons, {size}x{size} ({preset} preset): test %Success by "
                     "shortest-path length")
    return text


def main(argv=None) -> int:
    parser = study_parser("python -m experiments.studies.long_horizon",
                          __doc__.split("\n")[0], PRESETS)
    args = parse_study(parser, argv)
    protocol = PRESETS[args.preset]
    size = args.size or protocol.sizes[0]
    if size not in protocol.sizes:
        parser.error(f"--size {size}: the {args.preset} preset has sizes {protocol.sizes}")
    root = os.path.join(args.out, "long-horizon", args.preset, f"m{size}")
    code = train_stage(lambda: train_cells(protocol, size, root, args.data_dir, args.until_epoch,
                                           args.chunk, not args.quiet, args.stop), args)
    if code == 0:
        print(write_table(protocol, args.preset, size, root, args.data_dir))
    return code


if __name__ == "__main__":
    sys.exit(main())
