"""jgppn.io.configio (one serialiser with a format version) and the flags jgppn.cli.cli
generates."""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax.numpy as jnp
import pytest

from jgppn.cli import cli
from jgppn.doom import fit as doom_fit
from jgppn.doom.model import DoomModelConfig, EncoderConfig
from jgppn.doom.training import DoomTrainConfig
from jgppn.io import configio
from jgppn.io.configio import ConfigError, from_dict, from_record, to_dict, to_record
from jgppn.models import PlannerConfig
from jgppn.train.run import RunError, config_from_dict, config_to_dict
from jgppn.train.training import HParams, TrainConfig

CONFIG = TrainConfig(planner=PlannerConfig(model="vin", mechanism="moore", k=7, f=5, l_h=12,
                                           l_q=6, gppn_gate="full", remat=-1, impl="conv",
                                           hyper_kernel=1),
                     epochs=3, batch_size=8, optimizer="adam", mask_walls=True,
                     eval_batch_size=16, micro_batch=4)
DOOM = DoomTrainConfig(model=DoomModelConfig(PlannerConfig(model="gppn", k=4, f=3, l_h=8),
                                             EncoderConfig(32, channels=(8, 16), features=16,
                                                           geometry=(4, 2, 3, 2))),
                       epochs=2, design_weight=0.5)


def json_round_trip(raw: dict) -> dict:
    return json.loads(json.dumps(raw))


# ----------------------------------------------------------------------------- to / from


def test_to_dict_is_plain_json_types():
    raw = to_dict(DOOM)
    assert raw["model"]["encoder"]["channels"] == [8, 16]
    assert raw["model"]["encoder"]["geometry"] == [4, 2, 3, 2]
    assert raw["model"]["planner"] == dataclasses.asdict(DOOM.model.planner)
    assert json_round_trip(raw) == raw
    assert list(to_dict(CONFIG)) == [f.name for f in dataclasses.fields(TrainConfig)]
    assert to_dict(HParams(jnp.float32(0.5), 2.0)) == {
        "learning_rate": 0.5, "max_grad_norm": 2.0, "rmsprop_decay": 0.99,
        "rmsprop_eps": 1e-6}
    with pytest.raises(TypeError, match="dataclass or NamedTuple"):
        to_dict({"a": 1})


@pytest.mark.parametrize("value", [CONFIG, TrainConfig(), DOOM, DoomTrainConfig(),
                                   HParams(3e-3, 10.0, 0.9, 1e-8), EncoderConfig(16)])
def test_round_trip_through_json(value):
    assert from_dict(type(value), json_round_trip(to_dict(value))) == value
    assert from_record(type(value), json_round_trip(to_record(value))) == value


def test_lists_become_tuples_and_nested_configs_are_rebuilt():
    loaded = from_dict(DoomTrainConfig, json_round_trip(to_dict(DOOM)))
    assert isinstance(loaded.model, DoomModelConfig)
    assert isinstance(loaded.model.planner, PlannerConfig)
    assert loaded.model.encoder.geometry == (4, 2, 3, 2)
    assert isinstance(loaded.model.encoder.channels, tuple)
    assert from_dict(EncoderConfig, {"image_size": 16, "geometry": None}).geometry == (4, 2,
                                                                                     3, 2)


def test_missing_fields_take_their_defaults_at_every_depth():
    assert from_dict(TrainConfig, {}) == TrainConfig()
    assert from_dict(TrainConfig, {"epochs": 2, "planner": {"k": 5}}) == TrainConfig(
        planner=PlannerConfig(k=5), epochs=2)
    assert from_dict(DoomTrainConfig, {"model": {"encoder": {"image_size": 32}}}) == (
        DoomTrainConfig(model=DoomModelConfig(encoder=EncoderConfig(32))))
    assert from_dict(HParams, {"rmsprop_eps": 1e-8}) == HParams(rmsprop_eps=1e-8)


