"""The SymPlan protocol preset and study driver (experiments.studies.symplan)."""

import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from experiments.studies import symplan
from jgppn import generate_mazes
from jgppn.models import make_planner
from jgppn.train import training


def test_paper_preset_is_symplans_protocol():
    """The numbers of SymPlan's text (10k/2k/2k maps, K 30, F 3/5/5, 30 epochs, batch 32,
    RMSprop 1e-3, clip 5, 3 seeds, l_h 150, l_q 40, D4, the plain readout)."""
    p = symplan.PRESETS["paper"]
    assert (p.train_size, p.valid_size, p.test_size) == (10000, 2000, 2000)
    assert (p.k, p.epochs, p.batch_size, p.learning_rate, p.max_grad_norm, p.seeds) == (
        30, 30, 32, 1e-3, 5.0, 3)
    assert [p.kernel(m) for m in (15, 28, 50)] == [3, 5, 5]
    for model in symplan.PLANNERS:
        spec = symplan.spec_for(p, model, 28, "data")
        (group,) = spec.groups()
        config = spec.train_config(group)
        assert (config.planner.k, config.planner.f, config.planner.l_h, config.planner.l_q,
                config.planner.group, config.planner.equivariant_head) == (
            30, 5, 150, 40, "d4", False)
        assert (config.epochs, config.batch_size, config.optimizer) == (30, 32, "rmsprop")
        runs = spec.runs()
        assert [r["seed"] for r in runs] == [0, 1, 2]
        assert {(r["learning_rate"], r["max_grad_norm"]) for r in runs} == {(1e-3, 5.0)}


def test_cpu_preset_divides_the_symmetric_widths_by_the_group():
    p = symplan.PRESETS["cpu"]
    assert p.planner("symgppn", 15).l_q == 5 and p.planner("symvin", 15).l_q == 5
    assert p.planner("convgppn", 15).l_q == 40 and p.planner("vin", 15).l_q == 40


def test_generalisation_uses_sqrt2_m():
    assert symplan.generalisation_ks(30, 99) == (("fixed", 30), ("sqrt2-m", 140))
    assert symplan.generalisation_ks(30, 15) == (("fixed", 30), ("sqrt2-m", 21))


def _fake_history(root, protocol, model, epochs, finished):
    spec = symplan.spec_for(protocol, model, 15, "data")
    gdir = os.path.join(root, model, "groups", spec.groups()[0].name)
    os.makedirs(gdir)
    with open(os.path.join(gdir, "history.jsonl"), "w") as handle:
        for epoch in range(1, epochs + 1):
            row = {"epoch": epoch, "val_suc": [0.5, 0.7], "val_opt": [0.4, 0.6],
                   "wall_seconds": 36.0}
            handle.write(json.dumps(row) + "\n")
    if finished:
        runs = [{"test_suc": 0.9, "test_opt": 0.8}, {"test_suc": 0.95, "test_opt": 0.9}]
        with open(os.path.join(gdir, "result.json"), "w") as handle:
            json.dump({"runs": runs}, handle)


def test_table_labels_unfinished_planners_and_reports_test_of_finished(tmp_path):
    protocol = symplan.PRESETS["cpu"]
    root = str(tmp_path)
    _fake_history(root, protocol, "gppn", 4, finished=False)
    _fake_history(root, protocol, "symgppn", 30, finished=True)
    text = symplan.write_table(protocol, "cpu", 15, root)
    rows = {line.split(" | ")[0].strip("| "): line for line in text.splitlines()
            if line.startswith("| ") and "planner" not in line}
    assert set(rows) == {"GPPN", "SymGPPN"}
    # by hand: mean of 50 and 70 is 60.0, sample std 14.1; test 92.5 ± 3.5
    assert "4 of 30 epochs | validation | 60.0 ± 14.1 | 50.0 ± 14.1 | 96.36" in rows["GPPN"]
    assert "| 30 | test | 92.5 ± 3.5 | 85.0 ± 7.1 | 99.98" in rows["SymGPPN"]
    assert os.path.exists(tmp_path / "curves.png")


@pytest.mark.parametrize("bad", [["--until-epoch", "0"], ["--size", "3"]])
def test_bad_arguments_are_named(bad, capsys):
    with pytest.raises(SystemExit) as err:
        symplan.main(["--preset", "smoke", *bad])
    assert err.value.code == 2
    assert bad[1] in capsys.readouterr().err


