"""Gather every finished table into one markdown report.

    python -m experiments.report [--out results] [--presets paper,cpu,smoke] [--report PATH]

Reads ``OUT/<table>/<preset>/result.json`` and ``table.md`` of every table that has run (any
preset), and writes ``OUT/REPORT.md`` (or ``--report``): an index saying which preset
produced each table, then each table's markdown with its figures, paper before cpu before
smoke.
"""

from __future__ import annotations

import argparse
import os
import re
import sys

from experiments.run_all import NAMES as ORDER  # most important first
from jgppn import reproduce as rp
from jgppn.fileio import atomic_open


def build_report(results: list[dict], report_dir: str) -> str:
    """The report's markdown; figure links made relative to ``report_dir``."""
    results = sorted(results, key=lambda r: (ORDER.index(r["experiment"]) if r["experiment"]
                                             in ORDER else len(ORDER), r["experiment"],
                                             rp.PRESET_RANK.get(r["preset"], 9), r["dir"]))
    lines = ["# jgppn: the paper's tables and figures, reproduced", "",
             "Each table puts our number next to the paper's (from "
             "`experiments/paper_tables.json`). The preset says at what scale it ran: "
             "`paper` is the paper's setting, `cpu` a reduced one (stated in each section), "
             "`smoke` a pipeline check whose numbers mean nothing.", ""]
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
        lines += [text.rstrip(), ""]
    return "\n".join(lines)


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
    path = args.report or os.path.join(args.out, "REPORT.md")
    results = [r for r in rp.collect_results(args.out) if r["preset"] in presets]
    text = build_report(results, os.path.dirname(os.path.abspath(path)))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_open(path, "w") as handle:
        handle.write(text)
    print(f"wrote {path}: {len(results)} tables")
    return 0


if __name__ == "__main__":
    sys.exit(main())
