"""Sweeps: spec validation, vmapped == standalone, per-run divergence, resume, devices."""

import dataclasses
import json
import os
import socket
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from experiments import sweep as sweep_cli
from experiments.paper import seed_sensitivity as seed_cli
from jgppn.sweeps import sweep as sweep_lib
from jgppn.sweeps.sweep import SweepError, run_sweep, summarize, sweep_train
from jgppn.sweeps.sweep_spec import SweepSpec, SweepSpecError
from jgppn.train.training import HParams, make_train
from jgppn.worlds.data import save_dataset
from tests.helpers import Killed, kill_after

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WORKER = os.path.join(ROOT, "tests", "sweep_two_process_worker.py")
# Tiny VIN on 7x7 mazes; lr 1e30 diverges in the first epoch.
SPEC = {"base": {"epochs": 2, "batch_size": 16, "eval_batch_size": 32,
                 "planner": {"model": "vin", "k": 4, "f": 3, "l_h": 8, "l_q": 8}},
        "grid": {"seed": [0, 1, 2], "learning_rate": [3e-3, 1e30]},
        "data": {"size": 7, "train_size": 64, "valid_size": 24, "test_size": 24}}
NUMERIC = ("best_val_loss", "best_val_opt", "best_val_suc", "test_loss", "test_opt",
           "test_suc", "final_train_opt", "final_val_opt", "best_val_spl", "test_spl")

# one xdist worker for the file (the Makefile's --dist loadgroup): nearly every test shares
# the sweep and standalone-run fixtures below, which each worker would otherwise build again
pytestmark = pytest.mark.xdist_group("sweep-fixtures")


@pytest.fixture(scope="module")
def spec():
    return SweepSpec.from_dict(SPEC)


@pytest.fixture(scope="module")
def config(spec):
    return spec.train_config(spec.groups()[0])


@pytest.fixture(scope="module")
def standalone(config, data):
    """{(seed, lr): history} of the standalone make_train runs."""
    train = make_train(config, data)
    out = {}
    for seed in (0, 1, 2):
        for lr in (3e-3, 1e-2, 1e30):
            state, history = train(jax.random.key(seed), HParams(learning_rate=lr))
            out[(seed, lr)] = {k: np.asarray(v) for k, v in history.items()}
            out[(seed, lr)]["best_epoch"] = int(state.best_epoch)
    return out