def test_generalise_tests_each_seed_at_each_size_and_k_and_retests_a_planner_trained_further(
        tmp_path, monkeypatch):
    """The wiring of --generalise: seed i's parameters, the test size's fresh mazes, K as
    trained and K = √2·M; results cached with their epoch and maze count, and tested again
    when either changes."""
    protocol = dataclasses.replace(symplan.PRESETS["smoke"], planners=("vin",), k=3)
    root = str(tmp_path / "m15")
    _fake_history(root, protocol, "vin", 1, finished=False)
    gdir = symplan._group_dir(protocol, "vin", 15, root)
    os.makedirs(os.path.join(gdir, "checkpoints"))
    planner = protocol.planner("vin", 15)
    mazes, goal_maps = generate_mazes(jax.random.key(0), 1, 7, "news")
    inits = [make_planner(planner).init(jax.random.key(s), mazes, goal_maps)["params"]
             for s in range(protocol.seeds)]
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *inits)
    checkpoint_epoch = [1]
    restored = []
    monkeypatch.setattr(symplan, "group_checkpoint_epoch", lambda d: checkpoint_epoch[0])
    monkeypatch.setattr(symplan, "restore_group_params",
                        lambda d, epoch: restored.append(epoch) or stacked)
    calls = []
    real = training.jit_evaluate

    def recording(config, params, split):
        out = real(config, params, split)
        calls.append((config.planner.k, split.mazes.shape, params, float(out[2])))
        return out

    monkeypatch.setattr(training, "jit_evaluate", recording)
    data_dir = str(tmp_path / "data")
    text = symplan.generalise(protocol, 15, (7,), root, data_dir, mazes=3)
    assert [(k, shape) for k, shape, _, _ in calls] == [(3, (3, 7, 7))] * 2 + [(10, (3, 7, 7))] * 2
    for (_, _, params, _), seed in zip(calls, [0, 1, 0, 1], strict=True):
        jax.tree.map(np.testing.assert_array_equal, params, inits[seed])
    cached = json.loads(open(os.path.join(gdir, "generalisation-7x7-k10.json")).read())
    assert (cached["epoch"], cached["mazes"]) == (1, 3)
    assert [r["test_suc"] for r in cached["runs"]] == [c[3] for c in calls[2:]]
    assert "| VIN | 1 of 2 epochs | 7 | 3 (fixed) |" in text
    assert "| VIN | 1 of 2 epochs | 7 | 10 (sqrt2-m) |" in text
    assert open(os.path.join(root, "generalisation.md")).read() == text

    calls.clear()  # the same epoch and maze count: read back, nothing evaluated
    assert symplan.generalise(protocol, 15, (7,), root, data_dir, mazes=3) == text
    assert calls == []
    symplan.generalise(protocol, 15, (7,), root, data_dir, mazes=2)  # another maze count
    assert len(calls) == 4 and calls[0][1] == (2, 7, 7)
    calls.clear()  # the history has epoch 2, its checkpoint not yet written: epoch 1 stands
    with open(os.path.join(gdir, "history.jsonl"), "a") as handle:
        handle.write(json.dumps({"epoch": 2, "val_suc": [0.5, 0.7], "val_opt": [0.4, 0.6]})
                     + "\n")
    text = symplan.generalise(protocol, 15, (7,), root, data_dir, mazes=2)
    assert calls == [] and "| VIN | 1 of 2 epochs | 7 | 10 (sqrt2-m) |" in text
    checkpoint_epoch[0] = 2  # trained one epoch further: tested again, the label follows
    text = symplan.generalise(protocol, 15, (7,), root, data_dir, mazes=2)
    assert len(calls) == 4 and "| VIN | 2 | 7 | 10 (sqrt2-m) |" in text
    assert restored == [1, 1, 2]  # each restore names the epoch it labels


@pytest.mark.parametrize("bad, message", [
    (["--test-sizes", "15,x"], "--test-sizes '15,x': give comma-separated integers"),
    (["--test-sizes", "15,3"], "--test-sizes '15,3': every entry must be at least 5, got 3"),
    (["--test-mazes", "0"], "--test-mazes 0: give at least 1")])
def test_bad_generalise_arguments_are_named(bad, message, capsys):
    with pytest.raises(SystemExit) as err:
        symplan.main(["--preset", "smoke", "--generalise", *bad])
    assert err.value.code == 2 and message in capsys.readouterr().err
