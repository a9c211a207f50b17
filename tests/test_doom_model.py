"""The 3D model (encoder, design head, planner), its training and the Table 8 experiment.

Synthetic first-person "views" made with numpy stand in for ViZDoom renders, so only the
smoke run of ``experiments.paper.doom3d`` needs vizdoom.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.doom.dataset import FORMAT, MANIFEST, MAZES_FILE, shard_name
from jgppn.doom.fit import config_from_dict, config_to_dict, fit_doom
from jgppn.doom.model import (
    DoomModelConfig,
    EncoderConfig,
    ImageEncoder,
    conv_lax,
    conv_same_matmul,
    conv_valid_matmul,
    default_geometry,
    design_accuracy,
    design_bce,
    init_params,
    make_doom_model,
)
from jgppn.doom.training import (
    METRICS,
    DoomData,
    DoomTrainConfig,
    doom_split,
    forward,
    jit_init_state,
    jit_train_steps,
    make_train,
    per_maze_metrics,
)
from jgppn.models import PlannerConfig, count_params, make_planner
from jgppn.train.training import HParams, check_hparams
from jgppn.worlds.data import build_dataset
from jgppn.worlds.metrics import actions_from_logits, policy_metrics
from tests.helpers import Killed, kill_after

FRONT = ((-1, 0), (0, 1), (0, -1), (1, 0))  # view directions N, E, W, S as (dy, dx)


def synthetic_views(mazes: np.ndarray, image_size: int) -> np.ndarray:
    """uint8 [N, 4, S, S, 3, H, W]: red top half if the cell in front is free, green bottom
    half if the cell itself is free, blue = 40 · orientation (a trivial "renderer")."""
    n, s, _ = mazes.shape
    h = image_size
    padded = np.pad(mazes, ((0, 0), (1, 1), (1, 1)))
    images = np.zeros((n, 4, s, s, 3, h, h), np.uint8)
    for o, (dy, dx) in enumerate(FRONT):
        front = padded[:, 1 + dy:1 + dy + s, 1 + dx:1 + dx + s]
        images[:, o, :, :, 0, : h // 2] = (200 * front)[..., None, None]
        images[:, o, :, :, 1, h // 2:] = (200 * mazes)[..., None, None]
        images[:, o, :, :, 2] = 40 * o
    return images


def write_synthetic_doom_dir(directory, dataset, image_size: int, shard_size: int) -> str:
    """A ``jgppn.doom`` dataset directory (manifest + shards) of synthetic views."""
    os.makedirs(directory, exist_ok=True)
    num = {name: len(dataset.split(name)) for name in ("train", "valid", "test")}
    config = {"format": FORMAT, "mechanism": dataset.mechanism, "size": dataset.size,
              "seed": 0, "num": num, "image_size": image_size, "shard_size": shard_size,
              "wall_views": "inside", "textures": "fixed"}
    shards = {}
    for name in num:
        split, entries = dataset.split(name), []
        for k, start in enumerate(range(0, num[name], shard_size)):
            part = split.take(slice(start, start + shard_size))
            entries.append({"file": shard_name(name, k), "start": start,
                            "count": len(part), "complete": True})
            np.savez(os.path.join(directory, entries[-1]["file"]),
                     images=synthetic_views(part.mazes, image_size), mazes=part.mazes,
                     goal_maps=part.goal_maps, actions=part.actions)
        shards[name] = entries
    with open(os.path.join(directory, MANIFEST), "w") as handle:
        json.dump({"config": config, "shards": shards}, handle)
    open(os.path.join(directory, MAZES_FILE), "wb").close()  # not read by training
    return str(directory)


TINY_ENCODER = EncoderConfig(16, channels=(8, 8), features=16, design_channels=8)


def tiny_config(model="vin", mechanism="news", epochs=3, **kwargs) -> DoomTrainConfig:
    planner = PlannerConfig(model=model, mechanism=mechanism, k=4, f=3, l_h=8, l_q=8)
    return DoomTrainConfig(model=DoomModelConfig(planner, TINY_ENCODER), epochs=epochs,
                           batch_size=8, eval_batch_size=16, **kwargs)


# -------------------------------------------------------------------------------- shapes

@pytest.mark.parametrize(("size", "maps", "geometry"), [
    (64, (15, 6), (8, 4, 4, 2)), (32, (15, 6), (4, 2, 4, 2)), (16, (7, 3), (4, 2, 3, 2)),
    (48, (15, 6), (6, 3, 4, 2))])
def test_encoder_output_shapes(size, maps, geometry):
    config = EncoderConfig(size)
    assert config.geometry == geometry and config.feature_maps == maps
    encoder = ImageEncoder(config)
    x = jax.ShapeDtypeStruct((5, size, size, 3), jnp.float32)
    variables = jax.eval_shape(encoder.init, jax.random.key(0), x)
    assert jax.eval_shape(encoder.apply, variables, x).shape == (5, 256)
    conv2 = variables["params"]["linear"]["kernel"]
    assert conv2.shape == (maps[1] * maps[1] * 64, 256)


def test_encoder_parameter_count_at_64_by_hand():
    conv1 = 3 * 32 * 8 * 8 + 32
    conv2 = 32 * 64 * 4 * 4 + 64
    side = ((64 - 8) // 4 + 1 - 4) // 2 + 1  # 15 then 6
    linear = side * side * 64 * 256 + 256
    x = jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.float32)
    params = jax.eval_shape(ImageEncoder(EncoderConfig(64)).init, jax.random.key(0), x)
    assert count_params(params) == conv1 + conv2 + linear == 629_088


@pytest.mark.parametrize(("kernel", "stride", "padding"), [(8, 4, "VALID"), (4, 2, "VALID"),
                                                      (3, 2, "VALID"), (3, 1, "SAME")])
def test_matmul_convolutions_equal_lax_convolutions(kernel, stride, padding):
    rng = np.random.default_rng(kernel + stride)
    x = jnp.asarray(rng.normal(size=(3, 17 if padding == "SAME" else 32, 17, 5)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(kernel, kernel, 5, 6)), jnp.float32)
    want = conv_lax(x, w, stride, padding)
    got = jax.jit(lambda x, w: conv_same_matmul(x, w) if padding == "SAME"
                  else conv_valid_matmul(x, w, stride))(x, w)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-4)


def test_geometry_rejects_sizes_without_a_default():
    for size in (8, 24, 40, 63):
        with pytest.raises(ValueError, match="geometry"):
            default_geometry(size)
    with pytest.raises(ValueError, match="does not fit"):
        EncoderConfig(16, geometry=(8, 4, 4, 2))


@pytest.mark.parametrize(("mechanism", "num_a", "num_o"), [("news", 4, 1), ("diffdrive", 3, 4)])
def test_joint_model_and_design_head_shapes(mechanism, num_a, num_o):
    planner = PlannerConfig(model="gppn", mechanism=mechanism, k=3, f=3, l_h=8)
    model = make_doom_model(DoomModelConfig(planner, EncoderConfig(32)))
    images = jax.ShapeDtypeStruct((2, 4, 9, 9, 3, 32, 32), jnp.uint8)
    goals = jax.ShapeDtypeStruct((2, num_o, 9, 9), jnp.float32)
    params = jax.eval_shape(model.init, jax.random.key(0), images, goals)["params"]
    assert set(params) == {"encoder", "design", "planner"}
    assert params["design"]["conv1"]["kernel"].shape == (3, 3, 1024, 64)
    assert params["design"]["conv2"]["kernel"].shape == (3, 3, 64, 1)
    logits, design = jax.eval_shape(model.apply, {"params": params}, images, goals)
    assert logits.shape == (2, num_a, num_o, 9, 9) and design.shape == (2, 9, 9)
    # The planner's subtree is exactly a 2D planner's parameters.
    planner_params = jax.eval_shape(make_planner(planner).init, jax.random.key(0),
                                    jax.ShapeDtypeStruct((2, 9, 9), jnp.float32), goals)
    assert (jax.tree.structure(planner_params["params"])
            == jax.tree.structure(params["planner"]))


# ----------------------------------------------------------------------------- property

@pytest.fixture(scope="module")
def news_dataset():
    return build_dataset(0, "news", 7, 32, 16, 8, progress=False)


def test_perfect_design_gives_the_2d_planner_logits(news_dataset):
    split = news_dataset.train.take(slice(0, 4))
    config = DoomModelConfig(PlannerConfig(model="gppn", k=4, f=3, l_h=8), TINY_ENCODER)
    model = make_doom_model(config)
    images = jnp.asarray(synthetic_views(split.mazes, 16))
    mazes, goals = jnp.asarray(split.mazes), jnp.asarray(split.goal_maps)
    params = init_params(config, jax.random.key(3))
    planner = make_planner(config.planner)

    @jax.jit
    def both(params):
        forced, _ = model.apply({"params": params}, images, goals, design=mazes)
        predicted, design_logits = model.apply({"params": params}, images, goals)
        in_2d = planner.apply({"params": params["planner"]}, mazes, goals)
        on_prediction = planner.apply({"params": params["planner"]},
                                      jax.nn.sigmoid(design_logits), goals)
        return forced, in_2d, predicted, on_prediction

    forced, in_2d, predicted, on_prediction = both(params)
    np.testing.assert_array_equal(np.asarray(forced), np.asarray(in_2d))
    np.testing.assert_array_equal(np.asarray(predicted), np.asarray(on_prediction))
    assert not np.allclose(np.asarray(predicted), np.asarray(in_2d))  # an untrained head


def test_accuracy_and_bce_against_numpy():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(3, 5, 5)).astype(np.float32) * 3
    mazes = rng.integers(0, 2, size=(3, 5, 5)).astype(np.uint8)
    hits = [sum(int((logits[b, y, x] > 0) == (mazes[b, y, x] == 1))
                for y in range(5) for x in range(5)) for b in range(3)]
    np.testing.assert_allclose(np.asarray(design_accuracy(logits, mazes)),
                               np.array(hits) / 25, rtol=0, atol=1e-7)
    inner = [sum(int((logits[b, y, x] > 0) == (mazes[b, y, x] == 1))
                 for y in range(1, 4) for x in range(1, 4)) for b in range(3)]
    np.testing.assert_allclose(np.asarray(design_accuracy(logits, mazes, interior=True)),
                               np.array(inner) / 9, rtol=0, atol=1e-7)
    p = 1 / (1 + np.exp(-logits.astype(np.float64)))
    bce = -(mazes * np.log(p) + (1 - mazes) * np.log(1 - p)).mean()
    np.testing.assert_allclose(float(design_bce(logits, mazes)), bce, rtol=1e-5)


def test_config_round_trip():
    config = tiny_config("gppn", "moore", design_weight=0.5)
    assert config_from_dict(json.loads(json.dumps(config_to_dict(config)))) == config
    with pytest.raises(ValueError, match="design_weight"):
        tiny_config(design_weight=-1.0)


# ----------------------------------------------------------------------------- training

def test_training_on_synthetic_views_learns_and_resumes(news_dataset, tmp_path):
    """The per-epoch driver: loss falls and %Acc rises; a killed run resumes to the same
    history as an uninterrupted one; summary and checkpoints are written."""
    data_dir = write_synthetic_doom_dir(tmp_path / "data", news_dataset, 16, shard_size=16)
    config = tiny_config("vin", epochs=3)
    hparams = HParams(learning_rate=3e-3)

    with pytest.raises(Killed):
        fit_doom(config, data_dir, 0, tmp_path / "a", hparams, progress=False,
                 on_epoch=kill_after(1))
    # a run started before micro_batch existed resumes (its default is filled in)
    with open(tmp_path / "a" / "config.json") as handle:
        record = json.load(handle)
    del record["config"]["micro_batch"]
    with open(tmp_path / "a" / "config.json", "w") as handle:
        json.dump(record, handle)
    # ... and so does one whose history rows were written before SPL existed
    with open(tmp_path / "a" / "history.jsonl") as handle:
        old = [{k: v for k, v in json.loads(line).items()
                if k not in ("train_spl", "val_spl")} for line in handle]
    with open(tmp_path / "a" / "history.jsonl", "w") as handle:
        handle.writelines(json.dumps(r) + "\n" for r in old)
    resumed = fit_doom(config, data_dir, 0, tmp_path / "a", hparams, resume=True,
                       progress=False)
    whole = fit_doom(config, data_dir, 0, tmp_path / "b", hparams, progress=False)

    def history(run):
        with open(tmp_path / run / "history.jsonl") as handle:
            return [json.loads(line) for line in handle]

    rows = history("b")
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    for a, b in zip(history("a"), rows, strict=True):
        for name in ("train_loss", "val_loss", "val_acc", "val_opt", "val_spl"):
            if name in a or a["epoch"] > 1:  # the first epoch's row is from before SPL
                assert a[name] == pytest.approx(b[name], rel=1e-5, abs=1e-6)
    assert rows[-1]["train_loss"] < rows[0]["train_loss"]
    assert rows[-1]["train_design_loss"] < 0.8 * rows[0]["train_design_loss"]
    assert rows[-1]["val_acc"] > rows[0]["train_acc"] + 0.1
    for key in ("best_train", "best_val", "test"):
        for name in METRICS:
            assert resumed[f"{key}_{name}"] == pytest.approx(whole[f"{key}_{name}"], rel=1e-5,
                                                              abs=1e-6)
    assert 1 <= whole["best_epoch"] <= 3
    assert whole["best_val_opt"] == pytest.approx(max(r["val_opt"] for r in rows), abs=1e-6)
    assert whole["num_params"]["total"] == sum(
        v for k, v in whole["num_params"].items() if k != "total")
    assert os.path.isdir(tmp_path / "b" / "checkpoints")
    with pytest.raises(ValueError, match="already holds a run"):
        fit_doom(config, data_dir, 0, tmp_path / "b", hparams, progress=False)


def test_per_maze_metrics_are_the_2d_policy_metrics(news_dataset):
    """%Opt, %Suc and SPL of the 3D evaluator are jgppn.worlds.metrics' (tested against rollouts)
    of the greedy policy of the same logits."""
    split = news_dataset.valid
    batch = doom_split("news", synthetic_views(split.mazes, 16), split.mazes,
                       split.goal_maps, split.actions)
    config = tiny_config("vin")
    state = jit_init_state(config, jax.random.key(0), check_hparams(HParams()), batch)

    @jax.jit
    def evaluate(params, batch):
        logits, design_logits = forward(config, params, batch)
        return logits, per_maze_metrics(config, batch, logits, design_logits)

    logits, got = evaluate(state.params, batch)
    got = np.asarray(got)
    want = policy_metrics("news", split.mazes, split.goal_maps, actions_from_logits(logits))
    assert got.shape == (len(split), len(METRICS))
    for name, values in (("opt", want.optimal), ("suc", want.success), ("spl", want.spl)):
        np.testing.assert_allclose(got[:, METRICS.index(name)], values, atol=1e-6)


def test_micro_batches_give_the_whole_batch_updates(news_dataset):
    """A batch as micro-batches of 2 mazes: the same loss normalisation (policy over the
    whole batch's free states, whose count differs between micro-batches; design BCE over
    its cells), so the same updates to rounding."""
    split = news_dataset.train
    data = doom_split("news", synthetic_views(split.mazes[:16], 16), split.mazes[:16],
                      split.goal_maps[:16], split.actions[:16])
    order = jnp.arange(16).reshape(2, 8)
    hparams = check_hparams(HParams(learning_rate=3e-3))
    out = {}
    for micro in (8, 2):
        config = tiny_config("vin", mask_walls=True, micro_batch=micro)
        state = jit_init_state(config, jax.random.key(0), hparams, data)
        out[micro] = jit_train_steps(config, state.params, state.opt_state, hparams, data,
                                     order)
    params, _, per_batch = out[8]
    micro_params, _, micro_per_batch = out[2]
    np.testing.assert_allclose(micro_per_batch, per_batch, rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree.leaves(micro_params), jax.tree.leaves(params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert not np.allclose(jax.tree.leaves(params)[0],
                           jax.tree.leaves(state.params)[0])  # the updates did something


@pytest.mark.slow
def test_pure_train_matches_driver_and_streaming_runs(news_dataset, tmp_path):
    """make_train (one jit) gives the driver's history; streaming from shards trains too."""
    data_dir = write_synthetic_doom_dir(tmp_path / "data", news_dataset, 16, shard_size=8)
    config = tiny_config("gppn", epochs=2)
    hparams = HParams(learning_rate=3e-3)
    driver = fit_doom(config, data_dir, 1, tmp_path / "run", hparams, progress=False)
    data = DoomData(*(doom_split("news", synthetic_views(s.mazes, 16), s.mazes, s.goal_maps,
                                 s.actions)
                      for s in (news_dataset.train, news_dataset.valid, news_dataset.test)))
    _, history = make_train(config, data)(jax.random.key(1), hparams)
    with open(tmp_path / "run" / "history.jsonl") as handle:
        rows = [json.loads(line) for line in handle]
    np.testing.assert_allclose(np.asarray(history["val_opt"]), [r["val_opt"] for r in rows],
                               rtol=1e-5, atol=1e-6)
    assert float(history["test_acc"]) == pytest.approx(driver["test_acc"], abs=1e-5)
    streamed = fit_doom(config, data_dir, 1, tmp_path / "stream", hparams, progress=False,
                        stream_mazes=16)
    assert streamed["streamed"] and streamed["epochs_done"] == 2
    assert 0 <= streamed["test_opt"] <= 1


