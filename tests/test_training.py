"""Training as a pure function, the per-epoch driver, checkpoints and resume."""

import json
import os

import jax
import numpy as np
import pytest

from experiments import evaluate as evaluate_cli
from experiments import train as train_cli
from jgppn.io import checkpoint
from jgppn.io.checkpoint import CheckpointError
from jgppn.models import PlannerConfig, make_planner
from jgppn.train.run import RunError, fit, restore_best_params
from jgppn.train.training import (
    HParams,
    TrainConfig,
    check_hparams,
    cross_entropy,
    epochs_to_reach,
    jit_evaluate,
    jit_init_state,
    jit_run_epoch,
    make_train,
    micro_batch_size,
    split_arrays,
)
from jgppn.worlds.data import save_dataset
from jgppn.worlds.metrics import actions_from_logits
from tests.helpers import PLANNER_FLAG_ERRORS, Killed, kill_after
from tests.reference import rollout_spl

TINY = PlannerConfig(model="vin", mechanism="news", k=4, f=3, l_h=8, l_q=8)
CONFIG = TrainConfig(planner=TINY, epochs=3, batch_size=16, eval_batch_size=32)
# the tests that share the `history` fixture run on one xdist worker (--dist loadgroup)
SHARES_HISTORY = pytest.mark.xdist_group("training-history")


@pytest.fixture(scope="module")
def history(data):
    state, history = make_train(CONFIG, data)(jax.random.key(0), HParams(learning_rate=3e-3))
    return state, {k: np.asarray(v) for k, v in history.items()}


@SHARES_HISTORY
def test_train_is_deterministic_and_learns(data, history):
    state, first = history
    _, again = make_train(CONFIG, data)(jax.random.key(0), HParams(learning_rate=3e-3))
    for name, values in first.items():
        np.testing.assert_array_equal(values, np.asarray(again[name]), err_msg=name)
    assert first["val_opt"].shape == (3,)
    assert first["train_loss"][-1] < first["train_loss"][0]
    assert not first["diverged"].any()


@SHARES_HISTORY
def test_selection_uses_validation_only(history):
    state, h = history
    best = int(np.argmax(h["val_opt"])) + 1
    assert int(state.best_epoch) == best
    assert float(h["best_val_opt"]) == pytest.approx(float(h["val_opt"][best - 1]), abs=1e-6)
    assert 0.0 <= float(h["test_opt"]) <= 1.0


@SHARES_HISTORY
def test_different_seeds_differ(data, history):
    _, other = make_train(CONFIG, data)(jax.random.key(1), HParams(learning_rate=3e-3))
    assert not np.array_equal(history[1]["train_loss"], np.asarray(other["train_loss"]))


def test_divergence_is_reported_not_raised(data):
    huge = HParams(learning_rate=1e30, max_grad_norm=1e30)
    config = TrainConfig(planner=TINY, epochs=3, batch_size=16, eval_batch_size=32,
                         optimizer="sgd")
    state, h = make_train(config, data)(jax.random.key(0), huge)
    assert bool(np.asarray(h["diverged"])[-1]) and bool(state.diverged)


def test_epochs_to_reach_by_hand():
    curve = np.array([0.2, 0.6, 0.8, 0.7, 0.93], np.float32)
    np.testing.assert_array_equal(np.asarray(epochs_to_reach(curve)), [2, 3, 5, -1])


def test_cross_entropy_against_numpy():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(2, 4, 1, 5, 5)).astype(np.float32)
    actions = rng.integers(0, 4, size=(2, 1, 5, 5))
    mazes = (rng.random((2, 5, 5)) < 0.6).astype(np.uint8)
    log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    picked = np.take_along_axis(log_p, actions[:, None], axis=1)[:, 0]
    assert float(cross_entropy(logits, actions, mazes, False)) == pytest.approx(
        -picked.mean(), rel=1e-5)
    free = np.broadcast_to(mazes[:, None] > 0, picked.shape)
    assert float(cross_entropy(logits, actions, mazes, True)) == pytest.approx(
        -picked[free].mean(), rel=1e-5)


