"""Figure 3 (fig:2d-vary-k): validation %Opt learning curves per K and F (training stability).

    python -m experiments.paper.stability --preset smoke|cpu|paper [--out results]

From the K x F sweep of ``experiments.paper.varying_k_f``: a panel per model and F, a line per K
(mean over seeds, ±1 std band), one figure per mechanism. The paper's point: VIN's curves
oscillate between epochs (especially for F > 3), GPPN's are smooth. The table gives, per
(K, F), the last and best validation %Opt and the mean absolute epoch-to-epoch change of
validation %Opt after the first epoch (an oscillation measure; the paper has no number for it).

Presets: those of ``experiments.paper.varying_k_f`` (shared sweep).
"""

from __future__ import annotations

import sys

import numpy as np

from jgppn.analysis import reproduce as rp


def render(outcome, plan, tables):
    figures, cells, lines, names = {}, [], [], []
    for mechanism in plan.settings["mechanisms"]:
        panels = []
        for model in ("vin", "gppn"):
            for f in plan.settings["fs"]:
                curves = []
                for k in plan.settings["ks"]:
                    rows = [r for r in outcome.rows if (r["mechanism"], r["model"], r["k"],
                                                        r["f"]) == (mechanism, model, k, f)]
                    if not rows:
                        continue
                    curve = rp.runs_curve(outcome, rows)
                    curves.append((f"K={k}", curve))
                    jumps = np.abs(np.diff(100 * curve[:, 1:], axis=1))
                    wobble = float(jumps.mean()) if jumps.size else None
                    mean_curve = (100 * curve).mean(axis=0)
                    cells.append({"mechanism": mechanism, "model": model, "K": k, "F": f,
                                  "val_opt_curve": mean_curve.tolist(),
                                  "mean_abs_change": wobble})
                    lines.append([rp.MECHANISM_NAMES[mechanism], rp.MODEL_NAMES[model], k, f,
                                  rp.fmt(float(mean_curve[-1])), rp.fmt(float(mean_curve.max())),
                                  rp.fmt(wobble, 2)])
                panels.append((f"{rp.MODEL_NAMES[model]} F={f}", curves))
        name = f"curves-{mechanism}.png"
        figures[name] = rp.curves_figure(
            panels, title=f"{rp.MECHANISM_NAMES[mechanism]}: validation %Opt per epoch "
                          f"({outcome.preset} preset)", columns=len(plan.settings["fs"]))
        names.append(name)
    body = ("Per (K, F): the last epoch's and the best epoch's validation %Opt (mean over "
            "seeds) and the mean |change| of validation %Opt between consecutive epochs "
            "after epoch 1 (larger: more oscillation; the paper gives no number for it).\n\n"
            + rp.markdown_table(["mechanism", "model", "K", "F", "last val %Opt",
                                 "best val %Opt", "mean abs change (points)"], lines))
    text = rp.document("Figure 3: learning curves per K and F", outcome.preset, plan.note,
                       body, names, outcome)
    return rp.Rendered(text, cells, figures)


EXPERIMENT = rp.Experiment("stability", "Figure 3: training stability", rp.kf_plan, render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.stability")


if __name__ == "__main__":
    sys.exit(main())
