"""Training the 3D model (encoder + design head + planner): the 3D task of the engine.

The loop, evaluation and selection are :mod:`jgppn.train.engine`'s, the disk driver
:func:`jgppn.train.run.run_epochs`; what is 3D is here (:class:`DoomTask`):

- the loss: ``policy cross-entropy + design_weight · design BCE`` (default weight 1, i.e. 1:1;
  the paper gives no weighting). The policy term is the 2D one (mean over all B·O·S·S states,
  walls included unless ``mask_walls``); the BCE is the mean over all S·S cells, walls and
  the border included;
- %Acc, the fraction of cells whose thresholded prediction (logit > 0, i.e. p > 0.5) equals
  the true maze, joins %Opt and %Suc. %Opt / %Suc are those of the planner's greedy policy
  (planned on the *predicted* design) followed on the *true* maze, exactly as in 2D;
- the data: a split's images stay uint8 ``[N, 4, S, S, 3, H, W]`` on the device; a batch is
  gathered and scaled to float inside the step.

``train = make_train(config, data)`` gives ``train(key, hparams) -> (state, history)``: init,
``config.epochs`` epochs, best-by-validation %Opt selection (never by test), then the selected
model on all three splits. :func:`jgppn.doom.fit.fit_doom` is the per-epoch driver on disk
(history.jsonl, orbax checkpoints, resume, summary.json) over a ``jgppn.doom`` dataset
directory; its epoch is :func:`jgppn.train.engine.train_epoch` compiled, a validation pass over one
compiled eval batch (:func:`jgppn.train.engine.evaluate_on_host`) and :func:`finish_epoch`, so that
validation, the final evaluation of all splits and streamed blocks share one eval program.

Data too large for the device (the paper's 10k mazes of 15×15 at 64×64 are 110 GB of uint8
images) can be streamed: ``fit_doom(..., stream_mazes=M)`` keeps the splits on disk and runs
each epoch as blocks of ``M`` mazes (:mod:`jgppn.doom.stream`: shards drawn in a shuffled
order, mazes shuffled within a block, a partial batch carried to the next block; only the last
partial batch of an epoch is dropped), with the same compiled step and the same selection rule.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.models import PlannerConfig, count_params
from jgppn.train import engine
from jgppn.train.engine import HParams, TrainConfig, TrainSettings, TrainState
from jgppn.train.training import cross_entropy, cross_entropy_sum, loss_count, policy_maze_metrics

from .model import (
    DoomModelConfig,
    design_accuracy,
    design_bce,
    fast_init_key,
    make_doom_model,
)
from .splits import (  # noqa: F401  (re-exported: the 3D training API)
    DoomData,
    DoomSplit,
    doom_split,
    empty_arrays,
    load_doom_data,
    optimal_distances_fixed,
)

METRICS = ("loss", "policy_loss", "design_loss", "acc", "opt", "suc", "interior_acc", "spl")
"""Per-split metrics, in this order everywhere (means over mazes); ``interior_acc`` is %Acc
without the border cells (see :func:`jgppn.doom.model.design_accuracy`); ``spl`` is SPL
(:mod:`jgppn.worlds.metrics`; added later: history rows and summaries written before lack it)."""


@dataclass(frozen=True)
class DoomTrainConfig(TrainSettings):
    """Static settings of a 3D training run: the model, :class:`jgppn.train.engine.TrainSettings`
    (100 epochs and evaluation batches of 32 by default) and ``design_weight``, the scale of
    the design BCE in the loss."""

    model: DoomModelConfig = dataclasses.field(default_factory=DoomModelConfig)
    epochs: int = dataclasses.field(default=100, kw_only=True)
    eval_batch_size: int = dataclasses.field(default=32, kw_only=True)
    design_weight: float = dataclasses.field(default=1.0, kw_only=True)

    def __post_init__(self):
        super().__post_init__()
        if not (isinstance(self.design_weight, int | float) and self.design_weight >= 0
                and np.isfinite(self.design_weight)):
            raise ValueError(f"design_weight must be a finite number >= 0, "
                             f"got {self.design_weight!r}")

    @property
    def planner(self) -> PlannerConfig:
        return self.model.planner

    @property
    def train_config(self) -> TrainConfig:
        """The 2D TrainConfig of the shared fields (optimizer, batch sizes, loss masking)."""
        return TrainConfig(planner=self.model.planner, epochs=self.epochs,
                           batch_size=self.batch_size, optimizer=self.optimizer,
                           mask_walls=self.mask_walls, eval_batch_size=self.eval_batch_size,
                           micro_batch=self.micro_batch)


PAPER_HPARAMS = HParams(learning_rate=5e-4)
"""The paper's 3D hyperparameters: the 2D RMSprop defaults (decay 0.99, eps 1e-6 outside the
root, clipping 40) at learning rate 5e-4."""


# ---------------------------------------------------------------------------------- data

def check_data_matches(config: DoomTrainConfig, data_config: dict, num_train: int,
                       num_valid: int, path: str = "dataset") -> None:
    """A ValueError if a dataset (its build config and sizes) cannot feed ``config``."""
    if data_config["mechanism"] != config.planner.mechanism:
        raise ValueError(f"{path} is a {data_config['mechanism']!r} dataset but the model is "
                         f"configured for {config.planner.mechanism!r}")
    if data_config["image_size"] != config.model.encoder.image_size:
        raise ValueError(f"{path} has {data_config['image_size']}-pixel images but the encoder "
                         f"expects {config.model.encoder.image_size}")
    if num_train < config.batch_size:
        raise ValueError(f"{path} has {num_train} training mazes, fewer than one batch of "
                         f"{config.batch_size}")
    if num_valid == 0:
        raise ValueError(f"{path} has an empty validation split: nothing to select a model by")


# ------------------------------------------------------------------------------ the task

class EpochMetrics(NamedTuple):
    """One epoch: train (batches seen, before each update) and validation means."""

    train_loss: jax.Array
    train_policy_loss: jax.Array
    train_design_loss: jax.Array
    train_acc: jax.Array
    train_opt: jax.Array
    train_suc: jax.Array
    train_interior_acc: jax.Array
    train_spl: jax.Array
    val_loss: jax.Array
    val_policy_loss: jax.Array
    val_design_loss: jax.Array
    val_acc: jax.Array
    val_opt: jax.Array
    val_suc: jax.Array
    val_interior_acc: jax.Array
    val_spl: jax.Array
    diverged: jax.Array


def forward(config: DoomTrainConfig, params, batch: DoomSplit, design=None):
    """``(policy logits [B,A,O,S,S], design logits [B,S,S])`` of a batch."""
    model = make_doom_model(config.model)
    return model.apply({"params": params}, batch.images, batch.goal_maps, design=design)


def per_maze_metrics(config: DoomTrainConfig, batch: DoomSplit, logits, design_logits):
    """``[B, 8]``: the :data:`METRICS` per maze (%Acc, %Opt, %Suc, SPL as fractions)."""
    policy = jax.vmap(lambda lg, a, m: cross_entropy(lg[None], a[None], m[None],
                                                     config.mask_walls))(
        logits, batch.actions, batch.mazes)
    design = jax.vmap(lambda d, m: design_bce(d[None], m[None]))(design_logits, batch.mazes)
    acc = design_accuracy(design_logits, batch.mazes)
    pm = policy_maze_metrics(config.planner.mechanism, batch, logits)
    return jnp.stack([policy + config.design_weight * design, policy, design, acc,
                      pm.optimal, pm.success,
                      design_accuracy(design_logits, batch.mazes, interior=True), pm.spl],
                     axis=1)


@dataclass(frozen=True)
class DoomTask:
    """The 3D task for :mod:`jgppn.train.engine`: images and a goal map to a predicted design and a
    policy planned on it; the loss and the :data:`METRICS` of the module doc."""

    config: DoomTrainConfig

    metrics: ClassVar[tuple[str, ...]] = METRICS
    final_splits: ClassVar[tuple[tuple[str, str], ...]] = (
        ("best_train", "train"), ("best_val", "valid"), ("test", "test"))

    @property
    def train_config(self) -> TrainConfig:
        return self.config.train_config

    def init_params(self, key, sample):
        model = make_doom_model(self.config.model)
        return model.init(fast_init_key(key), sample.images[:1],
                          sample.goal_maps[:1])["params"]

    def loss_count(self, batch):
        return loss_count(batch.mazes, self.config.planner.num_orientations,
                          self.config.mask_walls)

    def loss(self, params, part, count):
        """``part``'s share of the whole batch's loss (the same maths in micro-batches)."""
        config = self.config
        logits, design_logits = forward(config, params, part)
        policy = cross_entropy_sum(logits, part.actions, part.mazes, config.mask_walls) / count
        design = design_bce(design_logits, part.mazes) * (part.mazes.shape[0]
                                                          / config.batch_size)
        return policy + config.design_weight * design, (logits, design_logits)

    def batch_metrics(self, batch, outputs, loss):
        return per_maze_metrics(self.config, batch, *outputs).mean(axis=0)

    def forward(self, params, batch):
        return forward(self.config, params, batch)

    def eval_micro_batch(self, batch: int, maze_size: int) -> int:
        return batch  # the 3D evaluation runs whole batches

    def maze_metrics(self, batch, outputs):
        return per_maze_metrics(self.config, batch, *outputs)


def init_state(config: DoomTrainConfig, key, hparams: HParams, sample: DoomSplit) -> TrainState:
    """Fresh parameters and optimizer state (``sample`` shapes the init)."""
    return engine.init_state(DoomTask(config), key, hparams, sample)


def evaluate_sums(config: DoomTrainConfig, params, split: DoomSplit):
    """Sums over the mazes of ``split`` of the :data:`METRICS` ([8]); padded batches are
    weighted out, so each maze counts once. Divide by ``len(split)`` for means."""
    return engine.evaluate_sums(DoomTask(config), params, split)


def evaluate_params(config: DoomTrainConfig, params, split: DoomSplit):
    """Means over ``split`` of the :data:`METRICS`, float32 [8]."""
    return engine.evaluate(DoomTask(config), params, split)


def evaluate_batched(config: DoomTrainConfig, params, split: DoomSplit) -> np.ndarray:
    """Means of the :data:`METRICS` like :func:`evaluate_params`, as a host loop over one
    compiled batch (:func:`jgppn.train.engine.evaluate_on_host`). float64 [8]."""
    return engine.evaluate_on_host(DoomTask(config), params, split)


def train_steps(config: DoomTrainConfig, params, opt_state, hparams: HParams,
                split: DoomSplit, order, on_batches=None):
    """Updates over the batches ``order`` int [num_batches, B] of ``split`` (a ``lax.scan``):
    ``(params, opt_state, per_batch [num_batches, 8])`` (metrics before each update); see
    :func:`jgppn.train.engine.train_steps`."""
    return engine.train_steps(DoomTask(config), params, opt_state, hparams, split, order,
                              on_batches)


def finish_epoch(state: TrainState, params, opt_state, key, train_means, val_means):
    """The epoch's new state (divergence, best-by-validation-%Opt selection) and metrics."""
    state, metrics = engine.finish_epoch(METRICS, state, params, opt_state, key, train_means,
                                         val_means)
    return state, EpochMetrics(**metrics)


