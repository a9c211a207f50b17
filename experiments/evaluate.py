"""Re-evaluate a saved run's selected model on any dataset (either file layout).

    python -m experiments.evaluate RUN_DIR [--data PATH] [--splits valid,test]

or a model trained with the authors' PyTorch code (their ``.pth``, or its state_dict's arrays
as ``.npz``; see :mod:`jgppn.torch_checkpoint`), with the planner sizes it was trained with:

    python -m experiments.evaluate --torch-checkpoint FILE.pth --model gppn --mechanism news \
        --k 20 --f 9 [--l-h 150] [--l-q 600] [--torch-key best_model|model] --data DATA.npz

or a shipped pretrained planner (``jgppn.pretrained_names()``), on a dataset or on fresh test
mazes of any size:

    python -m experiments.evaluate --pretrained gppn-news-15 [--data PATH | --mechanism news \
        --size 28] [--mazes 1000]
"""

from __future__ import annotations

import argparse
import json
import sys

from jgppn.data import load_dataset
from jgppn.models import PlannerConfig
from jgppn.run import load_run, restore_best_params
from jgppn.torch_checkpoint import CHECKPOINT_KEYS, load_params
from jgppn.training import TrainConfig, jit_evaluate, split_arrays


def evaluate_run(run_dir: str, data: str | None = None, splits=("train", "valid", "test")):
    """{split: {"loss", "opt", "suc", "spl", "mazes"}} of the run's best-by-validation
    model (fractions; SPL as :mod:`jgppn.metrics` defines it)."""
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
        results[name] = split_result(config, params, split)
    return results


def evaluate_torch_checkpoint(checkpoint: str, planner: PlannerConfig, data: str,
                              splits=("train", "valid", "test"), key: str = "best_model"):
    """:func:`evaluate_run`'s results for a model trained with the authors' PyTorch code.

    ``checkpoint``: their ``.pth`` (entry ``key``) or the state_dict's arrays as ``.npz``;
    ``planner``: the sizes it was trained with (a mismatch is an error naming the tensor).
    """
    dataset = load_dataset(data, mechanism=planner.mechanism)
    config = TrainConfig(planner=planner)
    params = load_params(checkpoint, planner, key)
    results = {"data": data, "size": dataset.size, "checkpoint": checkpoint,
               "torch_key": key if not checkpoint.endswith(".npz") else None}
    return {**results, **splits_results(config, params, dataset, splits)}


def splits_results(config: TrainConfig, params, dataset, splits) -> dict:
    """{split: :func:`split_result`} of ``params`` on the non-empty ``splits`` of ``dataset``."""
    return {name: split_result(config, params, split_arrays(dataset.mechanism,
                                                            dataset.split(name)))
            for name in splits if len(dataset.split(name))}


def evaluate_pretrained(name: str, data: str | None = None, splits=("train", "valid", "test"),
                        mechanism: str | None = None, size: int | None = None,
                        mazes: int = 1000, seed: int = 1):
    """:func:`evaluate_run`'s results for a shipped pretrained planner
    (:func:`jgppn.pretrained`): on ``data``'s splits, or on ``mazes`` freshly generated test
    mazes of ``size`` (default: the size it was trained on) with dataset seed ``seed``."""
    from jgppn.data import build_dataset
    from jgppn.pretrained_models import pretrained, pretrained_info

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
    return {**results, **splits_results(train_config, params, dataset, splits)}


_PLANNER_FLAGS = ("model", "mechanism", "k", "f", "l_h", "l_q", "torch_key")


def _torch_planner(args) -> PlannerConfig:
    """The PlannerConfig of the --torch-checkpoint flags (ValueError naming a missing one)."""
    for name in ("model", "mechanism", "k", "f", "data"):
        if getattr(args, name) is None:
            raise ValueError(f"--torch-checkpoint needs --{name}")
    sizes = {name: getattr(args, name) for name in ("l_h", "l_q")
             if getattr(args, name) is not None}
    return PlannerConfig(model=args.model, mechanism=args.mechanism, k=args.k, f=args.f,
                         **sizes)


def split_result(config, params, split) -> dict:
    """``{"loss", "opt", "suc", "spl", "mazes"}`` of ``params`` on one split's arrays."""
    loss, opt, suc, spl = (float(v) for v in jit_evaluate(config, params, split))
    return {"loss": loss, "opt": opt, "suc": suc, "spl": spl,
            "mazes": int(split.mazes.shape[0])}


def split_line(name: str, r: dict) -> str:
    """The printed line of one split's :func:`split_result` (%Opt, %Suc and SPL x 100)."""
    return (f"{name:5s}  %Opt {100 * r['opt']:6.2f}  %Suc {100 * r['suc']:6.2f}  "
            f"SPL {100 * r['spl']:6.2f}  loss {r['loss']:.4f}  ({r['mazes']} mazes)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.evaluate",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", nargs="?")
    parser.add_argument("--data", help="dataset file (default: the run's own)")
    parser.add_argument("--splits", default="train,valid,test")
    torch_args = parser.add_argument_group(
        "a model trained with the authors' PyTorch code (instead of RUN_DIR)")
    torch_args.add_argument("--torch-checkpoint", metavar="FILE",
                            help="their .pth, or its state_dict's arrays as .npz")
    torch_args.add_argument("--model", choices=("vin", "gppn"))
    torch_args.add_argument("--mechanism")
    torch_args.add_argument("--k", type=int)
    torch_args.add_argument("--f", type=int)
    torch_args.add_argument("--l-h", type=int, help="default 150")
    torch_args.add_argument("--l-q", type=int, help="VIN only; default 600")
    torch_args.add_argument("--torch-key", choices=CHECKPOINT_KEYS,
                            help="the .pth entry to read (default best_model)")
    pre = parser.add_argument_group("a shipped pretrained planner (instead of RUN_DIR)")
    pre.add_argument("--pretrained", metavar="NAME",
                     help="one of jgppn.pretrained_names(); with --data, or fresh test mazes "
                          "of --size (default its own) for --mechanism")
    pre.add_argument("--size", type=int, help="maze size of the fresh test mazes")
    pre.add_argument("--mazes", type=int, default=1000, help="fresh test mazes (default 1000)")
    args = parser.parse_args(argv)
    splits = tuple(args.splits.split(","))
    try:
        if args.pretrained is not None:
            if args.run_dir is not None or args.torch_checkpoint is not None:
                raise ValueError("--pretrained goes alone: no run directory or "
                                 "--torch-checkpoint")
            if args.mazes < 1:
                raise ValueError(f"--mazes must be >= 1, got {args.mazes}")
            results = evaluate_pretrained(args.pretrained, args.data, splits, args.mechanism,
                                          args.size, args.mazes)
        elif args.size is not None:
            raise ValueError("--size goes with --pretrained")
        elif args.torch_checkpoint is None:
            given = [n for n in _PLANNER_FLAGS if getattr(args, n) is not None]
            if given:
                raise ValueError(f"--{given[0].replace('_', '-')} goes with "
                                 "--torch-checkpoint")
            if args.run_dir is None:
                raise ValueError("pass a run directory or --torch-checkpoint FILE")
            results = evaluate_run(args.run_dir, args.data, splits)
        elif args.run_dir is not None:
            raise ValueError("pass a run directory or --torch-checkpoint, not both")
        else:
            results = evaluate_torch_checkpoint(args.torch_checkpoint, _torch_planner(args),
                                                args.data, splits,
                                                args.torch_key or "best_model")
    except (ValueError, ModuleNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name in dict.fromkeys(splits + ("test",)):
        if name in results:
            print(split_line(name, results[name]))
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
