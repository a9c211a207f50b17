"""Training and evaluation of the 2D planners as pure, jit-compiled functions.

The 2D task (:class:`PlannerTask`) for :mod:`jgppn.train.engine`, which holds the loop itself, and
the 2D names around it. ``train = make_train(config, data)`` gives ``train(key, hparams) ->
(state, history)``: init, ``config.epochs`` epochs (each a ``lax.scan`` over shuffled batches,
shuffling by key inside jit, then a full evaluation on the validation split), best-by-validation
%Opt selection and the test metrics of the selected model. It is one pure function of the key
and the float hyperparameters, so ``jax.vmap(train)(keys, hparams)`` trains many runs at once.

The test split never selects or overwrites a model (the original's final pass could).

Defaults are the original's: RMSprop (lr 1e-3, decay 0.99, eps 1e-6 outside the square root,
no momentum), gradient clipping to global norm 40, batch 32, 30 epochs, the last incomplete
batch dropped, cross-entropy over all B*O*S*S states (``mask_walls`` averages over free
states only).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from jgppn.models import count_params, make_planner
from jgppn.models.highway import NEVER, Highway, scored_layers
from jgppn.train import engine
from jgppn.train.engine import (  # noqa: F401  (the training API, re-exported for 2D users)
    CPU_MICRO_BATCH_FLOATS,
    MIN_AUTO_MICRO_BATCH,
    OPTIMIZERS,
    THRESHOLDS,
    HParams,
    TrainConfig,
    TrainState,
    check_hparams,
    epochs_to_reach,
    make_optimizer,
    micro_batch_size,
    micro_batched_grads,
    next_state,
    scan_batches,
)
from jgppn.worlds.data import Dataset, Split
from jgppn.worlds.mechanisms import get_mechanism
from jgppn.worlds.metrics import (
    actions_from_logits,
    metrics_from_distances,
    policy_distances_unchecked,
)
from jgppn.worlds.planning import optimal_distances_unchecked, unreachable_distance


class SplitArrays(NamedTuple):
    """A split on the device: mazes, goal maps, actions (uint8) and optimal distances."""

    mazes: jax.Array  # uint8 [N, S, S]
    goal_maps: jax.Array  # uint8 [N, O, S, S]
    actions: jax.Array  # uint8 [N, O, S, S]
    distances: jax.Array  # int32 [N, O, S, S]


class TrainData(NamedTuple):
    train: SplitArrays
    valid: SplitArrays
    test: SplitArrays


def split_arrays(mechanism, split: Split, chunk: int = 2048) -> SplitArrays:
    """Move a split to the device with its optimal distances (computed in chunks)."""
    mech = get_mechanism(mechanism)
    mazes, maps = jnp.asarray(split.mazes), jnp.asarray(split.goal_maps)
    parts = [optimal_distances_unchecked(mech, mazes[i:i + chunk], maps[i:i + chunk])
             for i in range(0, len(split), chunk)]
    distances = jnp.concatenate(parts) if parts else jnp.zeros(maps.shape, jnp.int32)
    return SplitArrays(mazes, maps, jnp.asarray(split.actions), distances)


def prepare_data(dataset: Dataset) -> TrainData:
    """All three splits of ``dataset`` as :class:`SplitArrays`."""
    return TrainData(*(split_arrays(dataset.mechanism, dataset.split(name))
                       for name in ("train", "valid", "test")))


def check_data_matches(config: TrainConfig, dataset: Dataset, path: str = "dataset") -> None:
    """A ValueError if the dataset's mechanism or size cannot feed this configuration."""
    planner = config.planner
    if dataset.mechanism != planner.mechanism:
        raise ValueError(f"{path} is a {dataset.mechanism!r} dataset but the model is "
                         f"configured for {planner.mechanism!r}")
    if len(dataset.train) < config.batch_size:
        raise ValueError(f"{path} has {len(dataset.train)} training mazes, fewer than one "
                         f"batch of {config.batch_size}")
    if len(dataset.valid) == 0:
        raise ValueError(f"{path} has an empty validation split: nothing to select a model by")


class EpochMetrics(NamedTuple):
    """One epoch: means over its mazes (train: the batches seen, before each update)."""

    train_loss: jax.Array
    train_opt: jax.Array
    train_suc: jax.Array
    train_spl: jax.Array
    val_loss: jax.Array
    val_opt: jax.Array
    val_suc: jax.Array
    val_spl: jax.Array
    diverged: jax.Array


