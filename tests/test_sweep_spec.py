"""The sweep spec's format: a grid over a base TrainConfig, flat (format 1) files still read."""

import dataclasses
import json
import os
import re

import pytest

from experiments import sweep as sweep_cli
from experiments.paper import seed_sensitivity as seed_cli
from jgppn.analysis import reproduce as rp
from jgppn.io.fileio import write_json
from jgppn.models import PlannerConfig
from jgppn.sweeps import sweep as sweep_lib
from jgppn.sweeps import sweep_spec
from jgppn.sweeps.sweep_spec import DataSpec, SweepSpec, SweepSpecError
from jgppn.train.run import config_from_dict
from jgppn.train.training import HParams, TrainConfig

LEGACY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fixtures", "legacy_specs")
NAMES = ("default", "per_model", "static")
# The fixture specs, as the new code writes them by hand.
NESTED = {
    "default": {},
    "per_model": {
        "name": "per-model",
        "grid": {"model": ["vin", "gppn"], "mechanism": ["news", "diffdrive"], "size": [7, 9],
                 "k": {"vin": [5, 10], "gppn": [5]}, "f": {"vin": [3, 5], "gppn": [7]},
                 "l_h": [16], "l_q": [8, 16], "seed": [0, 1, 2],
                 "learning_rate": [1e-3, 5e-3]}},
    "static": {
        "name": "static",
        "base": {"epochs": 3, "batch_size": 16, "optimizer": "adam", "mask_walls": True,
                 "eval_batch_size": 64, "micro_batch": 4,
                 "planner": {"k": 4, "f": 3, "l_h": 16, "gppn_gate": "full",
                             "dtype": "bfloat16", "unroll": 2}},
        "grid": {"model": ["hypervin", "gppn"], "l_q": [4, 8], "seed": [3, 7],
                 "max_grad_norm": [10, 40], "rmsprop_decay": [0.9], "rmsprop_eps": [1e-8]},
        "data": {"path": "mazes/{mechanism}_{size}.npz", "train_size": 100, "valid_size": 20,
                 "test_size": 30, "seed": 7, "dir": "cache"}},
}


def _legacy(name: str):
    with open(os.path.join(LEGACY, f"{name}.spec.json")) as handle:
        raw = json.load(handle)
    with open(os.path.join(LEGACY, f"{name}.expected.json")) as handle:
        return raw, json.load(handle)


# ------------------------------------------------------------------------------ legacy files


@pytest.mark.parametrize("name", NAMES)
def test_legacy_files_give_the_groups_runs_and_configs_they_gave(name, tmp_path):
    """A flat spec.json written by the code of commit 64af923 reads to the same groups (names
    and order), runs, train configs and reproduce key; it equals the spec written anew, so its
    sweep directory resumes; its flat form is the file itself."""
    raw, expected = _legacy(name)
    spec = SweepSpec.from_file(os.path.join(LEGACY, f"{name}.spec.json"))
    groups = spec.groups()
    assert [{"name": g.name, **g.as_dict()} for g in groups] == expected["groups"]
    assert spec.runs() == expected["runs"]
    # fields added to the configs since then read as their defaults (config_from_dict)
    assert [dataclasses.asdict(spec.train_config(g)) for g in groups] == [
        dataclasses.asdict(config_from_dict(c)) for c in expected["train_configs"]]
    assert rp.spec_key(spec) == expected["spec_key"]
    assert spec.flat_dict() == raw
    assert spec == SweepSpec.from_dict(NESTED[name]) == SweepSpec.from_dict(spec.to_dict())

    out = tmp_path / "sweep"
    out.mkdir()
    (out / "spec.json").write_text(json.dumps(raw))
    sweep_lib._check_spec_file(str(out), SweepSpec.from_dict(NESTED[name]), resume=True)
    with pytest.raises(sweep_lib.SweepError, match="base.epochs"):
        sweep_lib._check_spec_file(str(out), spec.replace(epochs=spec.base.epochs + 1),
                                   resume=True)


@pytest.mark.parametrize("raw, match", [
    ({"modles": ["vin"]}, "unknown key.*modles"),
    ({"ks": []}, "ks=\\[\\]: empty grid"),
    ({"fs": [3, 4]}, "fs=\\[3, 4\\]: f must be odd"),
    ({"fs": {"vin": [3]}}, "fs=.*models \\['vin'\\] are not in the model axis"),
    ({"models": ["vin", "gppn"], "ks": {"vin": [3], "gppn": [0]}}, "ks\\['gppn'\\]=\\[0\\]"),
    ({"seeds": 0}, "seeds=0: a seed count must be >= 1"),
    ({"seeds": [1, 1]}, "seeds=\\[1, 1\\]: duplicate values"),
    ({"learning_rates": [-1e-3]}, "learning_rates=.*out of range"),
    ({"epochs": 0}, "epochs=0: must be an integer >= 1"),
    ({"gppn_gate": "half"}, "gppn_gate='half'"),
    ({"mask_walls": 1}, "mask_walls=1: must be true or false"),
    ({"train_size": 8}, "train_size=8: must be an integer >= 32"),
    ({"data": "x_{nope}.npz"}, "data='x_\\{nope\\}.npz': only \\{mechanism\\} and \\{size\\}"),
    ({"data_dir": ""}, "data_dir='': must be a directory name"),
])
def test_flat_errors_name_the_flat_key(raw, match):
    with pytest.raises(SweepSpecError, match=match):
        SweepSpec.from_dict(raw)
    with pytest.raises(SweepSpecError, match=match):
        SweepSpec().replace(**raw)


