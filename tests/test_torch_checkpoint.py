"""jgppn.weights.torch_checkpoint: the authors' PyTorch state_dicts as jgppn parameters,
and back.

The fixtures ``tests/fixtures/authors_{vin,gppn}_{news,diffdrive}.npz`` were made once by
running the authors' own VIN / GPPN modules (github.com/lileee/gated-path-planning-networks,
commit df010fc26667f2b4f0dbbcc0d3d528d4ae6efeb1, torch 2.13.0 CPU, seeded init) with

    .venv/bin/python tests/fixtures/make_authors_fixture.py \
        /work/.mirror/lileee+gated-path-planning-networks/repo/.git

(the argument: a checkout or git directory of their repository). Each holds the module's
state_dict arrays under its key names, the inputs (their ``forward(map_design [B,1,S,S],
goal_map [B,O,S,S])``) and their output logits ``[B,A,O,S,S]`` (policy channel ``o·A + a``
viewed as [B,O,A,S,S], then axes 1 and 2 swapped); see that script. None of these tests
needs torch; ``test_pth_round_trip`` is an extra beside the ``.npz`` tests, run when torch is
installed.
"""

from __future__ import annotations

import json
import os
import re
import sys

import numpy as np
import pytest

from experiments import evaluate
from jgppn.models import PlannerConfig, make_planner
from jgppn.weights.torch_checkpoint import (
    StateDictError,
    load_params,
    params_from_state_dict,
    read_state_dict,
    state_dict_from_params,
    write_state_dict,
)
from jgppn.worlds.data import build_dataset, save_dataset
from tests.reference import rollout_metrics

FIXTURE_DIR = os.path.join(os.path.dirname(__file__), "fixtures")
FIXTURES = ("vin_news", "vin_diffdrive", "gppn_news", "gppn_diffdrive")


def _fixture(name: str):
    """(PlannerConfig, state_dict in the authors' key order, the npz archive's arrays)."""
    with np.load(os.path.join(FIXTURE_DIR, f"authors_{name}.npz")) as archive:
        arrays = {key: archive[key] for key in archive.files}
    meta = json.loads(str(arrays["meta"]))
    config = PlannerConfig(model=meta["model"], mechanism=meta["mechanism"], k=meta["k"],
                           f=meta["f"], l_h=meta["l_h"], l_q=meta["l_q"])
    assert (config.num_actions, config.num_orientations) == (meta["num_actions"],
                                                            meta["num_orientations"])
    state = {key: arrays[key] for key in meta["state_dict_keys"]}
    return config, state, arrays


@pytest.mark.parametrize("name", FIXTURES)
def test_logits_equal_the_authors(name):
    config, state, arrays = _fixture(name)
    params = params_from_state_dict(state, config)
    logits, mid = make_planner(config).apply(
        {"params": params}, arrays["input_maze"], arrays["input_goal_map"],
        return_intermediates=True)
    np.testing.assert_allclose(np.asarray(logits), arrays["output_logits"], rtol=0, atol=1e-5)
    if config.model == "vin":  # their third output: the last value map [B,O,S,S]
        np.testing.assert_allclose(np.asarray(mid["v"][-1]), arrays["output_v"], rtol=0,
                                   atol=1e-5)
    else:  # their fourth: the last hidden map [B,l_h,S,S]
        np.testing.assert_allclose(np.asarray(mid["h"][-1]).transpose(0, 3, 1, 2),
                                   arrays["output_hk"], rtol=0, atol=1e-5)


