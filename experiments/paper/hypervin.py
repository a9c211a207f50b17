"""Appendix Table 10 (table:hypervin): Hyper-VIN, VIN and GPPN over seeds, beside value iteration.

    python -m experiments.paper.hypervin --preset smoke|cpu|paper [--out results]

Test %Opt / %Suc, mean ± std over seeds on one dataset, next to the paper's 7-run numbers;
"Value Iteration" is K steps of exact value iteration on the true maze (greedy, ties to the
first action; deterministic, so no std), computed on the same test split.

Presets:

- ``smoke``: 7x7, 1 epoch, K=3, F=3, l_h = l_q = 8, 1 seed: seconds.
- ``cpu``: 9x9, 4k/500/500 mazes, 10 epochs, l_h 32 / l_q 64, NEWS only, K=10, F=3 (VIN,
  Hyper-VIN) / 7 (GPPN; not 11 on these small mazes), 3 seeds (not 7): 9 runs, 17
  minutes of wall time on 2 cores shared with benchmarks (measured; Hyper-VIN is the slow one).
- ``paper``: the appendix's setting: 15x15, 25k/5k/5k, 30 epochs, K=20, F=3/3/11, half the
  hidden sizes (l_h 75, l_q 300), 7 seeds, NEWS and Diff. Drive.
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp

MODELS = ("hypervin", "vin", "gppn")
SETTINGS = {  # K, F per model, widths, seeds, mechanisms
    "smoke": dict(k=3, f={"hypervin": 3, "vin": 3, "gppn": 3}, l_h=8, l_q=8, seeds=1,
                  mechanisms=("news",)),
    "cpu": dict(k=10, f={"hypervin": 3, "vin": 3, "gppn": 7}, l_h=32, l_q=64, seeds=3,
                mechanisms=("news",)),
    "paper": dict(k=20, f={"hypervin": 3, "vin": 3, "gppn": 11}, l_h=75, l_q=300, seeds=7,
                  mechanisms=("news", "diffdrive")),
}
TABLE = "table:hypervin"


def plan(preset, tables):
    scale, s = rp.scale_of(preset), SETTINGS[preset]
    specs = tuple(rp.make_spec(scale, f"hypervin-{mechanism}-{model}", models=[model],
                               mechanisms=[mechanism], ks=[s["k"]], fs=[s["f"][model]],
                               l_hs=[s["l_h"]], l_qs=[s["l_q"]], seeds=s["seeds"])
                  for mechanism in s["mechanisms"] for model in MODELS)
    note = (f"{preset} preset: {scale.size}x{scale.size} mazes, {scale.train_size}/"
            f"{scale.valid_size}/{scale.test_size} mazes, {scale.epochs} epochs, K={s['k']}, "
            f"F {s['f']}, l_h {s['l_h']}, l_q {s['l_q']}, {s['seeds']} seeds, mechanisms "
            f"{list(s['mechanisms'])}" + (" (the paper's setting)." if preset == "paper" else
                                         "; see the module doc for the reduction."))
    return rp.Plan(specs, note, {"k": s["k"], "mechanisms": list(s["mechanisms"])})


def run(plan, preset, sweep_root, **kwargs):
    """The sweeps, then value iteration with the same K on each mechanism's test split."""
    import jax.numpy as jnp

    from jgppn.sweeps.sweep import load_or_build_dataset
    from jgppn.worlds.metrics import policy_metrics
    from jgppn.worlds.planning import value_iteration_actions

    outcome = rp.run_plan(plan, preset, sweep_root, **kwargs)
    rows = list(outcome.rows)
    for mechanism in plan.settings["mechanisms"]:
        spec = next(s for s in plan.specs if s.mechanisms[0] == mechanism).replace(
            data_dir=kwargs.get("data_dir", "data"))
        test = load_or_build_dataset(spec, mechanism, spec.sizes[0], progress=False).test
        actions = value_iteration_actions(mechanism, test.mazes, test.goal_maps,
                                          plan.settings["k"])
        m = policy_metrics(mechanism, test.mazes, test.goal_maps, actions)
        rows.append({"model": "vi", "mechanism": mechanism, "k": plan.settings["k"],
                     "f": None, "seed": None, "diverged": False, "spec": "value-iteration",
                     "test_opt": float(jnp.mean(m.optimal)),
                     "test_suc": float(jnp.mean(m.success)),
                     "test_spl": float(jnp.mean(m.spl)), "best_val_opt": None})
    return rp.Outcome(outcome.preset, tuple(rows), outcome.histories, outcome.groups_run,
                      outcome.groups_skipped)


def render(outcome, plan, tables):
    entries = rp.aggregate(outcome.rows, ("mechanism", "model"))
    lines, cells = [], []
    names = {**rp.MODEL_NAMES, "vi": "Value Iteration"}
    for e in entries:
        p = rp.paper_rows(tables, TABLE, model=names[e["model"]], mechanism=e["mechanism"])
        p = p[0] if p else {}
        lines.append([rp.MECHANISM_NAMES[e["mechanism"]], names[e["model"]], e["runs"],
                      e["diverged"], rp.fmt_stat(e["test_opt"]),
                      rp.pm(p.get("opt_mean"), p.get("opt_std")), rp.fmt_stat(e["test_suc"]),
                      rp.pm(p.get("suc_mean"), p.get("suc_std")), rp.fmt_stat(e["test_spl"])])
        cells.append({"mechanism": e["mechanism"], "model": e["model"], "opt": e["test_opt"],
                      "spl": e["test_spl"],
                      "suc": e["test_suc"], "paper_opt": p.get("opt_mean"),
                      "paper_opt_std": p.get("opt_std"), "paper_suc": p.get("suc_mean"),
                      "paper_suc_std": p.get("suc_std")})
    body = ("Test split, mean ± std over seeds (paper: 7 runs).\n\n" + rp.markdown_table(
        ["mechanism", "model", "runs", "diverged", "%Opt", "paper %Opt", "%Suc",
         "paper %Suc", "SPL x100"], lines))
    text = rp.document("Table 10: Hyper-VIN and value iteration", outcome.preset, plan.note,
                       body, outcome=outcome)
    return rp.Rendered(text, cells)


EXPERIMENT = rp.Experiment("hypervin", "Table 10: Hyper-VIN and value iteration", plan, render,
                           run)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.hypervin")


if __name__ == "__main__":
    sys.exit(main())
