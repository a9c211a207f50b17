"""Shared command-line pieces: planner/training flags and dataset loading or building."""

from __future__ import annotations

import argparse
import os

from jgppn.data import Dataset, build_dataset, load_dataset, save_dataset
from jgppn.models import PlannerConfig
from jgppn.training import HParams, TrainConfig


def add_training_flags(parser: argparse.ArgumentParser) -> None:
    """Every planner and training hyperparameter as a flag, with the original's default."""
    p, t, h = PlannerConfig(), TrainConfig(), HParams()
    group = parser.add_argument_group("planner")
    group.add_argument("--model", default=p.model, help="vin | gppn | hypervin")
    group.add_argument("--mechanism", default=p.mechanism, help="news | moore | diffdrive")
    group.add_argument("--k", type=int, default=p.k, help="planning iterations K")
    group.add_argument("--f", type=int, default=p.f, help="recurrent kernel size F (odd)")
    group.add_argument("--l-h", type=int, default=p.l_h, help="hidden channels")
    group.add_argument("--l-q", type=int, default=p.l_q, help="VIN q channels")
    group.add_argument("--gppn-gate", default=p.gppn_gate, help="single | full")
    group.add_argument("--dtype", default=p.dtype, help="float32 | bfloat16 compute")
    group.add_argument("--impl", default=p.impl,
                       help="auto | custom | conv | autodiff | reference: how the planner "
                            "computes (speed only; auto: custom on CPU, conv on GPU/TPU)")
    group.add_argument("--unroll", type=int, default=p.unroll, help="scan unroll (speed)")
    group.add_argument("--remat", type=int, default=p.remat,
                       help="checkpoint the recurrence every n steps in the backward pass "
                            "(memory; 0 off, -1 every round(sqrt(K)) steps)")
    group = parser.add_argument_group("training")
    group.add_argument("--epochs", type=int, default=t.epochs)
    group.add_argument("--batch-size", type=int, default=t.batch_size)
    group.add_argument("--optimizer", default=t.optimizer, help="rmsprop | adam | sgd")
    group.add_argument("--lr", type=float, default=h.learning_rate)
    group.add_argument("--max-grad-norm", type=float, default=h.max_grad_norm)
    group.add_argument("--rmsprop-decay", type=float, default=h.rmsprop_decay)
    group.add_argument("--rmsprop-eps", type=float, default=h.rmsprop_eps)
    group.add_argument("--mask-walls", action="store_true",
                       help="average the loss over free states only")
    group.add_argument("--eval-batch-size", type=int, default=t.eval_batch_size)
    group.add_argument("--micro-batch", type=int, default=t.micro_batch,
                       help="mazes per forward/backward pass (speed only; 0 automatic)")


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
    planner = PlannerConfig(model=args.model, mechanism=args.mechanism, k=args.k, f=args.f,
                            l_h=args.l_h, l_q=args.l_q, gppn_gate=args.gppn_gate,
                            impl=args.impl,
                            dtype=args.dtype, unroll=args.unroll, remat=args.remat)
    config = TrainConfig(planner=planner, epochs=args.epochs, batch_size=args.batch_size,
                         optimizer=args.optimizer, mask_walls=args.mask_walls,
                         eval_batch_size=args.eval_batch_size, micro_batch=args.micro_batch)
    hparams = HParams(args.lr, args.max_grad_norm, args.rmsprop_decay, args.rmsprop_eps)
    return config, hparams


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
