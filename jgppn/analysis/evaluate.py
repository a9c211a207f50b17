"""Evaluate a trained planner on a dataset's splits: %Opt, %Suc, SPL and loss per split.

Three sources of parameters, each with one function returning the same kind of dict
(``{split: {"loss", "opt", "suc", "spl", "mazes"}}`` plus a description of what was
evaluated; fractions, SPL as :mod:`jgppn.worlds.metrics` defines it; with distance band ``edges``
each split also holds ``"by_distance"``, :func:`jgppn.analysis.diagnostics.diagnose`'s %Opt per
band of
distance to the goal and, for VIN and Hyper-VIN, how their value map ranks the states):

- :func:`evaluate_run`: a run directory written by :func:`jgppn.train.run.fit` (its model selected
  by validation %Opt);
- :func:`evaluate_torch_checkpoint`: a model trained with the authors' PyTorch code (see
  :mod:`jgppn.weights.torch_checkpoint`);
- :func:`evaluate_pretrained`: a shipped pretrained planner (:func:`jgppn.pretrained`).

The command line is ``jgppn evaluate`` (:mod:`jgppn.cli.commands`).
"""

from __future__ import annotations

from collections.abc import Sequence

from jgppn.analysis.diagnostics import diagnose
from jgppn.models import PlannerConfig
from jgppn.train.training import TrainConfig, jit_evaluate, split_arrays
from jgppn.worlds.data import Dataset, load_dataset

SPLITS = ("train", "valid", "test")


def split_result(config: TrainConfig, params, split, edges: Sequence[int] | None = None) -> dict:
    """``{"loss", "opt", "suc", "spl", "mazes"}`` of ``params`` on one split's arrays; with
    distance band ``edges``, also ``"by_distance"``: :func:`jgppn.analysis.diagnostics.diagnose`."""
    loss, opt, suc, spl = (float(v) for v in jit_evaluate(config, params, split))
    result = {"loss": loss, "opt": opt, "suc": suc, "spl": spl,
              "mazes": int(split.mazes.shape[0])}
    if edges is not None:
        result["by_distance"] = diagnose(config.planner, params, split.mazes, split.goal_maps,
                                         split.distances, edges)
    return result


def split_line(name: str, r: dict) -> str:
    """The printed line of one split's :func:`split_result` (%Opt, %Suc and SPL x 100)."""
    return (f"{name:5s}  %Opt {100 * r['opt']:6.2f}  %Suc {100 * r['suc']:6.2f}  "
            f"SPL {100 * r['spl']:6.2f}  loss {r['loss']:.4f}  ({r['mazes']} mazes)")


def splits_results(config: TrainConfig, params, dataset: Dataset,
                   splits: Sequence[str], edges: Sequence[int] | None = None) -> dict:
    """{split: :func:`split_result`} of ``params`` on the non-empty ``splits`` of ``dataset``."""
    return {name: split_result(config, params, split_arrays(dataset.mechanism,
                                                            dataset.split(name)), edges)
            for name in splits if len(dataset.split(name))}


def evaluate_run(run_dir: str, data: str | None = None, splits: Sequence[str] = SPLITS,
                 edges: Sequence[int] | None = None) -> dict:
    """{split: {"loss", "opt", "suc", "spl", "mazes"}} of the run's best-by-validation
    model (fractions; SPL as :mod:`jgppn.worlds.metrics` defines it), on ``data`` (default: the
    dataset the run was trained on); ``edges``: add each split's "by_distance"
    (:func:`split_result`)."""
    from jgppn.train.run import load_run, restore_best_params  # orbax: only for run directories

    record, config = load_run(run_dir)
    path = data or record.get("data")
    if not path:
        raise ValueError(f"{run_dir}: the run names no dataset; pass --data")
    dataset = load_dataset(path, mechanism=config.planner.mechanism)
    results = {"data": path, "size": dataset.size, "trained_size": record.get("size")}
    params = None
    for name in splits:
        split = split_arrays(dataset.mechanism, dataset.split(name))
        if len(dataset.split(name)) == 0:
            continue
        if params is None:
            params, results["best_epoch"] = restore_best_params(run_dir, config, record, split)
        results[name] = split_result(config, params, split, edges)
    return results


def evaluate_torch_checkpoint(checkpoint: str, planner: PlannerConfig, data: str,
                              splits: Sequence[str] = SPLITS, key: str = "best_model",
                              edges: Sequence[int] | None = None) -> dict:
    """:func:`evaluate_run`'s results for a model trained with the authors' PyTorch code.

    ``checkpoint``: their ``.pth`` (entry ``key``) or the state_dict's arrays as ``.npz``;
    ``planner``: the sizes it was trained with (a mismatch is an error naming the tensor).
    """
    from jgppn.weights.torch_checkpoint import load_params

    dataset = load_dataset(data, mechanism=planner.mechanism)
    config = TrainConfig(planner=planner)
    params = load_params(checkpoint, planner, key)
    results = {"data": data, "size": dataset.size, "checkpoint": checkpoint,
               "torch_key": key if not checkpoint.endswith(".npz") else None}
    return {**results, **splits_results(config, params, dataset, splits, edges)}


def evaluate_pretrained(name: str, data: str | None = None, splits: Sequence[str] = SPLITS,
                        mechanism: str | None = None, size: int | None = None,
                        mazes: int = 1000, seed: int = 1,
                        edges: Sequence[int] | None = None) -> dict:
    """:func:`evaluate_run`'s results for a shipped pretrained planner
    (:func:`jgppn.pretrained`): on ``data``'s splits, or on ``mazes`` freshly generated test
    mazes of ``size`` (default: the size it was trained on) with dataset seed ``seed``."""
    from jgppn.weights.pretrained_models import pretrained, pretrained_info
    from jgppn.worlds.data import build_dataset

    config, params = pretrained(name)
    info = pretrained_info(name)
    if mechanism is not None and mechanism != config.mechanism:
        raise ValueError(f"--mechanism {mechanism}: {name} plans for {config.mechanism}")
    train_config = TrainConfig(planner=config)
    if data is not None:
        dataset = load_dataset(data, mechanism=config.mechanism, size=size)
        results = {"data": data}
    else:
        size = size or info["trained"]["size"]
        dataset = build_dataset(seed, config.mechanism, size, 0, 0, mazes, progress=False)
        results = {"data": f"fresh: {mazes} {size}x{size} {config.mechanism} mazes, seed "
                           f"{seed}"}
        splits = ("test",)
    results.update({"size": dataset.size, "pretrained": name, "label": info["label"],
                    "trained_size": info["trained"]["size"]})
    return {**results, **splits_results(train_config, params, dataset, splits, edges)}
