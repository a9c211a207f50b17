"""SPL in the report tables: cells cached before SPL existed (results_cpu) still render, with
their numbers unchanged and ``--`` for SPL; rows with SPL show its mean x 100. (SPL in
evaluation, the run driver and sweeps: tests/test_training.py, tests/test_sweep.py.)"""

import os

import numpy as np
import pytest

from experiments.paper import hypervin as hypervin_table
from experiments.paper import varying_f
from jgppn.analysis import reproduce as rp
from jgppn.io.fileio import read_json

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cached(name):
    return read_json(os.path.join(ROOT, "results_cpu", name, "cpu", "result.json"))


def test_cells_cached_before_spl_render_with_dashes_and_unchanged_numbers():
    """Table 1 re-rendered from results_cpu's cached rows (no SPL): the same %Opt / %Suc
    cells as cached, ``--`` in the SPL column; rows with SPL show its mean x 100."""
    tables = rp.load_paper_tables()
    cached = _cached("2d-varying-f")
    plan = rp.kf_plan("cpu", tables)
    outcome = rp.Outcome("cpu", tuple(cached["rows"]), {}, 0, 0)
    rendered = varying_f.EXPERIMENT.render(outcome, plan, tables)
    assert len(rendered.cells) == len(cached["cells"])
    for got, want in zip(rendered.cells, cached["cells"], strict=True):
        assert {k: got[k] for k in want} == want
        assert got["spl"]["mean"] is None
    lines = [line for line in rendered.markdown.splitlines() if line.startswith("| NEWS")]
    header = next(line for line in rendered.markdown.splitlines() if "SPL x100" in line)
    column = [c.strip() for c in header.split("|")].index("SPL x100")
    assert lines and all([c.strip() for c in line.split("|")][column] == "--"
                         for line in lines)

    with_spl = tuple({**r, "test_spl": 0.5 + 0.01 * i} for i, r in enumerate(cached["rows"]))
    again = varying_f.EXPERIMENT.render(rp.Outcome("cpu", with_spl, {}, 0, 0), plan, tables)
    first = again.cells[0]
    members = [r["test_spl"] for r in with_spl if r["model"] == first["model"]
               and r["f"] == first["F"] and r["k"] == first["K"] and not r["diverged"]]
    assert first["spl"]["mean"] == pytest.approx(100 * np.mean(members))


def test_hypervin_table_renders_old_rows_and_value_iteration_spl():
    tables = rp.load_paper_tables()
    cached = _cached("hypervin")
    rows = [r for r in cached["rows"] if r["model"] != "vi"]
    rows.append({"model": "vi", "mechanism": "news", "diverged": False, "test_opt": 0.9,
                 "test_suc": 0.95, "test_spl": 0.875, "best_val_opt": None})
    plan = hypervin_table.plan("cpu", tables)
    rendered = hypervin_table.render(rp.Outcome("cpu", tuple(rows), {}, 0, 0), plan, tables)
    by_model = {c["model"]: c for c in rendered.cells}
    assert by_model["vi"]["spl"]["mean"] == pytest.approx(87.5)
    assert by_model["gppn"]["spl"]["mean"] is None
    old = {c["model"]: c for c in cached["cells"]}
    assert by_model["gppn"]["opt"] == old["gppn"]["opt"]