def train_epoch(config: DoomTrainConfig, state: TrainState, hparams: HParams,
                train: DoomSplit, on_batches=None):
    """The training half of an epoch: ``(params, opt_state, next key, train means [8])``
    (:func:`jgppn.train.engine.train_epoch`)."""
    return engine.train_epoch(DoomTask(config), state, hparams, train, on_batches)


def run_epoch(config: DoomTrainConfig, state: TrainState, hparams: HParams,
              data: DoomData, on_batches=None) -> tuple[TrainState, EpochMetrics]:
    """One epoch: training, the validation pass and the selection; pure (jit it with
    ``config`` and ``on_batches`` static)."""
    state, metrics = engine.run_epoch(DoomTask(config), state, hparams, data, on_batches)
    return state, EpochMetrics(**metrics)


def selected_model_metrics(config: DoomTrainConfig, state: TrainState, data: DoomData) -> dict:
    """The selected (best-by-validation) model on train, valid and test: ``best_train_*``,
    ``best_val_*``, ``test_*`` for each of :data:`METRICS`."""
    return engine.selected_model_metrics(DoomTask(config), state, data)


def make_train(config: DoomTrainConfig, data: DoomData):
    """``train(key, hparams) -> (state, history)``, pure and jit-compiled (data an argument).

    ``history``: per epoch the fields of :class:`EpochMetrics` ([epochs]); ``epochs_to_reach``
    ([4]: 50/75/90/95 validation %Opt); the selected model's ``best_train_*``, ``best_val_*``
    and ``test_*`` metrics. ``hparams`` left out: :data:`PAPER_HPARAMS`.
    """
    return engine.make_train(DoomTask(config), data, PAPER_HPARAMS)


