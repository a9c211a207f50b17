"""Pretrained planners shipped with the package: ``jgppn.pretrained(name) -> (config, params)``.

Each planner is two files of package data in ``jgppn/weights/data/``: ``NAME.npz`` (the
float32 parameters, one array per leaf, keys the leaf's path joined by ``/``) and
``NAME.json`` (its :class:`~jgppn.models.PlannerConfig`, how it was trained: dataset seed
and sizes, epochs, the run it came from, a label saying at what scale, and the %Opt / %Suc /
SPL it scores on freshly generated test mazes, with the seed and count that regenerate
them). Loading needs neither the training code nor an orbax run directory.

    config, params = jgppn.pretrained("gppn-news-15")
    logits = jgppn.make_planner(config).apply({"params": params}, mazes, goal_maps)

:func:`export` writes such a pair from a run directory (its best-by-validation parameters).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from importlib import resources

import numpy as np

from jgppn.io.fileio import atomic_open
from jgppn.models import PlannerConfig
from jgppn.worlds.mechanisms import MECHANISMS

PACKAGE = "jgppn.weights.data"
FRESH_SEED = 20181  # the seed of the fresh test mazes each planner's score is measured on


class PretrainedError(ValueError):
    """An unknown name or a damaged file; the message says which."""


def _files():
    return resources.files(PACKAGE)


def pretrained_names(mechanism: str | None = None) -> list[str]:
    """The names of the shipped planners, sorted; with ``mechanism`` (``"news"``, ``"moore"``,
    ``"diffdrive"``) only those planning with that kernel."""
    names = sorted(p.name[:-5] for p in _files().iterdir() if p.name.endswith(".json"))
    if mechanism is None:
        return names
    if mechanism not in MECHANISMS:
        raise PretrainedError(f"mechanism={mechanism!r}: one of {', '.join(MECHANISMS)}")
    return [name for name in names if _read_info(name)["config"]["mechanism"] == mechanism]


def _read_info(name: str) -> dict:
    return json.loads(_files().joinpath(f"{name}.json").read_text())


def pretrained_info(name: str) -> dict:
    """The metadata of planner ``name`` (config, training, scores on fresh mazes)."""
    names = pretrained_names()
    if name not in names:
        raise PretrainedError(f"unknown pretrained planner {name!r}; shipped: "
                              f"{', '.join(names) or 'none'}")
    return _read_info(name)


def pretrained(name: str) -> tuple[PlannerConfig, dict]:
    """``(PlannerConfig, params)`` of the shipped planner ``name`` (params: nested dicts of
    float32 numpy arrays, as ``make_planner(config).apply({"params": params}, ...)`` takes)."""
    pretrained_info(name)  # the clear error for an unknown name
    return read_planner(_files(), name)


def read_planner(root, name: str) -> tuple[PlannerConfig, dict]:
    """``(config, params)`` from ``root/NAME.json`` and ``root/NAME.npz`` (``root``: a folder
    path or an importlib.resources Traversable), checked against the config's shapes."""
    import pathlib

    root = pathlib.Path(root) if isinstance(root, str | os.PathLike) else root
    info = json.loads(root.joinpath(f"{name}.json").read_text())
    fields = {f.name for f in dataclasses.fields(PlannerConfig)}
    config = PlannerConfig(**{k: v for k, v in info["config"].items() if k in fields})
    with root.joinpath(f"{name}.npz").open("rb") as handle:
        flat = dict(np.load(io.BytesIO(handle.read())))
    expected = _param_shapes(config, info["fresh_test"]["size"])
    got = {k: tuple(v.shape) for k, v in flat.items()}
    if got != expected:
        wrong = sorted(set(got) ^ set(expected)) or sorted(
            k for k in got if got[k] != expected[k])
        raise PretrainedError(f"{name}: parameters do not match its config at {wrong[:3]}")
    return config, unflatten(flat)


def _param_shapes(config: PlannerConfig, size: int) -> dict[str, tuple]:
    import jax
    import jax.numpy as jnp

    from jgppn.models import make_planner

    o = config.num_orientations
    shapes = jax.eval_shape(
        lambda: make_planner(config).init(jax.random.key(0), jnp.zeros((1, size, size)),
                                          jnp.zeros((1, o, size, size))))["params"]
    return {k: tuple(v.shape) for k, v in flatten(shapes, arrays=False).items()}


