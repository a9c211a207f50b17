"""A sweep's summary (:mod:`jgppn.sweeps.sweep`): per configuration, statistics over its seeds.

:func:`summarize` turns a sweep's rows (one per run) into one entry per configuration, each
metric's mean and sample std over the seeds whose runs did not diverge;
:func:`summary_markdown` renders them as the table of ``summary.md``. :func:`group_rows` is
the grouping both this and :func:`jgppn.analysis.reproduce.aggregate` use.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from jgppn.train.training import THRESHOLDS

# Per-run outputs that the summary averages over seeds.
SUMMARY_METRICS = ("best_val_opt", "best_val_suc", "test_opt", "test_suc", "final_train_opt",
                   "final_val_opt", "best_epoch", "best_val_spl", "test_spl")
REACH_KEYS = tuple(f"epochs_to_{int(t * 100)}" for t in THRESHOLDS)
CONFIG_KEYS = ("model", "mechanism", "size", "k", "f", "l_h", "l_q", "learning_rate",
               "max_grad_norm", "rmsprop_decay", "rmsprop_eps")


def group_rows(rows: Iterable[dict], keys: Sequence[str]) -> Iterator[tuple[dict, list, list]]:
    """Per distinct value of ``keys`` (order of first appearance): that value as a dict, its
    rows, and those of its rows whose runs did not diverge."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    for key, members in groups.items():
        ok = [r for r in members if not r["diverged"]]
        yield dict(zip(keys, key, strict=True)), members, ok


def _stats(values: list[float]) -> dict:
    """Mean, sample std (None for one value) and count of ``values``."""
    if not values:
        return {"mean": None, "std": None, "n": 0}
    array = np.asarray(values, np.float64)
    std = float(array.std(ddof=1)) if len(array) > 1 else None
    return {"mean": float(array.mean()), "std": std, "n": len(array)}


def summarize(rows: list[dict]) -> list[dict]:
    """One entry per configuration (every key of ``CONFIG_KEYS``): mean and sample std
    (ddof=1; None for one seed) over its seeds of each ``SUMMARY_METRICS`` value, computed
    over the runs that did not diverge (and that have it: rows written before SPL existed
    have no ``test_spl``), and for each %Opt threshold the mean epoch over the runs that
    reached it (with how many did)."""
    out = []
    for entry, members, ok in group_rows(rows, CONFIG_KEYS):
        entry.update(seeds=[r["seed"] for r in members], num_runs=len(members),
                     num_diverged=len(members) - len(ok))
        for name in SUMMARY_METRICS:
            entry[name] = _stats([r[name] for r in ok if r.get(name) is not None])
        for name in REACH_KEYS:
            reached = [r[name] for r in ok if r[name] > 0]
            entry[name] = {**_stats(reached), "reached": len(reached)}
        out.append(entry)
    return out


def _pm(stat: dict, scale: float = 100.0, digits: int = 1) -> str:
    if stat["mean"] is None:
        return "--"
    text = f"{stat['mean'] * scale:.{digits}f}"
    return text if stat["std"] is None else f"{text} ± {stat['std'] * scale:.{digits}f}"


def summary_markdown(summary: list[dict], title: str = "Sweep summary") -> str:
    """The summary as a markdown table (percentages; mean ± sample std over seeds)."""
    varied = [k for k in ("learning_rate", "max_grad_norm", "rmsprop_decay", "rmsprop_eps")
              if len({e[k] for e in summary}) > 1 or k == "learning_rate"]
    head = ["model", "mech", "size", "K", "F", "l_h", "l_q", *varied, "seeds", "diverged",
            "val %Opt (best)", "test %Opt", "test %Suc", "test SPL", "final train %Opt",
            "final val %Opt", "best epoch", "epochs to 90%", "epochs to 95%"]
    lines = [f"# {title}", "", "Mean ± sample std over seeds (runs that did not diverge); "
             "'epochs to' averages the runs that reached it (reached/ok runs).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in summary:
        ok = e["num_runs"] - e["num_diverged"]
        reach = [f"{_pm(e[k], 1.0)} ({e[k]['reached']}/{ok})" for k in
                 ("epochs_to_90", "epochs_to_95")]
        cells = [e["model"], e["mechanism"], e["size"], e["k"], e["f"], e["l_h"],
                 e["l_q"] if e["model"] != "gppn" else "-", *(f"{e[k]:g}" for k in varied),
                 e["num_runs"], e["num_diverged"], _pm(e["best_val_opt"]), _pm(e["test_opt"]),
                 _pm(e["test_suc"]), _pm(e["test_spl"]), _pm(e["final_train_opt"]),
                 _pm(e["final_val_opt"]),
                 _pm(e["best_epoch"], 1.0), *reach]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"

