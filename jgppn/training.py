"""Training and evaluation of planners as pure, jit-compiled functions.

``train = make_train(config, data)`` gives ``train(key, hparams) -> (state, history)``: init,
``config.epochs`` epochs (each a ``lax.scan`` over shuffled batches, shuffling by key inside
jit, then a full evaluation on the validation split), best-by-validation %Opt selection and
the test metrics of the selected model. It is one pure function of the key and the float
hyperparameters, so ``jax.vmap(train)(keys, hparams)`` trains many runs at once.

The test split never selects or overwrites a model (the original's final pass could).

Defaults are the original's: RMSprop (lr 1e-3, decay 0.99, eps 1e-6 outside the square root,
no momentum), gradient clipping to global norm 40, batch 32, 30 epochs, the last incomplete
batch dropped, cross-entropy over all B*O*S*S states (``mask_walls`` averages over free
states only).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jgppn.data import Dataset, Split
from jgppn.mechanisms import get_mechanism
from jgppn.metrics import _policy_distances, actions_from_logits, metrics_from_distances
from jgppn.models import PlannerConfig, count_params, make_planner
from jgppn.planning import _optimal_distances
from jgppn.progress import report_every

OPTIMIZERS = ("rmsprop", "adam", "sgd")
THRESHOLDS = (0.5, 0.75, 0.9, 0.95)


@dataclass(frozen=True)
class TrainConfig:
    """Static settings of a training run (shapes, loop lengths, choices).

    ``micro_batch`` (speed only, see :func:`micro_batch_size`): mazes per forward/backward
    pass; a batch is processed as micro-batches in turn and their gradients summed, the same
    maths as one pass (the loss keeps its whole-batch normalisation). 0: automatic.
    """

    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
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


class HParams(NamedTuple):
    """Float hyperparameters: traced values, so a sweep can vmap over them."""

    learning_rate: jax.Array | float = 1e-3
    max_grad_norm: jax.Array | float = 40.0
    rmsprop_decay: jax.Array | float = 0.99
    rmsprop_eps: jax.Array | float = 1e-6


def check_hparams(hparams: HParams) -> HParams:
    """The same hparams as float32 arrays, or a ValueError naming a bad value."""
    for name, value in hparams._asdict().items():
        array = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(array)) or np.any(array <= 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if name == "rmsprop_decay" and np.any(array >= 1):
            raise ValueError(f"rmsprop_decay must be < 1, got {value!r}")
    return HParams(*(jnp.asarray(v, jnp.float32) for v in hparams))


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
    parts = [_optimal_distances(mech, mazes[i:i + chunk], maps[i:i + chunk])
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


class TrainState(NamedTuple):
    """Everything a run needs to continue: a checkpoint is exactly this."""

    params: dict
    opt_state: optax.OptState
    best_params: dict
    best_val_opt: jax.Array  # float32 []
    best_epoch: jax.Array  # int32 [], 1-based epoch of best_params; -1 before any
    epoch: jax.Array  # int32 [], epochs done
    key: jax.Array  # uint32 key data (raw, so checkpoints need no typed-key support)
    diverged: jax.Array  # bool []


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


# Floats (rows x cell width) of one micro-batch when ``micro_batch`` is automatic on CPU: about
# 6 MB, so a step's per-cell buffers stay in the L3 cache; never below 2 mazes (1-maze
# micro-batches slowed Hyper-VIN down). Measurements: experiments/PERFORMANCE.md.
CPU_MICRO_BATCH_FLOATS = 1_500_000
MIN_AUTO_MICRO_BATCH = 2


def micro_batch_size(config: TrainConfig, batch: int, maze_size: int) -> int:
    """Mazes per forward/backward pass for batches of ``batch`` mazes: a divisor of ``batch``.

    ``config.micro_batch`` > 0 asks for that many (the largest divisor not above it); 0 is
    automatic: on CPU the largest divisor whose micro-batch holds at most
    :data:`CPU_MICRO_BATCH_FLOATS` floats of :attr:`PlannerConfig.cell_width` per cell (but
    at least :data:`MIN_AUTO_MICRO_BATCH` mazes where the batch allows), on accelerators the
    whole batch.
    """
    size = config.micro_batch
    if size == 0:
        if jax.default_backend() != "cpu":
            return batch
        size = max(MIN_AUTO_MICRO_BATCH,
                   CPU_MICRO_BATCH_FLOATS // (maze_size ** 2 * config.planner.cell_width))
    return max(d for d in range(1, min(size, batch) + 1) if batch % d == 0)


def _split_micro_batches(batch, size: int):
    """A pytree of [B, ...] arrays -> [B/size, size, ...]: micro-batches for a scan or map."""
    return jax.tree.map(lambda a: a.reshape(-1, size, *a.shape[1:]), batch)


def _merge_micro_batches(x):
    """[n, size, ...] per-micro-batch outputs -> [n·size, ...]."""
    return x.reshape(-1, *x.shape[2:])


def micro_batched_grads(grad_fn, params, batch, size: int):
    """``grad_fn(params, batch) -> ((loss, aux), grads)`` over ``batch`` ([B, ...] arrays) as
    micro-batches of ``size`` mazes in a ``lax.scan``: losses and gradients summed (so each
    part's loss must carry its share of the whole batch's normalisation), ``aux`` ([size,
    ...] per part) merged back to [B, ...]. One call of ``grad_fn`` when ``size`` is B.
    """
    if size == jax.tree.leaves(batch)[0].shape[0]:
        return grad_fn(params, batch)

    def accumulate(total, part):
        (loss, aux), grads = grad_fn(params, part)
        return jax.tree.map(jnp.add, total, (loss, grads)), aux

    zero = (jnp.float32(0), jax.tree.map(jnp.zeros_like, params))
    (loss, grads), aux = jax.lax.scan(accumulate, zero, _split_micro_batches(batch, size))
    return (loss, jax.tree.map(_merge_micro_batches, aux)), grads


def make_optimizer(config: TrainConfig, hparams: HParams) -> optax.GradientTransformation:
    """Global-norm clipping, then the configured optimizer at the (traced) learning rate."""
    if config.optimizer == "rmsprop":
        inner = optax.rmsprop(hparams.learning_rate, decay=hparams.rmsprop_decay,
                              eps=hparams.rmsprop_eps, eps_in_sqrt=False)
    elif config.optimizer == "adam":
        inner = optax.adam(hparams.learning_rate)
    else:
        inner = optax.sgd(hparams.learning_rate)
    return optax.chain(optax.clip_by_global_norm(hparams.max_grad_norm), inner)


def cross_entropy(logits, actions, mazes, mask_walls: bool):
    """Mean cross-entropy of logits [B, A, O, S, S] against action labels [B, O, S, S]."""
    return (_cross_entropy_sum(logits, actions, mazes, mask_walls)
            / _loss_count(mazes, logits.shape[2], mask_walls))


def _cross_entropy_sum(logits, actions, mazes, mask_walls: bool):
    """Summed cross-entropy over the states the loss averages (all, or free ones)."""
    log_probs = jax.nn.log_softmax(logits, axis=1)
    picked = jnp.take_along_axis(log_probs, actions[:, None].astype(jnp.int32), axis=1)[:, 0]
    if mask_walls:
        picked = picked * (mazes > 0)[:, None]
    return -picked.sum()


def _loss_count(mazes, num_orientations: int, mask_walls: bool):
    """Number of states the loss averages over (≥ 1), from the mazes [B, S, S] alone."""
    if not mask_walls:
        return jnp.float32(mazes.size * num_orientations)
    return jnp.maximum((mazes > 0).sum() * num_orientations, 1).astype(jnp.float32)


def _take(split: SplitArrays, index) -> SplitArrays:
    return SplitArrays(*(a[index] for a in split))


def _batch_metrics(mechanism, batch: SplitArrays, logits):
    achieved = _policy_distances(mechanism, batch.mazes, batch.goal_maps,
                                 actions_from_logits(logits))
    return metrics_from_distances(batch.mazes, batch.distances, achieved)


def init_state(config: TrainConfig, key: jax.Array, hparams: HParams, sample) -> TrainState:
    """Fresh parameters and optimizer state; ``sample`` is a SplitArrays to shape the init."""
    model = make_planner(config.planner)
    init_key, run_key = jax.random.split(key)
    mazes, maps = sample.mazes[:1], sample.goal_maps[:1]
    params = model.init(init_key, mazes, maps)["params"]
    opt_state = make_optimizer(config, hparams).init(params)
    return TrainState(params, opt_state, params, jnp.float32(-1.0), jnp.int32(-1),
                      jnp.int32(0), jax.random.key_data(run_key), jnp.bool_(False))


def evaluate_params(config: TrainConfig, params, split: SplitArrays):
    """(loss, %Opt, %Suc, SPL) means over all mazes of ``split``, in fixed-size batches.

    The last batch is padded by repeating mazes and the padding is weighted out, so every
    maze counts once whatever the batch size.
    """
    model = make_planner(config.planner)
    mech = config.planner.mechanism
    n = split.mazes.shape[0]
    size = min(config.eval_batch_size, n)
    num_batches = -(-n // size)
    index = jnp.arange(num_batches * size) % n
    weight = (jnp.arange(num_batches * size) < n).astype(jnp.float32).reshape(num_batches, size)

    micro = micro_batch_size(config, size, split.mazes.shape[1])

    def forward(batch):
        return model.apply({"params": params}, batch.mazes, batch.goal_maps)

    def one(args):
        idx, w = args
        batch = _take(split, idx)
        if micro == size:
            logits = forward(batch)
        else:
            logits = _merge_micro_batches(jax.lax.map(forward,
                                                      _split_micro_batches(batch, micro)))
        per_maze_loss = jax.vmap(lambda lg, a, m: cross_entropy(
            lg[None], a[None], m[None], config.mask_walls))(logits, batch.actions, batch.mazes)
        m = _batch_metrics(get_mechanism(mech), batch, logits)
        return jnp.stack([(per_maze_loss * w).sum(), (m.optimal * w).sum(),
                          (m.success * w).sum(), (m.spl * w).sum()])

    sums = jax.lax.map(one, (index.reshape(num_batches, size), weight)).sum(axis=0)
    return sums[0] / n, sums[1] / n, sums[2] / n, sums[3] / n


def scan_batches(step, carry, order, on_batches=None):
    """``jax.lax.scan(step, carry, order)`` over the batches ``order`` [num_batches, ...],
    calling the host callable ``on_batches(done)`` (int32 [], batches done) every
    :func:`jgppn.progress.report_every` batches and after the last one.

    ``on_batches`` None is the plain scan. Otherwise the scan also carries the batch count
    (an unbatched [num_batches] input, so under ``vmap``/``lax.map``/``shard_map`` over runs
    each device calls once per report point and block of runs, with a plain int) and calls
    ``on_batches`` through ``jax.debug.callback`` under ``lax.cond``: the batch maths is
    untouched (the same updates, bit for bit). The call depends on no value of the step, so
    the runtime may make it while that batch is still running: counts lead by at most one
    batch. ``on_batches`` must be hashable (jit caches the epoch by it) and cheap.
    """
    if on_batches is None:
        return jax.lax.scan(step, carry, order)
    num_batches = order.shape[0]
    every = report_every(num_batches)

    def reporting(carry, xs):
        index, done = xs
        carry, out = step(carry, index)
        jax.lax.cond((done % every == 0) | (done == num_batches),
                     lambda: jax.debug.callback(on_batches, done), lambda: None)
        return carry, out

    return jax.lax.scan(reporting, carry,
                        (order, jnp.arange(1, num_batches + 1, dtype=jnp.int32)))


def run_epoch(config: TrainConfig, state: TrainState, hparams: HParams,
              data: TrainData, on_batches=None) -> tuple[TrainState, EpochMetrics]:
    """One epoch of training and the validation pass; pure (jit it with config static).

    ``on_batches``: an optional host callable shown the training batches done during the
    epoch (see :func:`scan_batches`; static); None compiles no callback.
    """
    model = make_planner(config.planner)
    tx = make_optimizer(config, hparams)
    mech = get_mechanism(config.planner.mechanism)
    key = jax.random.wrap_key_data(state.key)
    key, shuffle_key = jax.random.split(key)
    n = data.train.mazes.shape[0]
    num_batches = n // config.batch_size
    order = jax.random.permutation(shuffle_key, n)[: num_batches * config.batch_size]

    micro = micro_batch_size(config, config.batch_size, data.train.mazes.shape[1])

    def loss_fn(params, batch, count):
        """Loss of ``batch``'s share of a whole batch's ``count`` averaged states."""
        logits = model.apply({"params": params}, batch.mazes, batch.goal_maps)
        return _cross_entropy_sum(logits, batch.actions, batch.mazes,
                                  config.mask_walls) / count, logits

    def step(carry, index):
        params, opt_state = carry
        batch = _take(data.train, index)
        count = _loss_count(batch.mazes, config.planner.num_orientations, config.mask_walls)
        (loss, logits), grads = micro_batched_grads(
            jax.value_and_grad(partial(loss_fn, count=count), has_aux=True), params, batch,
            micro)
        updates, opt_state = tx.update(grads, opt_state, params)
        m = _batch_metrics(mech, batch, jax.lax.stop_gradient(logits))
        return (optax.apply_updates(params, updates), opt_state), jnp.stack(
            [loss, m.optimal.mean(), m.success.mean(), m.spl.mean()])

    (params, opt_state), per_batch = scan_batches(
        step, (state.params, state.opt_state),
        order.reshape(num_batches, config.batch_size), on_batches)
    train_loss, train_opt, train_suc, train_spl = per_batch.mean(axis=0)
    val_loss, val_opt, val_suc, val_spl = evaluate_params(config, params, data.valid)

    new_state = next_state(state, params, opt_state, key,
                           jnp.isfinite(train_loss) & jnp.isfinite(val_loss), val_opt)
    return new_state, EpochMetrics(train_loss, train_opt, train_suc, train_spl, val_loss,
                                   val_opt, val_suc, val_spl, new_state.diverged)


def next_state(state: TrainState, params, opt_state, key, finite, val_opt) -> TrainState:
    """The state after an epoch that trained ``params``: divergence (sticky) when ``finite``
    (the epoch's losses) is false or a parameter is not finite; the best-by-validation-%Opt
    selection of ``params`` when not diverged and ``val_opt`` beats the best so far."""
    finite = finite & jnp.all(jnp.stack(
        [jnp.all(jnp.isfinite(p)) for p in jax.tree.leaves(params)]))
    diverged = state.diverged | ~finite
    improved = ~diverged & (val_opt > state.best_val_opt)
    best_params = jax.tree.map(lambda new, old: jnp.where(improved, new, old), params,
                               state.best_params)
    return TrainState(
        params, opt_state, best_params,
        jnp.where(improved, val_opt, state.best_val_opt),
        jnp.where(improved, state.epoch + 1, state.best_epoch).astype(jnp.int32),
        state.epoch + 1, jax.random.key_data(key), diverged)


def epochs_to_reach(val_opt, thresholds=THRESHOLDS):
    """1-based epoch at which validation %Opt first reaches each threshold, -1 if never.

    ``val_opt`` is [..., epochs]; returns int32 [..., len(thresholds)].
    """
    val_opt = jnp.asarray(val_opt)
    reached = val_opt[..., None, :] >= jnp.asarray(thresholds)[:, None]
    first = jnp.argmax(reached, axis=-1) + 1
    return jnp.where(reached.any(axis=-1), first, -1).astype(jnp.int32)


def selected_model_metrics(config: TrainConfig, state: TrainState, data: TrainData) -> dict:
    """Validation and test (loss, %Opt, %Suc, SPL) of the selected (best-by-validation)
    model."""
    val = evaluate_params(config, state.best_params, data.valid)
    test = evaluate_params(config, state.best_params, data.test)
    return {"best_val_loss": val[0], "best_val_opt": val[1], "best_val_suc": val[2],
            "best_val_spl": val[3], "test_loss": test[0], "test_opt": test[1],
            "test_suc": test[2], "test_spl": test[3]}


def train_run(config, key, hparams: HParams, data, *, init=init_state, epoch=run_epoch,
              final=selected_model_metrics):
    """One whole run, pure and unjitted: init, ``config.epochs`` epochs as a ``lax.scan``, the
    learning-speed epochs and the selected model's metrics -> ``(state, history)``.

    ``init``/``epoch``/``final`` default to this module's 2D functions; the 3D trainer passes
    its own. ``jax.vmap`` or ``lax.map`` it over keys and hparams for many runs.
    """
    state = init(config, key, hparams, data.train)
    state, history = jax.lax.scan(lambda s, _: epoch(config, s, hparams, data), state, None,
                                  length=config.epochs)
    history = history._asdict()
    history["epochs_to_reach"] = epochs_to_reach(history["val_opt"])
    history.update(final(config, state, data))
    return state, history


_train = jax.jit(train_run, static_argnames="config")


def make_train(config: TrainConfig, data: TrainData):
    """``train(key, hparams) -> (state, history)``, pure and jit-compiled.

    ``history`` maps names to arrays: per epoch ``train_loss``, ``train_opt``, ``train_suc``,
    ``train_spl``, ``val_loss``, ``val_opt``, ``val_suc``, ``val_spl``, ``diverged``
    ([epochs]); ``epochs_to_reach``
    ([4], for 50/75/90/95 %Opt); and the selected model's ``best_val_*`` and ``test_*``.
    The data is passed to the compiled program as an argument, not baked into it.
    """

    def train(key, hparams: HParams = HParams()):
        return _train(config, key, HParams(*(jnp.asarray(v, jnp.float32) for v in hparams)),
                      data)

    return train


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
