"""Gather every finished table into one markdown report.

    python -m experiments.report [--out results] [--presets paper,cpu,smoke] [--report PATH]

Reads ``OUT/<table>/<preset>/result.json`` and ``table.md`` of every table that has run (any
preset), and writes ``OUT/REPORT.md`` (or ``--report``): an index saying which preset
produced each table, then each table's markdown with its figures, paper before cpu before
smoke. A preset trained for another epoch budget (``cpu-e80``, from ``experiments.paper.doom3d
--epochs 80``) is listed with its preset, after it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

import numpy as np

from experiments.paper.tables import NAMES as ORDER  # most important first
from experiments.paper_cells import cut_short, train_size_of
from jgppn.analysis import reproduce as rp
from jgppn.io.fileio import atomic_open
from jgppn.train.run import cores_used, training_hours

REDUCED_NOTE = ("> **A different experiment.** The paper's numbers in parentheses come from its "
                "own setting (15x15 mazes, 25k training mazes, l_h 150 / l_q 600, 30 epochs), "
                "not from this preset's. Read this table for directions (which model wins, "
                "which way K, F, N or the learning rate move %Opt), not for values; the "
                "conclusions at the top of the report say which directions agree.")


def build_report(results: list[dict], report_dir: str, out_root: str | None = None) -> str:
    """The report's markdown; figure links made relative to ``report_dir``.

    With ``out_root``: its ``CONCLUSIONS.md`` (the one-screen summary, written by hand as the
    evidence lands) comes first, then the paper-scale cells of ``out_root/paper-cells/``."""
    results = sorted(results, key=lambda r: (ORDER.index(r["experiment"]) if r["experiment"]
                                             in ORDER else len(ORDER), r["experiment"],
                                             rp.preset_order(r["preset"]), r["dir"]))
    lines = ["# jgppn: the paper's tables and figures, reproduced", "",
             "The paper's numbers (from `jgppn/analysis/paper_tables.json`) sit beside ours as "
             "equals only where the settings match: the `paper` preset and the paper-scale "
             "cells. A `cpu` table is a reduced experiment (stated in each section) and "
             "prints the paper's numbers as a reference from another setting; `smoke` is a "
             "pipeline check whose numbers mean nothing.", ""]
    conclusions = os.path.join(out_root, "CONCLUSIONS.md") if out_root else None
    if conclusions and os.path.exists(conclusions):
        with open(conclusions) as handle:
            text = handle.read()
        lines += [re.sub(r"^(#+) ", lambda m: "#" + m.group(1) + " ", text, flags=re.M)
                  .rstrip(), ""]
    cells = paper_cells_section(os.path.join(out_root, "paper-cells")) if out_root else ""
    if cells:
        lines += [cells, ""]
    if not results:
        return "\n".join(lines + ["No finished results yet: run `python -m experiments."
                                  "run_all --preset cpu` (or single modules) first.", ""])
    lines += [rp.markdown_table(["table", "preset", "runs", "directory"],
                                [[r["title"], f"`{r['preset']}`", len(r.get("rows", [])),
                                  os.path.relpath(r["dir"], report_dir)] for r in results]), ""]
    for r in results:
        with open(os.path.join(r["dir"], "table.md")) as handle:
            text = handle.read()
        rel = os.path.relpath(r["dir"], report_dir)
        text = re.sub(r"^(#+) ", lambda m: "#" + m.group(1) + " ", text, flags=re.M)
        text = re.sub(r"!\[([^\]]*)\]\(([^)/]+)\)", rf"![\1]({rel}/\2)", text)
        if r["preset"] != "paper":  # after the title and the preset paragraph
            parts = text.split("\n\n", 2)
            at = 2 if len(parts) > 1 and parts[1].startswith("**Preset") else 1
            text = "\n\n".join([*parts[:at], REDUCED_NOTE, *parts[at:]])
        lines += [text.rstrip(), ""]
    return "\n".join(lines)


def at_main_widths(planner: dict) -> bool:
    """Whether a cell's planner record has the paper's main widths, l_h 150 / l_q 600 (records
    written before the widths were recorded have them)."""
    return (planner.get("l_h", 150), planner.get("l_q", 600)) == (150, 600)


def table10_row(tables, planner: dict, mechanism: str, learning_rate: float) -> dict | None:
    """The paper's Table 10 row (test %Opt / %Suc mean and std over 7 runs) for a cell at its
    settings: halved widths (l_h 75, l_q 300), K and that model's F, lr 1e-3; None for any
    other cell."""
    settings = tables.get("table:hypervin", {}).get("settings", {})
    name = rp.MODEL_NAMES.get(planner["model"], planner["model"])
    if ((planner.get("l_h"), planner.get("l_q")) != (75, 300) or planner["k"] != settings.get("K")
            or planner["f"] != settings.get("F", {}).get(name) or learning_rate != 1e-3):
        return None
    rows = rp.paper_rows(tables, "table:hypervin", model=planner["model"], mechanism=mechanism)
    return rows[0] if len(rows) == 1 else None


def maze_size_row_opt(tables, planner: dict, mechanism: str, size: int, train_size: int,
                      learning_rate: float) -> float | None:
    """The paper's test %Opt at maze side ``size`` (the varying-maze-size table, the best
    over its K sweep at that size) for a cell in that sweep: main widths, 25k mazes, lr 1e-3,
    a K of the sweep and the model's best F at 15x15 (Table 2's); None for any other cell."""
    key = "table:2d-varying-maze-size"
    settings = tables.get(key, {}).get("settings", {})
    model = planner["model"]
    if (model not in ("vin", "gppn") or not at_main_widths(planner) or train_size != 25000
            or learning_rate != 1e-3
            or planner["k"] not in settings.get("K_sweep", {}).get(str(size), [])
            or planner["f"] != rp.paper_best_kf(tables, model, mechanism)[1]):
        return None
    return rp.paper_value(tables, key, model=model, mechanism=mechanism, m=size)


def paper_cells_section(root: str, tables=None) -> str:
    """Markdown of the paper-scale cells in ``root`` (``experiments.paper_cells``): one row
    per cell, finished or still running, beside the paper's Table 2 cell (test %Opt after 30
    epochs; Table 9's at another learning rate, Table 10's at its halved widths) and, at the
    paper's best (K, F), its Table 6 epochs to each validation %Opt."""
    if not os.path.isdir(root):
        return ""
    from jgppn.io.fileio import read_json, read_jsonl

    tables = rp.load_paper_tables() if tables is None else tables
    rows, finished = [], []
    for name in sorted(os.listdir(root)):
        history_path = os.path.join(root, name, "history.jsonl")
        if not os.path.exists(history_path):
            continue
        config = read_json(os.path.join(root, name, "config.json"))
        planner, hparams = config["config"]["planner"], config["hparams"]
        history = read_jsonl(history_path)
        summary_path = os.path.join(root, name, "summary.json")
        summary = read_json(summary_path) if os.path.exists(summary_path) else None
        model, mech, k, f = planner["model"], config["mechanism"], planner["k"], planner["f"]
        best_kf = rp.paper_best_kf(tables, model, mech) if model != "hypervin" else None
        table10 = table10_row(tables, planner, mech, hparams["learning_rate"])
        main_widths = at_main_widths(planner)
        train_size = train_size_of(config.get("data"))
        size = config.get("size", 15)
        at_best = (best_kf == (k, f) and hparams["learning_rate"] == 1e-3 and main_widths)
        if not main_widths or train_size != 25000 or size != 15:
            best_kf = None  # Table 6's epochs are at the main widths, 25k mazes and 15x15
        curve = [r["val_opt"] for r in history]
        reach = []
        for t in (50, 75, 90, 95):
            ours = next((i + 1 for i, v in enumerate(curve) if v >= t / 100), None)
            paper = (rp.paper_value(tables, "table:2d-learning-speed", "epochs", model=model,
                                    mechanism=mech, threshold=t)
                     if best_kf == (k, f) and hparams["learning_rate"] == 1e-3 else None)
            reach.append(f"{ours or '--'} ({rp.fmt(paper, 0)})")
        if size != 15:  # the maze-size table's row: its best K of the sweep, at the best F
            paper_opt = maze_size_row_opt(tables, planner, mech, size, train_size,
                                          hparams["learning_rate"])
        elif table10 is not None or model == "hypervin" or not main_widths:
            # Table 10's cell at its halved widths; no paper cell at other widths
            paper_opt = table10["opt_mean"] if table10 is not None else None
        elif train_size != 25000:  # Table 4's cell at the best (K, F); none elsewhere
            paper_opt = (rp.paper_value(tables, "table:2d-varying-train-size", model=model,
                                        mechanism=mech, N=train_size) if at_best else None)
        elif hparams["learning_rate"] == 1e-3:  # Table 2's cell; another rate: Table 9's
            paper_opt = rp.paper_value(tables, "table:2d-varying-k-f", model=model,
                                       mechanism=mech, K=k, F=f)
        else:
            paper_opt = rp.paper_value(tables, "table:lr", model=model, mechanism=mech, K=k,
                                       F=f, lr=hparams["learning_rate"])
        device_path = os.path.join(root, name, "device.json")
        record = read_json(device_path) if os.path.exists(device_path) else {}
        device = record.get("device_kind", "cpu")
        if device == "cpu" and "host_cpu" in record:  # which CPU: its speed and its rounding
            device = f"cpu ({record['host_cpu']})"
        hours = training_hours(history)
        epochs = config["config"]["epochs"]
        complete = summary is not None and not cut_short(summary, epochs)
        if summary is not None and not complete:  # a budget ended it; it resumes later
            status = f"{len(history)} of {epochs} epochs"
        else:
            status = ("done" if summary else "running") + f" {len(history)}/{epochs}"
        test = (f"{100 * summary['test_opt']:.1f} / {100 * summary['test_suc']:.1f}"
                if summary else "--")
        cores = cores_used(history)
        rows.append([name, status, device, f"{hours:.1f}", rp.fmt(cores),
                     f"{100 * max(curve):.1f}", test, rp.fmt(paper_opt), *reach])
        if complete:
            finished.append((name, config, summary, curve))
    if not rows:
        return ""
    table = rp.markdown_table(
        ["cell", "epochs", "device", "hours", "cores", "best val %Opt", "test %Opt / %Suc",
         "paper test %Opt", "50%", "75%", "90%", "95%"], rows)
    spread = seed_spread_section(finished, tables) if finished else ""
    return ("## Paper-scale cells\n\n"
            "Single runs at exactly the paper's settings (15x15 unless the name says -m28: "
            "28x28 mazes; 25k/5k/5k mazes unless the "
            "name says -n10k or -n100k: Table 4's 10k/2k/2k or 100k/10k/10k; l_h 150, "
            "l_q 600, batch 32, RMSprop lr 1e-3 unless the cell name says otherwise; "
            "`python -m experiments.paper_cells`), on this project's 2-core CPUs unless the "
            "device column names an accelerator (`experiments.gpu_check`). Test %Opt / %Suc "
            "of the model selected on validation (finished cells only; \"N of E epochs\": "
            "a cell a time budget stopped after N of its E epochs, its selected model so "
            "far); paper test %Opt: its "
            "Table 2 cell, after 30 epochs (Table 9's at a learning rate other than 1e-3; "
            "Table 10's mean over 7 runs for a cell at its halved widths, l_h 75 / l_q 300; "
            "Table 4's for a cell named -n10k or -n100k, trained on 10k or 100k mazes "
            "at the paper's best (K, F); the varying-maze-size table's for a cell named -m28, "
            "the best over its K in {14, 28, 56} at the model's best F at 15x15, after 100 "
            "epochs). "
            "The last four columns: epochs until validation %Opt first reaches 50/75/90/95% "
            "(paper's Table 6 in parentheses, at its best (K, F), lr 1e-3, 25k mazes and "
            "15x15 only; -- not reached in the epochs run). Hours: training epochs' wall time, "
            "evaluation excluded. Cores: the epochs' CPU seconds over their wall seconds "
            "(the host's CPU on an accelerator; -- for cells run before it was recorded); a "
            "figure well under what the machine gives a run alone "
            "(experiments/bench/PERFORMANCE.md) means other work shared it, and the hours "
            "are longer than the cell's own.\n\n"
            + table + spread)