def test_unknown_fields_are_one_error_naming_each_with_its_class():
    raw = {"planner": {"k": 5, "kk": 1}, "epoch": 2}
    with pytest.raises(ConfigError) as err:
        from_dict(TrainConfig, raw)
    assert str(err.value) == ("unknown configuration fields ['planner.kk (PlannerConfig)', "
                              "'epoch (TrainConfig)']")
    with pytest.raises(RunError, match=r"planner\.kk \(PlannerConfig\).*epoch \(TrainConfig\)"):
        config_from_dict(raw)
    with pytest.raises(RunError, match=r"model\.encoder\.size \(EncoderConfig\)"):
        doom_fit.config_from_dict({"model": {"encoder": {"size": 3}}})
    with pytest.raises(ConfigError, match=r"'lr \(HParams\)'"):
        from_dict(HParams, {"lr": 1.0})


def test_bad_shapes_and_values_are_named():
    with pytest.raises(ConfigError, match=r"planner must be a mapping of PlannerConfig "
                                          r"fields, got 'vin'"):
        from_dict(TrainConfig, {"planner": "vin"})
    with pytest.raises(RunError, match="must be a mapping, got \\[1, 2\\]"):
        config_from_dict([1, 2])
    with pytest.raises(ValueError, match="unknown optimizer 'adagrad'"):  # the class's check
        config_from_dict({"optimizer": "adagrad"})
    with pytest.raises(ValueError, match="channels must be 2 positive integers"):
        from_dict(EncoderConfig, {"channels": [8, 8, 8]})


# ----------------------------------------------------------------------------- format


def test_records_carry_the_format_first_and_old_ones_read_as_format_1():
    record = config_to_dict(CONFIG)
    assert list(record)[0] == "format" and record["format"] == configio.FORMAT == 1
    assert {k: v for k, v in record.items() if k != "format"} == dataclasses.asdict(CONFIG)
    old = dataclasses.asdict(CONFIG)  # a config.json entry from before the format entry
    assert configio.record_format(old) == 1
    assert config_from_dict(old) == CONFIG
    # on resume the stored entry is normalised before comparing: old and new records agree
    assert config_to_dict(config_from_dict(old)) == config_to_dict(CONFIG)
    doom_old = json_round_trip(dataclasses.asdict(DOOM))
    assert doom_fit.normalised_config_dict(doom_old) == doom_fit.config_to_dict(DOOM)
    assert doom_fit.config_to_dict(DOOM)["format"] == 1


def test_newer_or_bad_formats_are_refused():
    with pytest.raises(RunError, match="format 2 is newer than this jgppn reads"):
        config_from_dict({**config_to_dict(CONFIG), "format": 2})
    for bad in (0, "1", True, 1.5):
        with pytest.raises(RunError, match=f"format must be an integer >= 1, got {bad!r}"):
            config_from_dict({"format": bad})


def test_a_new_format_reads_old_records_through_its_migration(monkeypatch):
    """How a layout change would be made: FORMAT 2 renames a field; format-1 files (with or
    without the format entry) are migrated on reading."""

    def rename(raw):
        raw = dict(raw)
        raw["epochs"] = raw.pop("n_epochs")
        return raw

    monkeypatch.setattr(configio, "FORMAT", 2)
    monkeypatch.setattr(configio, "MIGRATIONS", {1: rename})
    old = {"n_epochs": 4, "planner": {"k": 3}}
    want = TrainConfig(planner=PlannerConfig(k=3), epochs=4)
    assert from_record(TrainConfig, old) == want
    assert from_record(TrainConfig, {"format": 1, **old}) == want
    assert from_record(TrainConfig, to_record(want)) == want
    assert to_record(want)["format"] == 2


def test_a_field_named_format_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Clash:
        format: int = 1

    with pytest.raises(TypeError, match="field named 'format'"):
        to_record(Clash())


# ----------------------------------------------------------------------------- flags

# Every flag the CLIs and tests use: name -> (dest, default); they must not change.
FLAGS = {
    "--model": ("model", "gppn"), "--mechanism": ("mechanism", "news"), "--k": ("k", 20),
    "--f": ("f", 9), "--l-h": ("l_h", 150), "--l-q": ("l_q", 600),
    "--gppn-gate": ("gppn_gate", "single"), "--dtype": ("dtype", "float32"),
    "--impl": ("impl", "auto"), "--unroll": ("unroll", 1), "--remat": ("remat", 0),
    "--hyper-kernel": ("hyper_kernel", 3), "--epochs": ("epochs", 30),
    "--batch-size": ("batch_size", 32),
    "--optimizer": ("optimizer", "rmsprop"), "--lr": ("lr", 1e-3),
    "--max-grad-norm": ("max_grad_norm", 40.0), "--rmsprop-decay": ("rmsprop_decay", 0.99),
    "--rmsprop-eps": ("rmsprop_eps", 1e-6), "--mask-walls": ("mask_walls", False),
    "--eval-batch-size": ("eval_batch_size", 128), "--micro-batch": ("micro_batch", 0),
    "--group": ("group", "d4"), "--equivariant-head": ("equivariant_head", False),
    "--highway-loss": ("highway_loss", False), "--highway-interval": ("highway_interval", 10),
}


