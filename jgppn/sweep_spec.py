"""A sweep specification: a grid over one base training configuration, checked up front.

A :class:`SweepSpec` has four parts:

- ``base``: one :class:`~jgppn.training.TrainConfig`, with its nested
  :class:`~jgppn.models.PlannerConfig`: the static settings every run shares. Every field of
  either is a setting of the spec, including fields added to them later (nothing here lists
  them).
- ``grid``: the swept axes, each named after the field it varies:

  - **structural** axes, in enumeration order (outermost first, so that a dataset is loaded
    once for all the groups that use it): ``mechanism``, ``size`` (the maze size, a data
    setting), ``model``, ``k``, ``f``, ``l_h``, ``l_q`` (PlannerConfig fields). They change
    array shapes, so each combination is one compiled program, a **group**
    (:meth:`SweepSpec.groups`). ``k``, ``f``, ``l_h`` and ``l_q`` may map model names to
    lists, so that each model gets its own values. ``l_q`` is ignored by GPPN, so a GPPN
    group takes only the first ``l_q`` value instead of repeating identical runs.
  - **run** axes: the :class:`~jgppn.training.HParams` fields (``learning_rate``,
    ``max_grad_norm``, ``rmsprop_decay``, ``rmsprop_eps``), then ``seed``: the **runs** of
    every group (:meth:`SweepSpec.runs`), stacked along a leading run axis of its one
    program; seeds innermost, so a configuration's seeds are contiguous.

  Each axis takes a list (a bare value means a one-element list; ``seed`` needs a list). An
  axis left out has one value: the base's (``base.planner.k``, ``data.size``), HParams' default
  or seed 0. In Python an axis given in the grid overrides the base's field (the spec's
  ``base`` then shows the first group's values); a file may give a field in one place only.
- ``data`` (:class:`DataSpec`): a dataset file per (mechanism, size), or the sizes and seed
  of the datasets to build and cache in ``dir``.
- ``name``: the sweep's name.

On disk (:meth:`SweepSpec.to_dict`, written as a sweep's ``spec.json``; read back by
:meth:`SweepSpec.from_file` / :meth:`SweepSpec.from_dict`), for example::

    {
      "format": 2,
      "name": "gppn-vs-vin",
      "base": {"epochs": 30, "batch_size": 32, "optimizer": "rmsprop",
               "planner": {"gppn_gate": "single", "dtype": "float32"}},
      "grid": {"model": ["vin", "gppn"], "k": [10, 20], "f": {"vin": [5], "gppn": [9]},
               "learning_rate": [0.001, 0.005], "seed": [0, 1, 2]},
      "data": {"train_size": 25000, "valid_size": 5000, "test_size": 5000}
    }

Keys left out take their defaults; ``to_dict`` writes every one, the fields the grid varies
only in the grid; ``format`` is the layout's version (the entry
:data:`jgppn.configio.FORMAT_KEY`). Files of format 1, from before it (one flat object:
``"models"``, ``"ks"``, ``"seeds": 3``, ``"epochs"``, ``"data_dir"``, ... with no ``"format"``),
are still read: each
flat key names its place in the new form (:data:`FLAT_KEYS`: an axis's flat key is its name
plus ``s``, a base field's its own name, ``data``/``data_seed``/``data_dir`` the data path,
seed and directory), and a flat ``seeds`` count ``N`` means seeds ``0..N-1``; such a spec
equals the one written anew, so old sweep directories resume. ``replace`` and the attributes
of a spec accept the flat names too (``spec.replace(ks=[5])``, ``spec.batch_size``), for
callers written against the flat form.

Any unknown key, empty grid, duplicate value or value out of range raises one
:class:`SweepSpecError` naming the key and the value; nothing touches JAX here.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from jgppn import configio
from jgppn.mazes import MIN_SIZE
from jgppn.mechanisms import MECHANISMS, get_mechanism
from jgppn.models import PlannerConfig
from jgppn.training import HParams, TrainConfig

# The layout to_dict writes, in the format entry of jgppn.configio's records (absent: the flat
# layout of format 1).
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


def _fail(key: str, value, why: str):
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
                _fail("data.path", self.path, "must be a file path (or null to build datasets)")
            try:
                self.path.format(mechanism="news", size=15)
            except (KeyError, IndexError, ValueError) as err:
                _fail("data.path", self.path, f"only {{mechanism}} and {{size}} may be "
                                              f"substituted ({err!r})")
        _int_setting("data.size", self.size, MIN_SIZE)
        for name in ("train_size", "valid_size", "test_size"):
            _int_setting(f"data.{name}", getattr(self, name), 1)
        _int_setting("data.seed", self.seed, 0)
        if not isinstance(self.dir, str) or not self.dir:
            _fail("data.dir", self.dir, "must be a directory name")


def _int_setting(key: str, value, minimum: int, why: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        _fail(key, value, f"must be an integer >= {minimum}{why}")
    return value


# ----------------------------------------------------------------------------- the flat form

def _flat_axis_key(axis: str) -> str:
    return axis if axis.endswith("s") else axis + "s"


def _flat_keys() -> dict[str, tuple[str, ...]]:
    """Flat key -> its path in the nested form, derived from the configs' fields."""
    out = {_flat_axis_key(axis): ("grid", axis) for axis in AXES}
    for f in dataclasses.fields(TrainConfig):
        if f.name != "planner":
            out[f.name] = ("base", f.name)
    for f in dataclasses.fields(PlannerConfig):
        if f.name not in PLANNER_AXES:
            out[f.name] = ("base", "planner", f.name)
    out.update({"data": ("data", "path"), "data_seed": ("data", "seed"),
                "data_dir": ("data", "dir")})
    for f in dataclasses.fields(DataSpec):
        if f.name not in ("path", "seed", "dir", "size"):
            out[f.name] = ("data", f.name)
    return out


