"""Random-seed sensitivity (the paper's Table 5 and its appendix 7-seed table), vmapped.

    python -m experiments.paper.seed_sensitivity --models vin,gppn --seeds 16 --ks 5,10,20 \
        --preset cpu --out DIR

For every model and K, all seeds train as one vmapped program (one group of a
:class:`jgppn.sweeps.sweep_spec.SweepSpec`, in ``DIR/<model>-k<K>-f<F>/``, resumable with
``--resume``). F defaults to the paper's best F for that model, K and mechanism (Table 2,
``table:2d-varying-k-f``), or set it with ``--fs 5`` / ``--fs vin=5,gppn=9``. Prints the mean
and sample std over seeds of the final-epoch train and validation %Opt (what Table 5
reports) and of the selected model's test %Opt, next to the paper's numbers, and writes
``DIR/seed_sensitivity.json``, ``DIR/seed_sensitivity.md`` and ``DIR/curves.png`` (per-seed
validation %Opt learning curves).

Presets (flags given explicitly override them). ``smoke``, ``cpu`` and ``paper`` are the scales
of the same names in :data:`jgppn.analysis.reproduce.SCALES` (maze size, data, widths, epochs, batch
sizes), which every reproduction uses, plus what a seed study adds (seeds, K, F); the others
are this study's own:

- ``smoke``: reproduce's smoke scale (7x7, 32/16/16 mazes, tiny planners, 1 epoch), 3 seeds,
  K=3, F=3: seconds, checks the pipeline, numbers meaningless.
- ``cpu``: reproduce's cpu scale (9x9, 4k/500/500 mazes, l_h 32 / l_q 64, 10 epochs), NEWS,
  K in 5, 10, 15, that scale's best F per model (VIN 5, GPPN 7, Hyper-VIN 3), 8 seeds,
  evaluation in batches of 100 (they divide the 500-maze splits): Table 5's cpu run
  (``experiments.paper.variance --preset cpu``).
- ``paper``: reproduce's paper scale with Table 5's data: 15x15, 100k/10k/10k mazes, l_h 150,
  l_q 600, 30 epochs, 3 seeds, K in 5, 10, 15, 20, the paper's best F per K: accelerator-sized.
- ``cpu-15x15`` (called ``cpu`` here before it meant reproduce's cpu scale): 15x15, 1k/200/200
  mazes, l_h 32 / l_q 64, 8 epochs, 4 seeds, K in 5, 10: a few CPU hours; shows the trend,
  not the paper's values.
- ``appendix``: the appendix's 7-run table: reproduce's paper scale (25k/5k/5k mazes, 30
  epochs) with K=20, F=3 (VIN, Hyper-VIN) / 11 (GPPN), half the hidden sizes (l_h 75, l_q
  300), 7 seeds (add ``hypervin`` to ``--models`` for its third row).
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _scale_preset(name: str, **changes) -> dict:
    """The settings of reproduce's scale ``name``, then a seed study's ``changes``."""
    from jgppn.analysis.reproduce import SCALES

    scale = SCALES[name]
    best = sorted({f for _, f in scale.best.values()}) if scale.best else []
    fs = ("best" if not best else str(best[0]) if len(best) == 1
          else ",".join(f"{model}={f}" for model, (_, f) in scale.best.items()))
    return {"size": scale.size, "train_size": scale.train_size,
            "valid_size": scale.valid_size, "test_size": scale.test_size, "l_h": scale.l_h,
            "l_q": scale.l_q, "epochs": scale.epochs, "seeds": scale.seeds,
            "ks": ",".join(map(str, scale.ks)), "fs": fs, "batch_size": scale.batch_size,
            "eval_batch_size": scale.eval_batch_size, **changes}


# The presets of the module doc: settings named after the flags they default.
PRESETS = {
    "smoke": _scale_preset("smoke", seeds=3),
    "cpu": _scale_preset("cpu", seeds=8, eval_batch_size=100),
    "paper": _scale_preset("paper", train_size=100000, valid_size=10000, test_size=10000,
                           seeds=3, ks="5,10,15,20", fs="best"),
    "cpu-15x15": dict(size=15, train_size=1000, valid_size=200, test_size=200, l_h=32, l_q=64,
                      epochs=8, seeds=4, ks="5,10", fs="best", batch_size=32,
                      eval_batch_size=100),
    "appendix": _scale_preset("paper", l_h=75, l_q=300, seeds=7, ks="20",
                              fs="vin=3,gppn=11,hypervin=3"),
}
DEFAULT_F = {"vin": 5, "gppn": 9, "hypervin": 3}
PAPER_NAMES = {"vin": "VIN", "gppn": "GPPN", "hypervin": "Hyper-VIN"}


def paper_tables() -> dict:
    """The paper's tables (the package data ``jgppn/analysis/paper_tables.json``)."""
    from jgppn.analysis.reproduce import load_paper_tables

    return load_paper_tables()


