"""Training the 3D model (encoder + design head + planner) as pure, jit-compiled functions.

The 2D pieces are reused as they are (``jgppn.training``: optimizer, policy cross-entropy,
``TrainState``, ``epochs_to_reach``; ``jgppn.metrics``: %Opt / %Suc). What is new:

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
``config.epochs`` epochs (each a ``lax.scan`` over batches shuffled by key inside jit, then a
validation pass), best-by-validation %Opt selection (never by test), then the selected model
on all three splits. :func:`fit_doom` is the per-epoch driver on disk (history.jsonl,
orbax checkpoints, resume, summary.json) over a ``jgppn.doom`` dataset directory; its epoch
is :func:`run_epoch` in three compiled parts (:func:`train_epoch`, a validation pass over one
compiled eval batch, :func:`finish_epoch`) so that validation, the final evaluation of all
splits and streamed blocks share one eval program.

Data too large for the device (the paper's 10k mazes of 15×15 at 64×64 are 110 GB of uint8
images) can be streamed: ``fit_doom(..., stream_mazes=M)`` keeps the splits on disk and runs
each epoch as blocks of ``M`` mazes (shards drawn in a shuffled order, mazes shuffled within
a block, a partial batch carried to the next block; only the last partial batch of an epoch is
dropped), with the same compiled step and the same selection rule.
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jgppn import checkpoint
from jgppn.fileio import append_jsonl, write_json
from jgppn.mechanisms import get_mechanism
from jgppn.metrics import _policy_distances, actions_from_logits, metrics_from_distances
from jgppn.models import PlannerConfig, count_params
from jgppn.planning import _optimal_distances
from jgppn.progress import BatchProgress
from jgppn.run import RunError, open_run_dir, restore_or_reset
from jgppn.training import (
    THRESHOLDS,
    HParams,
    TrainConfig,
    TrainState,
    _cross_entropy_sum,
    _loss_count,
    check_hparams,
    cross_entropy,
    epochs_to_reach,
    make_optimizer,
    micro_batch_size,
    micro_batched_grads,
    next_state,
    scan_batches,
    train_run,
)

from .model import (
    DoomModelConfig,
    EncoderConfig,
    design_accuracy,
    design_bce,
    fast_init_key,
    make_doom_model,
)

METRICS = ("loss", "policy_loss", "design_loss", "acc", "opt", "suc", "interior_acc", "spl")
"""Per-split metrics, in this order everywhere (means over mazes); ``interior_acc`` is %Acc
without the border cells (see :func:`jgppn.doom.model.design_accuracy`); ``spl`` is SPL
(:mod:`jgppn.metrics`; added later: history rows and summaries written before lack it)."""


@dataclass(frozen=True)
class DoomTrainConfig:
    """Static settings of a 3D training run. ``design_weight`` scales the design BCE;
    ``micro_batch`` is the 2D one (:func:`jgppn.training.micro_batch_size`; 0: automatic)."""

    model: DoomModelConfig = dataclasses.field(default_factory=DoomModelConfig)
    epochs: int = 100
    batch_size: int = 32
    optimizer: str = "rmsprop"
    mask_walls: bool = False
    eval_batch_size: int = 32
    design_weight: float = 1.0
    micro_batch: int = 0

    def __post_init__(self):
        _ = self.train_config  # validates the shared fields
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

class DoomSplit(NamedTuple):
    """A split on the device: images uint8 [N,4,S,S,3,H,W], mazes uint8 [N,S,S], goal maps
    uint8 [N,O,S,S], actions uint8 [N,O,S,S], optimal distances int32 [N,O,S,S]."""

    images: jax.Array
    mazes: jax.Array
    goal_maps: jax.Array
    actions: jax.Array
    distances: jax.Array


class DoomData(NamedTuple):
    train: DoomSplit
    valid: DoomSplit
    test: DoomSplit


def optimal_distances_fixed(mechanism: str, mazes, goal_maps, chunk: int = 128) -> jax.Array:
    """Optimal distances int32 [N, O, S, S] in chunks of a fixed size (the last padded), so
    splits and blocks of every size share one compiled search."""
    mech = get_mechanism(mechanism)
    n = mazes.shape[0]
    if n == 0:
        return jnp.zeros(goal_maps.shape, jnp.int32)
    index = np.minimum(np.arange(-(-n // chunk) * chunk), n - 1)
    mazes, goal_maps = jnp.asarray(mazes)[index], jnp.asarray(goal_maps)[index]
    parts = [_optimal_distances(mech, mazes[i:i + chunk], goal_maps[i:i + chunk])
             for i in range(0, len(index), chunk)]
    return jnp.concatenate(parts)[:n]


def doom_split(mechanism: str, images, mazes, goal_maps, actions) -> DoomSplit:
    """Arrays of one split (numpy or jax) on the device, with optimal distances."""
    mazes, goal_maps, actions = (jnp.asarray(np.asarray(a, np.uint8))
                                 for a in (mazes, goal_maps, actions))
    images = jnp.asarray(images, jnp.uint8)
    if images.shape[0] != mazes.shape[0] or images.shape[2:4] != mazes.shape[1:]:
        raise ValueError(f"images {images.shape} do not match mazes {mazes.shape}")
    return DoomSplit(images, mazes, goal_maps, actions,
                     optimal_distances_fixed(mechanism, mazes, goal_maps))


def load_doom_data(directory, splits=("train", "valid", "test")) -> tuple[DoomData, dict]:
    """A ``jgppn.doom`` dataset directory as :class:`DoomData` (and its build config)."""
    from .dataset import load_doom_split, load_manifest

    config = load_manifest(directory)["config"]
    parts = {}
    for name in ("train", "valid", "test"):
        if name in splits:
            arrays = load_doom_split(directory, name,
                                     ("images", "mazes", "goal_maps", "actions"))
        else:
            arrays = {}
        if not arrays:
            arrays = _empty_arrays(config)
        parts[name] = doom_split(config["mechanism"], arrays["images"], arrays["mazes"],
                                 arrays["goal_maps"], arrays["actions"])
        del arrays
    return DoomData(**parts), config


def _empty_arrays(config: dict) -> dict:
    s, h = config["size"], config["image_size"]
    o = get_mechanism(config["mechanism"]).num_orientations
    return {"images": np.zeros((0, 4, s, s, 3, h, h), np.uint8),
            "mazes": np.zeros((0, s, s), np.uint8),
            "goal_maps": np.zeros((0, o, s, s), np.uint8),
            "actions": np.zeros((0, o, s, s), np.uint8)}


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


def _take(split: DoomSplit, index) -> DoomSplit:
    return DoomSplit(*(a[index] for a in split))


# ------------------------------------------------------------------------------ the model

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
    mech = get_mechanism(config.planner.mechanism)
    achieved = _policy_distances(mech, batch.mazes, batch.goal_maps,
                                 actions_from_logits(logits))
    pm = metrics_from_distances(batch.mazes, batch.distances, achieved)
    return jnp.stack([policy + config.design_weight * design, policy, design, acc,
                      pm.optimal, pm.success,
                      design_accuracy(design_logits, batch.mazes, interior=True), pm.spl],
                     axis=1)


def init_state(config: DoomTrainConfig, key, hparams: HParams, sample: DoomSplit) -> TrainState:
    """Fresh parameters and optimizer state (``sample`` shapes the init)."""
    model = make_doom_model(config.model)
    init_key, run_key = jax.random.split(key)
    params = model.init(fast_init_key(init_key), sample.images[:1],
                        sample.goal_maps[:1])["params"]
    opt_state = make_optimizer(config.train_config, hparams).init(params)
    return TrainState(params, opt_state, params, jnp.float32(-1.0), jnp.int32(-1),
                      jnp.int32(0), jax.random.key_data(run_key), jnp.bool_(False))


def evaluate_sums(config: DoomTrainConfig, params, split: DoomSplit):
    """Sums over the mazes of ``split`` of the :data:`METRICS` ([8]); padded batches are
    weighted out, so each maze counts once. Divide by ``len(split)`` for means."""
    n = split.mazes.shape[0]
    if n == 0:
        return jnp.zeros(len(METRICS), jnp.float32)
    size = min(config.eval_batch_size, n)
    num_batches = -(-n // size)
    index = jnp.arange(num_batches * size) % n
    weight = (jnp.arange(num_batches * size) < n).astype(jnp.float32).reshape(num_batches, size)

    def one(args):
        idx, w = args
        batch = _take(split, idx)
        logits, design_logits = forward(config, params, batch)
        return (per_maze_metrics(config, batch, logits, design_logits) * w[:, None]).sum(0)

    return jax.lax.map(one, (index.reshape(num_batches, size), weight)).sum(axis=0)


def evaluate_params(config: DoomTrainConfig, params, split: DoomSplit):
    """Means over ``split`` of the :data:`METRICS`, float32 [8]."""
    return evaluate_sums(config, params, split) / max(split.mazes.shape[0], 1)


def train_steps(config: DoomTrainConfig, params, opt_state, hparams: HParams,
                split: DoomSplit, order, on_batches=None):
    """Updates over the batches ``order`` int [num_batches, B] of ``split`` (a ``lax.scan``).

    Returns ``(params, opt_state, per_batch [num_batches, 8])`` (metrics before each update).
    ``on_batches``: an optional host callable shown the batches done (static; see
    :func:`jgppn.training.scan_batches`).
    """
    tx = make_optimizer(config.train_config, hparams)
    micro = micro_batch_size(config.train_config, config.batch_size, split.mazes.shape[1])

    def loss_fn(p, part, policy_count):
        """``part``'s share of the whole batch's loss (the same maths in micro-batches)."""
        logits, design_logits = forward(config, p, part)
        policy = _cross_entropy_sum(logits, part.actions, part.mazes,
                                    config.mask_walls) / policy_count
        design = design_bce(design_logits, part.mazes) * (part.mazes.shape[0]
                                                          / config.batch_size)
        return policy + config.design_weight * design, (logits, design_logits)

    def step(carry, index):
        p, o = carry
        batch = _take(split, index)
        count = _loss_count(batch.mazes, config.planner.num_orientations, config.mask_walls)
        (_, (logits, design_logits)), grads = micro_batched_grads(
            jax.value_and_grad(partial(loss_fn, policy_count=count), has_aux=True), p, batch,
            micro)
        updates, o = tx.update(grads, o, p)
        m = per_maze_metrics(config, batch, jax.lax.stop_gradient(logits),
                             jax.lax.stop_gradient(design_logits)).mean(axis=0)
        return (optax.apply_updates(p, updates), o), m

    (params, opt_state), per_batch = scan_batches(step, (params, opt_state), order,
                                                  on_batches)
    return params, opt_state, per_batch


def finish_epoch(state: TrainState, params, opt_state, key, train_means, val_means):
    """The epoch's new state (divergence, best-by-validation-%Opt selection) and metrics."""
    finite = jnp.all(jnp.isfinite(train_means)) & jnp.all(jnp.isfinite(val_means))
    new_state = next_state(state, params, opt_state, key, finite,
                           val_means[METRICS.index("opt")])
    return new_state, EpochMetrics(*train_means, *val_means, new_state.diverged)