def cross_entropy(logits, actions, mazes, mask_walls: bool):
    """Mean cross-entropy of logits [B, A, O, S, S] against action labels [B, O, S, S]."""
    return (cross_entropy_sum(logits, actions, mazes, mask_walls)
            / loss_count(mazes, logits.shape[2], mask_walls))


def cross_entropy_sum(logits, actions, mazes, mask_walls: bool):
    """Summed cross-entropy over the states the loss averages (all, or free ones)."""
    log_probs = jax.nn.log_softmax(logits, axis=1)
    picked = jnp.take_along_axis(log_probs, actions[:, None].astype(jnp.int32), axis=1)[:, 0]
    if mask_walls:
        picked = picked * (mazes > 0)[:, None]
    return -picked.sum()


def loss_count(mazes, num_orientations: int, mask_walls: bool):
    """Number of states the loss averages over (≥ 1), from the mazes [B, S, S] alone."""
    if not mask_walls:
        return jnp.float32(mazes.size * num_orientations)
    return jnp.maximum((mazes > 0).sum() * num_orientations, 1).astype(jnp.float32)


def policy_maze_metrics(mechanism, batch, logits):
    """%Opt, %Suc and SPL per maze ([B] each, :func:`jgppn.worlds.metrics.metrics_from_distances`)
    of the greedy policy of ``logits`` on ``batch`` (with ``mazes``, ``goal_maps`` and
    optimal ``distances``)."""
    achieved = policy_distances_unchecked(get_mechanism(mechanism), batch.mazes,
                                          batch.goal_maps, actions_from_logits(logits))
    return metrics_from_distances(batch.mazes, batch.distances, achieved)


def highway_lengths(distances):
    """The highway loss's path length per state from the optimal distances [B,O,S,S]:
    walls and unreachable states (the planning sentinel) never enter a layer's term."""
    o, size = distances.shape[1], distances.shape[-1]
    return jnp.where(distances < unreachable_distance(o, size), distances, NEVER)


def highway_loss(config: TrainConfig, params, part, count):
    """``(loss, final logits)`` with the adaptive highway loss (``config.highway_loss``):

        loss = (CE_sum(final logits) + H / max(1, K // J)) / count

    H the highway sum of layers J, 2J, .. ≤ K (:mod:`jgppn.models.highway`, accumulated in
    the planner's scan), each over the states whose shortest path from ``part.distances`` is
    at most the layer; CE_sum and ``count`` as the plain loss (:func:`cross_entropy_sum`)."""
    planner, every = config.planner, config.highway_interval
    highway = Highway(part.actions, highway_lengths(part.distances), every)
    logits, term = make_planner(planner).apply({"params": params}, part.mazes, part.goal_maps,
                                               highway=highway)
    main = cross_entropy_sum(logits, part.actions, part.mazes, config.mask_walls)
    return (main + term / max(1, scored_layers(planner.k, every))) / count, logits


@dataclass(frozen=True)
class PlannerTask:
    """The 2D task for :mod:`jgppn.train.engine`: a planner's policy from a maze and a goal map,
    trained by cross-entropy against the optimal actions; metrics loss, %Opt, %Suc, SPL."""

    config: TrainConfig

    metrics: ClassVar[tuple[str, ...]] = ("loss", "opt", "suc", "spl")
    final_splits: ClassVar[tuple[tuple[str, str], ...]] = (("best_val", "valid"),
                                                           ("test", "test"))

    @property
    def train_config(self) -> TrainConfig:
        return self.config

    def _apply(self, params, batch):
        return make_planner(self.config.planner).apply({"params": params}, batch.mazes,
                                                       batch.goal_maps)

    def init_params(self, key, sample):
        model = make_planner(self.config.planner)
        return model.init(key, sample.mazes[:1], sample.goal_maps[:1])["params"]

    def loss_count(self, batch):
        return loss_count(batch.mazes, self.config.planner.num_orientations,
                          self.config.mask_walls)

    def loss(self, params, part, count):
        if self.config.highway_loss:
            return highway_loss(self.config, params, part, count)
        logits = self._apply(params, part)
        return cross_entropy_sum(logits, part.actions, part.mazes,
                                 self.config.mask_walls) / count, logits

    def batch_metrics(self, batch, logits, loss):
        m = policy_maze_metrics(self.config.planner.mechanism, batch, logits)
        return jnp.stack([loss, m.optimal.mean(), m.success.mean(), m.spl.mean()])

    def forward(self, params, batch):
        return self._apply(params, batch)

    def eval_micro_batch(self, batch: int, maze_size: int) -> int:
        return micro_batch_size(self.config, batch, maze_size)

    def maze_metrics(self, batch, logits):
        per_maze_loss = jax.vmap(lambda lg, a, m: cross_entropy(
            lg[None], a[None], m[None], self.config.mask_walls))(logits, batch.actions,
                                                                   batch.mazes)
        m = policy_maze_metrics(self.config.planner.mechanism, batch, logits)
        return jnp.stack([per_maze_loss, m.optimal, m.success, m.spl], axis=1)