@pytest.fixture(scope="module")
def swept(spec, dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "run"
    return out, run_sweep(spec, out, datasets={("news", 7): dataset}, progress=False)


# ------------------------------------------------------------------------------ spec


def test_spec_grid_groups_and_runs():
    spec = SweepSpec.from_dict({"grid": {"model": ["vin", "gppn"],
                                         "k": {"vin": [5, 10], "gppn": [5]}, "f": [3, 5],
                                         "l_q": [8, 16], "seed": [0, 1, 2],
                                         "learning_rate": [1e-3, 5e-3]}})
    groups = spec.groups()
    # VIN: 2 K x 2 F x 2 l_q; GPPN: 1 K x 2 F (l_q collapsed: GPPN has none)
    assert len(groups) == 8 + 2
    assert len({g.name for g in groups}) == len(groups)
    assert {g.l_q for g in groups if g.model == "gppn"} == {8}
    runs = spec.runs()
    assert len(runs) == 6 and [r["seed"] for r in runs[:3]] == [0, 1, 2]
    assert runs[3]["learning_rate"] == 5e-3
    assert SweepSpec.from_dict(spec.to_dict()) == spec
    assert SweepSpec(grid={"mechanism": "differential_drive"}).grid["mechanism"] == (
        "diffdrive",)
    assert spec.train_config(groups[0]).micro_batch == 0
    assert spec.replace(base={"micro_batch": 4}).train_config(groups[0]).micro_batch == 4


@pytest.mark.parametrize("raw, match", [
    ({"grid": {"modles": ["vin"]}}, "unknown key.*modles"),
    ({"bsae": {}}, "unknown key.*bsae"),
    ({"base": {"epoch": 3}}, "base: unknown key.*epoch"),
    ({"grid": {"k": []}}, "grid.k=\\[\\]: empty grid"),
    ({"grid": {"learning_rate": [1e-3, 0.0]}}, "learning_rate.*out of range"),
    ({"grid": {"learning_rate": [-1e-3]}}, "learning_rate.*out of range"),
    ({"grid": {"learning_rate": [float("nan")]}}, "learning_rate.*out of range"),
    ({"grid": {"f": [3, 4]}}, "grid.f=\\[3, 4\\]: f must be odd"),
    ({"grid": {"k": [0]}}, "grid.k=\\[0\\]: k must be an integer >= 1, got 0"),
    ({"grid": {"model": ["vin", "resnet"]}}, "unknown model 'resnet'"),
    ({"grid": {"mechanism": ["hex"]}}, "unknown mechanism 'hex'"),
    ({"grid": {"seed": 3}}, "grid.seed=3: a bare number is ambiguous"),
    ({"grid": {"seed": [1, 1]}}, "grid.seed.*duplicate"),
    ({"grid": {"rmsprop_decay": [1.0]}}, "rmsprop_decay.*out of range"),
    ({"grid": {"size": [3]}}, "grid.size=\\[3\\]"),
    ({"data": {"size": 3}}, "data.size=3"),
    ({"base": {"optimizer": "lbfgs"}}, "base.optimizer='lbfgs'"),
    ({"base": {"epochs": 0}}, "base.epochs=0: must be an integer >= 1"),
    ({"base": {"mask_walls": "yes"}}, "base.mask_walls='yes': must be true or false"),
    ({"base": {"planner": {"gppn_gate": "half"}}}, "base.planner.gppn_gate='half'"),
    ({"base": {"planner": {"remat": -3}}}, "base.planner.remat=-3"),
    ({"base": {"planner": {"k": 3}}, "grid": {"k": [4]}}, "base.planner.k=3: .*one place"),
    ({"grid": {"f": {"vin": [3]}}}, "grid.f=.*models \\['vin'\\] are not in the model axis"),
    ({"grid": {"model": ["vin", "gppn"], "k": {"vin": [3]}}},
     "no values for models \\['gppn'\\]"),
    ({"data": {"train_size": 8}}, "data.train_size=8: must be an integer >= 32"),
    ({"data": {"path": "x_{nope}.npz"}}, "data.path=.*only \\{mechanism\\} and \\{size\\}"),
    ({"base": {"micro_batch": -1}}, "base.micro_batch=-1: must be an integer >= 0"),
    ({"format": 3}, "format=3: this code reads format 2"),
    ({"grid": {}, "epochs": 3}, "unknown key.*'epochs' is a flat .* base.epochs"),
])
def test_bad_specs_raise_one_clear_error(raw, match):
    with pytest.raises(SweepSpecError, match=match):
        SweepSpec.from_dict(raw)


def test_bad_spec_file_and_cli_fail_before_compiling(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SweepSpecError, match="not valid JSON"):
        SweepSpec.from_file(bad)

    def must_not_run(*args, **kwargs):
        raise AssertionError("the sweep started despite a bad spec")

    monkeypatch.setattr(sweep_lib, "run_sweep", must_not_run)
    monkeypatch.setattr(sweep_lib, "programs", must_not_run)
    assert sweep_cli.main(["--models", "vin", "--fs", "4", "--out", str(tmp_path / "o")]) == 2
    assert "fs=[4]: f must be odd" in capsys.readouterr().err
    assert sweep_cli.main(["--ks", "vin=5", "--ks", "7", "--out", str(tmp_path / "o")]) == 2
    assert "mix of per-model" in capsys.readouterr().err
    assert sweep_cli.main(["--micro-batch", "-2", "--out", str(tmp_path / "o")]) == 2
    assert "micro_batch=-2: must be an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_resume_accepts_a_spec_file_from_before_new_keys(tmp_path):
    """A sweep directory started before ``micro_batch`` existed resumes (its default is
    filled in), in the nested and in the flat (version 1) form; a real difference is still
    refused, naming the key."""
    spec = SweepSpec.from_dict({"base": {"planner": {"model": "vin"}, "epochs": 2}})
    old = spec.to_dict()
    del old["base"]["micro_batch"]
    flat = {k: v for k, v in spec.flat_dict().items() if k != "micro_batch"}
    for before in (old, flat):
        (tmp_path / "spec.json").write_text(json.dumps(before))
        sweep_lib._check_spec_file(str(tmp_path), spec, resume=True)
        with pytest.raises(SweepError, match="base.epochs: 2 -> 3"):
            sweep_lib._check_spec_file(str(tmp_path), spec.replace(epochs=3), resume=True)


# ------------------------------------------------------------------------------ equality


def _assert_history_close(got: dict, want: dict, context):
    for name, value in want.items():
        if name == "best_epoch":
            continue
        np.testing.assert_allclose(np.asarray(got[name]), value, rtol=1e-5, atol=1e-6,
                                   err_msg=f"{context}: {name}")


def test_sweep_train_vmapped_equals_standalone(config, data, standalone):
    seeds = [0, 1, 2, 0]
    lrs = np.array([3e-3, 3e-3, 1e-2, 1e30], np.float32)
    state, history = sweep_train(config, data, seeds, HParams(learning_rate=lrs), chunk="all")
    assert np.asarray(history["val_opt"]).shape == (4, config.epochs)
    for i, (seed, lr) in enumerate(zip(seeds, (3e-3, 3e-3, 1e-2, 1e30), strict=True)):
        want = standalone[(seed, lr)]
        _assert_history_close({k: np.asarray(v)[i] for k, v in history.items()}, want,
                              f"run {i}")
        assert int(np.asarray(state.best_epoch)[i]) == want["best_epoch"]
    assert bool(np.asarray(state.diverged)[3]) and not np.asarray(state.diverged)[:3].any()


def test_vmapped_micro_batches_equal_standalone_whole_batches(config, data, standalone):
    """Micro-batches (a scan inside the vmapped runs) change nothing but float rounding."""
    micro = dataclasses.replace(config, micro_batch=config.batch_size // 4)
    _, history = sweep_train(micro, data, [0, 1], HParams(learning_rate=3e-3), chunk="all")
    for i, seed in enumerate((0, 1)):
        for name in ("train_loss", "val_opt", "test_opt"):
            np.testing.assert_allclose(np.asarray(history[name])[i],
                                       standalone[(seed, 3e-3)][name], rtol=2e-4, atol=1e-5,
                                       err_msg=f"seed {seed}: {name}")


def test_driver_equals_standalone_and_divergence_stays_per_run(swept, standalone):
    out, result = swept
    rows = result.rows
    assert len(rows) == 6 and result.groups_run == [rows[0]["group"]]
    for row in rows:
        want = standalone[(row["seed"], row["learning_rate"])]
        assert row["diverged"] == bool(want["diverged"][-1])
        assert row["diverged"] == (row["learning_rate"] == 1e30)
        assert row["epochs_done"] == 2  # the group ran on although half of it diverged
        assert row["best_epoch"] == want["best_epoch"]
        for name in ("best_val_opt", "test_opt", "test_suc", "best_val_loss", "test_loss",
                     "best_val_spl", "test_spl"):
            assert row[name] == pytest.approx(float(want[name]), rel=1e-5, abs=1e-6), name
        assert [row[f"epochs_to_{t}"] for t in (50, 75, 90, 95)] == list(want["epochs_to_reach"])
        if not row["diverged"]:
            assert all(np.isfinite(row[n]) for n in NUMERIC)
    history = result.histories[rows[0]["group"]]
    for i, row in enumerate(rows):
        want = standalone[(row["seed"], row["learning_rate"])]
        np.testing.assert_allclose(history["val_opt"][i], want["val_opt"], rtol=1e-5,
                                   atol=1e-6)
        np.testing.assert_allclose(history["train_loss"][i], want["train_loss"], rtol=1e-5)
        if not row["diverged"]:
            np.testing.assert_allclose(history["val_spl"][i], want["val_spl"], rtol=1e-5,
                                       atol=1e-6)
    on_disk = [json.loads(line) for line in open(out / "results.jsonl")]
    assert on_disk == json.loads(json.dumps(rows))
    assert "±" in (out / "summary.md").read_text()


def test_summary_mean_and_std_against_numpy(swept):
    _, result = swept
    rows = [dict(r) for r in result.rows[:3]]
    rows[1]["test_opt"], rows[2]["test_opt"] = 0.25, 0.75
    rows.append({**rows[0], "seed": 9, "test_opt": 0.0, "diverged": True})
    (entry,) = [e for e in summarize(rows)]
    values = np.array([rows[0]["test_opt"], 0.25, 0.75])
    assert entry["test_opt"]["mean"] == pytest.approx(values.mean())
    assert entry["test_opt"]["std"] == pytest.approx(values.std(ddof=1))
    assert entry["num_runs"] == 4 and entry["num_diverged"] == 1
    assert entry["seeds"] == [0, 1, 2, 9]
    finals = np.array([r["final_val_opt"] for r in rows[:3]])
    assert entry["final_val_opt"]["std"] == pytest.approx(finals.std(ddof=1))
    (diverged,) = [e for e in result.summary if e["learning_rate"] == 1e30]
    assert diverged["num_diverged"] == 3 and diverged["test_opt"]["mean"] is None


# ------------------------------------------------------------------------------ resume


def kill_after_first_epoch(spec, out, datasets):
    """Run ``spec`` into ``out`` and stop it once its first group's first epoch is written."""
    with pytest.raises(Killed):
        run_sweep(spec, out, datasets=datasets, progress=False, on_epoch=kill_after(1))


def test_resume_continues_a_killed_group_and_skips_finished_ones(spec, dataset, swept,
                                                                  tmp_path):
    datasets = {("news", 7): dataset}
    kill_after_first_epoch(spec, tmp_path / "s", datasets)
    gdir = tmp_path / "s" / "groups" / spec.groups()[0].name
    assert not (gdir / "result.json").exists() and (gdir / "checkpoints").is_dir()
    with pytest.raises(SweepError, match="already holds a sweep"):
        run_sweep(spec, tmp_path / "s", datasets=datasets, progress=False)
    with pytest.raises(SweepError, match="different spec.*epochs: 2 -> 3"):
        run_sweep(spec.replace(epochs=3), tmp_path / "s", datasets=datasets, progress=False,
                  resume=True)

    seen, epochs = [], []

    def resume():
        return run_sweep(spec, tmp_path / "s", datasets=datasets, progress=False, resume=True,
                         on_group=lambda g, skipped: seen.append(skipped),
                         on_epoch=lambda g, e, row: epochs.append(e))

    resumed = resume()
    assert seen == [False] and epochs == [2]  # only the epoch after the checkpoint ran again
    for got, want in zip(resumed.rows, swept[1].rows, strict=True):
        for name in (*NUMERIC, "best_epoch", "diverged", "seed", "learning_rate"):
            assert got[name] == pytest.approx(want[name], rel=1e-6, abs=1e-7), name
    lines = [json.loads(x) for x in open(gdir / "history.jsonl")]
    assert [r["epoch"] for r in lines] == [1, 2]

    mtime = (gdir / "result.json").stat().st_mtime_ns
    again = resume()  # the finished group is read back, not run: no epoch, same file
    assert seen == [False, True] and epochs == [2]
    assert again.groups_skipped == [spec.groups()[0].name] and again.groups_run == []
    assert (gdir / "result.json").stat().st_mtime_ns == mtime
    assert again.rows == resumed.rows


def test_staged_cells_equal_one_uninterrupted_sweep(spec, dataset, swept, tmp_path):
    """A study advanced one epoch per call (staged.train_cells) ends where the uninterrupted
    sweep does; a call at a budget already reached trains nothing; the restored selected
    parameters are stacked over the group's runs."""
    from jgppn.io.checkpoint import CheckpointError
    from jgppn.sweeps import staged
    from jgppn.sweeps.sweep import group_checkpoint_epoch, restore_group_params

    datasets = {("news", 7): dataset}
    out = str(tmp_path / "cell")
    gdir = staged.group_dir(out, spec)
    with pytest.raises(CheckpointError, match="no checkpoints folder"):
        restore_group_params(gdir)
    assert group_checkpoint_epoch(gdir) is None
    real = sweep_lib.run_sweep
    calls = []

    def counted(*args, **kwargs):
        calls.append(kwargs["resume"])
        return real(*args, datasets=datasets, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(staged, "run_sweep", counted)
        staged.train_cells([(spec, out)], spec.base.epochs, until_epoch=1, progress=False)
        assert staged.epochs_done(gdir) == 1 and not staged.finished(gdir)
        assert group_checkpoint_epoch(gdir) == 1
        epoch_1 = restore_group_params(gdir, 1)
        staged.train_cells([(spec, out)], spec.base.epochs, until_epoch=1, progress=False)
        assert calls == [False]  # already at its budget: not run again
        staged.train_cells([(spec, out)], spec.base.epochs, stop=lambda: False, progress=False)
        assert calls == [False, True] and staged.finished(gdir)
        staged.train_cells([(spec, out)], spec.base.epochs, progress=False)
        assert calls == [False, True]  # finished: passed over
    rows = [json.loads(line) for line in open(os.path.join(out, "results.jsonl"))]
    for got, want in zip(rows, swept[1].rows, strict=True):
        for name in (*NUMERIC, "best_epoch", "diverged", "seed", "learning_rate"):
            assert got[name] == pytest.approx(want[name], rel=1e-6, abs=1e-7), name
    params = restore_group_params(gdir)
    assert {leaf.shape[0] for leaf in jax.tree.leaves(params)} == {len(rows)}
    last = group_checkpoint_epoch(gdir)
    assert last == spec.base.epochs
    jax.tree.map(np.testing.assert_array_equal, restore_group_params(gdir, last), params)
    with pytest.raises(CheckpointError, match=f"no checkpoint of epoch 99 .*{last}"):
        restore_group_params(gdir, 99)
    assert jax.tree.structure(epoch_1) == jax.tree.structure(params)
    assert staged.epochs_label(1, 30) == "1 of 30 epochs" and staged.epochs_label(30, 30) == "30"


def test_group_and_rows_from_before_spl_resume_and_summarise(spec, dataset, swept, tmp_path):
    """A group killed after epoch 1 whose history rows lack SPL (written before it existed)
    resumes to the same rows; that epoch's SPL reads back as NaN. Results rows without SPL
    summarise with no SPL statistics and print ``--``."""
    datasets = {("news", 7): dataset}
    group = spec.groups()[0].name
    kill_after_first_epoch(spec, tmp_path / "s", datasets)
    path = tmp_path / "s" / "groups" / group / "history.jsonl"
    old = [{k: v for k, v in json.loads(line).items() if k not in ("train_spl", "val_spl")}
           for line in open(path)]
    path.write_text("".join(json.dumps(r) + "\n" for r in old))
    resumed = run_sweep(spec, tmp_path / "s", datasets=datasets, progress=False, resume=True)
    for got, want in zip(resumed.rows, swept[1].rows, strict=True):
        for name in (*NUMERIC, "best_epoch", "diverged"):
            assert got[name] == pytest.approx(want[name], rel=1e-6, abs=1e-7), name
    curve, fresh = resumed.histories[group]["val_spl"], swept[1].histories[group]["val_spl"]
    assert curve.shape == fresh.shape and np.isnan(curve[:, 0]).all()
    np.testing.assert_allclose(curve[:, 1], fresh[:, 1], rtol=1e-6)

    ok = [r for r in swept[1].rows if not r["diverged"]]
    without = [{k: v for k, v in r.items() if k not in ("test_spl", "best_val_spl")}
               for r in ok]
    (entry,), (before,) = summarize(ok), summarize(without)
    assert entry["test_spl"]["mean"] == pytest.approx(np.mean([r["test_spl"] for r in ok]))
    assert before["test_spl"]["mean"] is None and before["test_opt"] == entry["test_opt"]
    header, _, cells = sweep_lib.summary_markdown([before]).strip().splitlines()[-3:]
    assert cells.split(" | ")[header.split(" | ").index("test SPL")] == "--"


# ------------------------------------------------------------------------------ devices


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_four_devices_and_two_processes_match_one_device(spec, dataset, swept, tmp_path):
    """4 forced CPU devices in one process, and 2 processes joined by jax.distributed
    (2 devices each), give the 1-device rows; the 6 runs are padded to 8 on 4 devices."""
    spec_path, data_path = tmp_path / "spec.json", tmp_path / "data.npz"
    spec_path.write_text(json.dumps(spec.to_dict()))
    save_dataset(dataset, data_path)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": ROOT}
    address = f"127.0.0.1:{_free_port()}"
    base = [sys.executable, WORKER, str(spec_path), str(data_path)]
    procs = {
        "four": [subprocess.Popen(base + [str(tmp_path / "four"), "4"], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)],
        "two": [subprocess.Popen(base + [str(tmp_path / "two"), "2", address, "2", str(i)],
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True) for i in (0, 1)],
    }
    deadline = time.monotonic() + 240
    logs = {}
    try:
        for name, group in procs.items():
            for i, proc in enumerate(group):
                out, _ = proc.communicate(timeout=max(1, deadline - time.monotonic()))
                logs[f"{name}{i}"] = out
                assert proc.returncode == 0, f"{name} process {i} failed:\n{out[-3000:]}"
    finally:
        for group in procs.values():
            for proc in group:
                if proc.poll() is None:
                    proc.kill()
    assert "devices 4 rows 6" in logs["four0"]
    assert "process 1/2 devices 4 rows 6" in logs["two1"]
    four = json.loads((tmp_path / "four" / "groups" / swept[1].rows[0]["group"] /
                       "result.json").read_text())
    assert four["devices"] == 4 and four["padded_runs"] == 8
    for name in ("four", "two"):
        rows = [json.loads(x) for x in open(tmp_path / name / "results.jsonl")]
        assert len(rows) == 6
        for got, want in zip(rows, swept[1].rows, strict=True):
            for key in (*NUMERIC, "best_epoch", "diverged", "seed", "learning_rate"):
                assert got[key] == pytest.approx(want[key], rel=1e-5, abs=1e-6), (name, key)


# ------------------------------------------------------------------------------ commands


def test_sweep_command_writes_results_and_summary(dataset, swept, tmp_path, capsys):
    path = tmp_path / "data.npz"
    save_dataset(dataset, path)
    spec_file = tmp_path / "spec.json"
    no_seeds = {**SPEC, "grid": {k: v for k, v in SPEC["grid"].items() if k != "seed"}}
    spec_file.write_text(json.dumps(no_seeds))
    args = [str(spec_file), "--seeds", "3", "--data", str(path), "--out",
            str(tmp_path / "out"), "--quiet"]
    assert sweep_cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "| vin | news | 7 | 4 | 3 |" in printed and "6 runs in 1 groups" in printed
    rows = [json.loads(x) for x in open(tmp_path / "out" / "results.jsonl")]
    assert [r["test_opt"] for r in rows] == pytest.approx([r["test_opt"] for r in swept[1].rows],
                                                          rel=1e-6)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [e["num_runs"] for e in summary] == [3, 3]
    assert sweep_cli.main(args) == 2  # the directory holds a sweep: --resume needed
    assert "already holds a sweep" in capsys.readouterr().err
    assert sweep_cli.main(args + ["--resume"]) == 0  # everything read back


def test_seed_sensitivity_smoke(dataset, swept, tmp_path, capsys):
    path = tmp_path / "data.npz"
    save_dataset(dataset, path)
    # 6 seeds x 1 lr: the shapes (and so the compiled programs) of the sweep fixture
    args = ["--preset", "smoke", "--models", "vin", "--seeds", "6", "--ks", "4", "--epochs",
            "2", "--train-size", "64", "--valid-size", "24", "--test-size", "24",
            "--eval-batch-size", "32", "--lr", "3e-3", "--data", str(path), "--out",
            str(tmp_path / "seeds"), "--quiet"]
    assert seed_cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "| VIN | news | 4 | 3 | 6 | 0 |" in printed
    saved = json.loads((tmp_path / "seeds" / "seed_sensitivity.json").read_text())
    (entry,) = saved["entries"]
    assert np.asarray(entry["val_opt_curves"]).shape == (6, 2)
    assert (tmp_path / "seeds" / "curves.png").stat().st_size > 1000
    tables = seed_cli.paper_tables()
    assert seed_cli.best_f(tables, "vin", 20, "news") == 5
    assert seed_cli.paper_variance(tables, "gppn", 20, "news")["val"] == (99.7, 0.1)
