"""Helpers for the notebooks in ``notebooks/``: the run scale, and looking inside a planner.

The scale comes from the environment variable ``JGPPN_NOTEBOOK_SCALE`` (``tiny`` for CI,
seconds per notebook; ``small``, the default, a few CPU minutes; ``full``, the paper's
setting, accelerator-sized)::

    scale = notebook_scale(os.environ)
    dataset = scale.dataset("news")
    config = scale.train_config("gppn")
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jgppn.models import PlannerConfig, make_planner
from jgppn.train.training import TrainConfig, TrainData, TrainState, make_train
from jgppn.worlds.data import Dataset, build_dataset

ENV_VAR = "JGPPN_NOTEBOOK_SCALE"
DEFAULT_SCALE = "small"


@dataclass(frozen=True)
class NotebookScale:
    """Dataset, planner and training sizes for one scale of the notebooks."""

    name: str
    size: int  # maze side S
    train: int  # mazes per split
    valid: int
    test: int
    epochs: int
    k: int
    l_h: int
    l_q: int
    seeds: int  # runs of the seed study
    batch_size: int = 32
    eval_batch_size: int = 128
    f: tuple = (("vin", 3), ("gppn", 5), ("hypervin", 3))

    def f_of(self, model: str) -> int:
        """The notebooks' kernel size F for ``model`` (3 for a model the scale does not name,
        SymPlan's F at 15x15)."""
        return dict(self.f).get(model, 3)

    def planner(self, model: str, mechanism: str = "news", **changes) -> PlannerConfig:
        """The scale's PlannerConfig for ``model``; ``changes`` override fields (e.g. k, f)."""
        fields = dict(model=model, mechanism=mechanism, k=self.k, f=self.f_of(model),
                      l_h=self.l_h, l_q=self.l_q)
        return PlannerConfig(**{**fields, **changes})

    def train_config(self, model: str, mechanism: str = "news", **changes) -> TrainConfig:
        """The scale's TrainConfig for ``model`` (see :meth:`planner` for ``changes``)."""
        return TrainConfig(self.planner(model, mechanism, **changes), epochs=self.epochs,
                           batch_size=self.batch_size, eval_batch_size=self.eval_batch_size)

    def dataset(self, mechanism: str = "news", seed: int = 0) -> Dataset:
        """A freshly built dataset of this scale's size (no progress bar)."""
        return build_dataset(seed, mechanism, self.size, self.train, self.valid, self.test,
                             progress=False)


SCALES = {
    "tiny": NotebookScale("tiny", size=7, train=64, valid=16, test=16, epochs=2, k=5, l_h=16,
                          l_q=16, seeds=3, batch_size=16, eval_batch_size=16),
    "small": NotebookScale("small", size=11, train=2000, valid=200, test=200, epochs=10,
                           k=10, l_h=32, l_q=32, seeds=3, eval_batch_size=100),
    "full": NotebookScale("full", size=15, train=25000, valid=5000, test=5000, epochs=30, k=20,
                          l_h=150, l_q=600, seeds=3,
                          f=(("vin", 5), ("gppn", 9), ("hypervin", 3))),
}


def notebook_scale(environ: Mapping[str, str]) -> NotebookScale:
    """The scale named by ``environ[JGPPN_NOTEBOOK_SCALE]`` (default ``small``)."""
    name = environ.get(ENV_VAR, DEFAULT_SCALE).strip().lower() or DEFAULT_SCALE
    if name not in SCALES:
        raise ValueError(f"{ENV_VAR}={name!r}; expected one of {sorted(SCALES)}")
    return SCALES[name]


class Run(NamedTuple):
    """One trained planner: its config, final state, history and wall-clock seconds."""

    config: TrainConfig
    state: TrainState
    history: dict
    seconds: float


def train_planners(scale: NotebookScale, data: TrainData, models=("vin", "gppn"),
                   seed: int = 0, verbose: bool = True) -> dict[str, Run]:
    """Train each of ``models`` at ``scale`` with ``make_train`` (key ``seed``); with
    ``verbose`` print a line per model (time, compile included; best val and test %Opt)."""
    runs = {}
    for model in models:
        config = scale.train_config(model)
        start = time.perf_counter()
        state, history = jax.block_until_ready(make_train(config, data)(jax.random.key(seed)))
        runs[model] = Run(config, state, history, time.perf_counter() - start)
        if verbose:
            print(f"{model.upper()} K={config.planner.k} F={config.planner.f}: "
                  f"{runs[model].seconds:.1f} s (compile included), best val %Opt "
                  f"{100 * float(history['best_val_opt']):.1f}, test %Opt "
                  f"{100 * float(history['test_opt']):.1f}")
    return runs


@partial(jax.jit, static_argnames="config")
def planner_intermediates(config: PlannerConfig, params, mazes, goal_maps):
    """Logits [B,A,O,S,S] and the recurrent maps: ``{"v": [K,B,O,S,S]}`` (VIN) or
    ``{"h": [K,B,S,S,l_h]}`` (GPPN), after each of the K iterations."""
    return make_planner(config).apply({"params": params}, mazes, goal_maps,
                                      return_intermediates=True)


@partial(jax.jit, static_argnames="config")
def goal_influence(config: PlannerConfig, params, maze, goal_map):
    """How much each cell's recurrent state depends on the goal, after each iteration.

    maze [S,S], goal_map [O,S,S] -> float32 [K,S,S]: the largest change over channels of
    the state when the goal is removed from the input. Exactly zero outside the planner's
    receptive field around the goal (those cells compute the same numbers either way),
    which grows by (F-1)/2 cells per iteration (:func:`receptive_radius`).
    """
    planner = make_planner(config)

    def states(goals):
        # One maze a call: both calls then run the same arithmetic on every cell (within one
        # batch, compiled code may treat batch positions differently in the last bits).
        _, inter = planner.apply({"params": params}, maze[None], goals[None],
                                 return_intermediates=True)
        if "v" in inter:  # [K,1,O,S,S] -> [K,S,S,O]
            return jnp.moveaxis(inter["v"][:, 0], 1, -1)
        return inter["h"][:, 0]  # [K,S,S,l_h]

    return jnp.abs(states(goal_map) - states(jnp.zeros_like(goal_map))).max(axis=-1)


def receptive_radius(config: PlannerConfig, k: int) -> int:
    """Chebyshev radius (cells) around the goal that iteration ``k`` (1-based) can reach.

    GPPN: the 3x3 stem and 3x3 h0 conv reach 2 cells, each of the k-1 updates (F-1)/2 more.
    VIN: the 3x3 stem reaches 1 cell, each of the k value maps (F-1)/2 more.
    """
    step = (config.f - 1) // 2
    if config.model == "gppn":
        return 2 + (k - 1) * step
    if config.model == "vin":
        return 1 + k * step
    raise ValueError(f"receptive_radius knows vin and gppn, not {config.model!r}")


def longest_path_maze(mechanism: str, mazes, goal_maps) -> int:
    """Index of the maze [N,S,S] / goal map [N,O,S,S] with the longest shortest path to its
    goal (from a state that has one): the most telling one to draw."""
    from jgppn.worlds.planning import optimal_distances, unreachable_distance

    distances = optimal_distances(mechanism, mazes, goal_maps)
    big = unreachable_distance(goal_maps.shape[1], goal_maps.shape[-1])
    return int(jnp.argmax(jnp.where(distances < big, distances, 0).max(axis=(1, 2, 3))))