@pytest.mark.parametrize("name", ("vin_diffdrive", "gppn_diffdrive"))
def test_layouts_by_hand(name):
    """Every converted entry read back index by index, from the layouts written out."""
    config, state, _ = _fixture(name)
    params = params_from_state_dict(state, config)
    a_n, o_n = config.num_actions, config.num_orientations
    policy, torch_policy = params["policy"]["kernel"], state["policy.weight"]
    for a in range(a_n):
        for o in range(o_n):  # jgppn channel a·O + o is their channel o·A + a
            np.testing.assert_array_equal(policy[0, 0, :, a * o_n + o],
                                          torch_policy[o * a_n + a, :, 0, 0])
    stem = "h" if config.model == "vin" else "hid"
    kernel, torch_kernel = params[stem]["kernel"], state[f"{stem}.weight"]
    for u, v, i, c in np.ndindex(kernel.shape):  # HWIO against [C_out, C_in, F, F]
        assert kernel[u, v, i, c] == torch_kernel[c, i, u, v]
    if config.model == "gppn":
        lstm = params["lstm"]
        for g in range(4 * config.l_h):  # gate order (i, f, g, o) on both sides
            assert lstm["w_ih"][0, g] == state["lstm.weight_ih"][g, 0]
            assert lstm["b_ih"][g] == state["lstm.bias_ih"][g]
            assert lstm["b_hh"][g] == state["lstm.bias_hh"][g]
            for j in range(config.l_h):
                assert lstm["w_hh"][j, g] == state["lstm.weight_hh"][g, j]
        assert params["conv_x"]["kernel"].shape == (config.f, config.f, config.l_h, 1)
    else:  # q channels o·l_q + j on both sides: only the conv layout changes
        for u, v, i, c in np.ndindex(params["q"].shape):
            assert params["q"][u, v, i, c] == state["q.weight"][c, i, u, v]
            assert params["w"][u, v, i, c] == state["w"][c, i, u, v]


@pytest.mark.parametrize("name", FIXTURES)
def test_state_dict_round_trip(name):
    config, state, _ = _fixture(name)
    back = state_dict_from_params(params_from_state_dict(state, config), config)
    assert list(back) == list(state)  # their state_dict() order
    for key, value in state.items():
        assert back[key].dtype == np.float32
        np.testing.assert_array_equal(back[key], value)