jit_run_epoch = jax.jit(run_epoch, static_argnames=("config", "on_batches"))
jit_train_epoch = jax.jit(train_epoch, static_argnames=("config", "on_batches"))
jit_init_state = jax.jit(init_state, static_argnames="config")
jit_evaluate_sums = jax.jit(evaluate_sums, static_argnames="config")
jit_train_steps = jax.jit(train_steps, static_argnames=("config", "on_batches"))
jit_finish_epoch = jax.jit(finish_epoch)


def num_params(config: DoomTrainConfig, sample: DoomSplit) -> dict:
    """Parameter counts: ``{"encoder", "design", "planner", "total"}``."""
    model = make_doom_model(config.model)
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), sample.images[:1],
                                               sample.goal_maps[:1]))["params"]
    counts = {name: count_params(tree) for name, tree in shapes.items()}
    counts["total"] = sum(counts.values())
    return counts


__all__ = [
    "METRICS", "PAPER_HPARAMS", "DoomData", "DoomSplit", "DoomTask", "DoomTrainConfig",
    "EpochMetrics", "check_data_matches", "doom_split", "evaluate_batched", "evaluate_params",
    "evaluate_sums", "finish_epoch", "forward", "init_state", "load_doom_data", "make_train",
    "num_params", "optimal_distances_fixed", "per_maze_metrics", "run_epoch",
    "selected_model_metrics", "train_epoch", "train_steps",
]
