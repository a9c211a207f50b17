"""The static settings of a training run: :class:`TrainSettings` (every task) and
:class:`TrainConfig` (a 2D planner's run), frozen dataclasses checked on construction.

They sit below the engine and :mod:`jgppn.train.micro_batches`, which both read them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from jgppn.models import PlannerConfig
from jgppn.models.highway import HIGHWAY_MODELS

OPTIMIZERS = ("rmsprop", "adam", "sgd")


@dataclass(frozen=True, kw_only=True)
class TrainSettings:
    """The static settings every training run has, whatever its model (shapes, loop lengths,
    choices); :class:`TrainConfig` (2D) and :class:`jgppn.doom.training.DoomTrainConfig` (3D)
    add their model. Keyword-only, so each subclass's model is its one positional field.

    ``micro_batch`` (speed only, see :func:`micro_batch_size`): mazes per forward/backward
    pass; a batch is processed as micro-batches in turn and their gradients summed, the same
    maths as one pass (the loss keeps its whole-batch normalisation). 0: automatic.
    """

    epochs: int = 30
    batch_size: int = 32
    optimizer: str = "rmsprop"
    mask_walls: bool = False
    eval_batch_size: int = 128
    micro_batch: int = 0

    def __post_init__(self):
        for name in ("epochs", "batch_size", "eval_batch_size", "micro_batch"):
            value = getattr(self, name)
            low = 0 if name == "micro_batch" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {self.optimizer!r}; expected one of "
                             f"{OPTIMIZERS}")


@dataclass(frozen=True)
class TrainConfig(TrainSettings):
    """Static settings of a 2D training run: the planner and :class:`TrainSettings`.

    ``highway_loss`` (DT-VIN's adaptive highway loss, :mod:`jgppn.models.highway`; any
    planner): add to the cross-entropy of the final policy, on every ``highway_interval``-th
    layer n (J, 2J, .. ≤ K), the cross-entropy of layer n's policy over the states whose
    shortest-path length is at most n, averaged over the K // J scored layers and normalised
    as the main loss (per state of the batch). Training only; evaluation scores the final
    policy alone.
    """

    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
    highway_loss: bool = False
    highway_interval: int = 10

    def __post_init__(self):
        super().__post_init__()
        value = self.highway_interval
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"highway_interval must be an integer >= 1, got {value!r}")
        if self.highway_loss and self.planner.model not in HIGHWAY_MODELS:
            raise ValueError(f"highway_loss is not available for model "
                             f"{self.planner.model!r}; it is for {HIGHWAY_MODELS}")
