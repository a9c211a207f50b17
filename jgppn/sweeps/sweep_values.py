"""The settings of a sweep specification and their checks (:mod:`jgppn.sweeps.sweep_spec`).

The grid's axis names, :class:`SweepSpecError` (whose message names the key and the value),
:class:`DataSpec`, and the checks that turn a JSON-like value into a normalised one: axis
value lists, config dataclasses built one field at a time, and the dicts a spec writes.
:mod:`jgppn.sweeps.sweep_spec` re-exports the public names; nothing here touches JAX.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from jgppn.io import configio
from jgppn.models import PlannerConfig
from jgppn.train.training import HParams, TrainConfig
from jgppn.worlds.mazes import MIN_SIZE
from jgppn.worlds.mechanisms import MECHANISMS, get_mechanism

# The layout SweepSpec.to_dict writes, in the format entry of jgppn.io.configio's records
# (absent: the flat layout of format 1).
FORMAT_KEY = configio.FORMAT_KEY
FORMAT_VERSION = 2
# PlannerConfig fields that are grid axes, and the structural axes in enumeration order.
PLANNER_AXES = ("mechanism", "model", "k", "f", "l_h", "l_q")
STRUCTURAL_AXES = ("mechanism", "size", "model", "k", "f", "l_h", "l_q")
PER_MODEL_AXES = ("k", "f", "l_h", "l_q")
RUN_AXES = (*HParams._fields, "seed")  # seeds innermost
AXES = STRUCTURAL_AXES + RUN_AXES
DEFAULT_SEEDS = (0,)
MAX_SEED = 2**31 - 1


class SweepSpecError(ValueError):
    """A sweep specification that cannot run; the message names the key and the value."""

    def __init__(self, message: str, key: str | None = None, value=None, why: str = ""):
        super().__init__(message)
        self.key, self.value, self.why = key, value, why


def fail(key: str, value, why: str):
    raise SweepSpecError(f"sweep spec: {key}={value!r}: {why}", key, value, why)


@dataclass(frozen=True)
class DataSpec:
    """Where a sweep's mazes come from.

    ``path``: one dataset file per (mechanism, size), ``{mechanism}`` and ``{size}``
    substituted; None: datasets of ``train_size`` / ``valid_size`` / ``test_size`` mazes are
    built from ``seed`` and cached in ``dir``. ``size``: the maze size when the grid has no
    ``size`` axis (the paper's 15x15).
    """

    path: str | None = None
    size: int = 15
    train_size: int = 25000
    valid_size: int = 5000
    test_size: int = 5000
    seed: int = 0
    dir: str = "data"

    def __post_init__(self):
        if self.path is not None:
            if not isinstance(self.path, str) or not self.path:
                fail("data.path", self.path, "must be a file path (or null to build datasets)")
            try:
                self.path.format(mechanism="news", size=15)
            except (KeyError, IndexError, ValueError) as err:
                fail("data.path", self.path, f"only {{mechanism}} and {{size}} may be "
                                              f"substituted ({err!r})")
        int_setting("data.size", self.size, MIN_SIZE)
        for name in ("train_size", "valid_size", "test_size"):
            int_setting(f"data.{name}", getattr(self, name), 1)
        int_setting("data.seed", self.seed, 0)
        if not isinstance(self.dir, str) or not self.dir:
            fail("data.dir", self.dir, "must be a directory name")


def int_setting(key: str, value, minimum: int, why: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        fail(key, value, f"must be an integer >= {minimum}{why}")
    return value



def _as_list(key: str, value) -> tuple:
    if isinstance(value, list | tuple | range):
        values = tuple(value)
    elif isinstance(value, str | int | float | bool):
        values = (value,)
    else:
        fail(key, value, "expected a list (or a single value)")
    if not values:
        fail(key, value, "empty grid: give at least one value")
    for v in values:
        if isinstance(v, list | tuple | dict):
            fail(key, value, "expected a flat list of values")
    if len(set(values)) != len(values):
        fail(key, value, "duplicate values")
    return values


def _planner_values(key: str, axis: str, value) -> tuple:
    """Values of a PlannerConfig axis, each checked by PlannerConfig itself."""
    out = []
    for v in _as_list(key, value):
        if axis == "model" and isinstance(v, str):
            v = v.lower()
        if axis == "mechanism":
            try:
                get_mechanism(v)
            except (KeyError, TypeError, ValueError):
                fail(key, value, f"unknown mechanism {v!r}; expected one of "
                                  f"{tuple(MECHANISMS)}")
        try:
            PlannerConfig(**{axis: v})
        except (TypeError, ValueError) as err:
            fail(key, value, str(err))
        if axis == "mechanism":
            v = get_mechanism(v).name
        out.append(v)
    if len(set(out)) != len(out):
        fail(key, value, "duplicate values")
    return tuple(out)


def _int_values(key: str, value, minimum: int, maximum: int | None = None) -> tuple:
    values = _as_list(key, value)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int):
            fail(key, value, f"{v!r} is not an integer")
        if v < minimum:
            fail(key, value, f"{v} is below the minimum {minimum}")
        if maximum is not None and v > maximum:
            fail(key, value, f"{v} is above the maximum {maximum}")
    return values


def _float_values(key: str, value, high: float | None = None) -> tuple[float, ...]:
    """Positive finite numbers (below ``high`` when given), as floats."""
    out = []
    for v in _as_list(key, value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            fail(key, value, f"{v!r} is not a number")
        v = float(v)
        if not math.isfinite(v) or v <= 0 or (high is not None and v >= high):
            bound = f"in (0, {high:g})" if high is not None else "> 0"
            fail(key, value, f"{v!r} is out of range: must be finite and {bound}")
        out.append(v)
    return tuple(out)


def axis_values(axis: str, value, key: str) -> tuple:
    if axis in PLANNER_AXES:
        return _planner_values(key, axis, value)
    if axis == "size":
        return _int_values(key, value, MIN_SIZE)
    if axis == "seed":
        if isinstance(value, int) and not isinstance(value, bool):
            count = list(range(value)) if 0 < value <= 4 else f"[0, 1, ..., {value - 1}]"
            fail(key, value, f"a bare number is ambiguous here: give a list ([{value}] for "
                              f"seed {value}, {count} for {value} seeds)")
        return _int_values(key, value, 0, MAX_SEED)
    return _float_values(key, value, 1.0 if axis == "rmsprop_decay" else None)


def _field_defaults(cls) -> dict:
    return {f.name: getattr(cls(), f.name) for f in dataclasses.fields(cls)}


def _check_types(cls, values: Mapping, where: str) -> None:
    """Each value has the JSON type of the field's default (bool, int, str)."""
    defaults = _field_defaults(cls)
    for name, value in values.items():
        default = defaults[name]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                fail(f"{where}.{name}", value, "must be true or false")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                fail(f"{where}.{name}", value, "must be an integer")
        elif isinstance(default, str) and not isinstance(value, str):
            fail(f"{where}.{name}", value, "must be a string")


def build_config(cls, raw, where: str):
    """An instance of the config dataclass ``cls`` from a JSON-like dict (unknown keys, wrong
    types and values the class refuses raise one error naming the key)."""
    if not isinstance(raw, Mapping):
        fail(where, raw, "expected an object of settings")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in raw if k not in known]
    if unknown:
        raise SweepSpecError(f"sweep spec: {where}: unknown key(s) {unknown}; known keys: "
                             f"{known}", where, dict(raw), "unknown keys")
    kwargs = dict(raw)
    if cls is TrainConfig and "planner" in kwargs and not isinstance(kwargs["planner"],
                                                                      PlannerConfig):
        kwargs["planner"] = build_config(PlannerConfig, kwargs["planner"], f"{where}.planner")
    _check_types(cls, {k: v for k, v in kwargs.items() if k != "planner"}, where)
    for name, value in kwargs.items():  # one field at a time: the error names its key
        try:
            cls(**{name: value})
        except (TypeError, ValueError) as err:
            if isinstance(err, SweepSpecError):
                raise
            why = str(err)  # "epochs must be ...": the key is named already
            fail(f"{where}.{name}", value, why.removeprefix(f"{name} "))
    try:
        return cls(**kwargs)
    except SweepSpecError:
        raise
    except (TypeError, ValueError) as err:
        raise SweepSpecError(f"sweep spec: {where}: {err}", where, dict(raw), str(err)) from None


def check_object(obj, cls, where: str):
    if not isinstance(obj, cls):
        fail(where, obj, f"expected a {cls.__name__} (or a dict of its settings)")
    _check_types(cls, {f.name: getattr(obj, f.name) for f in dataclasses.fields(cls)
                       if f.name != "planner"}, where)
    return obj


def config_dict(obj, skip=()) -> dict:
    """A config dataclass as a dict (:func:`jgppn.io.configio.to_dict`), without the fields
    ``skip`` at any depth."""
    def drop(raw: dict) -> dict:
        return {k: drop(v) if isinstance(v, dict) else v for k, v in raw.items()
                if k not in skip}

    return drop(configio.to_dict(obj))


def flatten(nested: Mapping, prefix: str = "") -> dict:
    out = {}
    for key, value in nested.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out

