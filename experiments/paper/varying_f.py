"""Table 1 (table:2d-varying-f): test %Opt / %Suc per kernel size F at the best K for each F.

SPL (x100, :mod:`jgppn.worlds.metrics`; the paper has none) beside them: ``--`` for runs cached
before SPL was recorded.

    python -m experiments.paper.varying_f --preset smoke|cpu|paper [--out results]

Reads the K x F sweep of ``experiments.paper.varying_k_f`` (trained once, shared): for every model,
mechanism and F, the K with the best validation %Opt (the test split never selects), its
test %Opt and %Suc (mean ± std over seeds) next to the paper's.

Presets (the shared K x F sweep): ``smoke`` 7x7, K=3, F=3, seconds; ``cpu`` 9x9,
4k mazes, 10 epochs, l_h 32 / l_q 64, NEWS, K in {5, 10, 15} x F in {3, 5, 7}, about 15-30
minutes on 2 cores, estimated (nothing more once varying_k_f has run); ``paper`` the paper's 15x15,
25k, 30 epochs, full 5 x 5 grid, all mechanisms.
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp


def best_per(outcome, plan, tables, varied: str, table: str, other: str):
    """Rows of Tables 1 / 3: per (mechanism, model, ``varied``) the best ``other`` by val."""
    best = rp.select_best(rp.kf_entries(outcome), ("mechanism", "model", varied))
    lines, cells = [], []
    key = varied.upper()
    for e in sorted(best, key=lambda e: (plan.settings["mechanisms"].index(e["mechanism"]),
                                         e["model"] != "vin", e[varied])):
        match = dict(model=e["model"], mechanism=e["mechanism"], **{key: e[varied]})
        p_opt = rp.paper_value(tables, table, "opt", **match)
        p_suc = rp.paper_value(tables, table, "suc", **match)
        lines.append([rp.MECHANISM_NAMES[e["mechanism"]], rp.MODEL_NAMES[e["model"]],
                      e[varied], e[other], rp.fmt_stat(e["test_opt"]), rp.fmt(p_opt),
                      rp.fmt_stat(e["test_suc"]), rp.fmt(p_suc), rp.fmt_stat(e["test_spl"]),
                      e["runs"], e["diverged"]])
        cells.append({"mechanism": e["mechanism"], "model": e["model"], key: e[varied],
                      other.upper(): e[other], "opt": e["test_opt"], "suc": e["test_suc"],
                      "paper_opt": p_opt, "paper_suc": p_suc, "spl": e["test_spl"]})
    header = ["mechanism", "model", key, f"best {other.upper()} (by val)", "%Opt",
              "paper %Opt", "%Suc", "paper %Suc", "SPL x100", "runs", "diverged"]
    return rp.markdown_table(header, lines), cells


def best_per_render(title: str, table: str, varied: str, other: str):
    """The render of Table 1 (varied F, best K) or Table 3 (varied K, best F)."""

    def render(outcome, plan, tables):
        body, cells = best_per(outcome, plan, tables, varied, table, other)
        text = rp.document(title, outcome.preset, plan.note,
                           "Test split, mean ± std over seeds.\n\n" + body, outcome=outcome)
        return rp.Rendered(text, cells)

    return render


def best_per_experiment(varied: str) -> rp.Experiment:
    """Table 1 (``varied="f"``: each F at its best K) or Table 3 (``"k"``: each K at its best
    F), both read from the shared K x F sweep."""
    other = "k" if varied == "f" else "f"
    number, name, best = 1 if varied == "f" else 3, varied.upper(), other.upper()
    render = best_per_render(f"Table {number}: varying {name} (best {best} per {name})",
                             f"table:2d-varying-{varied}", varied, other)
    return rp.Experiment(f"2d-varying-{varied}", f"Table {number}: varying {name}", rp.kf_plan,
                         render)


EXPERIMENT = best_per_experiment("f")


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.varying_f")


if __name__ == "__main__":
    sys.exit(main())
