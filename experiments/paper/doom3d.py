"""The paper's Table 8: VIN and GPPN on 3D ViZDoom mazes (%Acc, %Opt, %Suc per split).

    python -m experiments.paper.doom3d --preset smoke|cpu|paper [--mechanisms news,moore,diffdrive]
        [--models vin,gppn] [--epochs N] [--out results/doom3d] [--data-dir data/doom3d]

For each transition kernel it builds (or finishes: cached and resumable) the 3D dataset with
``jgppn.doom``'s builder, trains the joint model (image encoder + design head + planner,
``jgppn.doom.model``) with ``jgppn.doom.fit.fit_doom`` for VIN and GPPN, and writes
``{out}/{preset}.md`` (ours with the paper's numbers in parentheses) and ``{out}/{preset}.json``
(raw rows). Each cell is a run directory ``{out}/{preset}/{model}_{mechanism}`` with
history.jsonl, checkpoints and summary.json: a finished cell is skipped, a killed one resumes.

Settings shared by all presets (the paper's): K = 30, RMSprop at lr 5e-4 (the 2D optimizer
otherwise: decay 0.99, eps 1e-6, clipping 40), batch 32, loss = policy cross-entropy + design
BCE (1:1), model selected by validation %Opt. F is the best F at K = 30 of the paper's 2D
(K, F) table for each model and kernel (``table:2d-varying-k-f``, 15×15, 25k mazes): VIN
5 / 5 / 3 and GPPN 7 / 9 / 9 for NEWS / Moore / DiffDrive (Moore GPPN ties F = 7 and 9 at
98.8; the paper marks 9). "Train" columns are the selected model evaluated on the whole
training split.

Presets:

- ``paper``: 15×15 mazes, 64×64 images, 10k / 2k / 2k mazes (the paper's 10k split sizes),
  100 epochs, l_h 150, l_q 600. Needs an accelerator: the images are 11 MB a maze (110 GB
  for the training split), so the data are streamed from disk in blocks of 1024 mazes
  (11 GB of uint8 images on the device), and convolutions use ``lax.conv`` (cuDNN) instead
  of the CPU-friendly matmul form (same numbers up to rounding; see ``jgppn.doom.model``).
- ``cpu`` (about an hour for all six cells on 2 idle CPU cores, estimated; 2-3× that on a
  shared machine): 9×9 mazes instead of 15×15, 16×16 images instead of 64×64 (the encoder's
  16-pixel geometry: 4×4/2 and 3×3/2 convs), 1024 / 256 / 256 mazes instead of 10k / 2k / 2k,
  20 epochs instead of 100 (640 updates instead of 31k), l_h 64 and l_q 150 instead of 150
  and 600; K, F, lr, batch size and loss as the paper. Measured with 512 mazes and 10 epochs
  (160 updates) on NEWS, the 3D and the 2D planner reached the same %Opt (VIN ~61%, GPPN
  ~22-27%): at this scale the planner's few updates, not the design, limit the numbers.
- ``smoke`` (seconds; used by the tests): NEWS only, 7×7 mazes, 16×16 images, 8 / 4 / 4
  mazes, batch 4, 1 epoch, K 5, l_h 8, l_q 8.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from dataclasses import dataclass

MECHANISMS = ("news", "moore", "diffdrive")
MODELS = ("vin", "gppn")
LABELS = {"news": "NEWS", "moore": "Moore", "diffdrive": "Diff. Drive", "vin": "VIN",
          "gppn": "GPPN"}
PAPER_K = 30


@dataclass(frozen=True)
class Preset:
    """One scale of the experiment (see the module docstring)."""

    name: str
    size: int
    image_size: int
    num_train: int
    num_valid: int
    num_test: int
    epochs: int
    l_h: int
    l_q: int
    k: int = PAPER_K
    batch_size: int = 32
    eval_batch_size: int = 32
    learning_rate: float = 5e-4
    design_weight: float = 1.0
    mechanisms: tuple[str, ...] = MECHANISMS
    models: tuple[str, ...] = MODELS
    stream_mazes: int | None = None
    conv_impl: str = "matmul"
    reduction: str = ""


PRESETS = {
    "paper": Preset("paper", 15, 64, 10000, 2000, 2000, epochs=100, l_h=150, l_q=600,
                    stream_mazes=1024, conv_impl="lax",
                    reduction="none (the paper's settings)"),
    "cpu": Preset("cpu", 9, 16, 1024, 256, 256, epochs=20, l_h=64, l_q=150,
                  reduction="9×9 mazes (paper 15×15), 16×16 images (paper 64×64), "
                            "1024/256/256 mazes (paper 10k/2k/2k), 20 epochs (paper 100), "
                            "l_h 64 / l_q 150 (paper 150 / 600)"),
    "smoke": Preset("smoke", 7, 16, 8, 4, 4, epochs=1, l_h=8, l_q=8, k=5, batch_size=4,
                    eval_batch_size=4, mechanisms=("news",),
                    reduction="a smoke test: 7×7 mazes, 16×16 images, 8/4/4 mazes, 1 epoch, "
                              "K 5, l_h 8, l_q 8 (numbers meaningless)"),
}


def with_epochs(preset: Preset, epochs: int) -> Preset:
    """``preset`` trained for ``epochs`` instead of its own budget, under the name
    ``<preset>-e<epochs>`` (its own run directories and files; the rendered datasets, which
    do not depend on the budget, are shared)."""
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"--epochs must be a positive integer, got {epochs!r}")
    if epochs == preset.epochs:
        return preset
    from jgppn.analysis.reproduce import (
        epochs_variant,  # lazily, as this module's other jgppn imports
    )

    return dataclasses.replace(
        preset, name=epochs_variant(preset.name, epochs), epochs=epochs,
        reduction=f"{preset.reduction}; trained {epochs} epochs instead of the "
                  f"`{preset.name}` preset's {preset.epochs}")


def paper_table() -> dict:
    from jgppn.analysis.reproduce import load_paper_tables

    return load_paper_tables()


def best_f(model: str, mechanism: str, k: int = PAPER_K) -> int:
    """The best F at iteration count ``k`` in the paper's 2D (K, F) table (ties: the row the
    paper marks best, else the smaller F)."""
    rows = [r for r in paper_table()["table:2d-varying-k-f"]["rows"]
            if r["model"].lower() == model and r["mechanism"] == mechanism and r["K"] == k
            and r.get("opt") is not None]
    if not rows:
        raise ValueError(f"no 2D (K={k}, F) rows for {model} {mechanism}")
    return max(rows, key=lambda r: (r["opt"], bool(r.get("best")), -r["F"]))["F"]


def paper_numbers(model: str, mechanism: str) -> dict:
    """``{split: {"acc", "opt", "suc"}}`` of Table 8 (percent; test has no %Acc)."""
    out = {}
    for r in paper_table()["table:3d-results"]["rows"]:
        if r["model"].lower() == model and r["mechanism"] == mechanism:
            out[r["split"]] = {k: r.get(k) for k in ("acc", "opt", "suc")}
    return out


def dataset_dir(preset: Preset, mechanism: str, data_root: str, seed: int) -> str:
    return os.path.join(data_root, f"{mechanism}_{preset.size}x{preset.size}_"
                                   f"{preset.image_size}px_{preset.num_train}-"
                                   f"{preset.num_valid}-{preset.num_test}_seed{seed}")


def train_config(preset: Preset, model: str, mechanism: str):
    from jgppn.doom.model import DoomModelConfig, EncoderConfig
    from jgppn.doom.training import DoomTrainConfig
    from jgppn.models import PlannerConfig

    planner = PlannerConfig(model=model, mechanism=mechanism, k=preset.k,
                            f=best_f(model, mechanism), l_h=preset.l_h, l_q=preset.l_q)
    encoder = EncoderConfig(preset.image_size, conv_impl=preset.conv_impl)
    return DoomTrainConfig(model=DoomModelConfig(planner, encoder),
                           epochs=preset.epochs, batch_size=preset.batch_size,
                           eval_batch_size=preset.eval_batch_size,
                           design_weight=preset.design_weight)


def run_cell(preset: Preset, model: str, mechanism: str, data: str, run_dir: str, seed: int,
             progress: bool) -> dict:
    """The summary of one (model, mechanism) cell: read if finished, else trained/resumed."""
    from jgppn.doom.fit import RunError, config_to_dict, fit_doom, normalised_config_dict
    from jgppn.io.fileio import read_json
    from jgppn.train.training import HParams

    config = train_config(preset, model, mechanism)
    hparams = HParams(learning_rate=preset.learning_rate)
    summary_path = os.path.join(run_dir, "summary.json")
    if os.path.exists(summary_path):
        before = read_json(os.path.join(run_dir, "config.json"))
        if (normalised_config_dict(before["config"]) != config_to_dict(config)
                or before["seed"] != seed
                or before["hparams"]["learning_rate"] != hparams.learning_rate):
            raise RunError(f"{run_dir} holds a run with other settings than preset "
                           f"{preset.name!r} now has; remove it (or use another --out)")
        summary = read_json(summary_path)
        if summary.get("epochs_done") == preset.epochs or summary.get("diverged"):
            return summary
    return fit_doom(config, data, seed, run_dir, hparams, resume=True, progress=progress,
                    stream_mazes=preset.stream_mazes)


def result_row(preset: Preset, model: str, mechanism: str, summary: dict) -> dict:
    ours = {split: {m: summary.get(f"{prefix}_{m}") for m in ("acc", "opt", "suc",
                                                              "interior_acc")}
            for split, prefix in (("train", "best_train"), ("val", "best_val"),
                                  ("test", "test"))}
    return {"preset": preset.name, "model": model, "mechanism": mechanism,
            "k": summary["k"], "f": summary["f"], "best_epoch": summary["best_epoch"],
            "epochs_done": summary["epochs_done"], "diverged": summary["diverged"],
            "ours": ours, "paper": paper_numbers(model, mechanism), "summary": summary}


def _cell(ours, paper) -> str:
    text = "–" if ours is None else f"{100 * ours:.1f}"
    return f"{text} ({'–' if paper is None else f'{paper:.1f}'})"


def markdown(preset: Preset, rows: list[dict]) -> str:
    """Table 8 layout, ours with the paper's value in parentheses."""
    cols = [(split, m) for split in ("train", "val", "test") for m in ("acc", "opt", "suc")]
    head = " | ".join(f"{s.capitalize()} %{m.capitalize()}" for s, m in cols)
    lines = [
        f"# 3D ViZDoom mazes (paper Table 8), preset `{preset.name}`",
        "",
        f"**Preset: `{preset.name}`.** Reduction from the paper: {preset.reduction}.",
        "",
        "Ours (paper) in percent.",
        f"Settings: {preset.size}×{preset.size} mazes, {preset.image_size}×"
        f"{preset.image_size} images, {preset.num_train}/{preset.num_valid}/"
        f"{preset.num_test} mazes, K={preset.k}, lr {preset.learning_rate:g}, "
        f"{preset.epochs} epochs, batch {preset.batch_size}, l_h {preset.l_h}, "
        f"l_q {preset.l_q}, loss = policy CE + {preset.design_weight:g}·design BCE; "
        "F = the paper's best 2D F at K=30; model selected by validation %Opt; Train = the "
        "selected model on the whole training split. The paper reports no test %Acc. %Acc "
        "counts all cells, the always-wall border included; \"interior\" leaves it out.",
        "",
        f"| Kernel | Model | F | {head} | Val / Test interior %Acc | best epoch |",
        "|" + "---|" * (len(cols) + 5),
    ]
    for r in rows:
        cells = " | ".join(_cell(r["ours"][s][m], r["paper"].get(s, {}).get(m)) for s, m in cols)
        inner = " / ".join("–" if r["ours"][s].get("interior_acc") is None
                           else f"{100 * r['ours'][s]['interior_acc']:.1f}"
                           for s in ("val", "test"))
        flag = " (diverged)" if r["diverged"] else ""
        lines.append(f"| {LABELS[r['mechanism']]} | {LABELS[r['model']]} | {r['f']} | {cells} "
                     f"| {inner} | {r['best_epoch']}/{r['epochs_done']}{flag} |")
    return "\n".join(lines) + "\n"


