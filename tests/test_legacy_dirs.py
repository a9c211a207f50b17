"""Run, sweep and cache directories written by an earlier jgppn still read and resume.

The fixtures in tests/fixtures/legacy/ were written by the commit named in its README.md
(by make_legacy_fixtures.py there): 2D runs (finished; stopped after epoch 1 of 2), a sweep
as jgppn.analysis.reproduce caches it (finished) and one killed in its second group, 3D runs
(finished; killed after epoch 1 of 2) and experiments.studies.generalise's cached cells. Each test
copies them to a temporary directory first (their records hold paths relative to it) and
checks today's code against the numbers those files hold: a resumed run ends where the
finished one of the same settings ended, finished work is read back, not redone.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from jgppn.io.fileio import read_json, read_jsonl
from jgppn.worlds.data import load_dataset

LEGACY = Path(__file__).parent / "fixtures" / "legacy"
DATA_FILE = "data/news_7x7_16_8_8_seed0.npz"
SPEC_KEY = "legacy-fe2f66df"  # the cached sweep's directory: spec_key of its spec.json
VIN, GPPN = "vin-news-7x7-k3-f3-lh4-lq4", "gppn-news-7x7-k3-f3-lh4"
# Per-run results that must agree (to float tolerance) between a resumed and a whole run.
SUMMARY_NUMBERS = ("best_val_loss", "best_val_opt", "best_val_suc", "best_val_spl",
                   "test_loss", "test_opt", "test_suc", "test_spl")
EXACT = ("epochs_done", "diverged", "best_epoch", "epochs_to_reach", "num_params",
         "train_size", "valid_size", "test_size", "model", "mechanism", "size", "k", "f",
         "seed", "learning_rate")
ROW_NUMBERS = ("best_val_opt", "best_val_suc", "best_val_spl", "test_opt", "test_suc",
               "test_spl", "final_train_opt", "final_val_opt")
ROW_EXACT = ("group", "model", "seed", "run", "learning_rate", "epochs_done", "diverged",
             "best_epoch", "epochs_to_50", "num_params")


@pytest.fixture
def legacy(tmp_path, monkeypatch):
    """A copy of the fixtures, the working directory while the test runs."""
    where = tmp_path / "legacy"
    shutil.copytree(LEGACY, where, ignore=shutil.ignore_patterns("*.py", "*.md"))
    monkeypatch.chdir(where)
    return where


def assert_same_results(got: dict, want: dict, numbers, exact, what: str) -> None:
    for name in exact:
        assert got[name] == want[name], f"{what}: {name}"
    for name in numbers:
        assert got[name] == pytest.approx(want[name], rel=1e-5, abs=1e-6), f"{what}: {name}"


def history(run_dir) -> list[dict]:
    return read_jsonl(os.path.join(run_dir, "history.jsonl"))


def assert_same_history(got: list[dict], want: list[dict], names) -> None:
    assert [r["epoch"] for r in got] == [r["epoch"] for r in want]
    for a, b in zip(got, want, strict=True):
        for name in names:
            assert a[name] == pytest.approx(b[name], rel=1e-5, abs=1e-6), (a["epoch"], name)


# PlannerConfig fields added after these directories were written: their records read them
# as the defaults, the behaviour the directories were trained with.
LATER_PLANNER_FIELDS = {"hyper_kernel": 3, "group": "d4", "equivariant_head": False}
# TrainConfig fields added after the format-1 records (2D training only)
LATER_TRAIN_FIELDS = {"highway_loss": False, "highway_interval": 10}


def with_later_fields(config_record: dict, *path: str) -> dict:
    """``config_record`` with format 1 and the later planner fields at ``path`` (the planner
    record's keys from the top: ``planner``, or ``model``, ``planner`` in 3D)."""
    out = {"format": 1, **config_record}
    node = out
    for key in path[:-1]:
        node[key] = dict(node[key])
        node = node[key]
    node[path[-1]] = {**node[path[-1]], **LATER_PLANNER_FIELDS}
    return out


# ---------------------------------------------------------------------------------- 2D


def test_2d_records_read_as_format_1():
    from jgppn.models import PlannerConfig
    from jgppn.train.run import config_from_dict, config_to_dict, load_run
    from jgppn.train.training import HParams, TrainConfig

    record, config = load_run(LEGACY / "run2d_done")
    assert "format" not in record["config"]  # written before the format entry existed
    assert config == TrainConfig(planner=PlannerConfig(model="vin", k=3, f=3, l_h=4, l_q=4),
                                 epochs=2, batch_size=8, eval_batch_size=16)
    assert HParams(**record["hparams"]) == HParams(learning_rate=3e-3)
    assert config_to_dict(config_from_dict(record["config"])) == {
        **with_later_fields(record["config"], "planner"), **LATER_TRAIN_FIELDS}


def test_2d_finished_run_restores_its_best_parameters():
    from experiments.studies.generalise import fingerprint
    from jgppn.train.run import load_run, restore_best_params
    from jgppn.train.training import split_arrays

    record, config = load_run(LEGACY / "run2d_done")
    dataset = load_dataset(LEGACY / DATA_FILE, mechanism="news", size=7)
    params, best_epoch = restore_best_params(LEGACY / "run2d_done", config, record,
                                             split_arrays("news", dataset.test))
    assert best_epoch == read_json(LEGACY / "run2d_done" / "summary.json")["best_epoch"] == 2
    # the same values the generalise cells were computed from (a hash of every leaf)
    cells = read_json(LEGACY / "generalise" / "generalisation.json")["rows"]
    assert {r["params"] for r in cells} == {fingerprint(params)}


def test_2d_stopped_run_resumes_to_the_finished_run(legacy):
    from jgppn.train.run import RunError, fit, load_run
    from jgppn.train.training import HParams

    record, config = load_run("run2d_stopped")
    dataset = load_dataset(record["data"], mechanism="news", size=7)
    hparams = HParams(**record["hparams"])
    assert read_json("run2d_stopped/summary.json")["epochs_done"] == 1
    with pytest.raises(RunError, match="already holds a run"):
        fit(config, dataset, 0, "run2d_stopped", hparams, progress=False)
    with pytest.raises(RunError, match="was started with seed=0, now 1"):
        fit(config, dataset, 1, "run2d_stopped", hparams, progress=False, resume=True)
    epochs = []
    summary = fit(config, dataset, record["seed"], "run2d_stopped", hparams, progress=False,
                  resume=True, data_path=record["data"],
                  on_epoch=lambda epoch, row: epochs.append(epoch))
    assert epochs == [2]  # only the epoch after the checkpoint
    whole = read_json("run2d_done/summary.json")
    assert_same_results(summary, whole, SUMMARY_NUMBERS, EXACT, "resumed 2D run")
    assert read_json("run2d_stopped/summary.json") == summary
    assert_same_history(history("run2d_stopped"), history("run2d_done"),
                        ("train_loss", "train_opt", "val_loss", "val_opt", "val_spl"))


# ------------------------------------------------------------------------------- sweeps


def test_cached_sweep_is_read_back_by_reproduce_without_training(legacy, monkeypatch):
    from jgppn.analysis.reproduce import Plan, run_plan, spec_key
    from jgppn.sweeps import sweep
    from jgppn.sweeps.sweep_spec import SweepSpec

    cached = Path("sweeps", "cpu", SPEC_KEY)
    spec = SweepSpec.from_dict(read_json(cached / "spec.json"))
    assert spec_key(spec) == SPEC_KEY  # the cache is found under the same key
    monkeypatch.setattr(sweep, "_run_group", lambda *a, **k: pytest.fail("trained again"))
    outcome = run_plan(Plan(specs=(spec,), note="legacy"), "cpu", "sweeps", data_dir="data",
                       progress=False, chunk=1)
    assert (outcome.groups_run, outcome.groups_skipped) == (0, 2)
    stored = read_jsonl(cached / "results.jsonl")
    assert [{k: v for k, v in r.items() if k != "spec"} for r in outcome.rows] == stored
    assert {r["spec"] for r in outcome.rows} == {SPEC_KEY}
    assert sorted(outcome.histories) == sorted(f"{SPEC_KEY}/{g}" for g in (VIN, GPPN))
    assert outcome.histories[f"{SPEC_KEY}/{GPPN}"]["val_opt"].shape == (2, 2)  # runs, epochs
    assert read_json(cached / "summary.json") == sweep.summarize(stored)


def test_killed_sweep_resumes_its_group_and_skips_the_finished_one(legacy):
    from jgppn.sweeps.sweep import SweepError, run_sweep
    from jgppn.sweeps.sweep_spec import SweepSpec

    spec = SweepSpec.from_dict(read_json("sweep_killed/spec.json"))
    assert [g.name for g in spec.groups()] == [VIN, GPPN]
    assert Path("sweep_killed/groups", VIN, "result.json").exists()
    assert not Path("sweep_killed/groups", GPPN, "result.json").exists()
    with pytest.raises(SweepError, match="already holds a sweep"):
        run_sweep(spec, "sweep_killed", progress=False, chunk=1)
    seen, epochs = [], []
    result = run_sweep(spec, "sweep_killed", resume=True, progress=False, chunk=1,
                       on_group=lambda group, skipped: seen.append((group.name, skipped)),
                       on_epoch=lambda group, epoch, row: epochs.append((group.name, epoch)))
    assert seen == [(VIN, True), (GPPN, False)] and epochs == [(GPPN, 2)]
    assert (result.groups_skipped, result.groups_run) == ([VIN], [GPPN])
    whole = read_jsonl(Path("sweeps", "cpu", SPEC_KEY, "results.jsonl"))
    assert len(result.rows) == len(whole) == 4
    for got, want in zip(result.rows, whole, strict=True):
        assert_same_results(got, want, ROW_NUMBERS, ROW_EXACT, f"sweep run {want['run']}")
    assert read_jsonl("sweep_killed/results.jsonl") == result.rows
    assert [r["epoch"] for r in history(Path("sweep_killed/groups", GPPN))] == [1, 2]


# ---------------------------------------------------------------------------------- 3D


def doom_data(legacy) -> str:
    """The fixtures' synthetic 3D data directory, written again (megabytes of images)."""
    from tests.test_doom_model import write_synthetic_doom_dir

    dataset = load_dataset(legacy / DATA_FILE, mechanism="news", size=7)
    return write_synthetic_doom_dir(legacy / "doom_data", dataset, 16, shard_size=16)


def test_3d_records_read_as_format_1():
    from jgppn.doom.fit import config_from_dict, normalised_config_dict
    from jgppn.doom.model import DoomModelConfig, EncoderConfig
    from jgppn.doom.training import DoomTrainConfig
    from jgppn.models import PlannerConfig

    record = read_json(LEGACY / "run3d_done" / "config.json")
    assert "format" not in record["config"]
    config = config_from_dict(record["config"])
    encoder = EncoderConfig(16, channels=(8, 8), features=16, design_channels=8)
    assert config == DoomTrainConfig(
        model=DoomModelConfig(PlannerConfig(model="vin", k=3, f=3, l_h=4, l_q=4), encoder),
        epochs=2, batch_size=8, eval_batch_size=16)
    assert normalised_config_dict(record["config"]) == with_later_fields(
        record["config"], "model", "planner")


def test_3d_killed_run_resumes_to_the_finished_run(legacy):
    from jgppn.doom.fit import config_from_dict, fit_doom
    from jgppn.doom.training import METRICS
    from jgppn.train.training import HParams

    record = read_json("run3d_killed/config.json")
    config = config_from_dict(record["config"])
    assert not Path("run3d_killed/summary.json").exists()
    data_dir = doom_data(legacy)
    epochs = []
    summary = fit_doom(config, data_dir, record["seed"], "run3d_killed",
                       HParams(**record["hparams"]), resume=True, progress=False,
                       on_epoch=lambda epoch, row: epochs.append(epoch))
    assert epochs == [2]
    whole = read_json("run3d_done/summary.json")
    numbers = [f"{prefix}_{name}" for prefix in ("best_train", "best_val", "test")
               for name in METRICS]
    assert_same_results(summary, whole, numbers, EXACT[:5] + ("image_size", "l_h", "l_q"),
                        "resumed 3D run")
    assert_same_history(history("run3d_killed"), history("run3d_done"),
                        ("train_loss", "train_acc", "val_loss", "val_acc", "val_opt"))


# ----------------------------------------------------------------------- cached cells


def test_generalise_reads_its_cached_cells_back(legacy, monkeypatch, capsys):
    from experiments.studies import generalise

    stored = read_json("generalise/generalisation.json")["rows"]
    assert [(r["size"], r["mode"], r["k"]) for r in stored] == [
        (7, "trained", 3), (9, "fixed", 3), (9, "scaled", 4)]
    monkeypatch.setattr(generalise, "evaluate", lambda *a, **k: pytest.fail("recomputed"))
    argv = ["--planners", "run2d_done", "--sizes", "9", "--mazes", "6", "--out", "generalise"]
    assert generalise.main(argv) == 0
    assert read_json("generalise/generalisation.json")["rows"] == stored
    assert "| run2d_done | 7x7 | 9x9 | scaled | 4 |" in Path("generalise/table.md").read_text()