# Flat (format 1) key -> where it lives now: ("grid", axis), ("base", field),
# ("base", "planner", field) or ("data", field).
FLAT_KEYS = _flat_keys()
_FLAT_OF_PATH = {".".join(path): key for key, path in FLAT_KEYS.items()}
# The keys of format-1 files; flat keys added since appear in flat_dict only when set.
FORMAT_1_KEYS = frozenset(
    ("name", "models", "mechanisms", "sizes", "ks", "fs", "l_hs", "l_qs", "seeds",
     "learning_rates", "max_grad_norms", "rmsprop_decays", "rmsprop_eps", "epochs",
     "batch_size", "optimizer", "mask_walls", "eval_batch_size", "gppn_gate", "dtype",
     "unroll", "micro_batch", "data", "train_size", "valid_size", "test_size", "data_seed",
     "data_dir"))
TOP_KEYS = (FORMAT_KEY, "name", "base", "grid", "data")


def _flat_key_of(key: str) -> str | None:
    """The flat name of an error's key (``grid.f['vin']`` -> ``fs['vin']``), if it has one."""
    path, bracket, rest = key.partition("[")
    flat = _FLAT_OF_PATH.get(path)
    return None if flat is None else flat + bracket + rest


def _with_flat_keys(err: SweepSpecError, given) -> SweepSpecError:
    """``err`` re-worded with the flat key the caller wrote, when it came from one."""
    flat = _flat_key_of(err.key) if err.key else None
    if flat is None or flat.partition("[")[0] not in given:
        return err
    return SweepSpecError(f"sweep spec: {flat}={err.value!r}: {err.why}", flat, err.value,
                          err.why)


def _flat_seeds(value):
    """A flat ``seeds`` value: a count N means seeds 0..N-1."""
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            _fail("seeds", value, "a seed count must be >= 1")
        if value > MAX_SEED:
            _fail("seeds", value, f"a seed count must be <= {MAX_SEED}")
        return list(range(value))
    return value


