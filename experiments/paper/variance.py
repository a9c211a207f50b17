"""Table 5 (table:variance): random-seed sensitivity, via ``experiments.paper.seed_sensitivity``.

    python -m experiments.paper.variance --preset smoke|cpu|paper [--seeds N] [--out results]

Trains as :mod:`experiments.paper.seed_sensitivity` does (all seeds of a (model, K) as one vmapped
program; its files, its helpers) at the preset below into ``OUT/variance/<preset>/``
(``<preset>-seeds<N>`` with ``--seeds``, e.g. 32 seeds on an accelerator: far beyond the
paper's 3 and 7, at little extra cost when vmapped), then writes the common ``table.md`` /
``result.json`` for the report. The table puts the mean ± std over seeds of the final train
and validation %Opt next to Table 5's.

Presets:

- ``smoke``: 7x7, 32/16/16 mazes, 1 epoch, K=3, F=3, l_h = l_q = 8, 1 seed: seconds.
- ``cpu``: 9x9 (not 15x15), 4k/500/500 mazes (not 100k/10k/10k), 10 epochs (not 30),
  l_h 32 / l_q 64, NEWS, K in {5, 10, 15}, F 5 (VIN) / 7 (GPPN), 8 seeds (not 3): 48 runs,
  52 minutes of wall time on 2 cores shared with two other runs, a 10-minute pause included
  (measured; XLA warned of one compile taking 2.6 minutes under that load).
- ``paper``: Table 5's setting: 15x15, 100k/10k/10k, 30 epochs, l_h 150 / l_q 600, K in
  {5, 10, 15, 20}, the paper's best F per K, 3 seeds.
"""

from __future__ import annotations

import os
import sys

from experiments.paper import seed_sensitivity as ss
from jgppn.analysis import reproduce as rp

MODELS = ("vin", "gppn")
MECHANISM = "news"
LEARNING_RATE = 1e-3
# What seed_sensitivity writes as its "settings": its own preset, overridden per table preset.
SETTINGS = {
    "smoke": {**ss.PRESETS["smoke"], "size": 7, "train_size": 32, "valid_size": 16,
              "test_size": 16, "l_h": 8, "l_q": 8, "epochs": 1, "batch_size": 16,
              "eval_batch_size": 16, "ks": "3", "fs": "3", "seeds": 1},
    "cpu": {**ss.PRESETS["cpu"], "size": 9, "train_size": 4000, "valid_size": 500,
            "test_size": 500, "l_h": 32, "l_q": 64, "epochs": 10, "ks": "5,10,15",
            "fs": "vin=5,gppn=7", "seeds": 8},
    "paper": dict(ss.PRESETS["paper"]),
}
NOTES = {
    "smoke": "smoke preset: 7x7, 32/16/16 mazes, 1 epoch, K=3, F=3, l_h = l_q = 8, 1 seed: "
             "checks the pipeline, the numbers mean nothing.",
    "cpu": "cpu preset: 9x9 (not 15x15), 4k/500/500 mazes (not 100k/10k/10k), 10 epochs (not "
           "30), l_h 32 / l_q 64, NEWS only, K in {5, 10, 15}, F 5 (VIN) / 7 (GPPN), 8 seeds "
           "(not 3); 52 minutes of wall time measured on 2 cores shared with two other runs.",
    "paper": "paper preset: Table 5's setting: 15x15, 100k/10k/10k, 30 epochs, l_h 150 / l_q "
             "600, K in {5, 10, 15, 20}, best F per K, 3 seeds.",
}


def main(argv=None) -> int:
    parser = rp.parser_for("python -m experiments.paper.variance", __doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, help="seed count instead of the preset's")
    args = parser.parse_args(argv)
    return run(args.preset, args.out, args.data_dir, args.chunk, not args.quiet, args.seeds)


def run(preset: str = "cpu", out: str = "results", data_dir: str = "data", chunk="auto",
        progress: bool = True, seeds: int | None = None) -> int:
    """Table 5 at ``preset`` into ``OUT/variance/<tag>/``; an exit status (2: bad input).

    ``chunk``: runs at once per device (``auto``, ``all`` or an int, as text or not);
    ``seeds``: a seed count instead of the preset's (the tag becomes ``<preset>-seeds<N>``).
    """
    try:
        rp.check_preset(preset)
        if seeds is not None and seeds < 1:
            raise rp.ReproduceError(f"--seeds must be >= 1, got {seeds}")
        chunk = rp.parse_chunk(str(chunk))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    tag = preset if seeds is None else f"{preset}-seeds{seeds}"
    out_dir = rp.result_dir(out, "variance", tag)
    settings = {**SETTINGS[preset], **({} if seeds is None else {"seeds": seeds})}
    settings.update(models=",".join(MODELS), mechanisms=MECHANISM, lr=LEARNING_RATE,
                    preset=preset)
    code = run_seeds(settings, out_dir, data_dir, chunk, progress)
    if code != 0:
        return code
    return write_common(out_dir, preset, tag, seeds)


def run_seeds(settings: dict, out_dir: str, data_dir: str, chunk, progress: bool) -> int:
    """:mod:`experiments.paper.seed_sensitivity`'s runs and files for ``settings`` (its layout):
    for each model and K, all seeds as one vmapped group under ``out_dir`` (resumed), then
    ``seed_sensitivity.json`` / ``.md`` and ``curves.png``; an exit status."""
    return ss.run_study(settings, out_dir, list(MODELS), [MECHANISM], data_dir=data_dir,
                        resume=True, chunk=chunk, progress=progress)


def write_common(out_dir: str, preset: str, tag: str, seeds: int | None) -> int:
    """table.md and result.json in the layout every other table writes."""
    from jgppn.io.fileio import read_json

    raw = read_json(os.path.join(out_dir, "seed_sensitivity.json"))
    with open(os.path.join(out_dir, "seed_sensitivity.md")) as handle:
        body = handle.read().split("\n", 1)[1]  # drop its own title
    note = NOTES[preset] + (f" Run with {seeds} seeds." if seeds is not None else "")
    text = rp.document(f"Table 5: seed variance ({tag})", preset, note, body, ["curves.png"])
    cells = [{k: v for k, v in e.items() if not k.endswith("_curves")}
             for e in raw["entries"]]
    plan = rp.Plan((), note, raw["settings"])
    rp.write_result(out_dir, "variance", "Table 5: seed variance", preset, plan,
                    rp.Rendered(text, cells), cells)
    print(f"wrote {out_dir}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