@pytest.mark.parametrize("mask_walls", [False, True])
def test_micro_batches_give_the_same_epoch(data, mask_walls):
    """Micro-batches of 4 mazes (gradients summed, whole-batch normalisation) against batches
    of 16 in one pass: same losses, metrics and parameters after an epoch, same evaluation."""
    hparams = check_hparams(HParams(learning_rate=3e-3))
    results = []
    for micro in (16, 4):
        config = TrainConfig(planner=PlannerConfig(model="gppn", k=3, f=3, l_h=8), epochs=1,
                             batch_size=16, eval_batch_size=8, mask_walls=mask_walls,
                             micro_batch=micro)
        state = jit_init_state(config, jax.random.key(0), hparams, data.train)
        state, metrics = jit_run_epoch(config, state, hparams, data)
        results.append((state.params, metrics, jit_evaluate(config, state.params, data.test)))
    (p_whole, m_whole, e_whole), (p_micro, m_micro, e_micro) = results
    for a, b in [(m_whole, m_micro), (e_whole, e_micro), (p_whole, p_micro)]:
        jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=2e-4, atol=1e-5), a, b)
    assert float(m_whole.train_loss) > 0


def test_micro_batch_size_is_a_divisor():
    vin = PlannerConfig(model="vin", l_q=600)  # 600 floats per cell
    assert micro_batch_size(TrainConfig(planner=vin, micro_batch=8), 32, 15) == 8
    assert micro_batch_size(TrainConfig(planner=vin, micro_batch=12), 32, 15) == 8
    assert micro_batch_size(TrainConfig(planner=vin, micro_batch=8), 30, 15) == 6
    assert micro_batch_size(TrainConfig(planner=vin, micro_batch=4), 7, 15) == 1
    assert micro_batch_size(TrainConfig(planner=vin, micro_batch=64), 32, 15) == 32
    if jax.default_backend() == "cpu":  # automatic: cache-sized on CPU, at least 2 mazes
        assert micro_batch_size(TrainConfig(planner=vin), 32, 15) == 8  # 1.5M / (225 x 600)
        assert micro_batch_size(TrainConfig(planner=vin), 32, 9) == 16  # 1.5M / (81 x 600)
        assert micro_batch_size(TrainConfig(planner=vin), 32, 64) == 2
    with pytest.raises(ValueError, match="micro_batch"):
        TrainConfig(micro_batch=-1)


# history entries that time the epoch, the only ones a resumed run may differ in
CLOCK_FIELDS = ("wall_seconds", "cpu_seconds", "train_mazes_per_second")


def checkpointed_states(run_dir, data, hparams):
    """{epoch: TrainState} of every checkpoint a run directory keeps (the last two epochs)."""
    template = jit_init_state(CONFIG, jax.random.key(0), check_hparams(hparams), data.train)
    mgr = checkpoint.manager(os.path.join(run_dir, "checkpoints"))
    try:
        return {step: checkpoint.restore(mgr, template, step) for step in mgr.all_steps()}
    finally:
        mgr.close()


@SHARES_HISTORY
def test_driver_matches_pure_train_and_resumes_after_a_kill(dataset, data, history, tmp_path):
    """The driver reproduces the pure run; a run killed after epoch 2 and resumed ends
    bit-for-bit where the uninterrupted one does: every leaf of the checkpointed state
    (parameters, selected parameters, optimizer state, PRNG key) at epochs 2 and 3, the
    selected parameters read back from the run directory, and the history rows but for their
    timings."""
    full = fit(CONFIG, dataset, 0, tmp_path / "full", HParams(learning_rate=3e-3),
               progress=False)
    rows = [json.loads(line) for line in open(tmp_path / "full" / "history.jsonl")]
    np.testing.assert_allclose([r["val_opt"] for r in rows], history[1]["val_opt"], atol=1e-6)
    assert full["test_opt"] == pytest.approx(float(history[1]["test_opt"]), abs=1e-6)
    assert full["best_epoch"] == int(history[0].best_epoch)

    with pytest.raises(Killed):
        fit(CONFIG, dataset, 0, tmp_path / "killed", HParams(learning_rate=3e-3),
            progress=False, on_epoch=kill_after(2))
    assert not os.path.exists(tmp_path / "killed" / "summary.json")
    with pytest.raises(RunError, match="already holds a run"):
        fit(CONFIG, dataset, 0, tmp_path / "killed", HParams(learning_rate=3e-3),
            progress=False)
    with pytest.raises(RunError, match="was started with seed=0, now 1"):
        fit(CONFIG, dataset, 1, tmp_path / "killed", HParams(learning_rate=3e-3),
            progress=False, resume=True)
    # a run started before a field existed (here micro_batch, planner.impl) resumes with its
    # default
    stored = json.loads((tmp_path / "killed" / "config.json").read_text())
    del stored["config"]["micro_batch"]
    del stored["config"]["planner"]["impl"]
    (tmp_path / "killed" / "config.json").write_text(json.dumps(stored))
    resumed = fit(CONFIG, dataset, 0, tmp_path / "killed", HParams(learning_rate=3e-3),
                  progress=False, resume=True)
    for name in ("best_epoch", "test_opt", "test_suc", "best_val_opt", "epochs_done"):
        assert resumed[name] == full[name], name
    resumed_rows = [json.loads(line) for line in open(tmp_path / "killed" / "history.jsonl")]
    assert [r["epoch"] for r in resumed_rows] == [1, 2, 3]
    untimed = [{k: v for k, v in r.items() if k not in CLOCK_FIELDS} for r in rows]
    assert [{k: v for k, v in r.items() if k not in CLOCK_FIELDS}
            for r in resumed_rows] == untimed
    assert {k: v for k, v in resumed.items() if k not in ("compile_seconds",
            "train_mazes_per_second")} == {
        k: v for k, v in full.items() if k not in ("compile_seconds", "train_mazes_per_second")}

    hparams = HParams(learning_rate=3e-3)
    states = checkpointed_states(tmp_path / "full", data, hparams)
    states_resumed = checkpointed_states(tmp_path / "killed", data, hparams)
    assert sorted(states) == sorted(states_resumed) == [2, 3]
    for step, state in states.items():
        again = states_resumed[step]
        assert int(again.epoch) == step
        assert jax.tree.structure(state) == jax.tree.structure(again)
        for (path, a), b in zip(jax.tree.leaves_with_path(state), jax.tree.leaves(again),
                                strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b)), (step, jax.tree_util.keystr(path))
    assert not np.array_equal(np.asarray(jax.tree.leaves(states[2].params)[0]),
                              np.asarray(jax.tree.leaves(states[3].params)[0]))
    record = json.loads((tmp_path / "full" / "config.json").read_text())
    best, best_epoch = restore_best_params(tmp_path / "full", CONFIG, record, data.train)
    best_again, best_epoch_again = restore_best_params(tmp_path / "killed", CONFIG, record,
                                                       data.train)
    assert best_epoch == best_epoch_again == full["best_epoch"]
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
                 best, best_again)


