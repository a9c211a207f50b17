"""Re-evaluate a saved run's selected model on any dataset (either file layout).

    python -m experiments.evaluate RUN_DIR [--data PATH] [--splits valid,test]

or a model trained with the authors' PyTorch code (their ``.pth``, or its state_dict's arrays
as ``.npz``; see :mod:`jgppn.weights.torch_checkpoint`), with the planner sizes it was
trained with:

    python -m experiments.evaluate --torch-checkpoint FILE.pth --model gppn --mechanism news \
        --k 20 --f 9 [--l-h 150] [--l-q 600] [--torch-key best_model|model] --data DATA.npz

or a shipped pretrained planner (``jgppn.pretrained_names()``), on a dataset or on fresh test
mazes of any size:

    python -m experiments.evaluate --pretrained gppn-news-15 [--data PATH | --mechanism news \
        --size 28] [--mazes 1000]

The same command as ``jgppn evaluate`` (:func:`jgppn.cli.commands.run_evaluate`); the functions
behind it are :mod:`jgppn.analysis.evaluate`'s, re-exported here for scripts that import them from
this module.
"""

from __future__ import annotations

import sys

from jgppn.analysis.evaluate import (
    evaluate_pretrained,
    evaluate_run,
    evaluate_torch_checkpoint,
    split_line,
    split_result,
    splits_results,
)
from jgppn.cli.commands import command_main

__all__ = ["evaluate_pretrained", "evaluate_run", "evaluate_torch_checkpoint", "main",
           "split_line", "split_result", "splits_results"]


def main(argv=None) -> int:
    return command_main("evaluate", argv, prog="python -m experiments.evaluate")


if __name__ == "__main__":
    sys.exit(main())