def training_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    cli.add_training_flags(parser)
    return parser


def test_generated_flags_keep_every_name_default_and_meaning():
    parser = training_parser()
    got = {a.option_strings[0]: (a.dest, a.default) for a in parser._actions
           if a.option_strings and a.dest != "help"}
    assert got == FLAGS
    config, hparams = cli.configs_from_args(parser.parse_args([]))
    assert config == TrainConfig() and hparams == HParams()
    argv = ["--model", "vin", "--mechanism", "moore", "--k", "7", "--f", "5", "--l-h", "12",
            "--l-q", "6", "--gppn-gate", "full", "--impl", "conv", "--remat", "-1",
            "--hyper-kernel", "1",
            "--epochs", "3", "--batch-size", "8", "--optimizer", "adam", "--mask-walls",
            "--eval-batch-size", "16", "--micro-batch", "4", "--lr", "0.003",
            "--max-grad-norm", "10", "--rmsprop-decay", "0.9", "--rmsprop-eps", "1e-8"]
    config, hparams = cli.configs_from_args(parser.parse_args(argv))
    assert config == CONFIG
    assert hparams == HParams(0.003, 10.0, 0.9, 1e-8)
    assert all(isinstance(v, float) for v in hparams)


def test_help_lists_the_closed_sets_and_bad_values_are_named():
    text = training_parser().format_help()
    for choices in ("{vin,gppn,hypervin,dtvin,convgppn,symvin,symgppn}", "{news,moore,diffdrive}",
                    "{single,full}",
                    "{float32,bfloat16}", "{auto,custom,conv,autodiff,reference}",
                    "{rmsprop,adam,sgd}"):
        assert choices in text
    assert "planning iterations K (default: 20)" in text
    args = training_parser().parse_args(["--optimizer", "adagrad"])
    with pytest.raises(ValueError, match="unknown optimizer 'adagrad'"):
        cli.configs_from_args(args)
    args = training_parser().parse_args(["--model", "hypervin", "--hyper-kernel", "2"])
    with pytest.raises(ValueError, match="hyper_kernel must be odd .*got hyper_kernel=2"):
        cli.configs_from_args(args)
    with pytest.raises(SystemExit):  # not a number: argparse's own error
        training_parser().parse_args(["--k", "many"])


def test_a_new_field_becomes_a_flag_with_no_other_change(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Planner(PlannerConfig):
        temperature: float = 1.5
        layers: tuple[int, ...] = (3, 4)
        fused: bool = True

    monkeypatch.setattr(cli, "SECTIONS", (("planner", (Planner,)),))
    parser = training_parser()
    text = parser.format_help()
    assert "--temperature" in text and "--layers" in text and "--no-fused" in text
    args = parser.parse_args(["--temperature", "0.5", "--layers", "5", "6", "7", "--no-fused",
                              "--k", "3"])
    planner = cli._from_args(Planner, args)
    assert planner == Planner(k=3, temperature=0.5, layers=(5, 6, 7), fused=False)
    assert cli._from_args(Planner, parser.parse_args([])) == Planner()


def test_a_field_without_a_flag_type_or_a_clashing_flag_is_refused(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Odd:
        table: dict = dataclasses.field(default_factory=dict)

    monkeypatch.setattr(cli, "SECTIONS", (("odd", (Odd,)),))
    with pytest.raises(TypeError, match="Odd.table: no command-line flag"):
        training_parser()

    @dataclasses.dataclass(frozen=True)
    class Twice:
        k: int = 1

    monkeypatch.setattr(cli, "SECTIONS", (("a", (PlannerConfig, Twice)),))
    with pytest.raises(TypeError, match="Twice.k and PlannerConfig.k would share the flag --k"):
        training_parser()
