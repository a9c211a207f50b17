"""A sweep specification: a small declarative grid, checked before anything is compiled.

A :class:`SweepSpec` is a grid over seeds × float hyperparameters × structural settings
(model, mechanism, maze size, K, F, l_h, l_q), plus the static training settings shared by
every run. In JSON (``SweepSpec.from_file``) it reads, for example::

    {"models": ["vin", "gppn"], "mechanisms": ["news"], "ks": [10, 20],
     "fs": {"vin": [5], "gppn": [9]}, "seeds": 3, "learning_rates": [1e-3, 5e-3],
     "epochs": 30, "train_size": 25000}

Every grid key takes a list (a bare value means a one-element list). ``ks``, ``fs``, ``l_hs``
and ``l_qs`` may instead map model names to lists, so that each model gets its own values.
``seeds`` is a count (``3`` means seeds 0, 1, 2) or an explicit list.

The grid splits in two:

- **groups** (:meth:`SweepSpec.groups`): the product of the structural settings. They change
  array shapes, so each group is one compiled program. ``l_q`` is ignored by GPPN, so a GPPN
  group takes only the first ``l_qs`` value instead of repeating identical runs.
- **runs** within a group (:meth:`SweepSpec.runs`): seeds × learning_rates × max_grad_norms
  × rmsprop_decays × rmsprop_eps, stacked along a leading run axis of that one program (seeds
  innermost, so a configuration's seeds are contiguous).

Any unknown key, empty grid, duplicate value or value out of range raises one
:class:`SweepSpecError` naming the key and the value; nothing touches JAX here.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
from dataclasses import dataclass
from typing import Any

from jgppn.mazes import MIN_SIZE
from jgppn.mechanisms import get_mechanism
from jgppn.models import PlannerConfig
from jgppn.models.config import DTYPES, GATES, MODELS
from jgppn.training import OPTIMIZERS, HParams, TrainConfig

# Structural grid keys, in the order groups are enumerated (outermost first: a dataset is
# loaded once for all the groups that use it).
STRUCTURAL_KEYS = ("mechanisms", "sizes", "models", "ks", "fs", "l_hs", "l_qs")
PER_MODEL_KEYS = ("ks", "fs", "l_hs", "l_qs")
# Float grid keys and the HParams field each one sweeps.
FLOAT_KEYS = {"learning_rates": "learning_rate", "max_grad_norms": "max_grad_norm",
              "rmsprop_decays": "rmsprop_decay", "rmsprop_eps": "rmsprop_eps"}
MAX_SEED = 2**31 - 1


class SweepSpecError(ValueError):
    """A sweep specification that cannot run; the message names the key and the value."""


def _fail(key: str, value, why: str):
    raise SweepSpecError(f"sweep spec: {key}={value!r}: {why}")


def _as_list(key: str, value) -> tuple:
    if isinstance(value, list | tuple):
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


def _int_list(key: str, value, minimum: int, odd: bool = False) -> tuple[int, ...]:
    values = _as_list(key, value)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int):
            _fail(key, value, f"{v!r} is not an integer")
        if v < minimum:
            _fail(key, value, f"{v} is below the minimum {minimum}")
        if odd and v % 2 == 0:
            _fail(key, value, f"{v} is even: kernel sizes must be odd ('same' zero padding)")
    return values


def _float_list(key: str, value, low: float, high: float | None = None) -> tuple[float, ...]:
    values = _as_list(key, value)
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float):
            _fail(key, value, f"{v!r} is not a number")
        v = float(v)
        if not math.isfinite(v) or v <= low or (high is not None and v >= high):
            bound = f"in ({low:g}, {high:g})" if high is not None else f"> {low:g}"
            _fail(key, value, f"{v!r} is out of range: must be finite and {bound}")
        out.append(v)
    return tuple(out)


def _name_list(key: str, value, known, canonical=lambda v: v) -> tuple[str, ...]:
    values = _as_list(key, value)
    out = []
    for v in values:
        if not isinstance(v, str):
            _fail(key, value, f"{v!r} is not a name")
        try:
            name = canonical(v)
        except (KeyError, TypeError, ValueError):
            name = None
        if name is None or name not in known:
            _fail(key, value, f"unknown {key[:-1]} {v!r}; expected one of {tuple(known)}")
        out.append(name)
    if len(set(out)) != len(out):
        _fail(key, value, "duplicate values")
    return tuple(out)


def _seeds(value) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            _fail("seeds", value, "a seed count must be >= 1")
        if value > MAX_SEED:
            _fail("seeds", value, f"a seed count must be <= {MAX_SEED}")
        return tuple(range(value))
    seeds = _int_list("seeds", value, 0)
    if max(seeds) > MAX_SEED:
        _fail("seeds", value, f"seeds must be <= {MAX_SEED}")
    return seeds


def _int_setting(key: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        _fail(key, value, f"must be an integer >= {minimum}")
    return value


def _choice(key: str, value, known) -> str:
    if value not in known:
        _fail(key, value, f"expected one of {tuple(known)}")
    return value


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
    """A grid of training runs; validated and normalised on construction (see module doc)."""

    name: str = "sweep"
    # structural grid (one compiled program per combination)
    models: Any = ("gppn",)
    mechanisms: Any = ("news",)
    sizes: Any = (15,)
    ks: Any = (20,)
    fs: Any = (9,)
    l_hs: Any = (150,)
    l_qs: Any = (600,)
    # run grid (stacked along the run axis of each program)
    seeds: Any = (0,)
    learning_rates: Any = (1e-3,)
    max_grad_norms: Any = (40.0,)
    rmsprop_decays: Any = (0.99,)
    rmsprop_eps: Any = (1e-6,)
    # static training settings shared by every run
    epochs: int = 30
    batch_size: int = 32
    optimizer: str = "rmsprop"
    mask_walls: bool = False
    eval_batch_size: int = 128
    gppn_gate: str = "single"
    dtype: str = "float32"
    unroll: int = 1
    micro_batch: int = 0  # mazes per forward/backward pass (speed only); 0: automatic
    # data: a file (``{mechanism}`` and ``{size}`` are substituted), or built and cached
    data: str | None = None
    train_size: int = 25000
    valid_size: int = 5000
    test_size: int = 5000
    data_seed: int = 0
    data_dir: str = "data"

    def __post_init__(self):
        set_ = lambda key, value: object.__setattr__(self, key, value)  # noqa: E731
        if not isinstance(self.name, str) or not self.name:
            _fail("name", self.name, "must be a non-empty string")
        set_("models", _name_list("models", self.models, MODELS, str.lower))
        set_("mechanisms", _name_list("mechanisms", self.mechanisms, ("news", "moore",
                                      "diffdrive"), lambda v: get_mechanism(v).name))
        set_("sizes", _int_list("sizes", self.sizes, MIN_SIZE))
        checks = {"ks": dict(minimum=1), "fs": dict(minimum=1, odd=True),
                  "l_hs": dict(minimum=1), "l_qs": dict(minimum=1)}
        for key, kwargs in checks.items():
            value = getattr(self, key)
            if isinstance(value, dict):
                unknown = set(value) - set(self.models)
                if unknown:
                    _fail(key, value, f"models {sorted(unknown)} are not in models="
                                      f"{list(self.models)}")
                missing = [m for m in self.models if m not in value]
                if missing:
                    _fail(key, value, f"no values for models {missing}")
                set_(key, {m: _int_list(f"{key}[{m!r}]", value[m], **kwargs)
                           for m in self.models})
            else:
                set_(key, _int_list(key, value, **kwargs))
        set_("seeds", _seeds(self.seeds))
        set_("learning_rates", _float_list("learning_rates", self.learning_rates, 0.0))
        set_("max_grad_norms", _float_list("max_grad_norms", self.max_grad_norms, 0.0))
        set_("rmsprop_decays", _float_list("rmsprop_decays", self.rmsprop_decays, 0.0, 1.0))
        set_("rmsprop_eps", _float_list("rmsprop_eps", self.rmsprop_eps, 0.0))
        for key in ("epochs", "batch_size", "eval_batch_size", "unroll"):
            _int_setting(key, getattr(self, key), 1)
        _int_setting("micro_batch", self.micro_batch, 0)
        _choice("optimizer", self.optimizer, OPTIMIZERS)
        _choice("gppn_gate", self.gppn_gate, GATES)
        _choice("dtype", self.dtype, DTYPES)
        if not isinstance(self.mask_walls, bool):
            _fail("mask_walls", self.mask_walls, "must be true or false")
        _int_setting("train_size", self.train_size, self.batch_size)
        _int_setting("valid_size", self.valid_size, 1)
        _int_setting("test_size", self.test_size, 1)
        _int_setting("data_seed", self.data_seed, 0)
        if not isinstance(self.data_dir, str) or not self.data_dir:
            _fail("data_dir", self.data_dir, "must be a directory name")
        if self.data is not None:
            if not isinstance(self.data, str) or not self.data:
                _fail("data", self.data, "must be a file path (or null to build datasets)")
            try:
                self.data.format(mechanism="news", size=15)
            except (KeyError, IndexError, ValueError) as err:
                _fail("data", self.data, f"only {{mechanism}} and {{size}} may be substituted "
                                         f"({err!r})")
        for group in self.groups():  # anything left that the planner itself refuses
            try:
                self.train_config(group)
            except ValueError as err:
                raise SweepSpecError(f"sweep spec: group {group.name}: {err}") from None

    # ------------------------------------------------------------------ reading and writing

    @classmethod
    def from_dict(cls, raw: dict) -> SweepSpec:
        """A spec from a JSON-like dict; unknown keys are an error."""
        if not isinstance(raw, dict):
            raise SweepSpecError(f"sweep spec: expected a JSON object, got {type(raw).__name__}")
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in raw if k not in known]
        if unknown:
            raise SweepSpecError(f"sweep spec: unknown key(s) {unknown}; known keys: {known}")
        return cls(**raw)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> SweepSpec:
        """A spec from a JSON file."""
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
            raise SweepSpecError(f"{path}: {err}") from None

    def to_dict(self) -> dict:
        """The normalised spec as plain JSON types (``from_dict`` of it is this spec)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, dict):
                value = {k: list(v) for k, v in value.items()}
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    def replace(self, **changes) -> SweepSpec:
        return SweepSpec.from_dict({**self.to_dict(), **changes})

    # ------------------------------------------------------------------ the grid

    def values_for(self, key: str, model: str) -> tuple:
        """The grid of ``key`` (one of ks, fs, l_hs, l_qs) that applies to ``model``."""
        value = getattr(self, key)
        return value[model] if isinstance(value, dict) else value

    def groups(self) -> list[Group]:
        """Structural settings, one compiled program each (mechanism and size outermost)."""
        out = []
        for mechanism, size, model in itertools.product(self.mechanisms, self.sizes,
                                                        self.models):
            l_qs = self.values_for("l_qs", model)
            if model == "gppn":
                l_qs = l_qs[:1]  # GPPN has no q-channels: more values would repeat runs
            for k, f, l_h, l_q in itertools.product(self.values_for("ks", model),
                                                    self.values_for("fs", model),
                                                    self.values_for("l_hs", model), l_qs):
                out.append(Group(mechanism, size, model, k, f, l_h, l_q))
        return out

    def runs(self) -> list[dict]:
        """The runs of every group: dicts of ``seed`` and the HParams fields."""
        grids = [getattr(self, key) for key in FLOAT_KEYS] + [self.seeds]
        names = list(FLOAT_KEYS.values()) + ["seed"]
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grids)]

    def num_runs(self) -> int:
        return len(self.groups()) * len(self.runs())

    def train_config(self, group: Group) -> TrainConfig:
        """The static training configuration of ``group``."""
        planner = PlannerConfig(model=group.model, mechanism=group.mechanism, k=group.k,
                                f=group.f, l_h=group.l_h, l_q=group.l_q,
                                gppn_gate=self.gppn_gate, dtype=self.dtype, unroll=self.unroll)
        return TrainConfig(planner=planner, epochs=self.epochs, batch_size=self.batch_size,
                           optimizer=self.optimizer, mask_walls=self.mask_walls,
                           eval_batch_size=self.eval_batch_size, micro_batch=self.micro_batch)


def run_hparams(run: dict) -> HParams:
    """The HParams of one entry of :meth:`SweepSpec.runs`."""
    return HParams(**{name: run[name] for name in HParams._fields})