def init_state(config: TrainConfig, key: jax.Array, hparams: HParams, sample) -> TrainState:
    """Fresh parameters and optimizer state; ``sample`` is a SplitArrays to shape the init."""
    return engine.init_state(PlannerTask(config), key, hparams, sample)


def evaluate_params(config: TrainConfig, params, split: SplitArrays):
    """(loss, %Opt, %Suc, SPL) means over all mazes of ``split``, in fixed-size batches.

    The last batch is padded by repeating mazes and the padding is weighted out, so every
    maze counts once whatever the batch size.
    """
    means = engine.evaluate(PlannerTask(config), params, split)
    return means[0], means[1], means[2], means[3]


def run_epoch(config: TrainConfig, state: TrainState, hparams: HParams,
              data: TrainData, on_batches=None) -> tuple[TrainState, EpochMetrics]:
    """One epoch of training and the validation pass; pure (jit it with config static).

    ``on_batches``: an optional host callable shown the training batches done during the
    epoch (see :func:`jgppn.train.engine.scan_batches`; static); None compiles no callback.
    """
    state, metrics = engine.run_epoch(PlannerTask(config), state, hparams, data, on_batches)
    return state, EpochMetrics(**metrics)


def selected_model_metrics(config: TrainConfig, state: TrainState, data: TrainData) -> dict:
    """Validation and test (loss, %Opt, %Suc, SPL) of the selected (best-by-validation)
    model: ``best_val_*`` and ``test_*``."""
    return engine.selected_model_metrics(PlannerTask(config), state, data)


def train_run(config: TrainConfig, key, hparams: HParams, data: TrainData):
    """One whole 2D run, pure and unjitted -> ``(state, history)``
    (:func:`jgppn.train.engine.train_run`)."""
    return engine.train_run(PlannerTask(config), key, hparams, data)


def make_train(config: TrainConfig, data: TrainData):
    """``train(key, hparams) -> (state, history)``, pure and jit-compiled.

    ``history`` maps names to arrays: per epoch ``train_loss``, ``train_opt``, ``train_suc``,
    ``train_spl``, ``val_loss``, ``val_opt``, ``val_suc``, ``val_spl``, ``diverged``
    ([epochs]); ``epochs_to_reach``
    ([4], for 50/75/90/95 %Opt); and the selected model's ``best_val_*`` and ``test_*``.
    The data is passed to the compiled program as an argument, not baked into it.
    """
    return engine.make_train(PlannerTask(config), data)


@partial(jax.jit, static_argnames=("config", "on_batches"))
def jit_run_epoch(config, state, hparams, data, on_batches=None):
    """:func:`run_epoch`, compiled (the per-epoch driver's unit); ``on_batches`` static."""
    return run_epoch(config, state, hparams, data, on_batches)


@partial(jax.jit, static_argnames="config")
def jit_init_state(config, key, hparams, sample):
    return init_state(config, key, hparams, sample)


@partial(jax.jit, static_argnames="config")
def jit_selected_model_metrics(config, state, data):
    return selected_model_metrics(config, state, data)


@partial(jax.jit, static_argnames="config")
def jit_evaluate(config, params, split):
    return evaluate_params(config, params, split)


def num_params(config: TrainConfig, sample: SplitArrays) -> int:
    """Parameter count of ``config``'s planner for maps shaped like ``sample``."""
    model = make_planner(config.planner)
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), sample.mazes[:1],
                                               sample.goal_maps[:1]))
    return count_params(shapes["params"])