def best_f(tables: dict, model: str, k: int, mechanism: str) -> int:
    """The paper's best F for (model, K, mechanism) in table:2d-varying-k-f, else a default."""
    rows = [r for r in tables.get("table:2d-varying-k-f", {}).get("rows", [])
            if r["model"] == PAPER_NAMES.get(model) and r["K"] == k
            and r["mechanism"] == mechanism and r.get("opt") is not None]
    return max(rows, key=lambda r: r["opt"])["F"] if rows else DEFAULT_F[model]


def paper_variance(tables: dict, model: str, k: int, mechanism: str) -> dict:
    """{"train": (mean, std), "val": (mean, std)} from table:variance (%Opt, 3 runs)."""
    out = {}
    for r in tables.get("table:variance", {}).get("rows", []):
        if (r.get("model") == PAPER_NAMES.get(model) and r.get("K") == k
                and r.get("mechanism") == mechanism and "split" in r):
            out[r["split"]] = (r["opt_mean"], r["opt_std"])
    return out


def paper_seven_runs(tables: dict, model: str, mechanism: str):
    """(opt mean, opt std) of the appendix's 7-run test table (K=20, half hidden sizes)."""
    for r in tables.get("table:hypervin", {}).get("rows", []):
        if r.get("model") == PAPER_NAMES.get(model) and r.get("mechanism") == mechanism:
            return r["opt_mean"], r["opt_std"]
    return None


def _fs_choice(text: str, models: list[str]):
    """'best' -> None per model; '5' -> 5 for all; 'vin=5,gppn=9' -> per model."""
    if text == "best":
        return dict.fromkeys(models)
    if "=" not in text:
        return dict.fromkeys(models, int(text))
    out = dict.fromkeys(models)
    for part in text.split(","):
        if "=" not in part:
            raise ValueError(f"--fs: expected best, a number or MODEL=F,..., got {text!r}")
        model, value = part.split("=", 1)
        out[model.strip().lower()] = int(value)
    return out