EXPERIMENT = "3d-results"  # its directory under a results root, as the 2D tables have
TITLE = "3D ViZDoom mazes (the paper's 3D table)"


def write_report_files(preset: Preset, rows: list[dict], results_root: str) -> str:
    """``results_root/3d-results/<preset>/result.json`` and ``table.md``, in the layout of
    the 2D tables, so that ``experiments.report`` gathers the 3D table with them."""
    from jgppn.io.fileio import atomic_open, write_json

    out_dir = os.path.join(results_root, EXPERIMENT, preset.name)
    cells = [{k: v for k, v in r.items() if k != "summary"} for r in rows]
    write_json(os.path.join(out_dir, "result.json"), {
        "experiment": EXPERIMENT, "title": TITLE, "preset": preset.name,
        "note": f"{preset.name} preset: {preset.reduction}",
        "settings": dataclasses.asdict(preset), "cells": cells, "rows": cells})
    with atomic_open(os.path.join(out_dir, "table.md"), "w") as handle:
        handle.write(markdown(preset, rows))
    return out_dir


def run(preset: Preset, out: str, data_root: str, seed: int = 0, progress: bool = True,
        workers: int | None = None, results_root: str | None = None) -> list[dict]:
    """Every cell of ``preset``; writes ``{out}/{name}.md`` / ``.json`` (and, with
    ``results_root``, the report's files: :func:`write_report_files`); returns the rows."""
    from jgppn.doom import build_doom_dataset
    from jgppn.io.fileio import atomic_open, write_json

    out, data_root = os.path.abspath(out), os.path.abspath(data_root)
    rows = []
    for mechanism in preset.mechanisms:
        data = dataset_dir(preset, mechanism, data_root, seed)
        build_doom_dataset(data, mechanism, preset.size, preset.num_train, preset.num_valid,
                           preset.num_test, seed=seed, image_size=preset.image_size,
                           workers=workers, progress=progress)
        for model in preset.models:
            run_dir = os.path.join(out, preset.name, f"{model}_{mechanism}")
            summary = run_cell(preset, model, mechanism, data, run_dir, seed, progress)
            rows.append(result_row(preset, model, mechanism, summary))
            write_json(os.path.join(out, f"{preset.name}.json"),
                       {"preset": dataclasses.asdict(preset), "rows": rows})
            with atomic_open(os.path.join(out, f"{preset.name}.md"), "w") as handle:
                handle.write(markdown(preset, rows))
            if results_root is not None:
                write_report_files(preset, rows, results_root)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.paper.doom3d",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="smoke", choices=sorted(PRESETS))
    parser.add_argument("--mechanisms", help="comma-separated subset (default: the preset's)")
    parser.add_argument("--models", help="comma-separated subset of vin,gppn")
    parser.add_argument("--out", default="results/doom3d")
    parser.add_argument("--data-dir", default="data/doom3d", help="3D dataset cache")
    parser.add_argument("--seed", type=int, default=0, help="data and training seed")
    parser.add_argument("--workers", type=int, default=None, help="render processes")
    parser.add_argument("--epochs", type=int, help="train this many epochs instead of the "
                        "preset's (its files are named <preset>-e<epochs>)")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--results", help="a results root (as experiments.run_all's --out): "
                        "also write its 3d-results/<preset>/result.json and table.md")
    args = parser.parse_args(argv)
    preset = PRESETS[args.preset]
    try:
        for name, allowed in (("mechanisms", MECHANISMS), ("models", MODELS)):
            value = getattr(args, name)
            if value:
                chosen = tuple(v.strip() for v in value.split(",") if v.strip())
                bad = [v for v in chosen if v not in allowed]
                if bad or not chosen:
                    raise ValueError(f"--{name} must be a subset of {','.join(allowed)}")
                preset = dataclasses.replace(preset, **{name: chosen})
        if args.epochs is not None:
            preset = with_epochs(preset, args.epochs)
        run(preset, args.out, args.data_dir, args.seed, not args.quiet, args.workers,
            args.results)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(open(os.path.join(os.path.abspath(args.out), f"{preset.name}.md")).read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
