"""Reproducing the paper's tables and figures: presets, cached sweeps, tables next to the paper.

The pipeline every ``experiments.paper.<table>`` module runs (:func:`run_experiment`):

1. **plan** ``(preset, paper tables) -> Plan``: the :class:`~jgppn.sweeps.sweep_spec.SweepSpec` s of
   the table at that scale (``smoke`` | ``cpu`` | ``paper``, see :data:`SCALES`) and a note
   that states what the preset reduces and how long it takes.
2. **run**: each spec is a :func:`jgppn.sweeps.sweep.run_sweep` in ``OUT/sweeps/<preset>/<spec>/``,
   always resumed, so an interrupted run continues and finished groups (cells) are skipped.
   A spec's directory name carries a hash of its contents, so tables that need the same
   training (Tables 1-3 and the two K x F figures; train size, learning speed and maze size
   at the best setting) share one set of runs.
3. **render** ``(Outcome, Plan, tables) -> Rendered``: markdown with every cell next to the
   paper's value from ``jgppn/analysis/paper_tables.json``, the cells as JSON, matplotlib figures.
4. **write** (atomically) ``OUT/<name>/<preset>/``: ``result.json`` (preset, note, raw rows,
   cells), ``table.md`` and the PNGs; :func:`collect_results` reads them back for the report.

Only pure helpers and frozen dataclasses; nothing global is mutated. The aggregation,
markdown and figure helpers of step 3 live in :mod:`jgppn.analysis.reproduce_tables` (their names
import from here too).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from jgppn.analysis.reproduce_tables import (  # noqa: F401  (the tables' names import from here too)
    Outcome,
    aggregate,
    curves_figure,
    document,
    fmt,
    fmt_stat,
    history_of,
    markdown_table,
    mean_std,
    pair,
    pm,
    pyplot,
    runs_curve,
    select_best,
    top_n_curve,
)
from jgppn.io.fileio import atomic_open, read_json, write_json
from jgppn.sweeps.sweep_spec import SweepSpec

PRESETS = ("smoke", "cpu", "paper")
PRESET_RANK = {"paper": 0, "cpu": 1, "smoke": 2}
MODEL_NAMES = {"vin": "VIN", "gppn": "GPPN", "hypervin": "Hyper-VIN", "dtvin": "DT-VIN"}
MECHANISM_NAMES = {"news": "NEWS", "moore": "Moore", "diffdrive": "Diff. Drive"}
_EPOCHS_VARIANT = re.compile(r"^(?P<base>.+)-e(?P<epochs>[1-9][0-9]*)$")


def epochs_variant(preset: str, epochs: int) -> str:
    """The name of ``preset`` trained for ``epochs`` instead of its own budget, ``<preset>-e<N>``
    (``experiments.paper.doom3d --epochs``): its own run directories and result files."""
    return f"{preset}-e{epochs}"


def _split_variant(name: str) -> tuple[str, int]:
    """``(preset, epochs)`` of an epochs variant ``P-e<N>`` of a known preset, else
    ``(name, 0)``."""
    match = _EPOCHS_VARIANT.match(name)
    if match and match["base"] in PRESETS:
        return match["base"], int(match["epochs"])
    return name, 0


def base_preset(name: str) -> str:
    """The preset that ``name`` belongs to: ``name`` itself, or ``P`` for an epochs variant
    ``P-e<N>`` of a known preset ``P`` (so that reports list the variant with its preset)."""
    return _split_variant(name)[0]


def preset_order(name: str) -> tuple:
    """Sort key of a preset: paper before cpu before smoke, each before its epochs variants
    (by epochs), unknown names last."""
    base, epochs = _split_variant(name)
    return PRESET_RANK.get(base, 9), epochs, name


class ReproduceError(ValueError):
    """Bad input to a reproduction command; the message says what and how to fix it."""


# ----------------------------------------------------------------------------- paper values

def load_paper_tables(path: str | os.PathLike | None = None) -> dict:
    """The ``tables`` mapping of a paper_tables.json file (default: the package's own copy,
    ``jgppn/analysis/paper_tables.json``, read as package data)."""
    try:
        if path is None:
            from importlib import resources

            text = resources.files("jgppn.analysis").joinpath("paper_tables.json").read_text()
        else:
            with open(path) as handle:
                text = handle.read()
        return json.loads(text)["tables"]
    except (OSError, json.JSONDecodeError, KeyError) as err:
        where = path or "the package data jgppn/analysis/paper_tables.json"
        raise ReproduceError(f"cannot read the paper's tables from {where}: {err}") from None


def paper_rows(tables: Mapping, key: str, **match) -> list[dict]:
    """Rows of table ``key`` whose fields equal ``match`` (``model`` in jgppn's names)."""
    if "model" in match:
        match = {**match, "model": MODEL_NAMES.get(match["model"], match["model"])}
    return [r for r in tables.get(key, {}).get("rows", [])
            if all(r.get(k) == v for k, v in match.items())]


def paper_value(tables: Mapping, key: str, metric: str = "opt", **match) -> float | None:
    """The one value of ``metric`` in the matching row (None: absent or diverged)."""
    rows = paper_rows(tables, key, **match)
    return rows[0].get(metric) if len(rows) == 1 else None


def paper_best_kf(tables: Mapping, model: str, mechanism: str) -> tuple[int, int]:
    """The paper's best (K, F) for ``model`` and ``mechanism`` (Table 2's bold cell)."""
    rows = [r for r in paper_rows(tables, "table:2d-varying-k-f", model=model,
                                  mechanism=mechanism) if r.get("opt") is not None]
    if not rows:
        raise ReproduceError(f"no (K, F) of {model} / {mechanism} in table:2d-varying-k-f")
    best = max(rows, key=lambda r: (r["opt"], r.get("best", False)))
    return best["K"], best["F"]


# ----------------------------------------------------------------------------- scales

@dataclass(frozen=True)
class Scale:
    """The shared scale of a preset: maze size, data, model width, epochs, the (K, F) grid."""

    size: int
    train_size: int
    valid_size: int
    test_size: int
    epochs: int
    l_h: int
    l_q: int
    batch_size: int = 32
    eval_batch_size: int = 128
    seeds: int = 1
    mechanisms: tuple[str, ...] = ("news", "moore", "diffdrive")
    ks: tuple[int, ...] = (5, 10, 15, 20, 30)
    fs: tuple[int, ...] = (3, 5, 7, 9, 11)
    # best (K, F) per model at this scale; None: the paper's best per mechanism (Table 2)
    best: Mapping[str, tuple[int, int]] | None = None

    def best_kf(self, tables: Mapping, model: str, mechanism: str) -> tuple[int, int]:
        if self.best is None:
            return paper_best_kf(tables, model, mechanism)
        return tuple(self.best[model])


SCALES = {
    "smoke": Scale(size=7, train_size=32, valid_size=16, test_size=16, epochs=1, l_h=8, l_q=8,
                   batch_size=16, eval_batch_size=16, mechanisms=("news",), ks=(3,), fs=(3,),
                   best={"vin": (3, 3), "gppn": (3, 3), "hypervin": (3, 3)}),
    "cpu": Scale(size=9, train_size=4000, valid_size=500, test_size=500, epochs=10, l_h=32,
                 l_q=64, mechanisms=("news",), ks=(5, 10, 15), fs=(3, 5, 7),
                 best={"vin": (10, 5), "gppn": (10, 7), "hypervin": (10, 3)}),
    "paper": Scale(size=15, train_size=25000, valid_size=5000, test_size=5000, epochs=30,
                   l_h=150, l_q=600),
}
CPU_NOTE = ("cpu preset: 9x9 mazes (not 15x15), 4k/500/500 mazes (not 25k/5k/5k), 10 epochs "
            "(not 30), l_h 32 / l_q 64 (not 150 / 600), NEWS only, K in {5, 10, 15} and F in "
            "{3, 5, 7}; best setting VIN (10, 5), GPPN (10, 7), Hyper-VIN (10, 3)")


def scale_of(preset: str) -> Scale:
    check_preset(preset)
    return SCALES[preset]


def check_preset(preset: str) -> str:
    if preset not in PRESETS:
        raise ReproduceError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    return preset


# SweepSpec keys added after results were cached: the hash leaves them out while they keep
# their default, so that earlier specs keep their keys (and their cached results).
LATER_SPEC_KEYS = ("micro_batch",)


def spec_key(spec: SweepSpec) -> str:
    """``spec.name`` plus a hash of everything else that changes results (not data_dir), in
    the spec's flat form (:meth:`SweepSpec.flat_dict`), so that keys stay as they were."""
    defaults = SweepSpec().flat_dict()
    body = {k: v for k, v in spec.flat_dict().items() if k not in ("name", "data_dir")
            and not (k in LATER_SPEC_KEYS and v == defaults[k])}
    digest = hashlib.sha1(json.dumps(body, sort_keys=True).encode()).hexdigest()[:8]
    return f"{spec.name}-{digest}"


def make_spec(scale: Scale, name: str, **changes) -> SweepSpec:
    """A SweepSpec at ``scale`` (size, data, widths, epochs, seeds), then ``changes``."""
    spec = SweepSpec(
        name=name, grid={"seed": list(range(scale.seeds))},
        base={"epochs": scale.epochs, "batch_size": scale.batch_size,
              "eval_batch_size": scale.eval_batch_size,
              "planner": {"l_h": scale.l_h, "l_q": scale.l_q}},
        data={"size": scale.size, "train_size": scale.train_size,
              "valid_size": scale.valid_size, "test_size": scale.test_size})
    return spec.replace(**changes) if changes else spec


def kf_grid_specs(scale: Scale, models: Sequence[str] = ("vin", "gppn")) -> tuple:
    """Table 2's sweep: every (K, F) of the scale's grid, per mechanism and model."""
    return tuple(make_spec(scale, f"kf-{mechanism}-{model}", models=[model],
                           mechanisms=[mechanism], ks=list(scale.ks), fs=list(scale.fs))
                 for mechanism in scale.mechanisms for model in models)


def best_setting_specs(scale: Scale, tables: Mapping, models: Sequence[str] = ("vin", "gppn"),
                       **changes) -> tuple:
    """One spec per (mechanism, model) at that model's best (K, F) for the scale."""
    out = []
    for mechanism in scale.mechanisms:
        for model in models:
            k, f = scale.best_kf(tables, model, mechanism)
            out.append(make_spec(scale, f"best-{mechanism}-{model}", models=[model],
                                 mechanisms=[mechanism], ks=[k], fs=[f], **changes))
    return tuple(out)


# ----------------------------------------------------------------------------- plan and run

@dataclass(frozen=True)
class Plan:
    """What one preset of one table trains, and the note that states its scale."""

    specs: tuple[SweepSpec, ...]
    note: str
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Rendered:
    """A table's output: markdown body, its cells (ours next to the paper's), figures."""

    markdown: str
    cells: list[dict]
    figures: Mapping[str, Any] = field(default_factory=dict)  # file name -> matplotlib figure


@dataclass(frozen=True)
class Experiment:
    """A table or figure of the paper: how to plan it per preset and how to render it."""

    name: str
    title: str
    plan: Callable[[str, Mapping], Plan]
    render: Callable[[Outcome, Plan, Mapping], Rendered]
    run: Callable | None = None  # (plan, sweep_root, data_dir, progress, chunk) -> Outcome


def run_plan(plan: Plan, preset: str, sweep_root: str, data_dir: str = "data",
             progress: bool = True, chunk="auto") -> Outcome:
    """Run (or read back) every spec of ``plan`` into ``sweep_root/<preset>/<spec key>/``."""
    from jgppn.sweeps.sweep import run_sweep

    rows, histories, ran, skipped = [], {}, 0, 0
    for spec in plan.specs:
        spec = spec.replace(data_dir=data_dir)
        key = spec_key(spec)
        result = run_sweep(spec, os.path.join(sweep_root, preset, key), resume=True,
                           chunk=chunk, progress=progress)
        rows.extend({**r, "spec": key} for r in result.rows)
        histories.update({f"{key}/{g}": h for g, h in result.histories.items()})
        ran += len(result.groups_run)
        skipped += len(result.groups_skipped)
    return Outcome(preset, tuple(rows), histories, ran, skipped)


def rendered_with_curves(outcome: Outcome, plan: Plan, title: str, intro: str,
                         header: Sequence[str], lines: Sequence[Sequence], cells: list,
                         panels: Sequence, figure_title: str) -> Rendered:
    """A table's :class:`Rendered`: ``intro``, then the table of ``header`` and ``lines``,
    and ``curves.png`` of the learning-curve ``panels`` (:func:`curves_figure`)."""
    fig = curves_figure(panels, title=figure_title)
    body = intro + "\n\n" + markdown_table(header, lines)
    text = document(title, outcome.preset, plan.note, body, ["curves.png"], outcome)
    return Rendered(text, cells, {"curves.png": fig})


# ----------------------------------------------------------------------------- files

def result_dir(out_root: str, name: str, preset: str) -> str:
    return os.path.join(out_root, name, preset)


def write_result(out_dir: str, experiment: str, title: str, preset: str, plan: Plan,
                 rendered: Rendered, rows: Sequence[dict], extra: Mapping | None = None) -> dict:
    """``result.json``, ``table.md`` and the PNGs of one table, each written atomically."""
    from jgppn.analysis.plot import save

    os.makedirs(out_dir, exist_ok=True)
    for name, fig in rendered.figures.items():
        save(fig, os.path.join(out_dir, name))
    with atomic_open(os.path.join(out_dir, "table.md"), "w") as handle:
        handle.write(rendered.markdown)
    result = {"experiment": experiment, "title": title, "preset": preset, "note": plan.note,
              "settings": dict(plan.settings), "cells": rendered.cells,
              "figures": sorted(rendered.figures), "rows": list(rows), **(extra or {})}
    write_json(os.path.join(out_dir, "result.json"), result)
    return result


def run_experiment(experiment: Experiment, preset: str, out_root: str = "results",
                   data_dir: str = "data", progress: bool = True, chunk="auto",
                   tables: Mapping | None = None) -> dict:
    """Plan, run (resuming), render and write one table; returns its ``result.json``."""
    check_preset(preset)
    tables = load_paper_tables() if tables is None else tables
    plan = experiment.plan(preset, tables)
    sweep_root = os.path.join(out_root, "sweeps")
    runner = experiment.run or run_plan
    outcome = runner(plan, preset, sweep_root, data_dir=data_dir, progress=progress,
                     chunk=chunk)
    rendered = experiment.render(outcome, plan, tables)
    return write_result(result_dir(out_root, experiment.name, preset), experiment.name,
                        experiment.title, preset, plan, rendered, outcome.rows,
                        {"groups_run": outcome.groups_run,
                         "groups_skipped": outcome.groups_skipped})


def collect_results(out_root: str) -> list[dict]:
    """Every finished ``OUT/<name>/<preset>/result.json`` (with ``dir`` added), sorted by
    experiment name, then paper before cpu before smoke (:func:`preset_order`)."""
    found = []
    if not os.path.isdir(out_root):
        return found
    for name in sorted(os.listdir(out_root)):
        base = os.path.join(out_root, name)
        if name == "sweeps" or not os.path.isdir(base):
            continue
        for sub in sorted(os.listdir(base)):
            path = os.path.join(base, sub, "result.json")
            if os.path.exists(path):
                result = read_json(path)
                found.append({**result, "dir": os.path.join(base, sub)})
    return sorted(found, key=lambda r: (r["experiment"], preset_order(r["preset"]), r["dir"]))


# ----------------------------------------------------------------------------- command line

def parser_for(prog: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--preset", default="cpu",
                        help=f"one of {', '.join(PRESETS)} (default cpu)")
    parser.add_argument("--out", default="results", help="results root (default results/)")
    parser.add_argument("--data-dir", default="data", help="dataset cache (default data/)")
    parser.add_argument("--chunk", default="auto",
                        help="runs at once per device: auto, all or an integer")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def parse_chunk(text: str):
    if text in ("auto", "all"):
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ReproduceError(f"--chunk: expected auto, all or an integer >= 1, got {text!r}")
    return value


def run_and_show(experiment: Experiment, preset: str, out_root: str = "results",
                 data_dir: str = "data", progress: bool = True, chunk="auto") -> int:
    """Run one table as its command does: its markdown printed, then where it was written;
    an exit status (2, the error in one line: bad input)."""
    try:
        check_preset(preset)
        result = run_experiment(experiment, preset, out_root, data_dir, progress=progress,
                                chunk=parse_chunk(str(chunk)))
    except ValueError as err:  # ReproduceError, SweepSpecError, SweepError, DatasetError
        print(f"error: {err}", file=sys.stderr)
        return 2
    out_dir = result_dir(out_root, experiment.name, preset)
    with open(os.path.join(out_dir, "table.md")) as handle:
        print(handle.read())
    print(f"wrote {out_dir}/ ({result['groups_run']} groups trained, "
          f"{result['groups_skipped']} read back)")
    return 0


def cli(experiment: Experiment, argv=None, doc: str | None = None,
        module: str | None = None) -> int:
    """``python -m <module>``: run one table at ``--preset``; errors in one line. ``module``
    names the command in its usage line (default ``experiments.paper.<experiment name>``)."""
    module = module or f"experiments.paper.{experiment.name.replace('-', '_')}"
    parser = parser_for(f"python -m {module}", (doc or experiment.title).split("\n")[0])
    args = parser.parse_args(argv)
    return run_and_show(experiment, args.preset, args.out, args.data_dir,
                        progress=not args.quiet, chunk=args.chunk)


# ----------------------------------------------------------------------------- shared plans

KF_NOTES = {
    "smoke": "smoke preset: 7x7 mazes, 32/16/16 mazes, 1 epoch, l_h = l_q = 8, NEWS, K=3, "
             "F=3 (a 1 x 1 grid): seconds; checks the pipeline, the numbers mean nothing.",
    "cpu": CPU_NOTE + ": 18 runs, about 15-30 minutes on 2 CPU cores (estimated from "
           "measured training speeds, not timed).",
    "paper": "paper preset: the paper's setting: 15x15, 25k/5k/5k mazes, 30 epochs, lr 1e-3, "
             "l_h 150 / l_q 600, all three mechanisms, K in {5, 10, 15, 20, 30} x F in "
             "{3, 5, 7, 9, 11}, VIN and GPPN (150 runs; accelerator-sized).",
}


def kf_plan(preset: str, tables: Mapping) -> Plan:
    """The K x F sweep behind Tables 1-3 and Figures 2-3 (shared, so trained once)."""
    scale = scale_of(preset)
    return Plan(kf_grid_specs(scale), KF_NOTES[preset],
                {"ks": list(scale.ks), "fs": list(scale.fs), "size": scale.size,
                 "mechanisms": list(scale.mechanisms), "train_size": scale.train_size,
                 "epochs": scale.epochs, "l_h": scale.l_h, "l_q": scale.l_q})


def kf_entries(outcome: Outcome) -> list[dict]:
    """Mean ± std over seeds per (mechanism, model, K, F) of the K x F sweep."""
    return aggregate(outcome.rows, ("mechanism", "model", "k", "f"))


BEST_NOTES = {
    "smoke": "smoke preset: 7x7 mazes, 32/16/16 mazes, 1 epoch, l_h = l_q = 8, NEWS, K=3, "
             "F=3: seconds; checks the pipeline, the numbers mean nothing.",
    "cpu": CPU_NOTE,
    "paper": "paper preset: the paper's setting: 15x15, 25k/5k/5k mazes, 30 epochs, lr 1e-3, "
             "l_h 150 / l_q 600, all three mechanisms, each model at the paper's best (K, F) "
             "per mechanism (Table 2's bold cells).",
}


def best_plan(preset: str, tables: Mapping, note: str = "", models=("vin", "gppn"),
              **changes) -> Plan:
    """Each model at its best (K, F) per mechanism (shared by learning speed, train size and
    maze size, which train the same runs at the scale's own size and data)."""
    scale = scale_of(preset)
    specs = best_setting_specs(scale, tables, models, **changes)
    return Plan(specs, f"{BEST_NOTES[preset]} {note}".strip(),
                {"mechanisms": list(scale.mechanisms), "size": scale.size,
                 "train_size": scale.train_size, "epochs": scale.epochs,
                 "models": list(models)})