def _set_flat(nested: dict, key: str, value) -> None:
    """Put flat ``key`` = ``value`` into a nested-form dict."""
    *parents, leaf = FLAT_KEYS[key]
    if key == "seeds":
        value = _flat_seeds(value)
    node = nested
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def _unknown_keys(unknown, known) -> SweepSpecError:
    hints = [f"{k!r} is a flat (format 1) key: write it as {'.'.join(FLAT_KEYS[k])}"
             for k in unknown if k in FLAT_KEYS]
    hint = f" ({'; '.join(hints)})" if hints else ""
    return SweepSpecError(f"sweep spec: unknown key(s) {list(unknown)}; known keys: "
                          f"{list(known)}{hint}")


# ----------------------------------------------------------------------------- checks

def _as_list(key: str, value) -> tuple:
    if isinstance(value, list | tuple | range):
        values = tuple(value)
    elif isinstance(value, str | int | float | bool):
        values = (value,)
    else:
        _fail(key, value, "expected a list (or a single value)")
    if not values:
        _fail(key, value, "empty grid: give at least one value")
    for v in values:
        if isinstance(v, list | tuple | dict):
            _fail(key, value, "expected a flat list of values")
    if len(set(values)) != len(values):
        _fail(key, value, "duplicate values")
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
                _fail(key, value, f"unknown mechanism {v!r}; expected one of "
                                  f"{tuple(MECHANISMS)}")
        try:
            PlannerConfig(**{axis: v})
        except (TypeError, ValueError) as err:
            _fail(key, value, str(err))
        if axis == "mechanism":
            v = get_mechanism(v).name
        out.append(v)
    if len(set(out)) != len(out):
        _fail(key, value, "duplicate values")
    return tuple(out)


def _int_values(key: str, value, minimum: int, maximum: int | None = None) -> tuple:
    values = _as_list(key, value)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int):
            _fail(key, value, f"{v!r} is not an integer")
        if v < minimum:
            _fail(key, value, f"{v} is below the minimum {minimum}")
        if maximum is not None and v > maximum:
            _fail(key, value, f"{v} is above the maximum {maximum}")
    return values