def _same_but_seed(config: dict) -> str:
    """The settings of a cell's ``config.json`` record, less its training seed and paths; the
    training configuration in its current form, so that a record written before a field was
    added (``format``) matches one written after."""
    from jgppn.train.run import config_from_dict, config_to_dict

    data = os.path.basename(config.get("data") or "")
    train = config_to_dict(config_from_dict(config["config"]))
    return json.dumps({**{k: v for k, v in config.items() if k not in ("seed", "data")},
                       "config": train, "data": data}, sort_keys=True)


def seed_spread_section(finished: list, tables) -> str:
    """Markdown of the finished paper-scale cells that differ only in their training seed:
    test %Opt per seed, then mean and standard deviation over the seeds; ``finished`` holds
    (name, config record, summary, validation %Opt curve) per finished cell."""
    groups: dict[str, list] = {}
    for cell in finished:
        groups.setdefault(_same_but_seed(cell[1]), []).append(cell)
    rows = []
    for cells in groups.values():
        if len(cells) < 2:
            continue
        cells = sorted(cells, key=lambda c: c[1]["seed"])
        test = np.array([100 * c[2]["test_opt"] for c in cells])
        val = np.array([100 * max(c[3]) for c in cells])
        record = cells[0][1]
        planner, mechanism = record["config"]["planner"], record["mechanism"]
        table10 = table10_row(tables, planner, mechanism, record["hparams"]["learning_rate"])
        if table10 is not None:
            paper = [table10]
        elif not at_main_widths(planner):
            paper = []  # Table 5 is at the main widths
        else:
            paper = rp.paper_rows(tables, "table:variance", model=planner["model"],
                                  mechanism=mechanism, K=planner["k"], split="val")
        paper_text = (f"{rp.fmt(paper[0]['opt_mean'])} ± {rp.fmt(paper[0]['opt_std'])}"
                      if len(paper) == 1 else "--")
        rows.append([", ".join(c[0] for c in cells), ", ".join(str(c[1]["seed"]) for c in cells),
                     " / ".join(f"{v:.1f}" for v in test),
                     f"{test.mean():.1f} ± {test.std(ddof=1):.1f}",
                     f"{val.mean():.1f} ± {val.std(ddof=1):.1f}", paper_text])
    if not rows:
        return ""
    return ("\n\n### Seed spread\n\nFinished cells that differ only in their training seed "
            "(the same dataset, settings and epochs): test %Opt per seed, then the mean ± "
            "standard deviation over the seeds (ddof 1) of test %Opt and of the best "
            "validation %Opt. The paper's spread: for cells at its main widths, Table 5's "
            "validation %Opt over 3 runs at its best F for that K, trained on 100k mazes (a "
            "different dataset size, for the size of the spread only); for cells at Table "
            "10's halved widths, Table 10's test %Opt over 7 runs on 25k mazes, the same "
            "setting.\n\n" + rp.markdown_table(
                ["cells", "seeds", "test %Opt per seed", "test %Opt", "best val %Opt",
                 "paper %Opt (Table 5 val at 100k, or Table 10 test)"], rows))


def write_report(out: str, presets=rp.PRESETS, path: str | None = None) -> str:
    """Write ``path`` (default ``OUT/REPORT.md``): the report of every finished table of
    ``presets`` in ``out``; says so in one line and returns the path."""
    path = path or os.path.join(out, "REPORT.md")
    results = [r for r in rp.collect_results(out) if rp.base_preset(r["preset"]) in presets]
    text = build_report(results, os.path.dirname(os.path.abspath(path)), out)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_open(path, "w") as handle:
        handle.write(text)
    print(f"wrote {path}: {len(results)} tables")
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.report",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="results", help="results root (default results/)")
    parser.add_argument("--presets", default=",".join(rp.PRESETS),
                        help="comma list of presets to include (default all)")
    parser.add_argument("--report", help="report file (default OUT/REPORT.md)")
    args = parser.parse_args(argv)
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    try:
        for preset in presets:
            rp.check_preset(preset)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    write_report(args.out, presets, args.report)
    return 0

if __name__ == "__main__":
    sys.exit(main())
