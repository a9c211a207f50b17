"""Write the notebooks of this folder from the cell sources below, with no outputs.

    .venv/bin/python notebooks/build_notebooks.py

Edit the cells here (or in Jupyter, then clear the outputs) and commit the .ipynb files
with outputs cleared. Plotting code lives in ``jgppn.analysis.plot``, scale and planner probes in
``jgppn.analysis.notebook``, so the cells stay short.
"""

from __future__ import annotations

import os

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = os.path.dirname(os.path.abspath(__file__))



def setup(*imports: str) -> str:
    """The first code cell: imports (plus ``imports``), then the scale from the environment."""
    lines = ["import os", "import warnings", "", "import jax", "import numpy as np", "",
             "import jgppn", "from jgppn.analysis import plot", *imports, "",
             'warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm, no widgets',
             "scale = notebook_scale(os.environ)  # JGPPN_NOTEBOOK_SCALE = tiny | small | full",
             "print(scale)"]
    return "\n".join(lines)


SCALE_NOTE = ("The scale is set by the environment variable `JGPPN_NOTEBOOK_SCALE`: `tiny` "
              "(seconds, what CI runs), `small` (default, a few CPU minutes) or `full` (the "
              "paper's setting, for an accelerator).")
LOAD_NEWS = """\
dataset = scale.dataset("news")
data = jgppn.prepare_data(dataset)
"""


def opening(text: str, *imports: str, before: str = "") -> list:
    """A notebook's first two cells: ``text`` with :data:`SCALE_NOTE` under it, then the
    :func:`setup` cell of ``imports`` (``before`` ahead of it)."""
    return [new_markdown_cell(f"{text}\n\n{SCALE_NOTE}"), new_code_cell(before + setup(*imports))]

