"""Figure 2 (fig:hyperparameter-sensitivity): mean test %Opt / %Suc of the top-n (K, F).

    python -m experiments.paper.sensitivity --preset smoke|cpu|paper [--out results]

For each model and mechanism the (K, F) settings of the K x F sweep are ranked by their test
%Opt (or %Suc; mean over seeds) and the curve is the mean of the n best against n. A flat,
high curve means good results do not hang on one lucky setting. Settings whose runs all
diverged are left out (so a curve can be shorter). The paper's %Opt curve is computed from
its Table 2 the same way and drawn dashed (its Table 2 has no %Suc per cell).

Presets: those of ``experiments.paper.varying_k_f`` (shared sweep; ``cpu``: 9 settings per model).
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp


def render(outcome, plan, tables):
    entries = rp.kf_entries(outcome)
    plt = rp.pyplot()
    mechanisms = plan.settings["mechanisms"]
    fig, axes = plt.subplots(len(mechanisms), 2, figsize=(9, 3.3 * len(mechanisms)),
                             squeeze=False)
    cells, lines = [], []
    for i, mechanism in enumerate(mechanisms):
        for j, metric in enumerate(("opt", "suc")):
            ax = axes[i][j]
            for model, color in (("vin", "tab:blue"), ("gppn", "tab:red")):
                ours = rp.top_n_curve(e[f"test_{metric}"]["mean"] for e in entries
                                      if (e["mechanism"], e["model"]) == (mechanism, model))
                paper = rp.top_n_curve(
                    r.get(metric) for r in rp.paper_rows(tables, "table:2d-varying-k-f",
                                                         model=model, mechanism=mechanism))
                if ours:
                    ax.plot(range(1, len(ours) + 1), ours, "-o", ms=3, color=color,
                            label=f"{rp.MODEL_NAMES[model]} (ours)")
                if paper:
                    ax.plot(range(1, len(paper) + 1), paper, "--", color=color, alpha=0.6,
                            label=f"{rp.MODEL_NAMES[model]} (paper)")
                cells.append({"mechanism": mechanism, "model": model, "metric": metric,
                              "ours": ours, "paper": paper})
                lines.append([rp.MECHANISM_NAMES[mechanism], rp.MODEL_NAMES[model],
                              f"%{metric.capitalize()}", len(ours),
                              " / ".join(rp.fmt(v) for v in ours[:3]) or "--",
                              rp.fmt(ours[-1] if ours else None),
                              " / ".join(rp.fmt(v) for v in paper[:3]) or "n/a",
                              rp.fmt(paper[-1] if paper else None)])
            ax.set_xlabel("top-n (K, F) settings")
            ax.set_ylabel(f"mean test %{metric.capitalize()}")
            ax.set_title(f"{rp.MECHANISM_NAMES[mechanism]}: %{metric.capitalize()}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(f"Hyperparameter sensitivity ({outcome.preset} preset)", fontsize=10)
    fig.tight_layout()
    body = ("Mean of the top-n settings: n = 1, 2, 3 and all settings, ours and the paper's "
            "(from its Table 2).\n\n" + rp.markdown_table(
                ["mechanism", "model", "metric", "settings", "ours n=1/2/3", "ours all",
                 "paper n=1/2/3", "paper all"], lines))
    text = rp.document("Figure 2: hyperparameter sensitivity", outcome.preset, plan.note, body,
                       ["sensitivity.png"], outcome)
    return rp.Rendered(text, cells, {"sensitivity.png": fig})


EXPERIMENT = rp.Experiment("sensitivity", "Figure 2: hyperparameter sensitivity", rp.kf_plan,
                           render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.sensitivity")


if __name__ == "__main__":
    sys.exit(main())
