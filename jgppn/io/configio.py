"""One serialiser for the configuration types: frozen dataclasses and NamedTuples <-> JSON.

- :func:`to_dict` ``(obj) -> dict``: a dataclass (nested ones included) or a NamedTuple as
  plain JSON types; tuples become lists.
- :func:`from_dict` ``(cls, raw) -> cls``: the inverse, driven by ``cls``'s field types: a
  list becomes a tuple where the field is a tuple, a dict is rebuilt as the field's
  dataclass, a missing field takes its default (so adding a field with a default needs no
  migration), and unknown fields, at any depth, are one :class:`ConfigError` naming each
  (as a dotted path) with its class. Values are checked by the classes themselves.
- :func:`to_record` / :func:`from_record`: the same, with the format version of the stored
  layout in a top-level ``"format"`` entry (:data:`FORMAT_KEY`).

**Format versions.** :data:`FORMAT` is the layout written now. A record without the key is
format 1: the layout of every file written before the key existed, which is the same
layout. Adding a field with a default, or removing one that nobody reads, is not a new
format (missing fields take their defaults). Renaming or restructuring a field is: bump
:data:`FORMAT` and add a ``MIGRATIONS[old]`` function that turns a format-``old`` record
into a format-``old + 1`` one. A record of a format newer than :data:`FORMAT` is refused.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Mapping

FORMAT = 1
"""The format version of the records :func:`to_record` writes."""

FORMAT_KEY = "format"
"""The entry of a record holding its format version (absent: format 1)."""

MIGRATIONS: dict[int, Callable[[dict], dict]] = {}
"""``MIGRATIONS[n](raw)``: a format-``n`` record (its format entry removed) as format
``n + 1``. Empty while every format so far is format 1."""


class ConfigError(ValueError):
    """A stored configuration that cannot be read back; the message names what and why."""


def _is_namedtuple(cls) -> bool:
    return isinstance(cls, type) and issubclass(cls, tuple) and hasattr(cls, "_fields")


def is_config_class(cls) -> bool:
    """True for the classes this module serialises: dataclasses and NamedTuples."""
    return (isinstance(cls, type) and dataclasses.is_dataclass(cls)) or _is_namedtuple(cls)


def _plain(value):
    """``value`` as JSON types: configs as dicts, tuples and lists as lists."""
    if is_config_class(type(value)):
        return to_dict(value)
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if hasattr(value, "tolist") and hasattr(value, "dtype"):  # numpy / jax arrays, scalars
        return value.tolist()
    return value


def to_dict(obj) -> dict:
    """A dataclass or NamedTuple instance as a dict of JSON types (field order kept)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if _is_namedtuple(type(obj)):
        return {name: _plain(value) for name, value in obj._asdict().items()}
    raise TypeError(f"to_dict needs a dataclass or NamedTuple instance, got {obj!r}")


def field_names(cls) -> tuple[str, ...]:
    """The fields of a dataclass or NamedTuple class, in order."""
    if dataclasses.is_dataclass(cls):
        return tuple(f.name for f in dataclasses.fields(cls))
    if _is_namedtuple(cls):
        return tuple(cls._fields)
    raise TypeError(f"{cls!r} is neither a dataclass nor a NamedTuple class")


def field_types(cls) -> dict[str, object]:
    """``{field: resolved type hint}`` of a dataclass or NamedTuple class."""
    hints = typing.get_type_hints(cls)
    return {name: hints.get(name, typing.Any) for name in field_names(cls)}


