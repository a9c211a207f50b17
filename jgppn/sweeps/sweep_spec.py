"""A sweep specification: a grid over one base training configuration, checked up front.

A :class:`SweepSpec` has four parts:

- ``base``: one :class:`~jgppn.train.training.TrainConfig`, with its nested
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
  - **run** axes: the :class:`~jgppn.train.training.HParams` fields (``learning_rate``,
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
:data:`jgppn.io.configio.FORMAT_KEY`). Files of format 1, from before it (one flat object:
``"models"``, ``"ks"``, ``"seeds": 3``, ``"epochs"``, ``"data_dir"``, ... with no ``"format"``),
are still read: each
flat key names its place in the new form (:data:`FLAT_KEYS`: an axis's flat key is its name
plus ``s``, a base field's its own name, ``data``/``data_seed``/``data_dir`` the data path,
seed and directory), and a flat ``seeds`` count ``N`` means seeds ``0..N-1``; such a spec
equals the one written anew, so old sweep directories resume. ``replace`` and the attributes
of a spec accept the flat names too (``spec.replace(ks=[5])``, ``spec.batch_size``), for
callers written against the flat form.

Any unknown key, empty grid, duplicate value or value out of range raises one
:class:`SweepSpecError` naming the key and the value; nothing touches JAX here. The checks
and :class:`DataSpec` live in :mod:`jgppn.sweeps.sweep_values`, the flat layout in
:mod:`jgppn.sweeps.sweep_flat`; their public names import from here too.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from jgppn.models import PlannerConfig
from jgppn.sweeps.sweep_flat import (  # noqa: F401  (FORMAT_1_KEYS: re-exported)
    FLAT_KEYS,
    FORMAT_1_KEYS,
    flat_dict,
    flat_value,
    read_flat,
    set_flat,
    unknown_keys,
    with_flat_keys,
)
from jgppn.sweeps.sweep_values import (  # noqa: F401  (MAX_SEED: re-exported)
    AXES,
    DEFAULT_SEEDS,
    FORMAT_KEY,
    FORMAT_VERSION,
    MAX_SEED,
    PER_MODEL_AXES,
    PLANNER_AXES,
    RUN_AXES,
    STRUCTURAL_AXES,
    DataSpec,
    SweepSpecError,
    axis_values,
    build_config,
    check_object,
    config_dict,
    fail,
    flatten,
    int_setting,
)
from jgppn.train.training import HParams, TrainConfig

# The top-level keys of the nested form.
TOP_KEYS = (FORMAT_KEY, "name", "base", "grid", "data")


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
            fail("name", self.name, "must be a non-empty string")
        base = self.base if isinstance(self.base, TrainConfig) else build_config(
            TrainConfig, self.base, "base")
        check_object(base, TrainConfig, "base")
        check_object(base.planner, PlannerConfig, "base.planner")
        data = self.data if isinstance(self.data, DataSpec) else build_config(
            DataSpec, self.data, "data")
        check_object(data, DataSpec, "data")
        if not isinstance(self.grid, Mapping):
            fail("grid", self.grid, "expected an object mapping axis names to lists")
        unknown = [k for k in self.grid if k not in AXES]
        if unknown:
            raise unknown_keys(unknown, AXES)
        grid = {}
        for axis in STRUCTURAL_AXES[:3]:
            grid[axis] = axis_values(axis, self.grid.get(axis, self._default(axis, base,
                                                                               data)),
                                      f"grid.{axis}")
        for axis in PER_MODEL_AXES:
            value = self.grid.get(axis, self._default(axis, base, data))
            key = f"grid.{axis}"
            if isinstance(value, Mapping):
                unknown = [m for m in value if m not in grid["model"]]
                if unknown:
                    fail(key, value, f"models {sorted(unknown)} are not in the model axis "
                                      f"{list(grid['model'])}")
                missing = [m for m in grid["model"] if m not in value]
                if missing:
                    fail(key, value, f"no values for models {missing}")
                grid[axis] = {m: axis_values(axis, value[m], f"{key}[{m!r}]")
                              for m in grid["model"]}
            else:
                grid[axis] = axis_values(axis, value, key)
        for axis in RUN_AXES:
            grid[axis] = axis_values(axis, self.grid.get(axis, self._default(axis, base,
                                                                               data)),
                                      f"grid.{axis}")
        set_("grid", grid)
        first = self.groups()[0]
        set_("base", dataclasses.replace(base, planner=dataclasses.replace(
            base.planner, **{axis: getattr(first, axis) for axis in PLANNER_AXES})))
        set_("data", dataclasses.replace(data, size=first.size))
        int_setting("data.train_size", self.data.train_size, self.base.batch_size,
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
        return cls._from_nested(raw) if nested else read_flat(raw, cls._from_nested)

    @classmethod
    def _from_nested(cls, raw: Mapping) -> SweepSpec:
        unknown = [k for k in raw if k not in TOP_KEYS]
        if unknown:
            raise unknown_keys(unknown, TOP_KEYS)
        version = raw.get(FORMAT_KEY, FORMAT_VERSION)
        if version != FORMAT_VERSION:
            fail(FORMAT_KEY, version, f"this code reads format {FORMAT_VERSION} (or the flat "
                                       f"format 1, which has no {FORMAT_KEY!r} entry)")
        base, grid, data = (raw.get(part, {}) for part in ("base", "grid", "data"))
        for part, value in (("base", base), ("grid", grid), ("data", data)):
            if not isinstance(value, Mapping):
                fail(part, value, "expected an object")
        planner = base.get("planner", {})
        twice = [(f"base.planner.{axis}", planner[axis], axis) for axis in PLANNER_AXES
                 if isinstance(planner, Mapping) and axis in planner and axis in grid]
        if "size" in data and "size" in grid:
            twice.append(("data.size", data["size"], "size"))
        if twice:
            key, value, axis = twice[0]
            fail(key, value, f"the grid also has {axis}={grid[axis]!r}: give it in one place")
        named = {"name": raw["name"]} if "name" in raw else {}
        return cls(**named, base=build_config(TrainConfig, base, "base"), grid=grid,
                   data=build_config(DataSpec, data, "data"))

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
        base = config_dict(self.base, skip=PLANNER_AXES)
        base["planner"] = base.pop("planner")  # the nested part last, for reading
        return {FORMAT_KEY: FORMAT_VERSION, "name": self.name, "base": base, "grid": grid,
                "data": config_dict(self.data, skip=("size",))}

    def dotted_dict(self) -> dict:
        """:meth:`to_dict` as one level of dotted keys (``"base.epochs"``, ``"grid.k"``,
        ``"grid.f.vin"``), without the format entry: what a resumed sweep compares."""
        out = flatten(self.to_dict())
        del out[FORMAT_KEY]
        return out

    def flat_dict(self) -> dict:
        """The spec in the flat form of format-1 files (every key of that form), plus each
        setting added since under its flat key where it differs from its default: the flat
        form of a spec that format 1 could hold is exactly what format 1 held."""
        return flat_dict(self)

    def __getattr__(self, name: str):
        """The flat (format 1) names of settings: ``spec.ks``, ``spec.batch_size``, ..."""
        if name in FLAT_KEYS and name != "data":
            return flat_value(self, name)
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
                    fail("grid", value, "expected an object mapping axis names to lists")
                nested["grid"].update(value)
            elif key == "data" and isinstance(value, Mapping | DataSpec):
                if isinstance(value, DataSpec):
                    value = config_dict(value)
                if "size" in value:
                    nested["grid"].pop("size", None)
                nested["data"].update(value)
            elif key in FLAT_KEYS:
                flat[key] = value
            else:
                raise unknown_keys([key], ["name", "base", "grid", "data", *FLAT_KEYS])
        try:
            for key, value in flat.items():
                set_flat(nested, key, value)
            return SweepSpec.from_dict(nested)
        except SweepSpecError as err:
            raise with_flat_keys(err, flat) from None

    @staticmethod
    def _merge_base(nested: dict, value) -> None:
        grid, base = nested["grid"], nested["base"]
        if isinstance(value, TrainConfig):  # the grid keeps its axes
            nested["base"] = config_dict(value, skip=[a for a in PLANNER_AXES if a in grid])
            return
        if not isinstance(value, Mapping):
            fail("base", value, "expected a TrainConfig or a dict of its settings")
        for key, setting in value.items():
            if key != "planner":
                base[key] = setting
                continue
            if isinstance(setting, PlannerConfig):
                setting = config_dict(setting, skip=[a for a in PLANNER_AXES if a in grid])
            if not isinstance(setting, Mapping):
                fail("base.planner", setting, "expected a PlannerConfig or a dict")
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


def run_hparams(run: dict) -> HParams:
    """The HParams of one entry of :meth:`SweepSpec.runs`."""
    return HParams(**{name: run[name] for name in HParams._fields})
