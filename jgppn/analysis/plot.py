"""Matplotlib pictures of mazes, policies, learning curves and planner internals.

Shared by the notebooks and the experiment commands, so both draw the same figures. Each
function draws into a given ``ax`` (or a new figure) and returns the figure or axes.
``matplotlib`` is an optional dependency (``pip install jgppn[plot]``).
"""

from __future__ import annotations

import numpy as np

from jgppn.worlds.mechanisms import get_mechanism

_STEP = {"N": (-1, 0), "E": (0, 1), "W": (0, -1), "S": (1, 0), "NE": (-1, 1),
         "NW": (-1, -1), "SE": (1, 1), "SW": (1, -1)}
_HEADING = [(-1, 0), (0, 1), (0, -1), (1, 0)]  # orientations N, E, W, S


def _pyplot():
    import matplotlib.pyplot as plt  # headless, matplotlib falls back to Agg by itself

    return plt


def _axes(ax, size=(4, 4)):
    if ax is not None:
        return ax.figure, ax
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=size)
    return fig, ax


def draw_maze(maze, goal=None, ax=None, title: str | None = None):
    """A maze [S, S] (walls dark, free light) with its goal ``(o, y, x)`` as a green dot."""
    fig, ax = _axes(ax)
    maze = np.asarray(maze)
    ax.imshow(maze, cmap="Greys_r", vmin=-0.3, vmax=1.0, interpolation="nearest")
    return _finish(ax, goal, title, "tab:green", 9)


def _finish(ax, goal, title: str | None, color: str, markersize: int):
    """The goal ``(o, y, x)`` (or a goal map) as a dot, no ticks, the title; -> ax."""
    if goal is not None:
        g = _goal_tuple(goal)
        ax.plot(g[2], g[1], "o", color=color, markersize=markersize, markeredgecolor="k")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title)
    return ax


def _goal_tuple(goal):
    goal = np.asarray(goal)
    if goal.ndim == 3:
        goal = np.argwhere(goal > 0)[0]
    return tuple(int(v) for v in goal)


def draw_values(maze, values, goal=None, ax=None, title: str | None = None,
                unreachable: int | None = None, cmap: str = "viridis"):
    """A value or distance map [S, S] over the free cells (walls blank), with a colour bar."""
    fig, ax = _axes(ax)
    maze, values = np.asarray(maze), np.asarray(values, dtype=float)
    shown = np.where(maze > 0, values, np.nan)
    if unreachable is not None:
        shown = np.where(values >= unreachable, np.nan, shown)
    image = ax.imshow(shown, cmap=cmap, interpolation="nearest")
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    _draw_walls(ax, maze)
    return _finish(ax, goal, title, "tab:red", 8)


def draw_policy(maze, actions, mechanism="news", goal=None, orientation: int = 0,
                wrong=None, ax=None, title: str | None = None):
    """Policy arrows on the free cells of orientation ``orientation``.

    ``actions`` int [O, S, S]. ``wrong`` (bool [O, S, S]) marks states where the policy is
    not optimal: those cells are shaded red. Differential drive: a forward move is an arrow
    along the orientation's heading, turns are drawn as small 'R' / 'L'.
    """
    fig, ax = _axes(ax)
    mech = get_mechanism(mechanism)
    maze, actions = np.asarray(maze), np.asarray(actions)
    draw_maze(maze, goal, ax=ax, title=title)
    if wrong is not None:
        bad = np.asarray(wrong)[orientation] & (maze > 0)
        ax.imshow(np.where(bad, 1.0, np.nan), cmap="Reds", vmin=0, vmax=1.5, alpha=0.6,
                  interpolation="nearest")
    ys, xs = np.nonzero(maze > 0)
    for y, x in zip(ys, xs, strict=True):
        name = mech.action_names[int(actions[orientation, y, x])]
        if mech.name == "diffdrive":
            if name == "forward":
                dy, dx = _HEADING[orientation]
            else:
                ax.text(x, y, "R" if name == "turn_right" else "L", ha="center",
                        va="center", fontsize=6, color="tab:blue")
                continue
        else:
            dy, dx = _STEP[name]
        ax.annotate("", xy=(x + 0.35 * dx, y + 0.35 * dy), xytext=(x - 0.3 * dx, y - 0.3 * dy),
                    arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 0.8})
    return ax


