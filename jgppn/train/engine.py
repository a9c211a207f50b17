"""The training engine: one epoch, one evaluator and one selection rule for every task.

A *task* (:class:`Task`) says what is particular to a kind of model: how its parameters are
initialised, its loss, and its per-maze metrics. The 2D planners
(:class:`jgppn.train.training.PlannerTask`) and the 3D model (:class:`jgppn.doom.training.DoomTask`)
are tasks; everything else is here, written once:

- :func:`init_state` and :class:`TrainState` (a checkpoint is exactly a ``TrainState``);
- :func:`train_epoch`: the batches of a shuffled epoch as a ``lax.scan`` of optimizer steps,
  each batch as micro-batches when asked (:func:`micro_batch_size`);
- :func:`evaluate`: per-maze metrics over a whole split in fixed-size batches;
- :func:`finish_epoch`: divergence (sticky) and the best-by-validation-%Opt selection;
- :func:`run_epoch`, :func:`train_run`: an epoch, and a whole run as one pure function of a
  key and the float hyperparameters (``jax.vmap`` it over seeds and learning rates).

The disk driver over these (progress, ``history.jsonl``, checkpoints, resume) is
:func:`jgppn.train.run.run_epochs`; sweeps map :func:`run_epoch` over a run axis
(:mod:`jgppn.sweeps.sweep`).

Defaults are the original's: RMSprop (lr 1e-3, decay 0.99, eps 1e-6 outside the square root,
no momentum), gradient clipping to global norm 40, batch 32, 30 epochs, the last incomplete
batch of an epoch dropped.
"""

from __future__ import annotations

from functools import partial
from typing import Any, ClassVar, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jgppn.io.progress import report_every
from jgppn.train.micro_batches import (  # noqa: F401  (re-exported: part of the engine's API)
    CPU_MICRO_BATCH_FLOATS,
    MIN_AUTO_MICRO_BATCH,
    merge_micro_batches,
    micro_batch_size,
    micro_batched_grads,
    split_micro_batches,
)
from jgppn.train.settings import (  # noqa: F401  (re-exported: part of the engine's API)
    OPTIMIZERS,
    TrainConfig,
    TrainSettings,
)

THRESHOLDS = (0.5, 0.75, 0.9, 0.95)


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


def as_float32(hparams: HParams) -> HParams:
    """``hparams`` as float32 arrays, unchecked (inside programs that checked them)."""
    return HParams(*(jnp.asarray(v, jnp.float32) for v in hparams))


class Task(Protocol):
    """What the engine needs of a kind of model. A task is a frozen (hashable) dataclass:
    programs are compiled per task, with the task static.

    A *split* is a NamedTuple of arrays with a leading maze axis, among them ``mazes``
    uint8 [N, S, S]; a *batch* is a split of B mazes. *Outputs* are whatever the model's
    forward pass returns (a pytree with a leading maze axis).
    """

    metrics: ClassVar[tuple[str, ...]]
    """Names of the per-maze metrics, in order; "opt" (%Opt) selects the model."""
    final_splits: ClassVar[tuple[tuple[str, str], ...]]
    """``(prefix, split)`` pairs the selected model is scored on at the end of a run."""

    @property
    def train_config(self) -> TrainConfig:
        """The shared settings: epochs, batch sizes, optimizer, micro-batching."""

    def init_params(self, key: jax.Array, sample) -> Any:
        """Fresh parameters; ``sample`` is a split whose first maze shapes the init."""

    def loss_count(self, batch) -> jax.Array:
        """float32 []: what the whole batch's loss is normalised by (so micro-batches add
        up to the batch's loss)."""

    def loss(self, params, part, count) -> tuple[jax.Array, Any]:
        """``(loss, outputs)`` of ``part`` (a micro-batch or the whole batch): its share of the
        whole batch's loss, given the batch's ``count``."""

    def batch_metrics(self, batch, outputs, loss) -> jax.Array:
        """float32 [M]: a training batch's metrics (means over its mazes), from the outputs
        before the update and the batch loss."""

    def forward(self, params, batch) -> Any:
        """The model's outputs for an evaluation batch."""

    def eval_micro_batch(self, batch: int, maze_size: int) -> int:
        """Mazes per forward pass within an evaluation batch of ``batch`` (a divisor)."""

    def maze_metrics(self, batch, outputs) -> jax.Array:
        """float32 [B, M]: the metrics of every maze of an evaluation batch."""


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


def take(split, index):
    """The mazes ``index`` of a split (every array of the NamedTuple indexed alike)."""
    return type(split)(*(a[index] for a in split))


def num_mazes(split) -> int:
    return split.mazes.shape[0]


# ------------------------------------------------------------------------------- pieces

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


