"""Table 7 (table:2d-varying-maze-size) and its learning curves (fig:maze-size).

    python -m experiments.paper.maze_size --preset smoke|cpu|paper [--out results]

Each model at its best (K, F) per mechanism on the scale's small mazes, and on larger mazes
(more epochs, K swept over about m, 2m, 4m / ... as the paper's {14, 28, 56} for 28x28, F
kept, the K chosen by validation %Opt); test %Opt / %Suc next to the paper's 15x15 and 28x28
numbers, and validation %Opt curves per maze size.

Presets:

- ``smoke``: 7x7 for both (K=3, 1 epoch), so no new program is compiled: seconds.
- ``cpu``: 9x9 (K=10, 10 epochs, 4k mazes) and 17x17 (odd, unlike the paper's 28: K in
  {8, 16, 32}, 15 epochs, 2k/250/250 mazes), l_h 32 / l_q 64, NEWS: 8 runs, 24
  minutes of wall time on 2 cores shared with two other runs (measured).
- ``paper``: 15x15 (30 epochs) and 28x28 (25k/5k/5k, 100 epochs, K in {14, 28, 56}), all
  mechanisms.
"""

from __future__ import annotations

import sys

from jgppn.analysis import reproduce as rp

LARGE = {  # size, K sweep, epochs, train/held-out mazes
    "smoke": dict(size=7, ks=(3,), epochs=1, train=32, held_out=16),
    "cpu": dict(size=17, ks=(8, 16, 32), epochs=15, train=2000, held_out=250),
    "paper": dict(size=28, ks=(14, 28, 56), epochs=100, train=25000, held_out=5000),
}


def plan(preset, tables):
    rp.check_preset(preset)
    small = rp.best_plan(preset, tables)
    large = LARGE[preset]
    specs = list(small.specs)
    for spec in small.specs:
        specs.append(spec.replace(name=spec.name + "-large", sizes=[large["size"]],
                                  ks=list(large["ks"]), epochs=large["epochs"],
                                  train_size=large["train"], valid_size=large["held_out"],
                                  test_size=large["held_out"]))
    note = (f"{small.note} Large mazes: {large['size']}x{large['size']}, K in "
            f"{list(large['ks'])}, {large['epochs']} epochs, {large['train']} training mazes.")
    return rp.Plan(tuple(specs), note, {**small.settings,
                                        "sizes": [small.settings["size"], large["size"]]})


def _role(spec_key: str) -> str:
    return "large" if spec_key.rsplit("-", 1)[0].endswith("-large") else "small"


def render(outcome, plan, tables):
    rows = [{**r, "role": _role(r["spec"])} for r in outcome.rows]
    entries = rp.aggregate(rows, ("mechanism", "model", "role", "size", "k", "f", "spec"))
    best = rp.select_best(entries, ("mechanism", "model", "role"))
    paper_m = {"small": 15, "large": 28}
    lines, cells, panels = [], [], []
    for mechanism in plan.settings["mechanisms"]:
        curves = []
        for model in ("vin", "gppn"):
            for role in ("small", "large"):
                e = next((e for e in best if (e["mechanism"], e["model"], e["role"]) == (
                    mechanism, model, role)), None)
                if e is None:
                    continue
                size = e["size"]
                match = dict(model=model, mechanism=mechanism, m=paper_m[role])
                p_opt = rp.paper_value(tables, "table:2d-varying-maze-size", "opt", **match)
                p_suc = rp.paper_value(tables, "table:2d-varying-maze-size", "suc", **match)
                lines.append([rp.MECHANISM_NAMES[mechanism], rp.MODEL_NAMES[model],
                              f"{size}x{size}", f"{paper_m[role]}x{paper_m[role]}", e["k"],
                              e["f"], rp.fmt_stat(e["test_opt"]), rp.fmt(p_opt),
                              rp.fmt_stat(e["test_suc"]), rp.fmt(p_suc),
                              rp.fmt_stat(e["test_spl"])])
                cells.append({"mechanism": mechanism, "model": model, "m": size,
                              "paper_m": paper_m[role], "K": e["k"], "F": e["f"],
                              "opt": e["test_opt"], "suc": e["test_suc"], "paper_opt": p_opt,
                              "paper_suc": p_suc, "spl": e["test_spl"]})
                runs = [r for r in rows if r["spec"] == e["spec"] and r["k"] == e["k"]]
                curves.append((f"{rp.MODEL_NAMES[model]} {size}x{size} K={e['k']}",
                               rp.runs_curve(outcome, runs)))
        panels.append((rp.MECHANISM_NAMES[mechanism], curves))
    return rp.rendered_with_curves(
        outcome, plan, "Table 7: varying maze size",
        "Test split, mean ± std over seeds; for the large mazes the K with the best "
        "validation %Opt.",
        ["mechanism", "model", "maze", "paper maze", "K", "F", "%Opt", "paper %Opt", "%Suc",
         "paper %Suc", "SPL x100"], lines, cells, panels,
        f"Validation %Opt per maze size ({outcome.preset} preset)")


EXPERIMENT = rp.Experiment("2d-varying-maze-size", "Table 7: maze size", plan, render)


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.maze_size")


if __name__ == "__main__":
    sys.exit(main())
