"""Train one planner: progress, history.jsonl, orbax checkpoints each epoch, summary.json.

    python -m experiments.train --model gppn --mechanism news --k 20 --f 9 \
        --data PATH --epochs 30 --seed 0 --out RUN_DIR [--resume]
"""

from __future__ import annotations

import argparse
import json
import sys

from jgppn.cli import add_data_flags, add_training_flags, configs_from_args, dataset_from_args
from jgppn.run import fit


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.train",
                                     description=__doc__.split("\n")[0])
    add_training_flags(parser)
    add_data_flags(parser)
    parser.add_argument("--seed", type=int, default=0, help="initialisation/shuffling seed")
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument("--resume", action="store_true", help="continue a killed run")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    try:
        config, hparams = configs_from_args(args)
        dataset, path = dataset_from_args(args, config.planner.mechanism, not args.quiet)
        summary = fit(config, dataset, args.seed, args.out, hparams, resume=args.resume,
                      progress=not args.quiet, data_path=path)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
