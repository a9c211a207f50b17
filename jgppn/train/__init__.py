"""Training: ``settings`` (the static settings of a run), ``micro_batches`` (a batch as parts,
the same maths), ``engine`` (one epoch, evaluator and selection rule for every task),
``training`` (the 2D planner task and its jit-compiled ``make_train``) and ``run`` (a
training run on disk: per-epoch checkpoints, history, resume).

May import :mod:`jgppn.models`, :mod:`jgppn.worlds` and :mod:`jgppn.io` (:mod:`jgppn.layers`).
"""
