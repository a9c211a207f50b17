"""The long-horizon study (experiments.studies.long_horizon): DT-VIN's settings, the
path-length buckets counted by hand, the table of a fake result, refused arguments."""

import numpy as np
import pytest

from experiments.studies import long_horizon as lh
from experiments.studies.staged_cli import parse_study, study_parser
from jgppn.worlds.planning import optimal_distances


def test_paper_preset_is_dtvins_protocol():
    """shared/reference/successors.md §8: 25000/5000/5000, depths 30/100/300/600 at 35x35 and
    up to 5000 at 100x100, 3 seeds, the highway loss with J = 10 (DT-VIN), F = 3."""
    p = lh.PRESETS["paper"]
    assert (p.train_size, p.valid_size, p.test_size) == (25000, 5000, 5000)
    assert p.sizes == (35, 100)
    assert p.ks(35) == (30, 100, 300, 600) and max(p.ks(100)) == 5000
    assert (p.seeds, p.highway_interval, p.f, p.remat) == (3, 10, 3, -1)
    for model in lh.PLANNERS:
        spec = lh.spec_for(p, model, 600, 35, "data")
        (group,) = spec.groups()
        config = spec.train_config(group)
        assert (config.planner.model, config.planner.k, config.planner.f,
                config.planner.remat) == (model, 600, 3, -1)
        assert config.highway_loss == (model == "dtvin") and config.highway_interval == 10
        assert [r["seed"] for r in spec.runs()] == [0, 1, 2]
        assert (spec.data.train_size, spec.data.valid_size, spec.data.test_size,
                spec.data.size) == (25000, 5000, 5000, 35)


def test_cells_go_depth_by_depth():
    assert lh.cells(lh.PRESETS["cpu"], 35) == [
        ("vin", 30), ("gppn", 30), ("dtvin", 30), ("vin", 100), ("gppn", 100),
        ("dtvin", 100), ("vin", 600), ("gppn", 600), ("dtvin", 600)]
    assert lh.bucket_names(lh.EDGES) == ["1-10", "11-30", "31-60", "61-100", "101-200",
                                         ">200"]
    assert lh.bucket_names(lh.bucket_edges(100))[-3:] == ["201-500", "501-1000", ">1000"]


def test_bucket_counts_by_hand():
    """A 7x7 maze: a 2x3 room (rows 3-4, columns 1-3) with a dead end (3, 4), the goal at
    (3, 1) and an isolated cell (1, 1). Greedy path from each state, by hand:
    (3,2) W: 1 step, d 1; (4,1) N: 1, d 1; (3,3) S,W,W,N: 4 steps, d 2 (success, not optimal);
    (4,2) W,N: 2, d 2; (4,3) W,W,N: 3, d 3; (3,4) E into a wall: never (d 3). (1,1) has no
    path and the goal d 0: in no bucket."""
    maze = np.zeros((7, 7), np.uint8)
    for y, x in [(3, 1), (3, 2), (3, 3), (3, 4), (4, 1), (4, 2), (4, 3), (1, 1)]:
        maze[y, x] = 1
    goal = np.zeros((1, 7, 7), np.uint8)
    goal[0, 3, 1] = 1
    north, east, west, south = 0, 1, 2, 3  # NEWS's action order
    actions = np.zeros((1, 7, 7), np.int32)
    for (y, x), a in {(3, 2): west, (4, 1): north, (3, 3): south, (4, 2): west,
                      (4, 3): west, (3, 4): east}.items():
        actions[0, y, x] = a
    mazes, goals, actions = maze[None], goal[None], actions[None]
    distances = np.asarray(optimal_distances("news", mazes, goals))
    assert [int(distances[0, 0, y, x]) for y, x in [(3, 2), (4, 1), (3, 3), (4, 2), (4, 3),
                                                      (3, 4)]] == [1, 1, 2, 2, 3, 3]
    counts = lh.bucket_counts(mazes, goals, actions, distances, (1, 3))
    assert counts["states"].tolist() == [4, 2]
    assert counts["success"].tolist() == [4, 1]
    assert counts["optimal"].tolist() == [3, 1]


def _row(model, k, epochs, of, best, success, optimal):
    return {"model": model, "k": k, "epochs": epochs, "of": of, "finished": epochs == of,
            "best_val_opt": best, "states": [10, 4, 0, 0, 0, 0], "success": success,
            "optimal": optimal}


def test_table_of_a_fake_result_by_hand():
    protocol = lh.PRESETS["cpu"]
    z = [0, 0, 0, 0]
    rows = [_row("vin", 30, 1, 10, [0.5, 0.7], [[9, 1, *z], [7, 4, *z]],
                 [[8, 0, *z], [6, 2, *z]]),
            _row("vin", 100, 1, 10, [0.8, 0.9], [[10, 4, *z], [10, 4, *z]],
                 [[10, 4, *z], [10, 4, *z]]),
            _row("dtvin", 30, 10, 10, [0.6, 0.6], [[5, 2, *z], [5, 2, *z]],
                 [[5, 2, *z], [5, 2, *z]])]
    text = lh.table_markdown(protocol, "cpu", 35, rows, pending=[("gppn", 600)])
    success, optimal = text.split("## %Success")[1].split("## %Optimal")
    # VIN K 30 success: 90 and 70 -> 80.0 ± 14.1; 25 and 100 -> 62.5 ± 53.0; all 10/14 and
    # 11/14 -> 75.0 ± 5.1; empty buckets "--"
    assert ("| VIN | 30 | 1 of 10 epochs | 80.0 ± 14.1 | 62.5 ± 53.0 | -- | -- | -- | -- | "
            "75.0 ± 5.1 |") in success
    # optimal: 80 and 60 -> 70.0 ± 14.1; 0 and 50 -> 25.0 ± 35.4; 8/14 and 8/14 -> 57.1 ± 0.0
    assert ("| VIN | 30 | 1 of 10 epochs | 70.0 ± 14.1 | 25.0 ± 35.4 | -- | -- | -- | -- | "
            "57.1 ± 0.0 |") in optimal
    assert "| DT-VIN | 30 | 10 | 50.0 ± 0.0 | 50.0 ± 0.0 |" in success  # finished: no "of"
    assert success.count("| GPPN | 600 | 0 of 10 epochs | -- | -- | -- | -- | -- | -- | -- |") == 1
    assert "Start states per bucket: 1-10: 10 | 11-30: 4 | 31-60: 0" in text
    # VIN's best validation %Optimal is at K 100 (mean 0.85 against 0.6)
    assert "VIN K 100, DT-VIN K 30." in text


def test_protocol_names_a_size_it_lacks():
    with pytest.raises(ValueError, match="maze size 50 is not in this preset"):
        lh.PRESETS["paper"].ks(50)


def test_budget_minutes_is_a_clock_started_at_parse():
    parser = study_parser("prog", "a study", lh.PRESETS)
    assert parse_study(parser, []).stop is None
    assert parse_study(parser, ["--budget-minutes", "60"]).stop() is False
    assert parse_study(parser, ["--budget-minutes", "1e-9"]).stop() is True


@pytest.mark.parametrize("bad", [["--until-epoch", "0"], ["--size", "50"],
                                 ["--budget-minutes", "0"], ["--budget-minutes", "nan"]])
def test_bad_arguments_are_named(bad, capsys):
    with pytest.raises(SystemExit) as err:
        lh.main(["--preset", "smoke", *bad])
    assert err.value.code == 2
    assert bad[1] in capsys.readouterr().err
