"""Table 4 (table:2d-varying-train-size) and its learning curves (fig:train-size).

    python -m experiments.paper.train_size --preset smoke|cpu|paper [--out results]

Each model at its best (K, F) per mechanism, trained on N mazes; test %Opt / %Suc next to
the paper's for the paper's matching N (the smallest, middle and largest of ours stand for
its 10k, 25k and 100k), and the validation %Opt curves per N.

Presets:

- ``smoke``: 7x7, N = 32 only (so no new program is compiled), 1 epoch: seconds.
- ``cpu``: 9x9, N in {1k, 4k, 10k} with 200/500/1000 validation and test mazes (not
  10k/25k/100k), 10 epochs, l_h 32 / l_q 64, NEWS, VIN (10, 5) and GPPN (10, 7): 6 runs,
  about 12 minutes of wall time on 2 cores shared with two other runs (measured; 4 of the 6
  runs trained, 2 cached).
- ``paper``: 15x15, 10k/2k/2k, 25k/5k/5k and 100k/10k/10k, 30 epochs, all mechanisms.
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp

SIZES = {"smoke": ((32, 16),), "cpu": ((1000, 200), (4000, 500), (10000, 1000)),
         "paper": ((10000, 2000), (25000, 5000), (100000, 10000))}
PAPER_N = (10000, 25000, 100000)


def plan(preset, tables):
    rp.check_preset(preset)
    specs = tuple(s for n, held_out in SIZES[preset] for s in rp.best_plan(
        preset, tables, train_size=n, valid_size=held_out, test_size=held_out).specs)
    base = rp.best_plan(preset, tables)
    sizes = [n for n, _ in SIZES[preset]]
    return rp.Plan(specs, f"{base.note} Training sizes N = {sizes}.",
                   {**base.settings, "train_sizes": sizes})


def render(outcome, plan, tables):
    sizes = plan.settings["train_sizes"]
    paper_n = dict(zip(sizes, PAPER_N, strict=True)) if len(sizes) == 3 else {sizes[0]: 25000}
    entries = rp.aggregate(outcome.rows, ("mechanism", "model", "train_size", "spec"))
    lines, cells, panels = [], [], []
    for mechanism in plan.settings["mechanisms"]:
        curves = []
        for model in ("vin", "gppn"):
            for n in sizes:
                e = next((e for e in entries if (e["mechanism"], e["model"],
                                                 e["train_size"]) == (mechanism, model, n)),
                         None)
                if e is None:
                    continue
                match = dict(model=model, mechanism=mechanism, N=paper_n.get(n))
                p_opt = rp.paper_value(tables, "table:2d-varying-train-size", "opt", **match)
                p_suc = rp.paper_value(tables, "table:2d-varying-train-size", "suc", **match)
                lines.append([rp.MECHANISM_NAMES[mechanism], rp.MODEL_NAMES[model], n,
                              paper_n.get(n), rp.fmt_stat(e["test_opt"]), rp.fmt(p_opt),
                              rp.fmt_stat(e["test_suc"]), rp.fmt(p_suc),
                              rp.fmt_stat(e["test_spl"])])
                cells.append({"mechanism": mechanism, "model": model, "N": n,
                              "paper_N": paper_n.get(n), "opt": e["test_opt"],
                              "suc": e["test_suc"], "paper_opt": p_opt, "paper_suc": p_suc,
                              "spl": e["test_spl"]})
                rows = [r for r in outcome.rows if r["spec"] == e["spec"]]
                curves.append((f"{rp.MODEL_NAMES[model]} N={n}", rp.runs_curve(outcome, rows)))
        panels.append((rp.MECHANISM_NAMES[mechanism], curves))
    header = ["mechanism", "model", "N", "paper N", "%Opt", "paper %Opt", "%Suc", "paper %Suc",
              "SPL x100"]
    figure_title = f"Validation %Opt per training-set size ({outcome.preset} preset)"
    return rp.rendered_with_curves(outcome, plan, "Table 4: varying dataset size",
                                   "Test split, mean ± std over seeds.", header, lines, cells,
                                   panels, figure_title)


EXPERIMENT = rp.Experiment("2d-varying-train-size", "Table 4: dataset size", plan, render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.train_size")


if __name__ == "__main__":
    sys.exit(main())
