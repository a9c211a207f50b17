"""Shared command-line pieces: planner/training flags and dataset loading or building.

The planner and training flags are generated from the configuration classes' fields
(:class:`~jgppn.models.PlannerConfig`, :class:`~jgppn.train.training.TrainConfig`,
:class:`~jgppn.train.training.HParams`): one flag per field, ``--`` and the field name with ``-``
for ``_`` (``l_h`` -> ``--l-h``; renamed in :data:`FLAG_NAMES`), the field's default, its
type from the annotation, its help from :data:`HELP`, and the accepted values of closed
sets (:data:`CHOICES`) in the usage. A field added to those classes becomes a flag with no
change here. Values are checked by the classes when :func:`configs_from_args` builds them,
so a bad value is one ValueError naming it (``--impl matmul``: "unknown impl 'matmul'...").
"""

from __future__ import annotations

import argparse
import os
import typing

from jgppn.io import configio
from jgppn.models import PlannerConfig
from jgppn.models.config import DTYPES, GATES, GROUPS, IMPLS, MODELS
from jgppn.train.training import OPTIMIZERS, HParams, TrainConfig
from jgppn.worlds.data import Dataset, build_dataset, load_dataset, save_dataset
from jgppn.worlds.mechanisms import MECHANISMS

SECTIONS = (("planner", (PlannerConfig,)), ("training", (TrainConfig, HParams)))
"""Argument groups and the classes whose fields they hold (nested configuration fields,
such as ``TrainConfig.planner``, are filled from their own class's flags)."""

FLAG_NAMES = {"learning_rate": "lr"}
"""Fields whose flag is not the field's name: field -> flag (without ``--``)."""

CHOICES = {"model": MODELS, "mechanism": tuple(MECHANISMS), "gppn_gate": GATES,
           "dtype": DTYPES, "impl": IMPLS, "optimizer": OPTIMIZERS, "group": GROUPS}
"""The closed sets the configuration classes validate, shown in the usage."""

HELP = {
    # PlannerConfig
    "model": "planner architecture",
    "mechanism": "movement mechanism (the dataset's)",
    "k": "planning iterations K",
    "f": "recurrent kernel size F (odd)",
    "l_h": "hidden channels",
    "l_q": "VIN q channels (DT-VIN: latent actions)",
    "gppn_gate": "GPPN gate: one-channel conv into a per-cell LSTM, or a ConvLSTM",
    "dtype": "compute dtype (parameters stay float32)",
    "hyper_kernel": "Hyper-VIN hypernetwork's receptive field over the maze (odd; 1: its own "
                    "cell only)",
    "group": "symmetry group of symvin/symgppn (d4: rotations and mirrors; c4: rotations)",
    "equivariant_head": "symvin/symgppn: an exactly equivariant readout instead of a plain 1x1 "
                        "conv",
    "impl": "how the planner computes (speed only; auto: custom on CPU, conv on GPU/TPU)",
    "unroll": "scan unroll (speed)",
    "remat": "checkpoint the recurrence every n steps in the backward pass (memory; 0 off, "
             "-1 every round(sqrt(K)) steps)",
    # TrainConfig
    "epochs": "training epochs",
    "batch_size": "mazes per training batch",
    "optimizer": "optimizer (after clipping to --max-grad-norm)",
    "mask_walls": "average the loss over free states only",
    "eval_batch_size": "mazes per evaluation batch (speed only)",
    "micro_batch": "mazes per forward/backward pass (speed only; 0 automatic)",
    "highway_loss": "add DT-VIN's adaptive highway loss: every J-th layer's policy, over the "
                    "states whose shortest path is at most that layer",
    "highway_interval": "J, the highway loss's interval between scored layers",
    # HParams
    "learning_rate": "learning rate",
    "max_grad_norm": "clip gradients to this global norm",
    "rmsprop_decay": "RMSprop decay of the squared-gradient average",
    "rmsprop_eps": "RMSprop epsilon (added outside the square root)",
}
"""Help text per field; a field without an entry is described by its class and name."""

_SCALARS = (bool, int, float, str)


def flag_name(field: str) -> str:
    """The flag of a configuration field, without ``--``: ``l_h`` -> ``l-h``."""
    return FLAG_NAMES.get(field, field).replace("_", "-")


def _dest(field: str) -> str:
    return flag_name(field).replace("-", "_")


def _scalar_type(hint, where: str):
    """The first of bool, int, float, str among the members of ``hint`` (a union such as
    ``jax.Array | float`` gives float)."""
    members = configio.union_members(hint)
    for kind in _SCALARS:
        if kind in members:
            return kind
    raise TypeError(f"{where}: no command-line flag for a field of type {hint!r}; give it "
                    "one of the types bool, int, float, str (or a tuple of them)")