def train_epoch(config: DoomTrainConfig, state: TrainState, hparams: HParams,
                train: DoomSplit, on_batches=None):
    """The training half of an epoch: shuffle by the state's key, scan over the batches (the
    last partial batch dropped). ``(params, opt_state, next key, train means [8])``.
    ``on_batches``: see :func:`train_steps`."""
    key = jax.random.wrap_key_data(state.key)
    key, shuffle_key = jax.random.split(key)
    n = train.mazes.shape[0]
    num_batches = n // config.batch_size
    order = jax.random.permutation(shuffle_key, n)[: num_batches * config.batch_size]
    params, opt_state, per_batch = train_steps(
        config, state.params, state.opt_state, hparams, train,
        order.reshape(num_batches, config.batch_size), on_batches)
    return params, opt_state, key, per_batch.mean(axis=0)


def run_epoch(config: DoomTrainConfig, state: TrainState, hparams: HParams,
              data: DoomData, on_batches=None) -> tuple[TrainState, EpochMetrics]:
    """One epoch: :func:`train_epoch`, the validation pass, :func:`finish_epoch`; pure (jit it
    with ``config`` and ``on_batches`` static; see :func:`train_steps`)."""
    params, opt_state, key, train = train_epoch(config, state, hparams, data.train,
                                                on_batches)
    val = evaluate_params(config, params, data.valid)
    return finish_epoch(state, params, opt_state, key, train, val)


