"""Train one planner: progress, history.jsonl, orbax checkpoints each epoch, summary.json.

    python -m experiments.train --model gppn --mechanism news --k 20 --f 9 \
        --data PATH --epochs 30 --seed 0 --out RUN_DIR [--resume]

The same command as ``jgppn train`` (:func:`jgppn.cli.commands.run_train`), under the name the
Makefile, README and scripts of this checkout use.
"""

from __future__ import annotations

import sys

from jgppn.cli.commands import command_main


def main(argv=None) -> int:
    return command_main("train", argv, prog="python -m experiments.train")


if __name__ == "__main__":
    sys.exit(main())
