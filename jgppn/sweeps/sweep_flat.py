"""The flat layout of format-1 sweep specs (:mod:`jgppn.sweeps.sweep_spec`), read and written.

Before the nested form a ``spec.json`` was one flat object (``"models"``, ``"ks"``,
``"seeds": 3``, ``"epochs"``, ``"data_dir"``, ...). :data:`FLAT_KEYS` names each flat key's
place in the nested form (an axis's flat key is its name plus ``s``, a base field's its own
name, ``data``/``data_seed``/``data_dir`` the data path, seed and directory); a flat
``seeds`` count ``N`` means seeds ``0..N-1``. :func:`read_flat` turns such a file into the
nested form, :func:`flat_dict` writes a spec back in the flat form, and errors name the flat
key the caller wrote.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping

from jgppn.models import PlannerConfig
from jgppn.sweeps.sweep_values import (
    AXES,
    FORMAT_KEY,
    FORMAT_VERSION,
    MAX_SEED,
    PLANNER_AXES,
    DataSpec,
    SweepSpecError,
    fail,
)
from jgppn.train.training import TrainConfig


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


def _flat_key_of(key: str) -> str | None:
    """The flat name of an error's key (``grid.f['vin']`` -> ``fs['vin']``), if it has one."""
    path, bracket, rest = key.partition("[")
    flat = _FLAT_OF_PATH.get(path)
    return None if flat is None else flat + bracket + rest


def with_flat_keys(err: SweepSpecError, given) -> SweepSpecError:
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
            fail("seeds", value, "a seed count must be >= 1")
        if value > MAX_SEED:
            fail("seeds", value, f"a seed count must be <= {MAX_SEED}")
        return list(range(value))
    return value


def set_flat(nested: dict, key: str, value) -> None:
    """Put flat ``key`` = ``value`` into a nested-form dict."""
    *parents, leaf = FLAT_KEYS[key]
    if key == "seeds":
        value = _flat_seeds(value)
    node = nested
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def unknown_keys(unknown, known) -> SweepSpecError:
    hints = [f"{k!r} is a flat (format 1) key: write it as {'.'.join(FLAT_KEYS[k])}"
             for k in unknown if k in FLAT_KEYS]
    hint = f" ({'; '.join(hints)})" if hints else ""
    return SweepSpecError(f"sweep spec: unknown key(s) {list(unknown)}; known keys: "
                          f"{list(known)}{hint}")



def read_flat(raw: Mapping, read_nested: Callable):
    """``read_nested`` of the nested form of the flat spec ``raw`` (a spec); errors name the
    flat keys ``raw`` used."""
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
                set_flat(nested, key, value)
        return read_nested(nested)
    except SweepSpecError as err:
        raise with_flat_keys(err, raw) from None


def flat_value(spec, key: str):
    """The setting of ``spec`` under the flat key ``key``."""
    kind, *rest = FLAT_KEYS[key]
    if kind == "grid":
        return spec.grid[rest[0]]
    node = getattr(spec, kind)
    for part in rest:
        node = getattr(node, part)
    return node


def flat_all(spec) -> dict:
    """Every flat key of ``spec``, as plain JSON types."""
    out = {"name": spec.name}
    for key in FLAT_KEYS:
        value = flat_value(spec, key)
        if isinstance(value, dict):
            value = {m: list(v) for m, v in value.items()}
        elif isinstance(value, tuple):
            value = list(value)
        out[key] = value
    return out


def flat_dict(spec) -> dict:
    """``spec`` in the flat form of format-1 files (every key of that form), plus each
    setting added since under its flat key where it differs from its default."""
    out, defaults = flat_all(spec), _default_flat(type(spec))
    return {k: v for k, v in out.items() if k in FORMAT_1_KEYS or v != defaults[k]}


@functools.cache
def _default_flat(cls) -> dict:
    return flat_all(cls())