def test_smoke_preset_runs_end_to_end(tmp_path, monkeypatch):
    pytest.importorskip("vizdoom", reason="rendering the 3D dataset needs vizdoom")
    from experiments.paper import doom3d

    monkeypatch.chdir(tmp_path)  # ViZDoom writes _vizdoom.ini into the working directory
    assert doom3d.main(["--preset", "smoke", "--models", "vin", "--out", "res",
                        "--data-dir", "data", "--quiet", "--results", "results"]) == 0
    with open(tmp_path / "res" / "smoke.json") as handle:
        rows = json.load(handle)["rows"]
    # the report's layout, as the 2D tables write it, so experiments.report gathers it
    report_dir = tmp_path / "results" / "3d-results" / "smoke"
    result = json.loads((report_dir / "result.json").read_text())
    assert (result["experiment"], result["preset"]) == ("3d-results", "smoke")
    assert [c["ours"] for c in result["cells"]] == [r["ours"] for r in rows]
    assert (report_dir / "table.md").read_text() == (tmp_path / "res" / "smoke.md").read_text()
    from experiments import report

    assert report.main(["--out", str(tmp_path / "results")]) == 0
    assert "3D ViZDoom mazes" in (tmp_path / "results" / "REPORT.md").read_text()
    assert [(r["model"], r["mechanism"]) for r in rows] == [("vin", "news")]
    row = rows[0]
    assert row["f"] == 5 and row["epochs_done"] == 1
    for split in ("train", "val", "test"):
        for name in ("acc", "opt", "suc", "interior_acc"):
            assert 0 <= row["ours"][split][name] <= 1
    assert row["paper"]["val"]["acc"] == 81.5
    table = (tmp_path / "res" / "smoke.md").read_text()
    assert "| NEWS | VIN | 5 |" in table and "(81.5)" in table
    # A finished cell is cached: a second run trains nothing and gives the same row.
    assert doom3d.main(["--preset", "smoke", "--models", "vin", "--out", "res",
                        "--data-dir", "data", "--quiet"]) == 0
    with open(tmp_path / "res" / "smoke.json") as handle:
        assert json.load(handle)["rows"][0]["ours"] == row["ours"]
    # --epochs: a run of its own (smoke-e2), on the same rendered data, the preset's untouched
    renders = sorted(os.listdir(tmp_path / "data"))
    assert doom3d.main(["--preset", "smoke", "--models", "vin", "--out", "res",
                        "--data-dir", "data", "--quiet", "--epochs", "2"]) == 0
    assert sorted(os.listdir(tmp_path / "data")) == renders
    with open(tmp_path / "res" / "smoke-e2.json") as handle:
        longer = json.load(handle)
    assert longer["preset"]["epochs"] == 2 and longer["rows"][0]["epochs_done"] == 2
    history = (tmp_path / "res" / "smoke-e2" / "vin_news" / "history.jsonl").read_text()
    assert len(history.splitlines()) == 2
    assert "trained 2 epochs instead of the `smoke` preset's 1" in (
        tmp_path / "res" / "smoke-e2.md").read_text()
    with open(tmp_path / "res" / "smoke.json") as handle:
        assert json.load(handle)["rows"][0]["ours"] == row["ours"]


def test_epochs_override_names_its_own_preset_and_rejects_bad_values(capsys):
    from experiments.paper import doom3d

    cpu = doom3d.PRESETS["cpu"]
    longer = doom3d.with_epochs(cpu, 80)
    assert (longer.name, longer.epochs) == ("cpu-e80", 80)
    assert dataclasses.replace(longer, name="cpu", epochs=20, reduction=cpu.reduction) == cpu
    assert doom3d.with_epochs(cpu, 20) is cpu
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match=f"--epochs must be a positive integer, got {bad}"):
            doom3d.with_epochs(cpu, bad)
    assert doom3d.main(["--preset", "smoke", "--epochs", "0"]) == 2
    assert "--epochs must be a positive integer, got 0" in capsys.readouterr().err


def test_paper_f_choices():
    from experiments.paper import doom3d

    chosen = {(m, k): doom3d.best_f(m, k) for m in doom3d.MODELS for k in doom3d.MECHANISMS}
    assert chosen == {("vin", "news"): 5, ("vin", "moore"): 5, ("vin", "diffdrive"): 3,
                      ("gppn", "news"): 7, ("gppn", "moore"): 9, ("gppn", "diffdrive"): 9}
