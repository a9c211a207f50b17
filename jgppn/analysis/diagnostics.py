"""Where a trained planner goes wrong: %Opt by distance to the goal, and how its value map
ranks the states.

%Opt (:mod:`jgppn.worlds.metrics`) is one fraction per maze. Split by each state's optimal distance
``d`` to the goal it says how far a planner plans correctly; and for the planners with a value
map (VIN and Hyper-VIN: ``v^K`` [O, S, S], the map their policy reads), the rank correlation
between ``v^K`` and ``-d`` says whether that map orders the states by nearness to the goal
(+1), reversed (-1) or not at all (0).

- :func:`distance_bands`: per band of distances, the states, how many of them the policy's
  path reaches the goal at all (%Suc restricted to the band) and in exactly ``d`` steps (%Opt
  restricted to the band: the same tests as :mod:`jgppn.worlds.metrics`), and how many take
  an optimal first action;
- :func:`value_rank_correlation`: per maze, Spearman's rank correlation of a value map with
  ``-d``;
- :func:`diagnose`: both for a planner's parameters on a split (``jgppn evaluate
  --by-distance``).

A band ``[lo, hi)`` counts the free states with a path to the goal whose optimal distance lies
in it; bands come from increasing ``edges`` (the last band is open above), so the goal itself
(``d = 0``) and states with no path are in no band. Counts are over mazes and orientations
together. All of it is numpy on the host after the planner's forward pass: an analysis, not
a training path.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import jax
import numpy as np

from jgppn.models import PlannerConfig, make_planner
from jgppn.worlds.mechanisms import Mechanism, get_mechanism
from jgppn.worlds.metrics import actions_from_logits, policy_distances
from jgppn.worlds.planning import optimal_action_mask, unreachable_distance

DEFAULT_EDGES = (1, 5, 10, 15, 20, 30)
# the planners whose intermediates hold v [K,B,O,S,S]
VALUE_MAP_MODELS = ("vin", "hypervin", "dtvin")


def check_edges(edges: Sequence[int]) -> tuple[int, ...]:
    """``edges`` as a tuple of ints; a ValueError naming them unless they are strictly
    increasing integers >= 1."""
    edges = tuple(edges)
    if (not edges or any(not isinstance(e, (int, np.integer)) or isinstance(e, bool)
                         for e in edges)
            or edges[0] < 1 or any(b <= a for a, b in zip(edges, edges[1:], strict=False))):
        raise ValueError(f"distance band edges must be strictly increasing integers >= 1, "
                         f"got {edges!r}")
    return tuple(int(e) for e in edges)


def band_names(edges: Sequence[int]) -> list[str]:
    """``"1-4"``-style names of the bands ``[edges[i], edges[i+1])``, the last ``"30+"``."""
    edges = check_edges(edges)
    names = [f"{lo}-{hi - 1}" if hi - 1 > lo else f"{lo}"
             for lo, hi in zip(edges, edges[1:], strict=False)]
    return names + [f"{edges[-1]}+"]


def _band_index(distances: np.ndarray, edges: tuple[int, ...]) -> np.ndarray:
    """The band of each distance (-1 below the first edge)."""
    return np.searchsorted(np.asarray(edges), distances, side="right") - 1


def _counted_states(mechanism: Mechanism, mazes: np.ndarray, distances: np.ndarray,
                    with_goal: bool) -> np.ndarray:
    """bool [N, O, S, S]: free states with a path (and d > 0 unless ``with_goal``)."""
    big = unreachable_distance(mechanism.num_orientations, mazes.shape[-1])
    free = np.broadcast_to((mazes > 0)[:, None], distances.shape)
    counted = free & (distances < big)
    return counted if with_goal else counted & (distances > 0)


def distance_bands(mechanism: str | Mechanism, mazes, goal_maps, actions, distances,
                   edges: Sequence[int] = DEFAULT_EDGES) -> dict:
    """Counts per distance band of a policy's states, each int64 [len(edges)]:

    ``{"states", "path_success", "path_optimal", "action_optimal"}``: the states in the band,
    those whose path under ``actions`` reaches the goal, those whose path reaches it in exactly
    their optimal distance, and those whose action at the state is an optimal one.
    ``mazes`` [N, S, S], ``goal_maps`` [N, O, S, S], ``actions`` int [N, O, S, S] (e.g.
    :func:`jgppn.worlds.metrics.actions_from_logits`), ``distances`` the optimal distances
    [N, O, S, S] (:func:`jgppn.worlds.planning.optimal_distances`).
    """
    mech = get_mechanism(mechanism)
    edges = check_edges(edges)
    achieved = np.asarray(policy_distances(mech, mazes, goal_maps, actions))
    distances = np.asarray(distances)
    mask = np.asarray(optimal_action_mask(mech, mazes, goal_maps, distances))  # [N,A,O,S,S]
    actions = np.asarray(actions)
    first_optimal = np.take_along_axis(mask, actions[:, None].astype(np.int64), axis=1)[:, 0]
    counted = _counted_states(mech, np.asarray(mazes), distances, with_goal=False)
    band = np.where(counted, _band_index(distances, edges), -1)
    nb = len(edges)

    def per_band(flags):
        return np.bincount(band[flags & (band >= 0)], minlength=nb).astype(np.int64)

    big = unreachable_distance(mech.num_orientations, distances.shape[-1])
    return {"states": per_band(counted),
            "path_success": per_band(counted & (achieved < big)),
            "path_optimal": per_band(counted & (achieved == distances)),
            "action_optimal": per_band(counted & first_optimal)}


def _average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n of a 1-D array, ties given the mean of the ranks they span."""
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    starts = np.cumsum(counts) - counts
    return (starts + (counts + 1) / 2.0)[inverse.reshape(-1)]