QUICKSTART = [
    *opening("""\
# jgppn quick start

Mazes and their exact solutions for each transition mechanism, then VIN and GPPN trained
for a few epochs, their predicted policies and the %Opt / %Suc table; last, the planners that
ship with jgppn, trained at the paper's scale, on new 15x15 mazes.""",
             "from jgppn.analysis.notebook import longest_path_maze, notebook_scale, train_planners"),
    new_markdown_cell("""\
## Mazes, exact distances and optimal policies

One maze per mechanism (NEWS, Moore, differential drive): the maze with its goal (green), the
exact shortest distance to the goal from every free cell (orientation 0, facing north, for
differential drive) and an optimal action at every free cell (arrows; `R`/`L` are turns)."""),
    new_code_cell("""\
mechanisms = ("news", "moore", "diffdrive")
fig, axes = plot._pyplot().subplots(len(mechanisms), 3, figsize=(10, 3.3 * len(mechanisms)))
for row, mech in zip(axes, mechanisms, strict=True):
    mazes, goal_maps = jgppn.generate_mazes(jax.random.key(1), 1, scale.size, mech)
    distances = jgppn.optimal_distances(mech, mazes, goal_maps)
    actions = jgppn.optimal_actions(jax.random.key(2), mech, mazes, goal_maps)
    big = jgppn.unreachable_distance(goal_maps.shape[1], scale.size)
    plot.draw_maze(mazes[0], goal_maps[0], ax=row[0], title=f"{mech}: maze and goal")
    plot.draw_values(mazes[0], distances[0, 0], goal_maps[0], ax=row[1], unreachable=big,
                     title="exact distance to goal")
    plot.draw_policy(mazes[0], actions[0], mech, goal=goal_maps[0], ax=row[2],
                     title="optimal policy")
fig.tight_layout()"""),
    new_markdown_cell("""\
## Train VIN and GPPN

`make_train(config, data)` is one jit-compiled pure function of a key: init, every epoch
(a `lax.scan` over shuffled batches, then validation), best-by-validation model selection
and the selected model's test metrics."""),
    new_code_cell(LOAD_NEWS + """\
runs = train_planners(scale, data, ("vin", "gppn"))  # make_train per model
ax = plot.plot_learning_curves([run.history["val_opt"] for run in runs.values()],
                               labels=[m.upper() for m in runs], title="validation %Opt")"""),
    new_markdown_cell("""\
## A predicted policy and where it is not optimal

Arrows: the greedy policy of each trained planner on the test maze with the longest
shortest path. Red cells: free states
from which following it does not reach the goal by a shortest path (what %Opt counts)."""),
    new_code_cell("""\
test = dataset.test
logits = {m: jgppn.make_planner(run.config.planner).apply(
              {"params": run.state.best_params}, test.mazes, test.goal_maps)
          for m, run in runs.items()}
actions = {m: jgppn.actions_from_logits(lg) for m, lg in logits.items()}
i = longest_path_maze("news", test.mazes, test.goal_maps)
fig, axes = plot._pyplot().subplots(1, 2, figsize=(9, 4.5))
for ax, (m, a) in zip(axes, actions.items(), strict=True):
    plot.draw_policy_errors(test.mazes[i], test.goal_maps[i], a[i], "news", ax=ax,
                            title=m.upper())
fig.tight_layout()"""),
    new_markdown_cell("""\
## GPPN's successors: ConvGPPN, SymVIN, SymGPPN

The same engine trains SymPlan's planners: ConvGPPN (a ConvLSTM fed the reward map at every
step) and SymVIN / SymGPPN (VIN and that ConvLSTM built from D4 group convolutions). Their
l_q counts regular fields of 8 channels each, so it is divided by 8 here to give every planner
the same channel width. The table compares them with the VIN and GPPN trained above."""),
    new_code_cell("""\
successors = {}
for model in ("convgppn", "symvin", "symgppn"):
    l_q = scale.l_q if model == "convgppn" else max(1, scale.l_q // 8)
    config = scale.train_config(model, l_q=l_q, group="d4")
    _, successors[model] = jax.block_until_ready(
        jgppn.make_train(config, data)(jax.random.key(0)))
table = [[m.upper(), f"{100 * float(h['test_opt']):.1f}", f"{100 * float(h['test_suc']):.1f}"]
         for m, h in [*((m, r.history) for m, r in runs.items()), *successors.items()]]
print(f"{'planner':<10} {'test %Opt':>9} {'test %Suc':>9}")
for name, opt, suc in table:
    print(f"{name:<10} {opt:>9} {suc:>9}")"""),
    new_markdown_cell("## %Opt and %Suc on the test split"),
    new_code_cell("""\
k = scale.k
vi = jgppn.value_iteration_actions("news", test.mazes, test.goal_maps, num_iterations=k)
policies = {f"value iteration (K={k})": vi, **{m.upper(): a for m, a in actions.items()}}
rows = []
for name, a in policies.items():
    metrics = jgppn.policy_metrics("news", test.mazes, test.goal_maps, a)
    rows.append([name, f"{100 * float(metrics.optimal.mean()):.1f}",
                 f"{100 * float(metrics.success.mean()):.1f}"])
print(f"test split: {len(test)} mazes, {scale.size}x{scale.size}, trained on "
      f"{len(dataset.train)} for {scale.epochs} epochs")
print(plot.markdown_table(["policy", "%Opt", "%Suc"], rows))"""),
    new_markdown_cell("""\
## Planners trained at the paper's scale, shipped with jgppn

No training needed: `jgppn.pretrained(name)` loads a planner trained at the paper's settings
(15x15, 25k mazes, l_h 150 / l_q 600, RMSprop 1e-3) on this project's CPU. Here the NEWS ones
(`jgppn.pretrained_names("news")`; `jgppn.pretrained_names()` lists all, DiffDrive included)
plan on new 15x15 mazes (a dataset seed none of them saw), beside value iteration with the same K,
whatever the notebook's scale; `jgppn.pretrained_info(name)` has how each was trained. A
learned planner can beat value iteration run for the same K: an F x F recurrent kernel
carries the value (F - 1) / 2 cells an iteration, value iteration's one."""),
    new_code_cell("""\
fresh = jgppn.build_dataset(7, "news", 15, 0, 0, min(scale.test, 500), progress=False).test
shipped, ks = {}, set()
for name in jgppn.pretrained_names("news"):
    config, params = jgppn.pretrained(name)
    logits = jgppn.make_planner(config).apply({"params": params}, fresh.mazes, fresh.goal_maps)
    shipped[f"{name} (K={config.k}, F={config.f})"] = jgppn.actions_from_logits(logits)
    ks.add(config.k)
exact = {f"value iteration (K={k})": jgppn.value_iteration_actions(
    "news", fresh.mazes, fresh.goal_maps, num_iterations=k) for k in sorted(ks)}
rows = []
for label, a in {**shipped, **exact}.items():
    metrics = jgppn.policy_metrics("news", fresh.mazes, fresh.goal_maps, a)
    rows.append([label, f"{100 * float(metrics.optimal.mean()):.1f}",
                 f"{100 * float(metrics.success.mean()):.1f}"])
print(f"{len(fresh)} new 15x15 NEWS mazes")
print(plot.markdown_table(["policy", "%Opt", "%Suc"], rows))
i = longest_path_maze("news", fresh.mazes, fresh.goal_maps)
fig, axes = plot._pyplot().subplots(1, len(shipped), figsize=(4.5 * len(shipped), 4.5))
for ax, (name, a) in zip(axes, shipped.items(), strict=True):
    plot.draw_policy_errors(fresh.mazes[i], fresh.goal_maps[i], a[i], "news", ax=ax, title=name)
fig.tight_layout()"""),
]