def init_state(task: Task, key: jax.Array, hparams: HParams, sample) -> TrainState:
    """Fresh parameters and optimizer state; ``sample`` is a split to shape the init."""
    init_key, run_key = jax.random.split(key)
    params = task.init_params(init_key, sample)
    opt_state = make_optimizer(task.train_config, hparams).init(params)
    return TrainState(params, opt_state, params, jnp.float32(-1.0), jnp.int32(-1),
                      jnp.int32(0), jax.random.key_data(run_key), jnp.bool_(False))


def scan_batches(step, carry, order, on_batches=None):
    """``jax.lax.scan(step, carry, order)`` over the batches ``order`` [num_batches, ...],
    calling the host callable ``on_batches(done)`` (int32 [], batches done) every
    :func:`jgppn.io.progress.report_every` batches and after the last one.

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


def train_steps(task: Task, params, opt_state, hparams: HParams, split, order,
                on_batches=None):
    """Optimizer steps over the batches ``order`` int [num_batches, B] of ``split``.

    Returns ``(params, opt_state, per_batch [num_batches, M])``, the task's batch metrics
    taken before each update. ``on_batches``: see :func:`scan_batches` (static).
    """
    config = task.train_config
    tx = make_optimizer(config, hparams)
    micro = micro_batch_size(config, config.batch_size, split.mazes.shape[1])

    def step(carry, index):
        params, opt_state = carry
        batch = take(split, index)
        count = task.loss_count(batch)
        (loss, outputs), grads = micro_batched_grads(
            jax.value_and_grad(partial(task.loss, count=count), has_aux=True), params, batch,
            micro)
        updates, opt_state = tx.update(grads, opt_state, params)
        row = task.batch_metrics(batch, jax.lax.stop_gradient(outputs), loss)
        return (optax.apply_updates(params, updates), opt_state), row

    (params, opt_state), per_batch = scan_batches(step, (params, opt_state), order,
                                                  on_batches)
    return params, opt_state, per_batch


def train_epoch(task: Task, state: TrainState, hparams: HParams, split, on_batches=None):
    """The training half of an epoch: a shuffle by the state's key and :func:`train_steps`
    over its whole batches (the last partial batch dropped).

    ``(params, opt_state, next key, train means [M])``.
    """
    batch_size = task.train_config.batch_size
    key = jax.random.wrap_key_data(state.key)
    key, shuffle_key = jax.random.split(key)
    n = num_mazes(split)
    num_batches = n // batch_size
    order = jax.random.permutation(shuffle_key, n)[: num_batches * batch_size]
    params, opt_state, per_batch = train_steps(
        task, state.params, state.opt_state, hparams, split,
        order.reshape(num_batches, batch_size), on_batches)
    return params, opt_state, key, per_batch.mean(axis=0)


def evaluation_batch_sums(task: Task, params, batch, weight):
    """float32 [M]: the task's per-maze metrics of ``batch`` weighted by ``weight`` [B] and
    summed; the forward pass in micro-batches as the task asks."""
    size = num_mazes(batch)
    micro = task.eval_micro_batch(size, batch.mazes.shape[1])
    if micro == size:
        outputs = task.forward(params, batch)
    else:
        outputs = jax.tree.map(merge_micro_batches, jax.lax.map(
            partial(task.forward, params), split_micro_batches(batch, micro)))
    return (task.maze_metrics(batch, outputs) * weight[:, None]).sum(axis=0)


def evaluate_sums(task: Task, params, split):
    """float32 [M]: sums over the mazes of ``split`` of the task's metrics, in batches of
    ``eval_batch_size`` (the last padded by repeating mazes, the padding weighted out, so
    every maze counts once whatever the batch size)."""
    n = num_mazes(split)
    if n == 0:
        return jnp.zeros(len(task.metrics), jnp.float32)
    size = min(task.train_config.eval_batch_size, n)
    num_batches = -(-n // size)
    index = jnp.arange(num_batches * size) % n
    weight = (jnp.arange(num_batches * size) < n).astype(jnp.float32).reshape(num_batches, size)

    def one(args):
        idx, w = args
        return evaluation_batch_sums(task, params, take(split, idx), w)

    return jax.lax.map(one, (index.reshape(num_batches, size), weight)).sum(axis=0)


def evaluate(task: Task, params, split):
    """float32 [M]: means over the mazes of ``split`` of the task's metrics (0 if empty)."""
    return evaluate_sums(task, params, split) / max(num_mazes(split), 1)


@partial(jax.jit, static_argnames="task")
def _weighted_batch(task: Task, params, batch, weight):
    return evaluation_batch_sums(task, params, batch, weight)