def test_cli_train_evaluate_and_errors(dataset, tmp_path, capsys):
    path = tmp_path / "news7.npz"
    save_dataset(dataset, path, layout="original")
    flags = ["--model", "vin", "--k", "4", "--f", "3", "--l-h", "8", "--l-q", "8",
             "--epochs", "2", "--batch-size", "16", "--eval-batch-size", "32", "--quiet"]
    run = tmp_path / "run"
    assert train_cli.main(flags + ["--data", str(path), "--out", str(run)]) == 0
    summary = json.loads(open(run / "summary.json").read())
    assert summary["num_params"] > 0 and summary["epochs_done"] == 2
    assert {"config.json", "history.jsonl", "summary.json", "checkpoints"} <= set(
        os.listdir(run))
    capsys.readouterr()
    assert evaluate_cli.main([str(run), "--data", str(path)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["test"]["opt"] == pytest.approx(summary["test_opt"], abs=1e-6)

    for bad, message in [
        (["--model", "cnn"], "unknown model 'cnn'"),
        *PLANNER_FLAG_ERRORS,
        (["--mechanism", "moore"], "dataset is for mechanism 'news', expected 'moore'"),
        (["--size", "9"], "are 7x7, expected 9x9"),
        (["--lr", "-1"], "learning_rate must be a positive finite number"),
    ]:
        code = train_cli.main(flags + ["--data", str(path), "--out", str(tmp_path / "x")]
                              + bad)
        assert code == 2 and message in capsys.readouterr().err, bad
    assert not os.path.exists(tmp_path / "x" / "summary.json")

    assert evaluate_cli.main([str(tmp_path / "nowhere")]) == 2
    assert "not a run directory" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # orbax's own
def test_missing_and_corrupt_checkpoints(dataset, tmp_path, capsys):
    from jgppn.train.run import load_run, restore_best_params
    from jgppn.train.training import split_arrays

    fit(CONFIG, dataset, 0, tmp_path / "r", HParams(learning_rate=3e-3), progress=False)
    record, config = load_run(tmp_path / "r")
    sample = split_arrays("news", dataset.test)
    params, best = restore_best_params(tmp_path / "r", config, record, sample)
    assert best >= 1 and jax.tree.leaves(params)
    # A model of another shape cannot take these parameters: one clear error.
    other = TrainConfig(planner=PlannerConfig(model="vin", mechanism="news", k=4, f=5, l_h=8,
                                              l_q=8), epochs=3, batch_size=16)
    # It is found from the stored metadata, before orbax starts reading arrays, and the
    # message names the first array that differs.
    with pytest.raises(CheckpointError, match=r"cannot be restored into this model \(.*"
                       r"best_params.q: stored \(3, 3, 1, 8\) float32, model \(5, 5, 1, 8\)"):
        restore_best_params(tmp_path / "r", other, record, sample)
    for step in os.listdir(tmp_path / "r" / "checkpoints"):
        for root, _, files in os.walk(tmp_path / "r" / "checkpoints" / step):
            for name in files:
                with open(os.path.join(root, name), "wb") as handle:
                    handle.write(b"garbage")
    with pytest.raises(CheckpointError, match="cannot be restored: its metadata is unreadable"):
        restore_best_params(tmp_path / "r", config, record, sample)
    import shutil

    shutil.rmtree(tmp_path / "r" / "checkpoints")
    save_dataset(dataset, tmp_path / "d.npz")
    assert evaluate_cli.main([str(tmp_path / "r"), "--data", str(tmp_path / "d.npz")]) == 2
    assert "no checkpoints in this run directory" in capsys.readouterr().err


# ------------------------------------------------------------------------------ SPL


@SHARES_HISTORY
def test_evaluation_spl_equals_python_rollouts_of_the_planner(data, history):
    state, h = history
    split = data.test
    logits = make_planner(TINY).apply({"params": state.best_params}, split.mazes,
                                      split.goal_maps)
    actions = np.asarray(actions_from_logits(logits))
    mazes, maps = np.asarray(split.mazes), np.asarray(split.goal_maps)
    expected = [rollout_spl("news", mazes[i], tuple(int(v) for v in np.argwhere(maps[i])[0]),
                            actions[i]) for i in range(len(mazes))]
    _, _, suc, spl = (float(v) for v in jit_evaluate(CONFIG, state.best_params, split))
    assert spl == pytest.approx(np.mean(expected), abs=1e-6)
    assert 0 < spl < 1 and spl <= suc + 1e-6  # SPL never exceeds the reachable success rate
    assert float(h["test_spl"]) == pytest.approx(spl, abs=1e-6)
    assert h["train_spl"].shape == h["val_spl"].shape == (3,)
    assert np.all((h["val_spl"] > 0) & (h["val_spl"] <= 1))


def _strip_spl(path) -> int:
    """Rewrite a history.jsonl as code from before SPL wrote it (no *_spl entries)."""
    rows = [json.loads(line) for line in open(path)]
    with open(path, "w") as handle:
        handle.writelines(json.dumps({k: v for k, v in r.items()
                                      if k not in ("train_spl", "val_spl")}) + "\n"
                          for r in rows)
    return len(rows)


@SHARES_HISTORY
def test_run_directory_from_before_spl_resumes_and_evaluates(dataset, history, tmp_path,
                                                             capsys):
    """A run killed after epoch 1 whose history rows lack SPL (written before it existed)
    resumes to the pure run's result, with SPL in the new rows and the summary; the evaluate
    command prints it and gives the library's number."""
    _, h = history

    class Killed(Exception):
        pass

    def kill(epoch, row):
        if epoch == 1:
            raise Killed

    run = tmp_path / "old"
    hparams = HParams(learning_rate=3e-3)
    with pytest.raises(Killed):
        fit(CONFIG, dataset, 0, run, hparams, progress=False, on_epoch=kill)
    assert _strip_spl(run / "history.jsonl") == 1
    summary = fit(CONFIG, dataset, 0, run, hparams, progress=False, resume=True)
    for name in ("test_spl", "best_val_spl", "test_opt", "test_suc"):
        assert summary[name] == pytest.approx(float(h[name]), abs=1e-6), name
    rows = [json.loads(line) for line in open(run / "history.jsonl")]
    assert [r["epoch"] for r in rows] == [1, 2, 3] and "val_spl" not in rows[0]
    np.testing.assert_allclose([r["val_spl"] for r in rows[1:]], h["val_spl"][1:], atol=1e-6)
    assert json.loads((run / "summary.json").read_text())["test_spl"] == summary["test_spl"]

    path = tmp_path / "news7.npz"
    save_dataset(dataset, path)
    capsys.readouterr()
    assert evaluate_cli.main([str(run), "--data", str(path), "--splits", "valid,test"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert result["test"]["spl"] == pytest.approx(summary["test_spl"], abs=1e-6)
    assert result["valid"]["spl"] == pytest.approx(summary["best_val_spl"], abs=1e-6)
    assert lines[1].startswith("test ") and f"SPL {100 * summary['test_spl']:6.2f}" in lines[1]
    test = split_arrays("news", dataset.test)
    params, _ = restore_best_params(run, CONFIG, json.loads((run / "config.json").read_text()),
                                    test)
    assert float(jit_evaluate(CONFIG, params, test)[3]) == pytest.approx(
        result["test"]["spl"], abs=1e-7)
