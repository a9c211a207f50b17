"""The tables and figures of :mod:`jgppn.analysis.reproduce`: statistics over runs, markdown,
plots, and :class:`Outcome` (the runs of a plan) that they read.

Pure helpers that the ``experiments.paper.<table>`` modules' render steps share: :func:`aggregate`
(mean ± std over the runs of each cell) and :func:`select_best`, the markdown cells and
tables (:func:`fmt_stat`, :func:`pair`, :func:`markdown_table`, :func:`document`), and the
learning-curve figures (:func:`curves_figure`, :func:`runs_curve`). Every name here imports
from :mod:`jgppn.analysis.reproduce` too.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from jgppn.sweeps.sweep_summary import group_rows


@dataclass(frozen=True)
class Outcome:
    """The runs of a plan: a row per run (``spec`` names its sweep) and per-group curves."""

    preset: str
    rows: tuple[dict, ...]
    histories: Mapping[str, Mapping[str, np.ndarray]]  # "<spec>/<group>" -> metric -> [runs, E]
    groups_run: int
    groups_skipped: int


# ----------------------------------------------------------------------------- aggregation

def mean_std(values: Iterable[float]) -> dict:
    """Mean and sample std (None for fewer than two values) of the finite ``values``."""
    array = np.asarray([v for v in values if v is not None and np.isfinite(v)], np.float64)
    if array.size == 0:
        return {"mean": None, "std": None, "n": 0}
    std = float(array.std(ddof=1)) if array.size > 1 else None
    return {"mean": float(array.mean()), "std": std, "n": int(array.size)}


def aggregate(rows: Iterable[dict], keys: Sequence[str],
              metrics: Sequence[str] = ("test_opt", "test_suc", "best_val_opt", "test_spl"),
              ) -> list[dict]:
    """One entry per distinct ``keys`` value: each metric's mean ± std over the runs that did
    not diverge (as percentages), run and divergence counts. Order of first appearance.

    A run without a metric (rows cached before SPL existed have no ``test_spl``) is left out
    of that metric's statistics; with none, its mean is None and its cells print ``--``."""
    out = []
    for entry, members, ok in group_rows(rows, keys):
        entry.update(runs=len(members), diverged=len(members) - len(ok))
        for name in metrics:
            stat = mean_std(100.0 * r[name] for r in ok if r.get(name) is not None)
            entry[name] = stat
        out.append(entry)
    return out


def select_best(entries: Iterable[dict], by: Sequence[str],
                score: str = "best_val_opt") -> list[dict]:
    """Per distinct ``by`` value, the entry with the highest mean ``score`` (validation: the
    test split never selects). Entries with no score (all diverged) lose to any other."""
    best: dict[tuple, dict] = {}
    for e in entries:
        key = tuple(e[k] for k in by)
        value = e[score]["mean"]
        held = best.get(key)
        if held is None or (value is not None and (held[score]["mean"] is None
                                                   or value > held[score]["mean"])):
            best[key] = e
    return list(best.values())


def top_n_curve(values: Iterable[float | None]) -> list[float]:
    """Figure 2's curve: the mean of the ``n`` best values for n = 1, 2, ... (None dropped)."""
    ranked = sorted((float(v) for v in values if v is not None), reverse=True)
    return (np.cumsum(ranked) / np.arange(1, len(ranked) + 1)).tolist() if ranked else []


# ----------------------------------------------------------------------------- markdown

def fmt(value: float | None, digits: int = 1) -> str:
    """A percentage cell: ``--`` for None (diverged or missing)."""
    return "--" if value is None else f"{value:.{digits}f}"


def fmt_stat(stat: Mapping, digits: int = 1) -> str:
    """``mean ± std`` (just the mean for one run, ``--`` for none)."""
    if stat is None or stat["mean"] is None:
        return "--"
    text = f"{stat['mean']:.{digits}f}"
    return text if stat.get("std") is None else f"{text} ± {stat['std']:.{digits}f}"


def pair(ours: str, paper: float | None) -> str:
    """``ours (paper)`` for one cell of a grid table."""
    return f"{ours} ({fmt(paper)})"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(str(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def document(title: str, preset: str, note: str, body: str, figures: Iterable[str] = (),
             outcome: Outcome | None = None) -> str:
    """The markdown file of one table: title, preset and its scale, body, figure links."""
    lines = [f"# {title}", "", f"**Preset: `{preset}`.** {note}", ""]
    if outcome is not None:
        lines += [f"Runs: {len(outcome.rows)} ({outcome.groups_run} groups trained now, "
                  f"{outcome.groups_skipped} read back from the cache).", ""]
    lines += [body.rstrip(), ""]
    lines += [f"![{name}]({name})" for name in figures]
    return "\n".join(lines).rstrip() + "\n"


# ----------------------------------------------------------------------------- figures

def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def curves_figure(panels: Sequence[tuple[str, Sequence[tuple[str, np.ndarray]]]],
                  ylabel: str = "validation %Opt", title: str | None = None, columns: int = 3):
    """Learning curves, one panel per ``(title, [(label, curve [runs, epochs]), ...])``; a
    line per label (the mean over runs, a band of ±1 std when there are several)."""
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    columns = max(1, min(columns, len(panels)))
    rows = -(-len(panels) // columns) if panels else 1
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.2 * rows),
                             squeeze=False, sharey=True)
    for ax, (panel_title, lines) in zip(axes.ravel(), panels, strict=False):
        for label, curve in lines:
            curve = 100.0 * np.atleast_2d(np.asarray(curve, float))
            epochs = np.arange(1, curve.shape[1] + 1)
            mean = np.nanmean(curve, axis=0)
            (line,) = ax.plot(epochs, mean, marker="o" if len(epochs) < 4 else None,
                              ms=3, lw=1.4, label=label)
            if len(curve) > 1:
                std = np.nanstd(curve, axis=0)
                ax.fill_between(epochs, mean - std, mean + std, color=line.get_color(),
                                alpha=0.15)
        ax.set_title(panel_title, fontsize=9)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def history_of(outcome: Outcome, row: dict) -> Mapping[str, np.ndarray]:
    """The per-group curves (metric -> [runs, epochs]) of the group of ``row``."""
    return outcome.histories[f"{row['spec']}/{row['group']}"]


def runs_curve(outcome: Outcome, rows: Iterable[dict], metric: str = "val_opt") -> np.ndarray:
    """The ``metric`` curves [runs, epochs] of ``rows`` (they share one group's history)."""
    rows = list(rows)
    history = history_of(outcome, rows[0])
    return np.asarray([history[metric][r["run"]] for r in rows])


def pm(mean: float | None, std: float | None, digits: int = 1) -> str:
    """``mean ± std`` of two numbers (``--`` without a mean)."""
    return fmt_stat({"mean": mean, "std": std}, digits)
