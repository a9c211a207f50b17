"""Table 3 (table:2d-varying-k): test %Opt / %Suc per iteration count K at the best F per K.

    python -m experiments.paper.varying_k --preset smoke|cpu|paper [--out results]

Reads the K x F sweep of ``experiments.paper.varying_k_f`` (trained once, shared): for every model,
mechanism and K, the F with the best validation %Opt, its test %Opt and %Suc next to the
paper's. Presets: those of ``experiments.paper.varying_k_f`` (``cpu``: 9x9, 4k mazes, 10 epochs,
l_h 32 / l_q 64, NEWS, K in {5, 10, 15} x F in {3, 5, 7}, about 20-30 minutes on 2
cores).
"""

from __future__ import annotations

import sys

from experiments.paper.varying_f import best_per_experiment
from jgppn.analysis import reproduce as rp

EXPERIMENT = best_per_experiment("k")


def main(argv=None) -> int:
    return rp.cli(EXPERIMENT, argv, __doc__, module="experiments.paper.varying_k")


if __name__ == "__main__":
    sys.exit(main())