SEEDS = [
    *opening("""\
# Random-seed sensitivity

The paper (Table 5) reports that GPPN varies less between runs than VIN. Here every seed
of one model trains in **one compiled program** (`jgppn.sweep_train`: the training function
mapped over a run axis), then we compare learning curves of all seeds and mean ± std with
the paper's numbers. The full study, with checkpoints and several K, is
`python -m experiments.paper.seed_sensitivity`.""",
             "from jgppn.analysis.notebook import notebook_scale",
             "from experiments.paper.seed_sensitivity import paper_seven_runs, paper_tables, "
             "paper_variance", before="import time\n\n"),
    new_code_cell(LOAD_NEWS + """\
seeds = list(range(scale.seeds))
histories = {}
for model in ("vin", "gppn"):
    config = scale.train_config(model)
    start = time.perf_counter()
    _, histories[model] = jax.block_until_ready(jgppn.sweep_train(config, data, seeds))
    print(f"{model.upper()} K={config.planner.k} F={config.planner.f}: {len(seeds)} seeds "
          f"in one program, {time.perf_counter() - start:.1f} s (compile included)")"""),
    new_markdown_cell("## Learning curves of every seed"),
    new_code_cell("""\
fig, axes = plot._pyplot().subplots(1, 2, figsize=(10, 3.6), sharey=True)
for ax, (model, h) in zip(axes, histories.items(), strict=True):
    plot.plot_learning_curves(h["val_opt"], labels=[f"seed {s}" for s in seeds], ax=ax,
                              mean_band=True, title=f"{model.upper()}: validation %Opt")
fig.tight_layout()"""),
    new_markdown_cell("""\
## Mean ± std over seeds, next to the paper

Ours: mean ± sample std over the seeds that did not diverge, of the last epoch's train
%Opt (mean over that epoch's batches), validation %Opt, and the selected model's test %Opt.
Paper: Table 5 (15x15, 100k mazes, 30 epochs, 3 runs, best F) at the same K, and for K=20
the appendix's 7-run test %Opt. The scales differ, so compare the spread, not the level."""),
    new_code_cell("""\
tables = paper_tables()
rows = []
for model, h in histories.items():
    ok = ~np.asarray(h["diverged"][:, -1])
    paper = paper_variance(tables, model, scale.k, "news")
    seven = paper_seven_runs(tables, model, "news") if scale.k == 20 else None
    rows.append([model.upper(), scale.k, f"{int(ok.sum())}/{len(seeds)}",
                 plot.mean_std(h["train_opt"][ok, -1]), plot.mean_std(h["val_opt"][ok, -1]),
                 plot.mean_std(h["test_opt"][ok]),
                 *(f"{paper[s][0]:.1f} ± {paper[s][1]:.1f}" if s in paper else "n/a"
                   for s in ("train", "val")),
                 f"{seven[0]:.1f} ± {seven[1]:.1f}" if seven else "n/a"])
print(plot.markdown_table(["model", "K", "seeds ok", "train %Opt", "val %Opt", "test %Opt",
                           "paper train", "paper val", "paper 7-run test"], rows))"""),
]