def value_rank_correlation(mechanism: str | Mechanism, mazes, values, distances) -> np.ndarray:
    """Per maze, Spearman's rank correlation (ties at their mean rank) between a value map
    ``values`` float [N, O, S, S] and minus the optimal distance, over the free states with a
    path (the goal included): float64 [N], NaN where fewer than two such states or either
    side is constant."""
    mech = get_mechanism(mechanism)
    values, distances = np.asarray(values, np.float64), np.asarray(distances)
    counted = _counted_states(mech, np.asarray(mazes), distances, with_goal=True)
    out = np.full(values.shape[0], np.nan)
    for i in range(values.shape[0]):
        sel = counted[i]
        if sel.sum() < 2:
            continue
        rv, rd = _average_ranks(values[i][sel]), _average_ranks(-distances[i][sel])
        rv, rd = rv - rv.mean(), rd - rd.mean()
        denom = np.sqrt((rv * rv).sum() * (rd * rd).sum())
        if denom > 0:
            out[i] = float((rv * rd).sum() / denom)
    return out


@partial(jax.jit, static_argnames=("config", "with_values"))
def _forward(config: PlannerConfig, params, mazes, goal_maps, with_values: bool):
    """Greedy actions [B, O, S, S] and, ``with_values``, the final value map v^K [B,O,S,S]."""
    model = make_planner(config)
    if not with_values:
        return actions_from_logits(model.apply({"params": params}, mazes, goal_maps)), None
    logits, inter = model.apply({"params": params}, mazes, goal_maps, return_intermediates=True)
    return actions_from_logits(logits), inter["v"][-1]


def diagnose(config: PlannerConfig, params, mazes, goal_maps, distances,
             edges: Sequence[int] = DEFAULT_EDGES, batch_size: int = 32) -> dict:
    """:func:`distance_bands` of a planner's greedy policy, and for VIN / Hyper-VIN the value
    map's :func:`value_rank_correlation` and mean ``v^K`` per band.

    ``mazes`` [N, S, S], ``goal_maps`` [N, O, S, S], ``distances`` [N, O, S, S] (a split's
    arrays, e.g. :class:`jgppn.train.training.SplitArrays`); the forward pass runs ``batch_size``
    mazes at a time. Returns ``{"mazes", "bands": [{"distances", "states", "opt",
    "action_opt", "mean_value"}], "value_rank_correlation"}``: fractions in [0, 1] (None for
    an empty band), ``mean_value`` None for GPPN, and ``value_rank_correlation`` None for GPPN
    or ``{"median", "min", "max", "negative"}`` (the last: the fraction of mazes below 0).
    """
    edges = check_edges(edges)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    mech = get_mechanism(config.mechanism)
    mazes, goal_maps, distances = (np.asarray(a) for a in (mazes, goal_maps, distances))
    with_values = config.model in VALUE_MAP_MODELS
    actions, values = [], []
    for start in range(0, mazes.shape[0], batch_size):
        part = slice(start, start + batch_size)
        a, v = _forward(config, params, mazes[part], goal_maps[part], with_values)
        actions.append(np.asarray(a))
        values.append(None if v is None else np.asarray(v))
    actions = np.concatenate(actions)
    counts = distance_bands(mech, mazes, goal_maps, actions, distances, edges)
    bands = []
    if with_values:
        values = np.concatenate(values)
        counted = _counted_states(mech, mazes, distances, with_goal=False)
        band = np.where(counted, _band_index(distances, edges), -1)
    for b, name in enumerate(band_names(edges)):
        n = int(counts["states"][b])
        mean_value = None
        if with_values and n:
            mean_value = float(values[band == b].mean())
        bands.append({"distances": name, "states": n,
                      "opt": float(counts["path_optimal"][b] / n) if n else None,
                      "action_opt": float(counts["action_optimal"][b] / n) if n else None,
                      "mean_value": mean_value})
    correlation = None
    if with_values:
        rho = value_rank_correlation(mech, mazes, values, distances)
        rho = rho[~np.isnan(rho)]
        if rho.size:
            correlation = {"median": float(np.median(rho)), "min": float(rho.min()),
                           "max": float(rho.max()), "negative": float((rho < 0).mean())}
    return {"mazes": int(mazes.shape[0]), "bands": bands,
            "value_rank_correlation": correlation}


def diagnosis_lines(result: dict) -> list[str]:
    """The printed table of one :func:`diagnose` result (percentages)."""
    def pct(x):
        return "     -" if x is None else f"{100 * x:6.1f}"

    lines = [f"distance  states   %Opt  action opt  mean v^K   ({result['mazes']} mazes)"]
    for row in result["bands"]:
        value = "         -" if row["mean_value"] is None else f"{row['mean_value']:10.3f}"
        lines.append(f"{row['distances']:>8s}  {row['states']:6d} {pct(row['opt'])}"
                     f"      {pct(row['action_opt'])}{value}")
    rho = result["value_rank_correlation"]
    if rho is not None:
        lines.append(f"rank correlation of v^K with -distance, per maze: median "
                     f"{rho['median']:.3f}, min {rho['min']:.3f}, max {rho['max']:.3f}; "
                     f"below 0 in {100 * rho['negative']:.1f}% of mazes")
    return lines
