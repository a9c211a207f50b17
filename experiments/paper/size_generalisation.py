"""Beyond the paper: train on small mazes, test on larger ones with K scaled with the size.

    python -m experiments.paper.size_generalisation --preset smoke|cpu|paper [--out results]

Each model is trained at its best (K, F) on the scale's maze size (the shared best-setting
runs), then its selected parameters are tested on larger mazes, with K kept and with K
scaled by the size ratio (K' = round(K * m' / m), as later work on planning networks does):
VIN and GPPN share weights over iterations and cells, so a trained model runs at any size
and K. At the training size the runs' own test split is used, at the larger sizes fresh test
sets. Results per cell are cached; a rerun reads them back.

Presets:

- ``smoke``: train 7x7 (K=3), test 9x9 (8 mazes): seconds.
- ``cpu``: train 9x9 (4k mazes, 10 epochs, l_h 32 / l_q 64, VIN (10, 5), GPPN (10, 7),
  NEWS), test 17x17 and 33x33 (200 mazes each, K 19 and 37 when scaled): the 2 shared runs
  plus evaluation, 109 s on 2 cores with those runs cached (measured).
- ``paper``: train 15x15 (25k, 30 epochs, the paper's best (K, F)), test 28x28 (the
  paper's large size), 49x49 and 99x99 (1000 mazes each; K scaled: 37, 65 and 132 for K=20).

Planners trained elsewhere (shipped pretrained ones, run directories) are evaluated the same
way, without training, by ``experiments.studies.generalise``.
"""

from __future__ import annotations

import dataclasses
import os
import sys

from jgppn.analysis import reproduce as rp
from jgppn.sweeps.sweep import restore_group_params

TESTS = {"smoke": ((9,), 8), "cpu": ((17, 33), 200), "paper": ((28, 49, 99), 1000)}


def plan(preset, tables):
    base = rp.best_plan(preset, tables)
    sizes, n = TESTS[preset]
    specs = tuple(s for s in base.specs if s.mechanisms[0] == "news")
    note = f"{base.note} Tested on {[f'{m}x{m}' for m in sizes]} mazes, {n} each."
    return rp.Plan(specs, note, {**base.settings, "mechanisms": ["news"],
                                 "test_sizes": list(sizes), "test_mazes": n})


def run(plan, preset, sweep_root, **kwargs):
    import jax

    from jgppn.io.fileio import read_json, write_json
    from jgppn.sweeps.sweep import load_or_build_dataset
    from jgppn.train.training import jit_evaluate, split_arrays

    outcome = rp.run_plan(plan, preset, sweep_root, **kwargs)
    rows = list(outcome.rows)
    for spec in plan.specs:
        spec = spec.replace(data_dir=kwargs.get("data_dir", "data"))
        key = rp.spec_key(spec)
        (group,) = spec.groups()
        gdir = os.path.join(sweep_root, preset, key, "groups", group.name)
        params = None
        for m in [group.size, *plan.settings["test_sizes"]]:
            scaled = max(1, round(group.k * m / group.size))
            for mode, k in (("fixed", group.k), ("scaled", scaled)):
                if m == group.size and mode == "scaled":
                    continue
                path = os.path.join(gdir, f"generalisation-{m}x{m}-k{k}.json")
                if m == group.size:  # the runs' own test split, as the sweep measured it
                    results = [{"test_opt": r["test_opt"], "test_suc": r["test_suc"],
                                "test_spl": r.get("test_spl")}
                               for r in outcome.rows if r["spec"] == key]
                elif os.path.exists(path):
                    results = read_json(path)
                else:
                    if params is None:
                        params = restore_group_params(gdir)
                    data_spec = spec.replace(sizes=[m], train_size=spec.batch_size,
                                             valid_size=1,
                                             test_size=plan.settings["test_mazes"])
                    test = split_arrays(group.mechanism, load_or_build_dataset(
                        data_spec, group.mechanism, m, progress=False).test)
                    config = spec.train_config(group)
                    config = dataclasses.replace(
                        config, planner=dataclasses.replace(config.planner, k=k))
                    results = []
                    for i in range(len(spec.runs())):
                        one = jax.tree.map(lambda x, i=i: x[i], params)
                        _, opt, suc, spl = jit_evaluate(config, one, test)
                        results.append({"test_opt": float(opt), "test_suc": float(suc),
                                        "test_spl": float(spl)})
                    write_json(path, results)
                for i, r in enumerate(results):
                    rows.append({"spec": "generalisation", "model": group.model,
                                 "mechanism": group.mechanism, "train_m": group.size,
                                 "test_m": m, "k_train": group.k, "k_test": k, "mode": mode,
                                 "f": group.f, "run": i, "diverged": False, **r})
    return rp.Outcome(outcome.preset, tuple(rows), outcome.histories, outcome.groups_run,
                      outcome.groups_skipped)


def render(outcome, plan, tables):
    rows = [r for r in outcome.rows if r["spec"] == "generalisation"]
    entries = rp.aggregate(rows, ("model", "test_m", "mode", "k_test"),
                           ("test_opt", "test_suc", "test_spl"))
    plt = rp.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    lines, cells = [], []
    for model, color in (("vin", "tab:blue"), ("gppn", "tab:red")):
        mine = [e for e in entries if e["model"] == model]
        train_m = next((r["train_m"] for r in rows if r["model"] == model), None)
        for mode, style in (("scaled", "-o"), ("fixed", "--s")):
            points = sorted((e["test_m"], e) for e in mine
                            if e["mode"] == mode or e["test_m"] == train_m)
            for j, metric in enumerate(("test_opt", "test_suc")):
                axes[j].plot([m for m, _ in points], [e[metric]["mean"] for _, e in points],
                             style, color=color, ms=4,
                             label=f"{rp.MODEL_NAMES[model]}, K {mode}")
        for e in mine:
            lines.append([rp.MODEL_NAMES[model], f"{train_m}x{train_m}",
                          f"{e['test_m']}x{e['test_m']}", e["mode"], e["k_test"],
                          rp.fmt_stat(e["test_opt"]), rp.fmt_stat(e["test_suc"]),
                          rp.fmt_stat(e["test_spl"])])
            cells.append({"model": model, "train_m": train_m, "test_m": e["test_m"],
                          "mode": e["mode"], "K": e["k_test"], "opt": e["test_opt"],
                          "suc": e["test_suc"], "spl": e["test_spl"]})
    for ax, name in zip(axes, ("%Opt", "%Suc"), strict=True):
        ax.set_xlabel("test maze size m")
        ax.set_ylabel(f"test {name}")
        ax.set_xticks(sorted({r["test_m"] for r in rows}))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Size generalisation ({outcome.preset} preset; trained on "
                 f"{rows[0]['train_m'] if rows else '?'}x{rows[0]['train_m'] if rows else '?'})",
                 fontsize=10)
    fig.tight_layout()
    body = ("Trained once per model; tested with K as trained (fixed) and with K scaled by "
            "the size ratio. Mean ± std over seeds. No paper value: the paper does not test "
            "across sizes.\n\n" + rp.markdown_table(
                ["model", "trained on", "tested on", "K", "K value", "%Opt", "%Suc",
                 "SPL x100"], lines))
    text = rp.document("Size generalisation (beyond the paper)", outcome.preset, plan.note,
                       body, ["generalisation.png"], outcome)
    return rp.Rendered(text, cells, {"generalisation.png": fig})


EXPERIMENT = rp.Experiment("size-generalisation", "Size generalisation (beyond the paper)",
                           plan, render, run)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.size_generalisation")


if __name__ == "__main__":
    sys.exit(main())