def plot_curves(path: str, entries: list[dict], title: str) -> None:
    """Per-seed validation %Opt curves, a panel per (model, K)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    models = sorted({e["model"] for e in entries}, key=[e["model"] for e in entries].index)
    ks = sorted({e["k"] for e in entries})
    fig, axes = plt.subplots(len(models), len(ks), figsize=(3.2 * len(ks), 2.6 * len(models)),
                             squeeze=False, sharey=True)
    for i, model in enumerate(models):
        for j, k in enumerate(ks):
            ax = axes[i][j]
            entry = next((e for e in entries if e["model"] == model and e["k"] == k), None)
            if entry is None:
                ax.set_visible(False)
                continue
            import numpy as np

            curves = np.asarray(entry["val_opt_curves"], float) * 100
            epochs = np.arange(1, curves.shape[1] + 1)
            for seed, curve in zip(entry["seeds"], curves, strict=True):
                ax.plot(epochs, curve, lw=0.8, alpha=0.6, label=f"seed {seed}")
            ax.plot(epochs, np.nanmean(curves, axis=0), color="black", lw=2, label="mean")
            stat = entry["final_val_opt"]
            text = "--" if stat["mean"] is None else (
                f"{stat['mean'] * 100:.1f} ± {(stat['std'] or 0) * 100:.1f}")
            ax.set_title(f"{PAPER_NAMES[model]} K={k} F={entry['f']}: {text}", fontsize=9)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.grid(alpha=0.3)
            if i == 0 and j == 0 and len(curves) <= 8:
                ax.legend(fontsize=6, loc="lower right")
            if i == len(models) - 1:
                ax.set_xlabel("epoch")
            if j == 0:
                ax.set_ylabel("validation %Opt")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pm(stat: dict) -> str:
    if stat["mean"] is None:
        return "--"
    std = "" if stat["std"] is None else f" ± {stat['std'] * 100:.1f}"
    return f"{stat['mean'] * 100:.1f}{std}"


def _paper_pm(pair) -> str:
    return "n/a" if pair is None else f"{pair[0]:.1f} ± {pair[1]:.1f}"


def markdown(entries: list[dict], settings: dict) -> str:
    lines = ["# Random-seed sensitivity", "",
             f"Settings: {json.dumps(settings)}", "",
             "Ours: mean ± sample std over seeds (runs that did not diverge) of the last "
             "epoch's train %Opt (mean over that epoch's batches, before each update) and "
             "validation %Opt, and of the selected model's test %Opt. Paper: Table 5 "
             "(train / val %Opt after 30 epochs, 3 runs, 100k mazes) and, for K=20, the "
             "appendix's 7-run test %Opt (half hidden sizes).", "",
             "| model | mech | K | F | seeds | diverged | train %Opt | val %Opt | test %Opt "
             "| paper train | paper val | paper 7-run test (K=20) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        paper = e["paper"]
        lines.append(
            f"| {PAPER_NAMES[e['model']]} | {e['mechanism']} | {e['k']} | {e['f']} | "
            f"{len(e['seeds'])} | {e['num_diverged']} | {_pm(e['final_train_opt'])} | "
            f"{_pm(e['final_val_opt'])} | {_pm(e['test_opt'])} | "
            f"{_paper_pm(paper.get('train'))} | {_paper_pm(paper.get('val'))} | "
            f"{_paper_pm(paper.get('seven_run_test')) if e['k'] == 20 else ''} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.paper.seed_sensitivity",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    parser.add_argument("--models", default="vin,gppn")
    parser.add_argument("--mechanisms", default="news", help="comma list")
    parser.add_argument("--seeds", type=int, help="seeds 0..N-1, one vmapped program")
    parser.add_argument("--ks", help="comma list of K")
    parser.add_argument("--fs", help="best (paper's best F per K), a value, or vin=5,gppn=9")
    for name in ("size", "train_size", "valid_size", "test_size", "l_h", "l_q", "epochs",
                 "batch_size", "eval_batch_size"):
        parser.add_argument("--" + name.replace("_", "-"), dest=name, type=int)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--data", help="dataset file ({mechanism} and {size} substituted)")
    parser.add_argument("--data-dir", default="data")
    parser.add_argument("--data-seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--chunk", default="auto")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    settings = dict(PRESETS[args.preset])
    for key in settings:
        if getattr(args, key, None) is not None:
            settings[key] = getattr(args, key)
    settings.update(models=args.models, mechanisms=args.mechanisms, lr=args.lr,
                    preset=args.preset)

    models = [m.strip().lower() for m in args.models.split(",") if m.strip()]
    mechanisms = [m.strip().lower() for m in args.mechanisms.split(",") if m.strip()]
    try:
        chunk = args.chunk if args.chunk in ("auto", "all") else int(args.chunk)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return run_study(settings, args.out, models, mechanisms, data=args.data,
                     data_dir=args.data_dir, data_seed=args.data_seed, resume=args.resume,
                     chunk=chunk, progress=not args.quiet)


def run_study(settings: dict, out: str, models: list[str], mechanisms: list[str], *,
              data: str | None = None, data_dir: str = "data", data_seed: int = 0,
              resume: bool = False, chunk="auto", progress: bool = True) -> int:
    """The study of ``settings`` (a preset's, with ``lr`` and ``preset``) into ``out``: for
    each mechanism, model and K, all seeds as one vmapped group in
    ``out/<model>-<mechanism>-k<K>-f<F>/``, then ``seed_sensitivity.json`` / ``.md`` and
    ``curves.png``, the table printed; an exit status (2: bad input). ``data``: a dataset
    file (``{mechanism}`` and ``{size}`` substituted) instead of building datasets from
    ``data_seed`` into ``data_dir``; ``chunk``: ``auto``, ``all`` or an int."""
    from jgppn.io.fileio import atomic_open, write_json
    from jgppn.models import PlannerConfig
    from jgppn.sweeps.sweep import run_sweep, summarize
    from jgppn.sweeps.sweep_spec import DataSpec, SweepSpec
    from jgppn.train.training import TrainConfig

    tables = paper_tables()
    try:
        ks = [int(v) for v in str(settings["ks"]).split(",") if v.strip()]
        fs = _fs_choice(str(settings["fs"]), models)
        plan = []  # (spec, out dir): all validated before anything is compiled
        for mechanism in mechanisms:
            for model in models:
                for k in ks:
                    f = fs.get(model) or best_f(tables, model, k, mechanism)
                    planner = PlannerConfig(model=model, mechanism=mechanism, k=k, f=f,
                                            l_h=settings["l_h"], l_q=settings["l_q"])
                    spec = SweepSpec(
                        name=f"seeds-{model}-{mechanism}-k{k}",
                        base=TrainConfig(planner=planner, epochs=settings["epochs"],
                                         batch_size=settings["batch_size"],
                                         eval_batch_size=settings["eval_batch_size"]),
                        grid={"seed": list(range(settings["seeds"])),
                              "learning_rate": [settings["lr"]]},
                        data=DataSpec(path=data, size=settings["size"],
                                      train_size=settings["train_size"],
                                      valid_size=settings["valid_size"],
                                      test_size=settings["test_size"], seed=data_seed,
                                      dir=data_dir))
                    plan.append((spec, os.path.join(out, f"{model}-{mechanism}-k{k}-f{f}")))
        entries = []
        for spec, out_dir in plan:
            result = run_sweep(spec, out_dir, resume=resume, chunk=chunk, progress=progress)
            (summary,) = summarize(result.rows)
            (history,) = result.histories.values()
            group = spec.groups()[0]
            entries.append({
                "model": group.model, "mechanism": group.mechanism, "k": group.k,
                "f": group.f, "seeds": summary["seeds"], "num_diverged": summary["num_diverged"],
                "final_train_opt": summary["final_train_opt"],
                "final_val_opt": summary["final_val_opt"], "test_opt": summary["test_opt"],
                "best_val_opt": summary["best_val_opt"],
                "val_opt_curves": history["val_opt"].tolist(),
                "train_opt_curves": history["train_opt"].tolist(),
                "paper": {**paper_variance(tables, group.model, group.k, group.mechanism),
                          "seven_run_test": paper_seven_runs(tables, group.model,
                                                             group.mechanism)},
                "dir": out_dir})
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "seed_sensitivity.json"),
               {"settings": settings, "entries": entries})
    text = markdown(entries, settings)
    with atomic_open(os.path.join(out, "seed_sensitivity.md"), "w") as handle:
        handle.write(text)
    png = os.path.join(out, "curves.png")
    plot_curves(png, entries, f"Per-seed validation %Opt ({settings['preset']} preset, "
                              f"{settings['train_size']} training mazes, "
                              f"{settings['size']}x{settings['size']})")
    print(text)
    print(f"wrote {png}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