def union_members(hint) -> tuple:
    """The members of a union hint (``X | None`` -> ``(X, NoneType)``), else ``(hint,)``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return (hint,)


def _unknown_fields(cls, raw, path: str, found: list[str]) -> None:
    """Append ``"path.name (Class)"`` for every key of ``raw`` (at any depth) that ``cls``
    has no field for."""
    if not isinstance(raw, Mapping):
        return
    hints = field_types(cls)
    for name, value in raw.items():
        where = f"{path}{name}"
        if name not in hints:
            found.append(f"{where} ({cls.__name__})")
            continue
        for member in union_members(hints[name]):
            if is_config_class(member):
                _unknown_fields(member, value, f"{where}.", found)
                break


def _convert(hint, value, where: str, error: type[Exception]):
    """``value`` (JSON types) for a field of type ``hint``: nested configs rebuilt, lists
    turned into tuples where the field is a tuple."""
    if value is None:
        return None
    for member in union_members(hint):
        if is_config_class(member):
            if not isinstance(value, Mapping):
                raise error(f"configuration field {where} must be a mapping of "
                            f"{member.__name__} fields, got {value!r}")
            return _build(member, value, f"{where}.", error)
        origin = typing.get_origin(member) or member
        if origin is tuple and isinstance(value, list | tuple):
            args = typing.get_args(member)
            if len(args) == 2 and args[1] is Ellipsis:
                args = (args[0],) * len(value)
            if len(args) != len(value):  # a wrong length: the class's own check names it
                return tuple(value)
            return tuple(_convert(a, v, f"{where}[{i}]", error)
                         for i, (a, v) in enumerate(zip(args, value, strict=True)))
    return value


def _build(cls, raw: Mapping, path: str, error: type[Exception]):
    hints = field_types(cls)
    values = {name: _convert(hints[name], value, f"{path}{name}", error)
              for name, value in raw.items()}
    return cls(**values)


def from_dict(cls, raw, error: type[Exception] = ConfigError):
    """An instance of ``cls`` (a dataclass or NamedTuple class) from :func:`to_dict`'s
    output, or an older one: missing fields take their defaults.

    Unknown fields (at any depth) raise one ``error`` (a ValueError subclass, default
    :class:`ConfigError`) naming each as ``path (Class)``; a value the class refuses raises
    the class's own ValueError.
    """
    if not is_config_class(cls):
        raise TypeError(f"{cls!r} is neither a dataclass nor a NamedTuple class")
    if not isinstance(raw, Mapping):
        raise error(f"a {cls.__name__} configuration must be a mapping, got {raw!r}")
    unknown: list[str] = []
    _unknown_fields(cls, raw, "", unknown)
    if unknown:
        raise error(f"unknown configuration fields {unknown}")
    return _build(cls, raw, "", error)


def record_format(raw: Mapping) -> int:
    """The format version of a stored record (1 when it has no :data:`FORMAT_KEY`)."""
    version = raw.get(FORMAT_KEY, 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ConfigError(f"configuration format must be an integer >= 1, got {version!r}")
    return version


def to_record(obj) -> dict:
    """:func:`to_dict` with the current :data:`FORMAT` as its first entry."""
    fields = to_dict(obj)
    if FORMAT_KEY in fields:
        raise TypeError(f"{type(obj).__name__} has a field named {FORMAT_KEY!r}, the "
                        "format entry's name")
    return {FORMAT_KEY: FORMAT, **fields}


def from_record(cls, raw, error: type[Exception] = ConfigError):
    """:func:`from_dict` of a stored record of any format up to :data:`FORMAT` (migrated
    first; without a format entry it is format 1). A newer format raises ``error``."""
    if not isinstance(raw, Mapping):
        raise error(f"a {cls.__name__} configuration must be a mapping, got {raw!r}")
    try:
        version = record_format(raw)
    except ConfigError as err:
        raise error(str(err)) from None
    if version > FORMAT:
        raise error(f"configuration format {version} is newer than this jgppn reads "
                    f"(format {FORMAT}); update jgppn to read it")
    body = {k: v for k, v in raw.items() if k != FORMAT_KEY}
    for old in range(version, FORMAT):
        body = MIGRATIONS[old](body)
    return from_dict(cls, body, error)


__all__ = ["FORMAT", "FORMAT_KEY", "MIGRATIONS", "ConfigError", "field_names", "field_types",
           "from_dict", "from_record", "is_config_class", "record_format", "to_dict",
           "to_record", "union_members"]