def selected_model_metrics(config: DoomTrainConfig, state: TrainState, data: DoomData) -> dict:
    """The selected (best-by-validation) model on train, valid and test: ``best_train_*``,
    ``best_val_*``, ``test_*`` for each of :data:`METRICS`."""
    out = {}
    for prefix, split in (("best_train", data.train), ("best_val", data.valid),
                          ("test", data.test)):
        means = evaluate_params(config, state.best_params, split)
        out.update({f"{prefix}_{name}": means[i] for i, name in enumerate(METRICS)})
    return out


@partial(jax.jit, static_argnames="config")
def _train(config: DoomTrainConfig, key, hparams: HParams, data: DoomData):
    return train_run(config, key, hparams, data, init=init_state, epoch=run_epoch,
                     final=selected_model_metrics)


def make_train(config: DoomTrainConfig, data: DoomData):
    """``train(key, hparams) -> (state, history)``, pure and jit-compiled (data an argument).

    ``history``: per epoch the fields of :class:`EpochMetrics` ([epochs]); ``epochs_to_reach``
    ([4]: 50/75/90/95 validation %Opt); the selected model's ``best_train_*``, ``best_val_*``
    and ``test_*`` metrics.
    """

    def train(key, hparams: HParams = PAPER_HPARAMS):
        return _train(config, key, HParams(*(jnp.asarray(v, jnp.float32) for v in hparams)),
                      data)

    return train