def _float_values(key: str, value, high: float | None = None) -> tuple[float, ...]:
    """Positive finite numbers (below ``high`` when given), as floats."""
    out = []
    for v in _as_list(key, value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            _fail(key, value, f"{v!r} is not a number")
        v = float(v)
        if not math.isfinite(v) or v <= 0 or (high is not None and v >= high):
            bound = f"in (0, {high:g})" if high is not None else "> 0"
            _fail(key, value, f"{v!r} is out of range: must be finite and {bound}")
        out.append(v)
    return tuple(out)


def _axis_values(axis: str, value, key: str) -> tuple:
    if axis in PLANNER_AXES:
        return _planner_values(key, axis, value)
    if axis == "size":
        return _int_values(key, value, MIN_SIZE)
    if axis == "seed":
        if isinstance(value, int) and not isinstance(value, bool):
            count = list(range(value)) if 0 < value <= 4 else f"[0, 1, ..., {value - 1}]"
            _fail(key, value, f"a bare number is ambiguous here: give a list ([{value}] for "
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
                _fail(f"{where}.{name}", value, "must be true or false")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                _fail(f"{where}.{name}", value, "must be an integer")
        elif isinstance(default, str) and not isinstance(value, str):
            _fail(f"{where}.{name}", value, "must be a string")


def _build(cls, raw, where: str):
    """An instance of the config dataclass ``cls`` from a JSON-like dict (unknown keys, wrong
    types and values the class refuses raise one error naming the key)."""
    if not isinstance(raw, Mapping):
        _fail(where, raw, "expected an object of settings")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in raw if k not in known]
    if unknown:
        raise SweepSpecError(f"sweep spec: {where}: unknown key(s) {unknown}; known keys: "
                             f"{known}", where, dict(raw), "unknown keys")
    kwargs = dict(raw)
    if cls is TrainConfig and "planner" in kwargs and not isinstance(kwargs["planner"],
                                                                      PlannerConfig):
        kwargs["planner"] = _build(PlannerConfig, kwargs["planner"], f"{where}.planner")
    _check_types(cls, {k: v for k, v in kwargs.items() if k != "planner"}, where)
    for name, value in kwargs.items():  # one field at a time: the error names its key
        try:
            cls(**{name: value})
        except (TypeError, ValueError) as err:
            if isinstance(err, SweepSpecError):
                raise
            why = str(err)  # "epochs must be ...": the key is named already
            _fail(f"{where}.{name}", value, why.removeprefix(f"{name} "))
    try:
        return cls(**kwargs)
    except SweepSpecError:
        raise
    except (TypeError, ValueError) as err:
        raise SweepSpecError(f"sweep spec: {where}: {err}", where, dict(raw), str(err)) from None


def _check_object(obj, cls, where: str):
    if not isinstance(obj, cls):
        _fail(where, obj, f"expected a {cls.__name__} (or a dict of its settings)")
    _check_types(cls, {f.name: getattr(obj, f.name) for f in dataclasses.fields(cls)
                       if f.name != "planner"}, where)
    return obj


def _config_dict(obj, skip=()) -> dict:
    """A config dataclass as a dict (:func:`jgppn.configio.to_dict`), without the fields
    ``skip`` at any depth."""
    def drop(raw: dict) -> dict:
        return {k: drop(v) if isinstance(v, dict) else v for k, v in raw.items()
                if k not in skip}

    return drop(configio.to_dict(obj))


def _flatten(nested: Mapping, prefix: str = "") -> dict:
    out = {}
    for key, value in nested.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


# ----------------------------------------------------------------------------- the spec

@dataclass(frozen=True)
class Group:
    """One compiled program of a sweep: the settings that change array shapes."""

    mechanism: str
    size: int
    model: str
    k: int
    f: int
    l_h: int
    l_q: int

    @property
    def name(self) -> str:
        """A file-system-safe identifier, unique within a sweep."""
        name = (f"{self.model}-{self.mechanism}-{self.size}x{self.size}-k{self.k}-f{self.f}"
                f"-lh{self.l_h}")
        return name if self.model == "gppn" else f"{name}-lq{self.l_q}"

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SweepSpec:
    """A grid of training runs over ``base``; validated and normalised on construction (see
    the module doc). ``base`` and ``data`` may be given as dicts of their settings."""

    name: str = "sweep"
    base: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    grid: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    data: DataSpec = dataclasses.field(default_factory=DataSpec)

    def __post_init__(self):
        set_ = lambda key, value: object.__setattr__(self, key, value)  # noqa: E731
        if not isinstance(self.name, str) or not self.name:
            _fail("name", self.name, "must be a non-empty string")
        base = self.base if isinstance(self.base, TrainConfig) else _build(
            TrainConfig, self.base, "base")
        _check_object(base, TrainConfig, "base")
        _check_object(base.planner, PlannerConfig, "base.planner")
        data = self.data if isinstance(self.data, DataSpec) else _build(
            DataSpec, self.data, "data")
        _check_object(data, DataSpec, "data")
        if not isinstance(self.grid, Mapping):
            _fail("grid", self.grid, "expected an object mapping axis names to lists")
        unknown = [k for k in self.grid if k not in AXES]
        if unknown:
            raise _unknown_keys(unknown, AXES)
        grid = {}
        for axis in STRUCTURAL_AXES[:3]:
            grid[axis] = _axis_values(axis, self.grid.get(axis, self._default(axis, base,
                                                                               data)),
                                      f"grid.{axis}")
        for axis in PER_MODEL_AXES:
            value = self.grid.get(axis, self._default(axis, base, data))
            key = f"grid.{axis}"
            if isinstance(value, Mapping):
                unknown = [m for m in value if m not in grid["model"]]
                if unknown:
                    _fail(key, value, f"models {sorted(unknown)} are not in the model axis "
                                      f"{list(grid['model'])}")
                missing = [m for m in grid["model"] if m not in value]
                if missing:
                    _fail(key, value, f"no values for models {missing}")
                grid[axis] = {m: _axis_values(axis, value[m], f"{key}[{m!r}]")
                              for m in grid["model"]}
            else:
                grid[axis] = _axis_values(axis, value, key)
        for axis in RUN_AXES:
            grid[axis] = _axis_values(axis, self.grid.get(axis, self._default(axis, base,
                                                                               data)),
                                      f"grid.{axis}")
        set_("grid", grid)
        first = self.groups()[0]
        set_("base", dataclasses.replace(base, planner=dataclasses.replace(
            base.planner, **{axis: getattr(first, axis) for axis in PLANNER_AXES})))
        set_("data", dataclasses.replace(data, size=first.size))
        _int_setting("data.train_size", self.data.train_size, self.base.batch_size,
                     " (one batch of base.batch_size)")
        for group in self.groups():  # anything left that the planner itself refuses
            try:
                self.train_config(group)
            except ValueError as err:
                raise SweepSpecError(f"sweep spec: group {group.name}: {err}") from None

    @staticmethod
    def _default(axis: str, base: TrainConfig, data: DataSpec):
        """The one value of an axis the grid leaves out: the base's, HParams' or seed 0."""
        if axis in PLANNER_AXES:
            return getattr(base.planner, axis)
        if axis == "size":
            return data.size
        if axis == "seed":
            return DEFAULT_SEEDS
        return getattr(HParams(), axis)

    # ------------------------------------------------------------------ reading and writing

    @classmethod
    def from_dict(cls, raw: Mapping) -> SweepSpec:
        """A spec from a JSON-like dict: the nested form (see the module doc), or a flat
        format-1 one (no format entry, no ``base`` or ``grid``). Unknown keys are an error."""
        if not isinstance(raw, Mapping):
            raise SweepSpecError(f"sweep spec: expected a JSON object, got {type(raw).__name__}")
        nested = (FORMAT_KEY in raw or "base" in raw or "grid" in raw
                  or isinstance(raw.get("data"), Mapping))
        return cls._from_nested(raw) if nested else cls._from_flat(raw)

    @classmethod
    def _from_flat(cls, raw: Mapping) -> SweepSpec:
        known = ["name", *FLAT_KEYS]
        unknown = [k for k in raw if k not in known]
        if unknown:
            raise SweepSpecError(f"sweep spec: unknown key(s) {unknown}; known keys: {known}")
        nested = {FORMAT_KEY: FORMAT_VERSION}
        try:
            for key, value in raw.items():
                if key == "name":
                    nested["name"] = value
                else:
                    _set_flat(nested, key, value)
            return cls._from_nested(nested)
        except SweepSpecError as err:
            raise _with_flat_keys(err, raw) from None

    @classmethod
    def _from_nested(cls, raw: Mapping) -> SweepSpec:
        unknown = [k for k in raw if k not in TOP_KEYS]
        if unknown:
            raise _unknown_keys(unknown, TOP_KEYS)
        version = raw.get(FORMAT_KEY, FORMAT_VERSION)
        if version != FORMAT_VERSION:
            _fail(FORMAT_KEY, version, f"this code reads format {FORMAT_VERSION} (or the flat "
                                       f"format 1, which has no {FORMAT_KEY!r} entry)")
        base, grid, data = (raw.get(part, {}) for part in ("base", "grid", "data"))
        for part, value in (("base", base), ("grid", grid), ("data", data)):
            if not isinstance(value, Mapping):
                _fail(part, value, "expected an object")
        planner = base.get("planner", {})
        twice = [(f"base.planner.{axis}", planner[axis], axis) for axis in PLANNER_AXES
                 if isinstance(planner, Mapping) and axis in planner and axis in grid]
        if "size" in data and "size" in grid:
            twice.append(("data.size", data["size"], "size"))
        if twice:
            key, value, axis = twice[0]
            _fail(key, value, f"the grid also has {axis}={grid[axis]!r}: give it in one place")
        named = {"name": raw["name"]} if "name" in raw else {}
        return cls(**named, base=_build(TrainConfig, base, "base"), grid=grid,
                   data=_build(DataSpec, data, "data"))

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> SweepSpec:
        """A spec from a JSON file (either form)."""
        path = os.fspath(path)
        try:
            with open(path) as handle:
                raw = json.load(handle)
        except OSError as err:
            raise SweepSpecError(f"sweep spec {path}: cannot read it ({err})") from None
        except json.JSONDecodeError as err:
            raise SweepSpecError(f"sweep spec {path}: not valid JSON ({err})") from None
        try:
            return cls.from_dict(raw)
        except SweepSpecError as err:
            raise SweepSpecError(f"{path}: {err}", err.key, err.value, err.why) from None

    def to_dict(self) -> dict:
        """The normalised spec in the nested form, as plain JSON types (``from_dict`` of it is
        this spec): every setting, the fields the grid varies in the grid only."""
        grid = {}
        for axis, value in self.grid.items():
            grid[axis] = ({m: list(v) for m, v in value.items()} if isinstance(value, dict)
                          else list(value))
        base = _config_dict(self.base, skip=PLANNER_AXES)
        base["planner"] = base.pop("planner")  # the nested part last, for reading
        return {FORMAT_KEY: FORMAT_VERSION, "name": self.name, "base": base, "grid": grid,
                "data": _config_dict(self.data, skip=("size",))}

    def dotted_dict(self) -> dict:
        """:meth:`to_dict` as one level of dotted keys (``"base.epochs"``, ``"grid.k"``,
        ``"grid.f.vin"``), without the format entry: what a resumed sweep compares."""
        out = _flatten(self.to_dict())
        del out[FORMAT_KEY]
        return out

    def flat_dict(self) -> dict:
        """The spec in the flat form of format-1 files (every key of that form), plus each
        setting added since under its flat key where it differs from its default: the flat
        form of a spec that format 1 could hold is exactly what format 1 held."""
        out, defaults = self._flat_all(), _default_flat()
        return {k: v for k, v in out.items() if k in FORMAT_1_KEYS or v != defaults[k]}

    def _flat_all(self) -> dict:
        out = {"name": self.name}
        for key in FLAT_KEYS:
            value = self._flat_value(key)
            if isinstance(value, dict):
                value = {m: list(v) for m, v in value.items()}
            elif isinstance(value, tuple):
                value = list(value)
            out[key] = value
        return out

    def _flat_value(self, key: str):
        kind, *rest = FLAT_KEYS[key]
        if kind == "grid":
            return self.grid[rest[0]]
        node = getattr(self, kind)
        for part in rest:
            node = getattr(node, part)
        return node

    def __getattr__(self, name: str):
        """The flat (format 1) names of settings: ``spec.ks``, ``spec.batch_size``, ..."""
        if name in FLAT_KEYS and name != "data":
            return self._flat_value(name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def replace(self, **changes) -> SweepSpec:
        """This spec with ``changes``: ``name``; ``base`` (a TrainConfig, or a dict of
        settings merged into the base, ``planner`` merged too); ``grid`` (a dict of axes,
        replacing those axes); ``data`` (a DataSpec, or a dict merged into it); or any flat
        key (``ks=[5]``, ``epochs=2``, ``data_dir="x"``, ``seeds=3``). A planner field that the
        grid varies, set through ``base``, becomes that axis's one value."""
        nested = self.to_dict()
        flat = {}
        for key, value in changes.items():
            if key == "name":
                nested["name"] = value
            elif key == "base":
                self._merge_base(nested, value)
            elif key == "grid":
                if not isinstance(value, Mapping):
                    _fail("grid", value, "expected an object mapping axis names to lists")
                nested["grid"].update(value)
            elif key == "data" and isinstance(value, Mapping | DataSpec):
                if isinstance(value, DataSpec):
                    value = _config_dict(value)
                if "size" in value:
                    nested["grid"].pop("size", None)
                nested["data"].update(value)
            elif key in FLAT_KEYS:
                flat[key] = value
            else:
                raise _unknown_keys([key], ["name", "base", "grid", "data", *FLAT_KEYS])
        try:
            for key, value in flat.items():
                _set_flat(nested, key, value)
            return SweepSpec.from_dict(nested)
        except SweepSpecError as err:
            raise _with_flat_keys(err, flat) from None

    @staticmethod
    def _merge_base(nested: dict, value) -> None:
        grid, base = nested["grid"], nested["base"]
        if isinstance(value, TrainConfig):  # the grid keeps its axes
            nested["base"] = _config_dict(value, skip=[a for a in PLANNER_AXES if a in grid])
            return
        if not isinstance(value, Mapping):
            _fail("base", value, "expected a TrainConfig or a dict of its settings")
        for key, setting in value.items():
            if key != "planner":
                base[key] = setting
                continue
            if isinstance(setting, PlannerConfig):
                setting = _config_dict(setting, skip=[a for a in PLANNER_AXES if a in grid])
            if not isinstance(setting, Mapping):
                _fail("base.planner", setting, "expected a PlannerConfig or a dict")
            for name in setting:
                grid.pop(name, None)
            base["planner"] = {**base["planner"], **setting}

    # ------------------------------------------------------------------ the grid

    def axis(self, name: str, model: str | None = None) -> tuple:
        """The values of axis ``name``; for a per-model axis, those of ``model``."""
        value = self.grid[name]
        if isinstance(value, dict):
            if model is None:
                raise ValueError(f"axis {name!r} has values per model: name the model")
            return value[model]
        return value

    def groups(self) -> list[Group]:
        """Structural settings, one compiled program each (mechanism and size outermost)."""
        out = []
        for mechanism, size, model in itertools.product(
                self.grid["mechanism"], self.grid["size"], self.grid["model"]):
            l_qs = self.axis("l_q", model)
            if model == "gppn":
                l_qs = l_qs[:1]  # GPPN has no q-channels: more values would repeat runs
            for k, f, l_h, l_q in itertools.product(self.axis("k", model), self.axis("f", model),
                                                    self.axis("l_h", model), l_qs):
                out.append(Group(mechanism, size, model, k, f, l_h, l_q))
        return out

    def runs(self) -> list[dict]:
        """The runs of every group: dicts of the HParams fields and ``seed`` (innermost)."""
        return [dict(zip(RUN_AXES, combo, strict=True))
                for combo in itertools.product(*(self.grid[axis] for axis in RUN_AXES))]

    def num_runs(self) -> int:
        return len(self.groups()) * len(self.runs())

    def train_config(self, group: Group) -> TrainConfig:
        """The static training configuration of ``group``: the base with its axes."""
        planner = dataclasses.replace(self.base.planner,
                                      **{axis: getattr(group, axis) for axis in PLANNER_AXES})
        return dataclasses.replace(self.base, planner=planner)


@functools.cache
def _default_flat() -> dict:
    return SweepSpec()._flat_all()


def run_hparams(run: dict) -> HParams:
    """The HParams of one entry of :meth:`SweepSpec.runs`."""
    return HParams(**{name: run[name] for name in HParams._fields})