def _defaults(cls) -> dict:
    """``{field: default}`` of a configuration class (every field has a default)."""
    return configio.to_dict(cls())


def _flag_fields(cls):
    """``(name, hint)`` of the fields of ``cls`` that are flags (not nested configs)."""
    for name, hint in configio.field_types(cls).items():
        if not any(configio.is_config_class(m) for m in configio.union_members(hint)):
            yield name, hint


def _tuple_hint(hint):
    """The ``tuple[...]`` member of ``hint``, or None."""
    return next((m for m in configio.union_members(hint)
                 if (typing.get_origin(m) or m) is tuple), None)


def _add_flag(group, cls, name: str, hint, default) -> None:
    where = f"{cls.__name__}.{name}"
    flag, help_text = f"--{flag_name(name)}", HELP.get(name, f"{cls.__name__} field {name}")
    kwargs = {"dest": _dest(name), "default": default}
    tuple_hint = _tuple_hint(hint)
    if tuple_hint is not None:  # tuple[int, int]: 2 values; tuple[int, ...]: one or more
        args = typing.get_args(tuple_hint) or (str, Ellipsis)
        variadic = len(args) == 2 and args[1] is Ellipsis
        kwargs.update(type=_scalar_type(args[0], where), nargs="+" if variadic else len(args))
    elif _scalar_type(hint, where) is bool:
        action = argparse.BooleanOptionalAction if default else "store_true"
        group.add_argument(flag, action=action, help=help_text, **kwargs)
        return
    else:
        kwargs["type"] = _scalar_type(hint, where)
    if name in CHOICES:
        kwargs["metavar"] = "{" + ",".join(CHOICES[name]) + "}"
    group.add_argument(flag, help=f"{help_text} (default: %(default)s)", **kwargs)


def add_training_flags(parser: argparse.ArgumentParser) -> None:
    """Every planner and training hyperparameter as a flag, with the original's default."""
    seen: dict[str, str] = {}
    for title, classes in SECTIONS:
        group = parser.add_argument_group(title)
        for cls in classes:
            defaults = _defaults(cls)
            for name, hint in _flag_fields(cls):
                if _dest(name) in seen:
                    raise TypeError(f"{cls.__name__}.{name} and {seen[_dest(name)]} would "
                                    f"share the flag --{flag_name(name)}; name one in "
                                    "FLAG_NAMES")
                seen[_dest(name)] = f"{cls.__name__}.{name}"
                _add_flag(group, cls, name, hint, defaults[name])


def _from_args(cls, args):
    """An instance of ``cls`` from the parsed flags (nested configs built likewise)."""
    values = {}
    for name, hint in configio.field_types(cls).items():
        nested = next((m for m in configio.union_members(hint)
                       if configio.is_config_class(m)), None)
        if nested is not None:
            values[name] = _from_args(nested, args)
            continue
        value = getattr(args, _dest(name))
        if isinstance(value, list) and _tuple_hint(hint) is not None:
            value = tuple(value)
        values[name] = value
    return cls(**values)


def add_data_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("data (built and cached when --data is omitted)")
    group.add_argument("--data", help="dataset file (jgppn or original layout)")
    group.add_argument("--size", type=int, default=None, help="maze size (default 15)")
    group.add_argument("--train-size", type=int, default=25000)
    group.add_argument("--valid-size", type=int, default=5000)
    group.add_argument("--test-size", type=int, default=5000)
    group.add_argument("--data-seed", type=int, default=0)
    group.add_argument("--data-dir", default="data", help="where built datasets are cached")


def configs_from_args(args) -> tuple[TrainConfig, HParams]:
    """The TrainConfig (with its PlannerConfig) and HParams of the parsed flags; a bad value
    is the ValueError of the class that refuses it."""
    return _from_args(TrainConfig, args), _from_args(HParams, args)


def dataset_from_args(args, mechanism: str, progress: bool = True) -> tuple[Dataset, str]:
    """The dataset ``--data`` names (checked against ``--mechanism``/``--size``), or one built
    to the ``--*-size`` flags and cached under ``--data-dir``."""
    if args.data:
        path = os.path.abspath(args.data)
        return load_dataset(path, mechanism=mechanism, size=args.size), path
    size = 15 if args.size is None else args.size
    name = (f"{mechanism}_{size}x{size}_{args.train_size}_{args.valid_size}_"
            f"{args.test_size}_seed{args.data_seed}.npz")
    path = os.path.abspath(os.path.join(args.data_dir, name))
    if os.path.exists(path):
        return load_dataset(path, mechanism=mechanism, size=size), path
    dataset = build_dataset(args.data_seed, mechanism, size, args.train_size,
                            args.valid_size, args.test_size, progress=progress)
    save_dataset(dataset, path)
    return dataset, path