@pytest.mark.parametrize("model", ("vin", "gppn"))
@pytest.mark.parametrize("mechanism", ("news", "moore", "diffdrive"))
def test_params_round_trip_is_the_identity(model, mechanism):
    import jax

    config = PlannerConfig(model=model, mechanism=mechanism, k=3, f=3, l_h=5, l_q=4)
    o = config.num_orientations
    shapes = jax.eval_shape(lambda: make_planner(config).init(
        jax.random.key(0), np.zeros((1, 5, 5)), np.zeros((1, o, 5, 5)))["params"])
    rng = np.random.default_rng(0)  # distinct values everywhere (VIN's init has w = 0)
    params = jax.tree.map(lambda s: rng.standard_normal(s.shape).astype(np.float32), shapes)
    back = params_from_state_dict(state_dict_from_params(params, config), config)
    assert jax.tree.structure(back) == jax.tree.structure(jax.tree.map(np.asarray, params))
    for got, want in zip(jax.tree.leaves(back), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(got, want)


def test_errors_name_the_key_and_shapes():
    config, state, _ = _fixture("gppn_diffdrive")
    missing = {k: v for k, v in state.items() if k != "lstm.bias_hh"}
    with pytest.raises(StateDictError, match=r"'lstm.bias_hh' \(expected shape \(32,\)\)"):
        params_from_state_dict(missing, config)
    extra = {**state, "sm.weight": np.zeros((3, 2), np.float32)}
    with pytest.raises(StateDictError, match=r"unexpected 'sm.weight' \(shape \(3, 2\)\)"):
        params_from_state_dict(extra, config)
    bad = {**state, "conv.weight": np.zeros((1, 8, 3, 3), np.float32)}
    with pytest.raises(StateDictError, match=r"'conv.weight'\] has shape \(1, 8, 3, 3\), "
                                             r"expected \(1, 8, 5, 5\)"):
        params_from_state_dict(bad, config)
    with pytest.raises(StateDictError, match=r"'hid.weight'\] has shape \(8, 5, 3, 3\), "
                                             r"expected \(16, 5, 3, 3\) for .* l_h=16"):
        params_from_state_dict(state, PlannerConfig(**{**_kwargs(config), "l_h": 16}))
    ints = {**state, "hid.bias": np.zeros(8, np.int64)}
    with pytest.raises(StateDictError, match=r"'hid.bias'\] holds int64"):
        params_from_state_dict(ints, config)
    params = params_from_state_dict(state, config)
    params["policy"]["kernel"] = params["policy"]["kernel"][..., :4]
    with pytest.raises(StateDictError, match=r"params\['policy/kernel'\] has shape "
                                             r"\(1, 1, 8, 4\), expected \(1, 1, 8, 12\)"):
        state_dict_from_params(params, config)
    del params["policy"]
    with pytest.raises(StateDictError, match=r"'policy/kernel' \(expected shape"):
        state_dict_from_params(params, config)
    for other in ({"gppn_gate": "full"}, {"model": "hypervin"}):
        with pytest.raises(StateDictError, match="authors'"):
            params_from_state_dict(state, PlannerConfig(**{**_kwargs(config), **other}))


def _kwargs(config: PlannerConfig) -> dict:
    return dict(model=config.model, mechanism=config.mechanism, k=config.k, f=config.f,
                l_h=config.l_h, l_q=config.l_q)


def test_npz_files_and_their_errors(tmp_path):
    config, state, _ = _fixture("vin_diffdrive")
    path = tmp_path / "vin.npz"
    write_state_dict(path, state)
    read = read_state_dict(path)
    assert list(read) == list(state)
    for key, value in state.items():
        np.testing.assert_array_equal(read[key], value)
    params = load_params(path, config)
    np.testing.assert_array_equal(params["q"], params_from_state_dict(state, config)["q"])
    with pytest.raises(StateDictError,
                       match=r"vin\.npz: state_dict\['w'\] has shape \(24, 4, 3, 3\)"):
        load_params(path, PlannerConfig(**{**_kwargs(config), "f": 5}))
    with pytest.raises(StateDictError, match="no such checkpoint file"):
        read_state_dict(tmp_path / "absent.npz")
    with pytest.raises(StateDictError, match="unknown checkpoint key 'best'"):
        read_state_dict(path, key="best")


def test_pth_without_torch_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch then raises ImportError
    path = tmp_path / "planner.final.pth"
    path.write_bytes(b"")
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'jgppn\[torch\]'"):
        read_state_dict(path)
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'jgppn\[torch\]'"):
        write_state_dict(tmp_path / "out.pth", {"w": np.zeros(2, np.float32)})


def _reference_results(config, params, split):
    """Mean loss, %Opt and %Suc over mazes by plain numpy / explicit rollouts."""
    logits = np.asarray(make_planner(config).apply({"params": params}, split.mazes,
                                                   split.goal_maps), np.float64)
    losses, opts, sucs = [], [], []
    for i in range(len(split)):
        lg = logits[i]  # [A,O,S,S]
        top = lg.max(axis=0)
        lse = top + np.log(np.exp(lg - top).sum(axis=0))
        picked = np.take_along_axis(lg, split.actions[i][None].astype(np.int64), 0)[0]
        losses.append(float((lse - picked).mean()))
        goal = tuple(int(v) for v in np.argwhere(split.goal_maps[i] == 1)[0])
        opt, suc = rollout_metrics(config.mechanism, split.mazes[i], goal, lg.argmax(axis=0))
        opts.append(opt)
        sucs.append(suc)
    return float(np.mean(losses)), float(np.mean(opts)), float(np.mean(sucs))


def test_cli_evaluates_a_state_dict(tmp_path, capsys):
    config, state, _ = _fixture("gppn_diffdrive")
    # equal splits: one compiled evaluation serves all three
    dataset = build_dataset(0, "diffdrive", 7, 3, 3, 3, batch_size=16, progress=False)
    data, checkpoint = tmp_path / "dd7.npz", tmp_path / "authors.npz"
    save_dataset(dataset, data)
    write_state_dict(checkpoint, state)
    argv = ["--torch-checkpoint", str(checkpoint), "--model", "gppn", "--mechanism",
            "diffdrive", "--k", str(config.k), "--f", str(config.f), "--l-h",
            str(config.l_h), "--data", str(data)]
    assert evaluate.main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4
    results = json.loads(lines[-1])
    assert results["checkpoint"] == str(checkpoint) and results["data"] == str(data)
    params = params_from_state_dict(state, config)
    for name, line in zip(("train", "valid", "test"), lines[:3], strict=True):
        loss, opt, suc = _reference_results(config, params, dataset.split(name))
        r = results[name]
        assert r["mazes"] == len(dataset.split(name))
        assert r["loss"] == pytest.approx(loss, abs=1e-5)
        assert r["opt"] == pytest.approx(opt, abs=1e-6)
        assert r["suc"] == pytest.approx(suc, abs=1e-6)
        match = re.match(rf"{name}\s+%Opt\s+([\d.]+)\s+%Suc\s+([\d.]+)\s", line)
        assert match, line
        assert float(match[1]) == pytest.approx(100 * opt, abs=0.006)
        assert float(match[2]) == pytest.approx(100 * suc, abs=0.006)


def test_cli_refuses_mixed_or_missing_arguments(tmp_path, capsys):
    checkpoint = tmp_path / "authors.npz"
    assert evaluate.main(["--torch-checkpoint", str(checkpoint), "--model", "gppn",
                          "--mechanism", "news", "--k", "5", "--f", "5"]) == 2
    assert "--data" in capsys.readouterr().err
    assert evaluate.main(["--torch-checkpoint", str(checkpoint), "--mechanism", "news",
                          "--k", "5", "--f", "5", "--data", "d.npz"]) == 2
    assert "--model" in capsys.readouterr().err
    assert evaluate.main(["runs/x", "--torch-checkpoint", str(checkpoint)]) == 2
    assert "not both" in capsys.readouterr().err
    assert evaluate.main(["runs/x", "--model", "gppn"]) == 2
    assert "--torch-checkpoint" in capsys.readouterr().err


def test_pth_round_trip(tmp_path):
    """Extra beside the .npz tests (they always run): the .pth form, when torch is there."""
    torch = pytest.importorskip("torch")
    config, state, _ = _fixture("gppn_diffdrive")
    path = tmp_path / "gppn.pth"
    write_state_dict(path, state)
    saved = torch.load(path, weights_only=True)
    assert set(saved) == {"model", "best_model"}
    for key in ("best_model", "model"):
        read = read_state_dict(path, key)
        assert list(read) == list(state)
        for name, value in state.items():
            np.testing.assert_array_equal(read[name], value)
    # the authors' form: two state_dicts and curves of numpy floats (their train.py)
    other = {k: torch.from_numpy(v + 1.0) for k, v in state.items()}
    theirs = tmp_path / "planner.final.pth"
    torch.save({"model": other, "best_model": {k: torch.from_numpy(v) for k, v in
                                               state.items()},
                "v_total_optimal": [np.float64(0.5)], "t_final_loss": np.float64(0.1)}, theirs)
    best = load_params(theirs, config)
    last = load_params(theirs, config, key="model")
    np.testing.assert_array_equal(best["lstm"]["w_hh"], state["lstm.weight_hh"].T)
    np.testing.assert_array_equal(last["lstm"]["w_hh"], state["lstm.weight_hh"].T + 1.0)
    torch.save({"best_model": other, "extra": _NotAllowed()}, tmp_path / "odd.pth")
    with pytest.raises(StateDictError, match="_NotAllowed"):
        read_state_dict(tmp_path / "odd.pth")
    torch.save({"curves": [1.0]}, tmp_path / "nokey.pth")
    with pytest.raises(StateDictError, match=r"no 'best_model' entry \(it holds \['curves'\]"):
        read_state_dict(tmp_path / "nokey.pth")


class _NotAllowed:
    """A pickled object that is no tensor, number or numpy scalar."""
