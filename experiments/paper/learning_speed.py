"""Table 6 (table:2d-learning-speed): epochs until validation %Opt first reaches 50/75/90/95%.

    python -m experiments.paper.learning_speed --preset smoke|cpu|paper [--out results]

Each model at its best (K, F) per mechanism; the number is the 1-based epoch of the first
validation %Opt >= the threshold (mean over the seeds that reached it; ``--``: never within
the epochs trained) next to the paper's. The runs are shared with train_size (its middle N)
and maze_size (its small mazes).

Presets: ``smoke`` 7x7, 1 epoch, seconds. ``cpu``: 9x9, 4k/500/500 mazes, 10 epochs (not
30), l_h 32 / l_q 64, NEWS, VIN (K=10, F=5) and GPPN (K=10, F=7): 2 runs, about 3 minutes
on 2 cores (estimated). ``paper``: 15x15, 25k, 30 epochs, all mechanisms at the paper's best (K, F).
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp

THRESHOLDS = (50, 75, 90, 95)


def render(outcome, plan, tables):
    lines, cells = [], []
    for mechanism in plan.settings["mechanisms"]:
        for model in ("vin", "gppn"):
            rows = [r for r in outcome.rows if (r["mechanism"], r["model"]) == (mechanism,
                                                                                model)]
            if not rows:
                continue
            line = [rp.MECHANISM_NAMES[mechanism], rp.MODEL_NAMES[model], rows[0]["k"],
                    rows[0]["f"], len(rows)]
            for t in THRESHOLDS:
                reached = [r[f"epochs_to_{t}"] for r in rows
                           if r[f"epochs_to_{t}"] > 0 and not r["diverged"]]
                ours = rp.mean_std(reached)
                paper = rp.paper_value(tables, "table:2d-learning-speed", "epochs",
                                       model=model, mechanism=mechanism, threshold=t)
                text = rp.fmt_stat(ours) if reached else "--"
                line.append(f"{text} [{len(reached)}/{len(rows)}] ({rp.fmt(paper, 0)})")
                cells.append({"mechanism": mechanism, "model": model, "threshold": t,
                              "epochs": ours, "reached": len(reached), "runs": len(rows),
                              "paper_epochs": paper})
            lines.append(line)
    body = ("Epochs to reach each validation %Opt: ours [runs that reached it / runs] "
            "(paper; -- never reached).\n\n" + rp.markdown_table(
                ["mechanism", "model", "K", "F", "runs", *(f"{t}%" for t in THRESHOLDS)],
                lines))
    text = rp.document("Table 6: learning speed", outcome.preset, plan.note, body,
                       outcome=outcome)
    return rp.Rendered(text, cells)


def plan(preset, tables):
    return rp.best_plan(preset, tables, "Time: that of the shared best-setting runs.")


EXPERIMENT = rp.Experiment("2d-learning-speed", "Table 6: learning speed", plan, render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.learning_speed")


if __name__ == "__main__":
    sys.exit(main())
