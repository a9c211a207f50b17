"""Trained weights: ``pretrained_models`` (the planners shipped in ``data/``, behind
``jgppn.pretrained``) and ``torch_checkpoint`` (the GPPN authors' PyTorch checkpoints,
converted both ways).

May import :mod:`jgppn.train` and the layers below it, not :mod:`jgppn.doom` or
:mod:`jgppn.sweeps` (:mod:`jgppn.layers`).
"""