def plot_learning_curves(curves, labels=None, ax=None, ylabel: str = "validation %Opt",
                         title: str | None = None, mean_band: bool = False):
    """Curves [runs, epochs] (fractions or percentages) against epoch number, one line each;
    ``mean_band`` adds the mean with a ±1 std band."""
    fig, ax = _axes(ax, size=(5, 3.5))
    curves = np.atleast_2d(np.asarray(curves, dtype=float))
    if curves.max() <= 1.0:
        curves = 100 * curves
    epochs = np.arange(1, curves.shape[1] + 1)
    for i, curve in enumerate(curves):
        label = labels[i] if labels is not None else None
        ax.plot(epochs, curve, lw=1.0, alpha=0.6 if mean_band else 0.9, label=label)
    if mean_band:
        mean, std = curves.mean(axis=0), curves.std(axis=0)
        ax.plot(epochs, mean, color="k", lw=2, label="mean")
        ax.fill_between(epochs, mean - std, mean + std, color="k", alpha=0.15)
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("epoch")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if labels is not None or mean_band:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return ax


def image_grid(maps, maze=None, columns: int = 5, titles=None, cmap: str = "viridis",
               figsize_per_cell: float = 2.0, goal=None, shared_scale: bool = False,
               suptitle: str | None = None):
    """A grid of maps [n, S, S] (e.g. a value map after each iteration); walls blanked.

    ``goal`` ``(o, y, x)`` or a goal map marks the goal in every panel; ``shared_scale``
    draws all maps on one colour scale with one colour bar (to compare iterations).
    """
    plt = _pyplot()
    maps = np.asarray(maps, dtype=float)
    if maze is not None:
        maps = np.where(np.asarray(maze) > 0, maps, np.nan)
    rows = -(-len(maps) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(figsize_per_cell * columns,
                                                     figsize_per_cell * rows), squeeze=False)
    finite = maps[np.isfinite(maps)]
    scale = ({"vmin": finite.min(), "vmax": finite.max()} if shared_scale and finite.size
             else {})
    image = None
    for i, ax in enumerate(axes.ravel()):
        ax.set_xticks([])
        ax.set_yticks([])
        if i >= len(maps):
            ax.axis("off")
            continue
        image = ax.imshow(maps[i], cmap=cmap, interpolation="nearest", **scale)
        if maze is not None:
            _draw_walls(ax, maze)
        if goal is not None:
            g = _goal_tuple(goal)
            ax.plot(g[2], g[1], "o", color="tab:red", markersize=5, markeredgecolor="k")
        if titles is not None:
            ax.set_title(titles[i], fontsize=8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    if shared_scale and image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), fraction=0.02, pad=0.02)
    return fig


def _draw_walls(ax, maze):
    """Walls of ``maze`` [S, S] as grey cells over whatever ``ax`` shows."""
    ax.imshow(np.where(np.asarray(maze) > 0, np.nan, 0.0), cmap="Greys", vmin=-1, vmax=1,
              interpolation="nearest")


def nonoptimal_states(mechanism, mazes, goal_maps, actions):
    """bool [N, O, S, S]: free states from which following ``actions`` int [N, O, S, S]
    does not reach the goal by a shortest path (the states %Opt counts as failures)."""
    from jgppn.worlds.metrics import policy_distances
    from jgppn.worlds.planning import optimal_distances

    optimal = np.asarray(optimal_distances(mechanism, mazes, goal_maps))
    achieved = np.asarray(policy_distances(mechanism, mazes, goal_maps, actions))
    return (achieved != optimal) & (np.asarray(mazes) > 0)[:, None]