def test_flat_names_work_as_attributes_and_in_replace():
    spec = SweepSpec().replace(models=["vin", "gppn"], ks={"vin": [5], "gppn": [7]}, seeds=3,
                               epochs=2, gppn_gate="full", train_size=64, data_dir="x",
                               data_seed=4, data="d_{size}.npz", remat=2)
    assert spec.models == ("vin", "gppn") and spec.ks == {"vin": (5,), "gppn": (7,)}
    assert spec.seeds == (0, 1, 2) and spec.epochs == 2 and spec.gppn_gate == "full"
    assert spec.train_size == spec.data.train_size == 64 and spec.data_dir == "x"
    assert spec.data_seed == 4 and spec.data.path == "d_{size}.npz"
    assert spec.train_config(spec.groups()[0]).planner.remat == 2
    # settings added since format 1 appear in the flat form only when set
    assert spec.flat_dict()["remat"] == 2 and "remat" not in SweepSpec().flat_dict()
    assert set(SweepSpec().flat_dict()) == sweep_spec.FORMAT_1_KEYS
    with pytest.raises(AttributeError):
        spec.no_such_setting  # noqa: B018


# ------------------------------------------------------------------------------ the new form


def test_module_doc_example_reads_and_shows_the_grid():
    text = sweep_spec.__doc__
    example = text[text.index("    {\n"):text.index("\n    }\n") + 6]
    spec = SweepSpec.from_dict(json.loads(example))
    assert [g.name for g in spec.groups()] == [
        "vin-news-15x15-k10-f5-lh150-lq600", "vin-news-15x15-k20-f5-lh150-lq600",
        "gppn-news-15x15-k10-f9-lh150", "gppn-news-15x15-k20-f9-lh150"]
    assert len(spec.runs()) == 6 and [r["seed"] for r in spec.runs()[:3]] == [0, 1, 2]


def test_axes_default_to_the_base_hparams_and_data():
    spec = SweepSpec(base=TrainConfig(planner=PlannerConfig(model="vin", k=10, l_q=32)),
                     data=DataSpec(size=9))
    (group,) = spec.groups()
    assert (group.model, group.k, group.l_q, group.size) == ("vin", 10, 32, 9)
    assert spec.runs() == [{**HParams()._asdict(), "seed": 0}]
    assert spec.grid["k"] == (10,) and spec.grid["learning_rate"] == (HParams().learning_rate,)
    assert spec == SweepSpec.from_dict({"grid": {"model": ["vin"], "k": [10], "l_q": [32],
                                                 "size": [9]}})


def test_grid_overrides_the_base_and_the_base_shows_the_first_group():
    base = TrainConfig(planner=PlannerConfig(k=5, impl="conv"), epochs=3)
    spec = SweepSpec(base=base, grid={"k": [10, 20], "size": [7, 9]})
    assert [g.k for g in spec.groups()] == [10, 20, 10, 20]
    assert spec.base == spec.train_config(spec.groups()[0])
    assert spec.base.planner.k == 10 and spec.data.size == 7
    assert all(spec.train_config(g).planner.impl == "conv" and spec.train_config(g).epochs == 3
               for g in spec.groups())


def test_every_config_field_is_a_setting():
    """Each TrainConfig / PlannerConfig field that is not an axis reads and writes in base."""
    changed = {"remat": 1, "impl": "conv", "unroll": 2, "dtype": "bfloat16",
               "gppn_gate": "full", "epochs": 3, "batch_size": 8, "optimizer": "sgd",
               "mask_walls": True, "eval_batch_size": 16, "micro_batch": 2, "hyper_kernel": 1,
               "group": "c4", "highway_loss": True, "highway_interval": 5}
    planner_fields = {f.name for f in dataclasses.fields(PlannerConfig)}
    fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"planner"}
    fields |= planner_fields - set(sweep_spec.PLANNER_AXES)
    # a field added to the configs: add a value here (equivariant_head needs a symmetric
    # model, so it is checked on its own below)
    assert fields == set(changed) | {"equivariant_head"}
    head = SweepSpec.from_dict({"base": {"planner": {"model": "symvin",
                                                    "equivariant_head": True}}})
    assert head.train_config(head.groups()[0]).planner.equivariant_head is True
    assert SweepSpec.from_dict(json.loads(json.dumps(head.to_dict()))) == head
    for name, value in changed.items():
        where = {"planner": {name: value}} if name in planner_fields else {name: value}
        spec = SweepSpec.from_dict({"base": where})
        config = spec.train_config(spec.groups()[0])
        got = getattr(config.planner if name in planner_fields else config, name)
        assert got == value, name
        assert SweepSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
        assert SweepSpec().replace(**{name: value}) == spec
        assert SweepSpec().replace(base=where) == spec