def evaluate_on_host(task: Task, params, split) -> np.ndarray:
    """:func:`evaluate` as a host loop over one compiled batch of ``eval_batch_size`` mazes
    (the last padded and weighted out), so splits and streamed blocks of every size share
    one program. float64 [M]."""
    n, size = num_mazes(split), task.train_config.eval_batch_size
    sums = jnp.zeros(len(task.metrics), jnp.float32)
    for start in range(0, n, size):  # dispatched asynchronously; one sync at the end
        index = np.arange(start, start + size)
        weight = jnp.asarray(index < n, jnp.float32)
        sums = sums + _weighted_batch(task, params, take(split, jnp.asarray(index % n)),
                                      weight)
    return np.asarray(sums, np.float64) / max(n, 1)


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


def epoch_metrics(metrics: tuple[str, ...], train_means, val_means, diverged) -> dict:
    """``{"train_<m>", ..., "val_<m>", ..., "diverged"}`` of an epoch, in that order."""
    out = {f"train_{name}": train_means[i] for i, name in enumerate(metrics)}
    out.update({f"val_{name}": val_means[i] for i, name in enumerate(metrics)})
    out["diverged"] = diverged
    return out


def finish_epoch(metrics: tuple[str, ...], state: TrainState, params, opt_state, key,
                 train_means, val_means) -> tuple[TrainState, dict]:
    """The epoch's new state (divergence when any mean is not finite, selection by the
    validation "opt" entry of ``metrics``) and its :func:`epoch_metrics`."""
    finite = jnp.all(jnp.isfinite(train_means)) & jnp.all(jnp.isfinite(val_means))
    new_state = next_state(state, params, opt_state, key, finite,
                           val_means[metrics.index("opt")])
    return new_state, epoch_metrics(metrics, train_means, val_means, new_state.diverged)


def run_epoch(task: Task, state: TrainState, hparams: HParams, data,
              on_batches=None) -> tuple[TrainState, dict]:
    """One epoch: :func:`train_epoch` on ``data.train``, :func:`evaluate` on ``data.valid``,
    :func:`finish_epoch`. Pure; jit it with ``task`` and ``on_batches`` static."""
    params, opt_state, key, train = train_epoch(task, state, hparams, data.train, on_batches)
    val = evaluate(task, params, data.valid)
    return finish_epoch(task.metrics, state, params, opt_state, key, train, val)


def epochs_to_reach(val_opt, thresholds=THRESHOLDS):
    """1-based epoch at which validation %Opt first reaches each threshold, -1 if never.

    ``val_opt`` is [..., epochs]; returns int32 [..., len(thresholds)].
    """
    val_opt = jnp.asarray(val_opt)
    reached = val_opt[..., None, :] >= jnp.asarray(thresholds)[:, None]
    first = jnp.argmax(reached, axis=-1) + 1
    return jnp.where(reached.any(axis=-1), first, -1).astype(jnp.int32)


def selected_model_metrics(task: Task, state: TrainState, data) -> dict:
    """The selected (best-by-validation) model on the task's ``final_splits``:
    ``<prefix>_<metric>`` for each."""
    out = {}
    for prefix, name in task.final_splits:
        means = evaluate(task, state.best_params, getattr(data, name))
        out.update({f"{prefix}_{metric}": means[i] for i, metric in enumerate(task.metrics)})
    return out


def train_run(task: Task, key, hparams: HParams, data):
    """One whole run, pure and unjitted: init, ``epochs`` epochs as a ``lax.scan``, the
    learning-speed epochs and the selected model's metrics -> ``(state, history)``.

    ``history``: per epoch (arrays [epochs]) the :func:`epoch_metrics` entries;
    ``epochs_to_reach`` ([4]: 50/75/90/95 % validation %Opt); the selected model's metrics
    (:func:`selected_model_metrics`). ``jax.vmap`` or ``lax.map`` it over keys and hparams.
    """
    state = init_state(task, key, hparams, data.train)
    state, history = jax.lax.scan(lambda s, _: run_epoch(task, s, hparams, data), state, None,
                                  length=task.train_config.epochs)
    history = dict(history)
    history["epochs_to_reach"] = epochs_to_reach(history["val_opt"])
    history.update(selected_model_metrics(task, state, data))
    return state, history


_train = jax.jit(train_run, static_argnames="task")


def make_train(task: Task, data, default_hparams: HParams | None = None):
    """``train(key, hparams) -> (state, history)`` of ``task`` on ``data``, pure and
    jit-compiled (the data an argument of the program, not baked into it); see
    :func:`train_run`. ``hparams`` left out is ``default_hparams`` (None: ``HParams()``)."""
    default = HParams() if default_hparams is None else default_hparams

    def train(key, hparams: HParams | None = None):
        return _train(task, key, as_float32(default if hparams is None else hparams), data)

    return train