def draw_policy_errors(maze, goal_map, actions, mechanism="news", orientation: int = 0,
                       ax=None, title: str | None = None):
    """A predicted policy (arrows, actions int [O, S, S]) with the free states it does not
    solve optimally shaded red; the title adds that maze's %Opt."""
    wrong = nonoptimal_states(mechanism, np.asarray(maze)[None], np.asarray(goal_map)[None],
                              np.asarray(actions)[None])[0]
    free = np.broadcast_to(np.asarray(maze) > 0, wrong.shape)
    opt = 100 * (1 - wrong.sum() / max(free.sum(), 1))
    title = f"{title + ': ' if title else ''}{opt:.0f}% optimal, {int(wrong.sum())} red"
    return draw_policy(maze, actions, mechanism, goal=goal_map, orientation=orientation,
                       wrong=wrong, ax=ax, title=title)


def first_principal_component(maps, mask=None, fit_on=None):
    """Projection of feature maps [n, S, S, C] on their first principal component -> [n, S, S].

    One component for all n maps (so iterations are comparable), fitted over the cells where
    ``mask`` [S, S] is true (default all) of the maps ``fit_on`` (indices, default all). The
    sign is chosen so the projection's largest magnitude is positive.
    """
    maps = np.asarray(maps, dtype=np.float64)
    n, s, _, c = maps.shape
    cells = np.ones((s, s), bool) if mask is None else np.asarray(mask) > 0
    fit = maps if fit_on is None else maps[np.atleast_1d(fit_on)]
    points = fit[:, cells].reshape(-1, c)
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    projection = (maps - mean) @ vt[0]
    extreme = projection[:, cells].ravel()[np.argmax(np.abs(projection[:, cells]))]
    return projection * (1.0 if extreme >= 0 else -1.0)


def receptive_field_grid(influence, maze, goal, radii, row_labels, col_labels,
                         figsize_per_cell: float = 1.8):
    """Where the goal can be felt: influence [R, C, S, S] (> 0 inside the receptive field),
    one row per setting (e.g. F), one column per iteration; a dashed square of Chebyshev
    radius ``radii[r][c]`` around the goal marks the theoretical field."""
    plt = _pyplot()
    influence = np.asarray(influence, dtype=float)
    rows, cols = influence.shape[:2]
    fig, axes = plt.subplots(rows, cols, figsize=(figsize_per_cell * cols,
                                                  figsize_per_cell * rows), squeeze=False)
    g = _goal_tuple(goal)
    for r in range(rows):
        for c in range(cols):
            ax = axes[r][c]
            ax.imshow(influence[r, c] > 0, cmap="Blues", vmin=0, vmax=1.6,
                      interpolation="nearest")
            _draw_walls(ax, maze)
            radius = radii[r][c]
            ax.add_patch(plt.Rectangle((g[2] - radius - 0.5, g[1] - radius - 0.5),
                                             2 * radius + 1, 2 * radius + 1, fill=False,
                                             ls="--", lw=1.2, color="tab:orange"))
            ax.plot(g[2], g[1], "o", color="tab:red", markersize=4, markeredgecolor="k")
            ax.set_xlim(-0.5, influence.shape[-1] - 0.5)
            ax.set_ylim(influence.shape[-2] - 0.5, -0.5)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(col_labels[c], fontsize=8)
            if c == 0:
                ax.set_ylabel(row_labels[r], fontsize=8)
    fig.tight_layout()
    return fig


def mean_std(values, scale: float = 100.0, digits: int = 1) -> str:
    """'mean ± sample std' of ``values`` [n] times ``scale`` (just the mean when n = 1)."""
    values = np.asarray(values, dtype=float).ravel() * scale
    text = f"{values.mean():.{digits}f}"
    return text if len(values) < 2 else f"{text} ± {values.std(ddof=1):.{digits}f}"


def markdown_table(header, rows) -> str:
    """A markdown table: ``header`` [columns] of names, ``rows`` of cells (any str())."""
    lines = ["| " + " | ".join(str(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def save(fig, path: str, dpi: int = 120) -> None:
    """Save a figure atomically (a PNG is complete or absent) and close it."""
    from jgppn.io.fileio import atomic_open

    fig = fig.figure if hasattr(fig, "figure") and not hasattr(fig, "savefig") else fig
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format=path.rsplit(".", 1)[-1], dpi=dpi, bbox_inches="tight")
    _pyplot().close(fig)
