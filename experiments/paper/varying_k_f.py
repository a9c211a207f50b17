"""Table 2 (table:2d-varying-k-f): test %Opt for every (K, F), VIN and GPPN.

    python -m experiments.paper.varying_k_f --preset smoke|cpu|paper [--out results]

Each cell: ours (mean ± std over seeds of the selected model's test %Opt) and, in brackets,
the paper's; ``--`` means every run diverged. Bold: our best (K, F) per model and mechanism
by validation %Opt. The sweep is shared with varying_f, varying_k, sensitivity and stability.

Presets:

- ``smoke``: 7x7, 32 mazes, 1 epoch, K=3, F=3, l_h 8: seconds.
- ``cpu``: 9x9, 4k/500/500, 10 epochs, l_h 32 / l_q 64, NEWS, K in {5, 10, 15} x F in {3, 5, 7}
  (18 runs): about 15-30 minutes on 2 cores
  (estimated from measured training speeds, not timed).
- ``paper``: 15x15, 25k/5k/5k, 30 epochs, the full 5 x 5 grid, all mechanisms (150 runs).
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp

TABLE = "table:2d-varying-k-f"


def render(outcome, plan, tables):
    entries = rp.kf_entries(outcome)
    best = {id(e) for e in rp.select_best(entries, ("mechanism", "model"))}
    ks, fs = plan.settings["ks"], plan.settings["fs"]
    body, cells = [], []
    for mechanism in plan.settings["mechanisms"]:
        lines = []
        for model in ("vin", "gppn"):
            for k in ks:
                row = [rp.MODEL_NAMES[model], k]
                for f in fs:
                    e = next((e for e in entries if (e["mechanism"], e["model"], e["k"],
                                                     e["f"]) == (mechanism, model, k, f)), None)
                    paper = rp.paper_value(tables, TABLE, model=model, K=k, F=f,
                                           mechanism=mechanism)
                    ours = rp.fmt_stat(e["test_opt"]) if e else "n/a"
                    if e is not None and id(e) in best:
                        ours = f"**{ours}**"
                    row.append(rp.pair(ours, paper))
                    cells.append({"mechanism": mechanism, "model": model, "K": k, "F": f,
                                  "opt": e["test_opt"] if e else None,
                                  "diverged": e["diverged"] if e else None,
                                  "paper_opt": paper})
                lines.append(row)
        body.append(f"## {rp.MECHANISM_NAMES[mechanism]}\n\nTest %Opt: ours (paper).\n\n"
                    + rp.markdown_table(["model", "K", *(f"F={f}" for f in fs)], lines))
    text = rp.document("Table 2: varying K and F", outcome.preset, plan.note, "\n".join(body),
                       outcome=outcome)
    return rp.Rendered(text, cells)


EXPERIMENT = rp.Experiment("2d-varying-k-f", "Table 2: varying K and F", rp.kf_plan, render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.varying_k_f")


if __name__ == "__main__":
    sys.exit(main())
