"""Appendix Table 9 (table:lr): test %Opt for learning rates 1e-4, 1e-3, 5e-3 and 1e-2.

    python -m experiments.paper.lr --preset smoke|cpu|paper [--out results]

Each model at the (K, F) the paper's table gives per mechanism (``paper``) or the scale's
best setting (``cpu``, ``smoke``); the learning rates are one vmapped run axis of one
program (``smoke`` runs them one by one to reuse the compiled single-run program).
``--``: every run diverged.

Presets: ``smoke`` 7x7, 1 epoch, seconds. ``cpu``: 9x9, 4k/500/500 mazes, 10 epochs, l_h 32
/ l_q 64, NEWS, VIN (10, 5) and GPPN (10, 7), 4 learning rates: 8 runs, 26 minutes of
wall time on 2 cores shared with benchmarks (measured). ``paper``: 15x15, 25k, 30 epochs,
all mechanisms, the table's (K, F).
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp

LRS = (1e-4, 1e-3, 5e-3, 1e-2)
TABLE = "table:lr"


def plan(preset, tables):
    base = rp.best_plan(preset, tables, "Learning rates 1e-4, 1e-3, 5e-3, 1e-2.")
    specs = []
    for spec in base.specs:
        model, mechanism = spec.models[0], spec.mechanisms[0]
        if preset == "paper":
            row = rp.paper_rows(tables, TABLE, model=model, mechanism=mechanism)[0]
            spec = spec.replace(ks=[row["K"]], fs=[row["F"]])
        if preset == "smoke":
            specs += [spec.replace(name=f"{spec.name}-lr{lr:g}", learning_rates=[lr])
                      for lr in LRS]
        else:
            specs.append(spec.replace(name=spec.name + "-lrs", learning_rates=list(LRS)))
    return rp.Plan(tuple(specs), base.note, base.settings)


def render(outcome, plan, tables):
    entries = rp.aggregate(outcome.rows, ("mechanism", "model", "k", "f", "learning_rate"))
    lines, cells = [], []
    for mechanism in plan.settings["mechanisms"]:
        for model in ("vin", "gppn"):
            mine = [e for e in entries if (e["mechanism"], e["model"]) == (mechanism, model)]
            if not mine:
                continue
            line = [rp.MECHANISM_NAMES[mechanism], rp.MODEL_NAMES[model], mine[0]["k"],
                    mine[0]["f"]]
            for lr in LRS:
                e = next((e for e in mine if abs(e["learning_rate"] - lr) < 1e-12), None)
                paper = rp.paper_value(tables, TABLE, model=model, mechanism=mechanism, lr=lr)
                line.append(rp.pair(rp.fmt_stat(e["test_opt"]) if e else "n/a", paper))
                cells.append({"mechanism": mechanism, "model": model, "lr": lr,
                              "opt": e["test_opt"] if e else None,
                              "diverged": e["diverged"] if e else None, "paper_opt": paper})
            lines.append(line)
    body = ("Test %Opt: ours (paper); -- diverged.\n\n" + rp.markdown_table(
        ["mechanism", "model", "K", "F", *(f"lr {lr:g}" for lr in LRS)], lines))
    text = rp.document("Table 9: learning rates", outcome.preset, plan.note, body,
                       outcome=outcome)
    return rp.Rendered(text, cells)


EXPERIMENT = rp.Experiment("lr", "Table 9: learning rates", plan, render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.lr")


if __name__ == "__main__":
    sys.exit(main())