jit_run_epoch = jax.jit(run_epoch, static_argnames=("config", "on_batches"))
jit_train_epoch = jax.jit(train_epoch, static_argnames=("config", "on_batches"))
jit_init_state = jax.jit(init_state, static_argnames="config")
jit_evaluate_sums = jax.jit(evaluate_sums, static_argnames="config")
jit_train_steps = jax.jit(train_steps, static_argnames=("config", "on_batches"))
jit_finish_epoch = jax.jit(finish_epoch)


@partial(jax.jit, static_argnames="config")
def _eval_batch(config: DoomTrainConfig, params, batch: DoomSplit, weight):
    logits, design_logits = forward(config, params, batch)
    return (per_maze_metrics(config, batch, logits, design_logits) * weight[:, None]).sum(0)


def evaluate_batched(config: DoomTrainConfig, params, split: DoomSplit) -> np.ndarray:
    """Means of the :data:`METRICS` like :func:`evaluate_params`, but as a host loop over
    one compiled batch of ``eval_batch_size`` mazes (the last padded and weighted out), so
    every split and block shares one program. float64 [8]."""
    n, size = split.mazes.shape[0], config.eval_batch_size
    sums = jnp.zeros(len(METRICS), jnp.float32)
    for start in range(0, n, size):  # dispatched asynchronously; one sync at the end
        index = np.arange(start, start + size)
        weight = jnp.asarray(index < n, jnp.float32)
        batch = _take(split, jnp.asarray(index % n))
        sums = sums + _eval_batch(config, params, batch, weight)
    return np.asarray(sums, np.float64) / max(n, 1)


def num_params(config: DoomTrainConfig, sample: DoomSplit) -> dict:
    """Parameter counts: ``{"encoder", "design", "planner", "total"}``."""
    model = make_doom_model(config.model)
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), sample.images[:1],
                                               sample.goal_maps[:1]))["params"]
    counts = {name: count_params(tree) for name, tree in shapes.items()}
    counts["total"] = sum(counts.values())
    return counts


# ------------------------------------------------------------------------- configuration

