"""experiments.studies.generalise: a trained planner on larger fresh mazes, K fixed and scaled."""

import json
import shutil

import pytest

from experiments.studies import generalise
from jgppn.models import PlannerConfig
from jgppn.train.run import fit
from jgppn.train.training import TrainConfig
from jgppn.worlds.data import build_dataset


def test_cells_fixed_and_scaled():
    assert generalise.cells_for(20, 15, [28, 49]) == [
        (15, "trained", 20), (28, "fixed", 20), (28, "scaled", 37), (49, "fixed", 20),
        (49, "scaled", 65)]
    assert generalise.cells_for(3, 7, [8]) == [(7, "trained", 3), (8, "fixed", 3)]  # 3.4 -> 3


def test_run_directory_on_larger_mazes_and_read_back(tmp_path, monkeypatch, capsys):
    dataset = build_dataset(0, "news", 7, 16, 8, 8, progress=False)
    planner = PlannerConfig(model="vin", mechanism="news", k=3, f=3, l_h=4, l_q=4)
    run = tmp_path / "vin7"
    fit(TrainConfig(planner=planner, epochs=1, batch_size=8), dataset, 0, str(run),
        progress=False)
    out = tmp_path / "out"
    argv = ["--planners", str(run), "--sizes", "9", "--mazes", "6", "--out", str(out)]
    assert generalise.main(argv) == 0
    rows = json.loads((out / "generalisation.json").read_text())["rows"]
    assert [(r["size"], r["mode"], r["k"]) for r in rows] == [(7, "trained", 3),
                                                             (9, "fixed", 3), (9, "scaled", 4)]
    _, config, params, trained = generalise.load_planner(str(run))
    assert trained == 7
    for r in rows:  # each cell is the evaluator's number on the same fresh mazes
        again = generalise.evaluate(config, params, r["size"], r["k"], 6)
        assert again["opt"] == pytest.approx(r["opt"], abs=1e-6)
        assert 0 <= r["spl"] <= 1
    table = (out / "table.md").read_text()
    assert "| vin7 | 7x7 | 9x9 | scaled | 4 |" in table
    real_evaluate = generalise.evaluate
    monkeypatch.setattr(generalise, "evaluate", lambda *a, **k: pytest.fail("recomputed"))
    assert generalise.main(argv) == 0  # finished cells are read back
    assert json.loads((out / "generalisation.json").read_text())["rows"] == rows
    # another planner under the same name (here: another seed): its cells are evaluated anew
    shutil.rmtree(run)
    fit(TrainConfig(planner=planner, epochs=1, batch_size=8), dataset, 1, str(run),
        progress=False)
    calls = []
    monkeypatch.setattr(generalise, "evaluate",
                        lambda *a, **k: calls.append(a) or real_evaluate(*a, **k))
    assert generalise.main(argv) == 0
    assert len(calls) == 3


@pytest.mark.parametrize("sizes, message", [
    ("a,b", "--sizes 'a,b': give comma-separated integers"),
    ("9,4", "--sizes '9,4': every entry must be at least 5, got 4")])
def test_bad_sizes_are_named(sizes, message, capsys):
    with pytest.raises(SystemExit) as err:
        generalise.main(["--planners", "x", "--sizes", sizes])
    assert err.value.code == 2 and message in capsys.readouterr().err