def flatten(params, prefix: str = "", arrays: bool = True) -> dict:
    """Nested dicts of arrays -> {"a/b/c": float32 array} (``arrays=False``: the leaves as
    they are, e.g. shape structs)."""
    out = {}
    for key, value in params.items():
        path = f"{prefix}/{key}" if prefix else str(key)
        if hasattr(value, "items"):
            out.update(flatten(value, path, arrays))
        else:
            out[path] = np.asarray(value, np.float32) if arrays else value
    return out


def unflatten(flat: dict[str, np.ndarray]) -> dict:
    """The inverse of :func:`flatten`."""
    out: dict = {}
    for path, value in flat.items():
        node = out
        *parents, leaf = path.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def fresh_test_scores(config: PlannerConfig, params, size: int, count: int,
                      seed: int = FRESH_SEED) -> dict:
    """%Opt, %Suc and SPL (fractions) of ``params`` on ``count`` freshly generated
    ``size``x``size`` mazes of ``config.mechanism`` (dataset seed ``seed``)."""
    from jgppn.train.training import TrainConfig, jit_evaluate, split_arrays
    from jgppn.worlds.data import build_dataset

    dataset = build_dataset(seed, config.mechanism, size, 0, 0, count, progress=False)
    split = split_arrays(dataset.mechanism, dataset.test)
    loss, opt, suc, spl = jit_evaluate(TrainConfig(planner=config), params, split)
    return {"opt": float(opt), "suc": float(suc), "spl": float(spl), "loss": float(loss),
            "mazes": count, "size": size, "seed": seed}


def export(run_dir: str, name: str, label: str, out_dir: str, fresh_mazes: int = 1000) -> dict:
    """Write ``out_dir/NAME.npz`` and ``NAME.json`` from a run directory's selected
    parameters, scored on ``fresh_mazes`` new test mazes; returns the metadata."""
    from jgppn.io.fileio import read_json, read_jsonl
    from jgppn.train.run import load_run, restore_best_params
    from jgppn.train.training import split_arrays

    record, train_config = load_run(run_dir)
    config = train_config.planner
    sample_set = fresh_dataset_sample(config, record["size"])
    params, best_epoch = restore_best_params(run_dir, train_config, record,
                                             split_arrays(config.mechanism, sample_set))
    params = flatten(params)
    history = read_jsonl(os.path.join(run_dir, "history.jsonl"))
    summary_path = os.path.join(run_dir, "summary.json")
    summary = read_json(summary_path) if os.path.exists(summary_path) else {}
    scores = fresh_test_scores(config, unflatten(params), record["size"], fresh_mazes)
    info = {
        "name": name, "label": label, "config": dataclasses.asdict(config),
        "trained": {"epochs_done": len(history), "epochs_planned": train_config.epochs,
                    "best_epoch": best_epoch, "seed": record["seed"],
                    "hparams": record["hparams"], "batch_size": train_config.batch_size,
                    "optimizer": train_config.optimizer, "dataset": os.path.basename(
                        record.get("data") or ""), "dataset_seed": _data_seed(record),
                    "size": record["size"], "best_val_opt": max(
                        (r["val_opt"] for r in history), default=None),
                    "test_opt": summary.get("test_opt"), "test_suc": summary.get("test_suc")},
        "fresh_test": scores,
    }
    os.makedirs(out_dir, exist_ok=True)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **params)
    with atomic_open(os.path.join(out_dir, f"{name}.npz"), "wb") as handle:
        handle.write(buffer.getvalue())
    with atomic_open(os.path.join(out_dir, f"{name}.json"), "w") as handle:
        handle.write(json.dumps(info, indent=1) + "\n")
    return info


def fresh_dataset_sample(config: PlannerConfig, size: int):
    """A one-maze split to shape the parameter template (any maze of the right size)."""
    from jgppn.worlds.data import build_dataset

    return build_dataset(0, config.mechanism, size, 0, 0, 1, progress=False).test


def _data_seed(record: dict):
    data = os.path.basename(record.get("data") or "")
    if "_seed" in data:
        try:
            return int(data.rsplit("_seed", 1)[1].split(".")[0])
        except ValueError:
            return None
    return None