def config_to_dict(config: DoomTrainConfig) -> dict:
    """JSON-ready dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def config_from_dict(raw: dict) -> DoomTrainConfig:
    """The inverse of :func:`config_to_dict`."""
    raw = dict(raw)
    model = dict(raw.pop("model", {}))
    encoder = dict(model.pop("encoder", {}))
    for name in ("channels", "geometry"):
        if encoder.get(name) is not None:
            encoder[name] = tuple(encoder[name])
    return DoomTrainConfig(model=DoomModelConfig(planner=PlannerConfig(**model.pop("planner",
                                                                                   {})),
                                                 encoder=EncoderConfig(**encoder), **model),
                           **raw)


def normalised_config_dict(raw: dict) -> dict:
    """A stored config dict with the defaults of fields added since it was written."""
    return config_to_dict(config_from_dict(raw))


# ------------------------------------------------------------------------------ streaming

def _load_shard(directory, entry: dict, keys) -> dict:
    path = os.path.join(os.fspath(directory), entry["file"])
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: shard missing (build not finished?)")
    with np.load(path) as shard:
        return {key: shard[key] for key in keys}


def _stream_blocks(directory, split: str, block_mazes: int, batch: int, rng,
                   keys=("images", "mazes", "goal_maps", "actions")):
    """Yield dicts of numpy arrays, each a whole number of batches (``block_mazes`` mazes,
    the last possibly fewer), reading one shard at a time: shards in ``rng``'s order (None:
    file order, no shuffling), mazes shuffled within a block, a remainder carried on; only
    the final partial batch is dropped (``batch`` 1 keeps every maze)."""
    from .dataset import load_manifest

    entries = load_manifest(directory)["shards"][split]
    order = np.arange(len(entries)) if rng is None else rng.permutation(len(entries))
    buffer: dict[str, list] = {k: [] for k in keys}
    have = 0

    def cut(count):
        nonlocal have
        joined = {k: np.concatenate(v) for k, v in buffer.items()}
        if rng is not None:
            perm = rng.permutation(len(joined["mazes"]))
            joined = {k: v[perm] for k, v in joined.items()}
        for k in keys:
            buffer[k] = [joined[k][count:]]
        have = len(joined["mazes"]) - count
        return {k: v[:count] for k, v in joined.items()}

    for i in order:
        shard = _load_shard(directory, entries[i], keys)
        for k in keys:
            buffer[k].append(shard[k])
        have += len(shard["mazes"])
        del shard
        while have >= block_mazes:
            yield cut(block_mazes)
    last = (have // batch) * batch
    if last:
        yield cut(last)


def _prefetch(iterator):
    """Run ``iterator`` one item ahead in a thread (reading shards while the device trains)."""
    sentinel = object()
    slot: list = []
    ready = threading.Semaphore(0)
    free = threading.Semaphore(1)

    def work():
        try:
            for item in iterator:
                free.acquire()
                slot.append(item)
                ready.release()
        except BaseException as err:  # re-raised in the consumer
            free.acquire()
            slot.append(err)
            ready.release()
            return
        free.acquire()
        slot.append(sentinel)
        ready.release()

    threading.Thread(target=work, daemon=True).start()
    while True:
        ready.acquire()
        item = slot.pop()
        free.release()
        if item is sentinel:
            return
        if isinstance(item, BaseException):
            raise item
        yield item


def _device_block(mechanism, arrays) -> DoomSplit:
    return doom_split(mechanism, arrays["images"], arrays["mazes"], arrays["goal_maps"],
                      arrays["actions"])


def stream_evaluate(config: DoomTrainConfig, params, directory, split: str,
                    block_mazes: int) -> np.ndarray:
    """Means of the :data:`METRICS` over a split read block by block from disk."""
    sums, n = np.zeros(len(METRICS)), 0
    for arrays in _prefetch(_stream_blocks(directory, split, block_mazes, 1, None)):
        block = _device_block(config.planner.mechanism, arrays)
        count = block.mazes.shape[0]
        sums += evaluate_batched(config, params, block) * count
        n += count
    return sums / max(n, 1)


def stream_epoch(config: DoomTrainConfig, state: TrainState, hparams: HParams, directory,
                 block_mazes: int, on_batches=None) -> tuple[TrainState, EpochMetrics]:
    """One epoch streamed from disk: the same state transition as :func:`run_epoch` (the
    shuffle differs: a numpy generator seeded by the state's key). ``on_batches(done)``, when
    given, is called on the host after each block with the batches done so far."""
    key = jax.random.wrap_key_data(state.key)
    key, shuffle_key = jax.random.split(key)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(shuffle_key)))
    params, opt_state, sums, count = state.params, state.opt_state, 0.0, 0
    b = config.batch_size
    for arrays in _prefetch(_stream_blocks(directory, "train", block_mazes, b, rng)):
        block = _device_block(config.planner.mechanism, arrays)
        order = jnp.arange(block.mazes.shape[0], dtype=jnp.int32).reshape(-1, b)
        params, opt_state, per_batch = jit_train_steps(config, params, opt_state, hparams,
                                                       block, order)
        sums = sums + np.asarray(per_batch).sum(axis=0)  # waits for the block
        count += per_batch.shape[0]
        if on_batches is not None:
            on_batches(count)
    train = jnp.asarray(sums / max(count, 1), jnp.float32)
    val = jnp.asarray(stream_evaluate(config, params, directory, "valid", block_mazes),
                      jnp.float32)
    return jit_finish_epoch(state, params, opt_state, key, train, val)


# ---------------------------------------------------------------------------- the driver

# The sink of the in-epoch bar of every 3D run of the process (programs are cached by it).
_BATCHES = BatchProgress()


def _row(metrics: EpochMetrics) -> dict:
    return {name: (bool(v) if name == "diverged" else float(v))
            for name, v in metrics._asdict().items()}


def _sample(config: DoomTrainConfig, data_config: dict) -> DoomSplit:
    arrays = _empty_arrays(data_config)
    s, h, o = data_config["size"], data_config["image_size"], arrays["goal_maps"].shape[1]
    return DoomSplit(jnp.zeros((1, 4, s, s, 3, h, h), jnp.uint8),
                     jnp.zeros((1, s, s), jnp.uint8), jnp.zeros((1, o, s, s), jnp.uint8),
                     jnp.zeros((1, o, s, s), jnp.uint8), jnp.zeros((1, o, s, s), jnp.int32))


def fit_doom(config: DoomTrainConfig, data_dir, seed: int, run_dir,
             hparams: HParams = PAPER_HPARAMS, resume: bool = False,
             progress: bool = True, stream_mazes: int | None = None, on_epoch=None) -> dict:
    """Train ``config`` on the 3D dataset in ``data_dir`` into ``run_dir``; the summary.

    ``run_dir`` gets config.json, history.jsonl (one row per epoch), checkpoints/ (orbax, the
    last two epochs) and summary.json. ``resume=True`` continues the last checkpoint of the
    same settings; without it an existing run is refused. ``stream_mazes`` (a multiple of the
    batch size): read the data from disk in blocks of that many mazes instead of holding it
    on the device. ``on_epoch(epoch, row)`` is called after each epoch is on disk.
    ``progress`` shows an epoch bar and, during each epoch, a bar of its batches (mazes/s,
    time left); False compiles the epoch without any callback.
    """
    from .dataset import load_manifest

    run_dir = os.path.abspath(os.fspath(run_dir))
    data_dir = os.path.abspath(os.fspath(data_dir))
    manifest = load_manifest(data_dir)
    data_config = manifest["config"]
    check_data_matches(config, data_config, data_config["num"]["train"],
                       data_config["num"]["valid"], data_dir)
    if stream_mazes is not None and (stream_mazes < config.batch_size
                                     or stream_mazes % config.batch_size):
        raise ValueError(f"stream_mazes must be a multiple of the batch size "
                         f"{config.batch_size}, got {stream_mazes}")
    hp = check_hparams(hparams)
    record = {"config": config_to_dict(config),
              "hparams": {k: float(v) for k, v in hparams._asdict().items()},
              "seed": int(seed), "data": data_dir, "data_config": data_config}
    history_path = os.path.join(run_dir, "history.jsonl")
    open_run_dir(run_dir, record, ("config", "hparams", "seed", "data_config"), resume,
                 normalise={"config": normalised_config_dict})

    tic = time.perf_counter()
    data = None
    if stream_mazes is None:
        data, _ = load_doom_data(data_dir)
        sample = data.train
    else:
        sample = _sample(config, data_config)
    load_seconds = time.perf_counter() - tic
    # The per-epoch programs do not depend on the number of epochs: compile them for a
    # config with epochs=1, so runs of any length (and resumed cells) share them.
    program = dataclasses.replace(config, epochs=1)
    state = jit_init_state(program, jax.random.key(seed), hp, sample)
    mgr = checkpoint.manager(os.path.join(run_dir, "checkpoints"))
    state, rows = restore_or_reset(mgr, state, history_path, resume)
    # Restored arrays are "committed" to a device; fresh ones are not, and jit compiles anew
    # for the difference. A host round trip makes them fresh (the state is small).
    state = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), state)

    compile_seconds = 0.0
    batches = _BATCHES if progress else None
    if data is not None:
        tic = time.perf_counter()
        compiled = jit_train_epoch.lower(program, state, hp, data.train,
                                         on_batches=batches).compile()
        compile_seconds = time.perf_counter() - tic

        def epoch_fn(s):
            params, opt_state, key, train = compiled(s, hp, data.train)
            val = jnp.asarray(evaluate_batched(program, params, data.valid), jnp.float32)
            return jit_finish_epoch(s, params, opt_state, key, train, val)
    else:
        def epoch_fn(s):
            return stream_epoch(program, s, hp, data_dir, stream_mazes, batches)

    num_train = data_config["num"]["train"] // config.batch_size * config.batch_size
    from jgppn.progress import bar as progress_bar

    bar = progress_bar(config.epochs, initial=int(state.epoch), unit="epoch",
               desc=f"3d {config.planner.model} {config.planner.mechanism}",
               disable=not progress)
    while int(state.epoch) < config.epochs and not bool(state.diverged):
        if batches is not None:
            batches.start(num_train // config.batch_size, num_train,
                          f"epoch {int(state.epoch) + 1}")
        tic = time.perf_counter()
        try:
            state, metrics = epoch_fn(state)
            jax.block_until_ready(state)
        finally:
            if batches is not None:
                batches.close()
        wall = time.perf_counter() - tic
        row = {"epoch": int(state.epoch), **_row(metrics), "wall_seconds": wall,
               "train_mazes_per_second": num_train / wall}
        append_jsonl(history_path, row)
        checkpoint.save(mgr, int(state.epoch), state)
        rows.append(row)
        bar.set_postfix(loss=f"{row['train_loss']:.3f}", acc=f"{row['val_acc']:.3f}",
                        val_opt=f"{row['val_opt']:.3f}")
        bar.update(1)
        if on_epoch is not None:
            on_epoch(int(state.epoch), row)
    bar.close()
    mgr.close()

    tic = time.perf_counter()
    final = {}
    for prefix, split in (("best_train", "train"), ("best_val", "valid"), ("test", "test")):
        if data is not None:
            means = evaluate_batched(program, state.best_params, getattr(data, split))
        else:
            means = stream_evaluate(program, state.best_params, data_dir, split,
                                    stream_mazes)
        final.update({f"{prefix}_{name}": float(means[i]) for i, name in enumerate(METRICS)})
    final_seconds = time.perf_counter() - tic
    val_curve = np.array([r["val_opt"] for r in rows], np.float32)
    reach = np.asarray(epochs_to_reach(val_curve)) if rows else -np.ones(len(THRESHOLDS), int)
    walls = [r["wall_seconds"] for r in rows]
    planner = config.planner
    summary = {
        "model": planner.model, "mechanism": planner.mechanism, "size": data_config["size"],
        "image_size": data_config["image_size"], "k": planner.k, "f": planner.f,
        "l_h": planner.l_h, "l_q": planner.l_q, "seed": int(seed),
        "learning_rate": record["hparams"]["learning_rate"],
        "design_weight": config.design_weight, "epochs": config.epochs,
        "epochs_done": int(state.epoch), "diverged": bool(state.diverged),
        "best_epoch": int(state.best_epoch), **final,
        "epochs_to_reach": {f"{int(t * 100)}": int(e)
                            for t, e in zip(THRESHOLDS, reach, strict=True)},
        "num_params": num_params(config, sample),
        "train_mazes_per_second": (num_train * len(walls) / sum(walls) if walls else None),
        "epoch_seconds_mean": (float(np.mean(walls)) if walls else None),
        "compile_seconds": compile_seconds, "load_seconds": load_seconds,
        "final_eval_seconds": final_seconds, "streamed": stream_mazes is not None,
        "train_size": data_config["num"]["train"], "valid_size": data_config["num"]["valid"],
        "test_size": data_config["num"]["test"],
    }
    write_json(os.path.join(run_dir, "summary.json"), summary)
    return summary


__all__ = [
    "METRICS", "DoomData", "DoomSplit", "DoomTrainConfig", "EpochMetrics", "RunError",
    "check_data_matches", "config_from_dict", "config_to_dict", "doom_split",
    "normalised_config_dict",
    "optimal_distances_fixed",
    "evaluate_params", "evaluate_sums", "finish_epoch", "fit_doom", "forward", "init_state",
    "load_doom_data", "make_train", "num_params", "PAPER_HPARAMS", "per_maze_metrics",
    "evaluate_batched", "run_epoch", "selected_model_metrics", "stream_epoch", "stream_evaluate",
    "train_epoch", "train_steps",
]
