"""Pretrained planners: the shipped ones score what their metadata says on freshly generated
mazes, load without training code, and export/read round-trips a run's selected model."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from jgppn.models import PlannerConfig, make_planner
from jgppn.train.run import fit
from jgppn.train.training import TrainConfig
from jgppn.weights import pretrained_models as pt
from jgppn.worlds.data import build_dataset
from tests.helpers import xla_flags_without

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


RESCORE = """
import json

from jgppn.weights import pretrained_models as pt
scores = {}
for name in pt.pretrained_names():
    fresh = pt.pretrained_info(name)["fresh_test"]
    config, params = pt.pretrained(name)
    scores[name] = pt.fresh_test_scores(config, params, fresh["size"], fresh["mazes"],
                                        fresh["seed"])
print(json.dumps(scores))
"""


@pytest.fixture(scope="module")
def rescored():
    """Every shipped planner rescored by ``fresh_test_scores`` on its metadata's fresh mazes,
    in one fresh interpreter that compiles at XLA's default optimisation: these 1000-maze
    evaluations are bound by run time, which the suite's level 0 (tests/conftest.py) makes
    slower than it saves in compiling."""
    env = {**os.environ, "XLA_FLAGS": xla_flags_without("--xla_backend_optimization_level"),
           "JAX_PLATFORMS": "cpu", "PYTHONPATH": ROOT}
    out = subprocess.run([sys.executable, "-c", RESCORE], capture_output=True, text=True,
                         timeout=600, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.xdist_group("pretrained-rescore")  # one worker, so one rescoring process
@pytest.mark.parametrize("name", pt.pretrained_names())
def test_shipped_planner_scores_its_metadata_on_fresh_mazes(name, rescored):
    info = pt.pretrained_info(name)
    fresh = info["fresh_test"]
    scores = rescored[name]
    for metric in ("opt", "suc", "spl"):  # within a point (fractions)
        assert abs(scores[metric] - fresh[metric]) <= 0.01, (metric, scores, fresh)
    assert info["label"] and info["trained"]["epochs_done"] >= 1


def test_at_least_the_15x15_news_planners_ship():
    names = pt.pretrained_names()
    assert any(n.startswith("gppn-news-15") for n in names), names


def test_names_by_mechanism_partition_the_shipped_planners():
    by_kernel = {m: pt.pretrained_names(m) for m in ("news", "moore", "diffdrive")}
    assert sorted(sum(by_kernel.values(), [])) == pt.pretrained_names()
    for mechanism, names in by_kernel.items():
        assert all(pt.pretrained(n)[0].mechanism == mechanism for n in names), by_kernel
    assert "gppn-news-15" in by_kernel["news"] and "vin-diffdrive-15" in by_kernel["diffdrive"]
    with pytest.raises(pt.PretrainedError, match="mechanism='hex'"):
        pt.pretrained_names("hex")


def test_loading_needs_no_training_code():
    """A fresh interpreter: loading a shipped planner imports neither the training loop nor
    orbax."""
    name = pt.pretrained_names()[0]
    code = ("import sys, jgppn\n"
            f"c, params = jgppn.pretrained({name!r})\n"
            "bad = [m for m in ('jgppn.train.training', 'jgppn.train.run', 'orbax', 'optax') "
            "if m in sys.modules]\n"
            "print(bad)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={"JAX_PLATFORMS": "cpu", "PATH": ""}, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_unknown_name_lists_the_shipped_ones():
    with pytest.raises(pt.PretrainedError, match="unknown pretrained planner 'nope'"):
        pt.pretrained("nope")


def test_export_and_read_round_trip(tmp_path):
    dataset = build_dataset(0, "news", 7, 32, 8, 8, progress=False)
    planner = PlannerConfig(model="gppn", mechanism="news", k=3, f=3, l_h=4)
    run = tmp_path / "run"
    fit(TrainConfig(planner=planner, epochs=2, batch_size=8), dataset, 0, str(run),
        progress=False)
    info = pt.export(str(run), "tiny", "a test planner", str(tmp_path / "out"), fresh_mazes=16)
    assert info["trained"]["epochs_done"] == 2 and info["fresh_test"]["mazes"] == 16
    config, params = pt.read_planner(tmp_path / "out", "tiny")
    assert config == planner
    scores = pt.fresh_test_scores(config, params, 7, 16)
    assert scores == info["fresh_test"]  # same mazes, same parameters: same numbers
    mazes = np.asarray(dataset.test.mazes[:2])
    logits = make_planner(config).apply({"params": params}, mazes, dataset.test.goal_maps[:2])
    assert logits.shape == (2, 4, 1, 7, 7) and bool(jax.numpy.isfinite(logits).all())
    stored = json.loads((tmp_path / "out" / "tiny.json").read_text())
    assert stored["config"]["l_h"] == 4 and stored["trained"]["best_epoch"] in (1, 2)


def test_a_damaged_file_is_named(tmp_path):
    dataset = build_dataset(0, "news", 7, 16, 8, 8, progress=False)
    planner = PlannerConfig(model="vin", mechanism="news", k=2, f=3, l_h=4, l_q=4)
    fit(TrainConfig(planner=planner, epochs=1, batch_size=8), dataset, 0, str(tmp_path / "r"),
        progress=False)
    pt.export(str(tmp_path / "r"), "v", "test", str(tmp_path), fresh_mazes=8)
    meta = json.loads((tmp_path / "v.json").read_text())
    meta["config"]["l_q"] = 8  # the arrays no longer fit the config
    (tmp_path / "v.json").write_text(json.dumps(meta))
    with pytest.raises(pt.PretrainedError, match="do not match its config"):
        pt.read_planner(tmp_path, "v")


def test_evaluate_cli_on_a_shipped_planner(tmp_path, capsys):
    from experiments import evaluate
    from jgppn.worlds.data import save_dataset

    name = pt.pretrained_names()[0]
    config, params = pt.pretrained(name)
    assert evaluate.main(["--pretrained", name, "--size", "9", "--mazes", "8"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert lines[0].startswith("test ") and result["size"] == 9 and result["test"]["mazes"] == 8
    fresh = pt.fresh_test_scores(config, params, 9, 8, seed=1)  # the same fresh mazes
    assert result["test"]["opt"] == pytest.approx(fresh["opt"], abs=1e-6)
    dataset = build_dataset(3, config.mechanism, 9, 4, 4, 4, progress=False)
    save_dataset(dataset, str(tmp_path / "d.npz"))
    assert evaluate.main(["--pretrained", name, "--data", str(tmp_path / "d.npz"),
                          "--splits", "valid,test"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out) >= {"valid", "test"} and "train" not in out
    other = {"news": "moore"}.get(config.mechanism, "news")
    assert evaluate.main(["--pretrained", name, "--mechanism", other]) == 2
    assert f"plans for {config.mechanism}" in capsys.readouterr().err