def test_to_dict_is_complete_and_reads_back_from_a_file(tmp_path):
    spec = SweepSpec.from_dict(NESTED["per_model"])
    raw = spec.to_dict()
    assert list(raw) == ["format", "name", "base", "grid", "data"]
    assert list(raw["grid"]) == list(sweep_spec.AXES)
    assert "k" not in raw["base"]["planner"] and "size" not in raw["data"]
    assert set(raw["base"]) == {f.name for f in dataclasses.fields(TrainConfig)}
    write_json(tmp_path / "spec.json", raw)
    assert SweepSpec.from_file(tmp_path / "spec.json") == spec
    (tmp_path / "bad.json").write_text(json.dumps({"grid": {"k": [0]}}))
    with pytest.raises(SweepSpecError, match=re.escape(str(tmp_path / "bad.json")) +
                       ": sweep spec: grid.k=\\[0\\]"):
        SweepSpec.from_file(tmp_path / "bad.json")


def test_replace_merges_each_part():
    spec = SweepSpec.from_dict(NESTED["static"])
    assert spec.replace(name="other").name == "other"
    assert spec.replace(base={"epochs": 9}).base.epochs == 9
    assert spec.replace(base={"planner": {"remat": 2}}).base.planner.gppn_gate == "full"
    # a TrainConfig replaces the base, the grid keeps its axes
    swapped = spec.replace(base=TrainConfig(epochs=4))
    assert swapped.base.epochs == 4 and swapped.grid == spec.grid
    # a planner axis set through the base becomes that axis's one value
    assert spec.replace(base={"planner": {"l_q": 12}}).grid["l_q"] == (12,)
    assert spec.replace(grid={"l_q": [2]}).grid["l_q"] == (2,)
    assert spec.replace(data={"seed": 1}).data.path == spec.data.path
    assert spec.replace(data={"size": 9}).grid["size"] == (9,)
    assert spec.replace(data=DataSpec(train_size=64)).data.path is None
    with pytest.raises(SweepSpecError, match="unknown key.*'nope'"):
        spec.replace(nope=1)
    with pytest.raises(SweepSpecError, match="grid: unknown|unknown key.*'kk'"):
        spec.replace(grid={"kk": [1]})


def test_sweep_command_set_flag_reaches_any_setting(tmp_path):
    parser = sweep_cli.argparse.ArgumentParser()
    parser.add_argument("spec", nargs="?")
    sweep_cli.add_spec_flags(parser)
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(NESTED["per_model"]))
    args = parser.parse_args([str(path), "--epochs", "3", "--set", "base.planner.remat=2",
                              "--set", "grid.l_h=[4,8]", "--set", "data.dir=cache",
                              "--set", "base.planner.impl=conv"])
    spec = sweep_cli.spec_from_args(args, sweep_cli.spec_changes_from_args(args))
    assert spec.base.epochs == 3 and spec.base.planner.remat == 2
    assert spec.base.planner.impl == "conv" and spec.grid["l_h"] == (4, 8)
    assert spec.data.dir == "cache" and spec.name == "per-model"
    with pytest.raises(sweep_cli.FlagError, match="--set: expected KEY=VALUE"):
        sweep_cli.parse_set("base.epochs")


# ------------------------------------------------------------------------------ presets


def test_seed_presets_are_reproduces_scales_where_they_share_a_name():
    """``smoke``, ``cpu`` and ``paper`` of the seed study are reproduce's scales of those names,
    changed only where documented; the old 15x15 ``cpu`` setting is ``cpu-15x15``."""
    own = {"smoke": {"seeds"}, "cpu": {"seeds", "eval_batch_size"},
           "paper": {"train_size", "valid_size", "test_size", "seeds", "ks", "fs"}}
    for name, changed in own.items():
        scale = rp.SCALES[name]
        preset = seed_cli.PRESETS[name]
        for key in ("size", "train_size", "valid_size", "test_size", "l_h", "l_q", "epochs",
                    "batch_size", "eval_batch_size"):
            if key not in changed:
                assert preset[key] == getattr(scale, key), (name, key)
    assert seed_cli.PRESETS["cpu"]["ks"] == "5,10,15"
    assert seed_cli.PRESETS["cpu-15x15"] == dict(
        size=15, train_size=1000, valid_size=200, test_size=200, l_h=32, l_q=64, epochs=8,
        seeds=4, ks="5,10", fs="best", batch_size=32, eval_batch_size=100)
    assert seed_cli.PRESETS["paper"]["train_size"] == 100000  # Table 5's data