INSIDE = [
    *opening("""\
# Inside the planner: how information propagates

A VIN computes a value map `v^k` per iteration (the max over its q-channels), a GPPN an
LSTM hidden state `h^k` (l_h channels per cell; here projected on the first principal
component of the last one). Both start at the goal and spread outwards through the maze,
`(F-1)/2` cells per iteration at most: the kernel size F sets the receptive field.""",
             "from jgppn.analysis.notebook import (goal_influence, longest_path_maze, notebook_scale,",
             "                            planner_intermediates, receptive_radius, "
             "train_planners)"),
    new_code_cell(LOAD_NEWS + """\
runs = train_planners(scale, data, ("vin", "gppn"))  # make_train per model
test = dataset.test
distances = np.asarray(jgppn.optimal_distances("news", test.mazes, test.goal_maps))
big = jgppn.unreachable_distance(1, scale.size)
i = longest_path_maze("news", test.mazes, test.goal_maps)
maze, goal_map = test.mazes[i], test.goal_maps[i]
inters = {m: planner_intermediates(run.config.planner, run.state.best_params,
                                   test.mazes[i:i + 1], test.goal_maps[i:i + 1])[1]
          for m, run in runs.items()}  # the maps after each iteration, for maze i
ax = plot.draw_values(maze, distances[i, 0], goal_map, unreachable=big,
                      title="exact distance to the goal")"""),
    new_markdown_cell("## VIN: the value map after each iteration"),
    new_code_cell("""\
values = np.asarray(inters["vin"]["v"][:, 0, 0])  # [K, S, S]
fig = plot.image_grid(values, maze, columns=5, goal=goal_map, shared_scale=True,
                      titles=[f"v^{k + 1}" for k in range(len(values))],
                      suptitle="VIN value map v^k")"""),
    new_markdown_cell("""\
## GPPN: the hidden state after each iteration (first principal component)

Projected on the first principal component of `h^K` (fitted over the free cells). It is
dominated by local structure (which way a corridor runs): the goal's part is shown next."""),
    new_code_cell("""\
hidden = np.asarray(inters["gppn"]["h"][:, 0])  # [K, S, S, l_h]
projection = plot.first_principal_component(hidden, mask=maze, fit_on=-1)  # PC of h^K
fig = plot.image_grid(projection, maze, columns=5, goal=goal_map, shared_scale=True,
                      titles=[f"h^{k + 1} (PC 1)" for k in range(len(hidden))],
                      suptitle="GPPN hidden state h^k on its first principal component")"""),
    new_markdown_cell("""\
## Where the goal has been felt

The hidden state mixes the goal signal with the local maze structure. Removing the goal
from the input isolates the goal's part: `log10 |state(goal) - state(no goal)|` (max over
channels) after each iteration, for the trained VIN (top) and GPPN (bottom). Blank cells
have not heard of the goal yet."""),
    new_code_cell("""\
waves = [np.asarray(goal_influence(run.config.planner, run.state.best_params, maze,
                                   goal_map)) for run in runs.values()]  # [K, S, S] each
logs = np.log10(np.maximum(np.concatenate(waves), 1e-12))
logs[logs < -11] = np.nan  # no change at all: the goal has not arrived
fig = plot.image_grid(logs, maze, columns=scale.k, goal=goal_map, shared_scale=True,
                      titles=[f"{m.upper()} k={k + 1}" for m in runs for k in range(scale.k)],
                      figsize_per_cell=1.5, cmap="magma",
                      suptitle="log10 |change of the state when the goal is removed|")"""),
    new_markdown_cell("""\
## The effect of F on the receptive field

Blue: cells whose recurrent state depends on the goal after k iterations (a forward-mode
derivative of the state along the goal input, for an untrained GPPN: the reach is
architectural). Dashed: the square the convolutions can reach,
`2 + (k - 1)(F - 1)/2` cells from the goal; white cells inside it depend on the goal too
weakly to change a float32 state. The convolutions ignore walls: the field is a square, and
a larger F covers the maze in fewer iterations."""),
    new_code_cell("""\
fs = (3, 5, 7)
ks = sorted({1, 2, max(2, scale.k // 2), scale.k})
influence, radii = [], []
for f in fs:
    planner = scale.planner("gppn", f=f)
    params = jgppn.make_planner(planner).init(jax.random.key(0), test.mazes[:1],
                                              test.goal_maps[:1])["params"]
    reach = np.asarray(goal_influence(planner, params, maze, goal_map))  # [K, S, S]
    influence.append(reach[[k - 1 for k in ks]])
    radii.append([receptive_radius(planner, k) for k in ks])
fig = plot.receptive_field_grid(np.stack(influence), maze, goal_map, radii,
                                row_labels=[f"F={f}" for f in fs],
                                col_labels=[f"k={k}" for k in ks])"""),
]


def write(name: str, cells) -> str:
    """Write ``cells`` as notebook ``name`` (outputs empty) next to this script."""
    nb = new_notebook(cells=cells, metadata={
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
        "language_info": {"name": "python"}})
    for index, cell in enumerate(nb.cells):  # stable ids: rebuilding changes no line
        cell.id = f"{name.split('.')[0].replace('_', '-')}-{index}"
    path = os.path.join(HERE, name)
    nbformat.validate(nb)
    with open(path, "w") as handle:
        nbformat.write(nb, handle)
    return path


if __name__ == "__main__":
    for name, cells in (("quickstart.ipynb", QUICKSTART),
                        ("seed_sensitivity.ipynb", SEEDS),
                        ("inside_the_planner.ipynb", INSIDE)):
        print("wrote", write(name, cells))
