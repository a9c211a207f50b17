"""``make demo``'s job at a tiny size: its table is the runs' own summaries and value
iteration's exact score, and it writes the picture it names."""

import json
import os

import numpy as np

from experiments import demo
from jgppn.worlds.data import load_dataset
from jgppn.worlds.metrics import policy_metrics
from jgppn.worlds.planning import value_iteration_actions


def test_demo_table_and_picture(tmp_path, capsys):
    out = tmp_path / "demo"
    assert demo.main(["--size", "7", "--train", "32", "--epochs", "1", "--k", "3",
                      "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1]
            for line in text.splitlines() if line.startswith("| ") and "planner" not in line}
    assert set(rows) == {"value iteration", "VIN", "GPPN"}
    for model in ("vin", "gppn"):
        summary = json.loads((out / model / "summary.json").read_text())
        assert summary["epochs_done"] == 1 and summary["size"] == 7
        opt, suc = (float(rows[model.upper()][i]) for i in (2, 3))
        assert opt == round(100 * summary["test_opt"], 1)
        assert suc == round(100 * summary["test_suc"], 1)
        assert float(rows[model.upper()][4]) == round(100 * summary["test_spl"], 1)
    test = load_dataset(str(out / "data_news_7_32.npz")).test
    actions = value_iteration_actions("news", test.mazes, test.goal_maps, 3)
    vi = policy_metrics("news", test.mazes, test.goal_maps, actions)
    assert float(rows["value iteration"][2]) == round(100 * float(np.mean(vi.optimal)), 1)
    png = str(out / "demo.png")
    assert f"picture: {os.path.abspath(png)}" in text
    with open(png, "rb") as handle:
        assert handle.read(8) == b"\x89PNG\r\n\x1a\n"
