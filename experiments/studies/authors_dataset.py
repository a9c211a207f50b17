"""A dataset made by the authors' own generator, for comparing training on it with jgppn's.

    python -m experiments.studies.authors_dataset --repo PATH/TO/gated-path-planning-networks \
        [--seed 0] [--mechanism news] [--size 15] [--out data/authors_news_15x15_..._seed0.npz]

Runs their ``generate_dataset.py`` unmodified from a checkout of their repository (the
public ``lileee/gated-path-planning-networks``), with numpy's global RNG seeded first (their
code sets no seed), writing their layout (``arr_0..arr_8``, float64), which
:func:`jgppn.worlds.data.load_dataset` reads. Their code is run, not copied. The generator
itself uses
only numpy, but the ``utils`` package it imports also imports torch, so run this with a Python
that has both, e.g.::

    python3 -m venv /tmp/torchenv && /tmp/torchenv/bin/pip install torch==2.13.0 numpy
    PYTHONPATH=. /tmp/torchenv/bin/python -m experiments.studies.authors_dataset --repo ...

(on these machines ``torch==2.13.0`` is the CPU build on local disk). A module their code
needs and this Python lacks is one error naming it.
"""

from __future__ import annotations

import argparse
import os
import runpy
import sys

import numpy as np


def default_name(mechanism: str, size: int, train: int, valid: int, test: int,
                 seed: int) -> str:
    return f"authors_{mechanism}_{size}x{size}_{train}_{valid}_{test}_seed{seed}.npz"


def _forget_modules_under(root: str) -> None:
    """Drop the modules imported from ``root`` (their ``utils`` package), so that they do not
    shadow a later import of that name in this process."""
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None) or ""
        if path and os.path.abspath(path).startswith(root + os.sep):
            del sys.modules[name]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.studies.authors_dataset",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--repo", required=True, help="a checkout of the authors' repository")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mechanism", default="news")
    parser.add_argument("--size", type=int, default=15)
    parser.add_argument("--train-size", type=int, default=25000)
    parser.add_argument("--valid-size", type=int, default=5000)
    parser.add_argument("--test-size", type=int, default=5000)
    parser.add_argument("--out", help="output .npz (default data/authors_...npz)")
    args = parser.parse_args(argv)
    script = os.path.join(args.repo, "generate_dataset.py")
    if not os.path.exists(script):
        print(f"error: {script} not found: --repo must be a checkout of the authors' code",
              file=sys.stderr)
        return 2
    out = os.path.abspath(args.out or os.path.join("data", default_name(
        args.mechanism, args.size, args.train_size, args.valid_size, args.test_size,
        args.seed)))
    os.makedirs(os.path.dirname(out), exist_ok=True)
    np.random.seed(args.seed)  # noqa: NPY002 - their code draws from the legacy global RNG
    saved_argv, saved_path, cwd = sys.argv, list(sys.path), os.getcwd()
    sys.argv = ["generate_dataset.py", "--output-path", out, "--mechanism", args.mechanism,
                "--maze-size", str(args.size), "--train-size", str(args.train_size),
                "--valid-size", str(args.valid_size), "--test-size", str(args.test_size)]
    sys.path.insert(0, os.path.abspath(args.repo))  # their utils/ package
    try:
        os.chdir(args.repo)
        runpy.run_path(script, run_name="__main__")
    except ModuleNotFoundError as err:
        hint = (" (their utils package imports it; pip install torch==2.13.0)"
                if err.name == "torch" else "")
        print(f"error: the authors' code needs the module {err.name!r}, which {sys.executable} "
              f"lacks{hint}", file=sys.stderr)
        return 2
    finally:
        os.chdir(cwd)
        sys.argv, sys.path[:] = saved_argv, saved_path
        _forget_modules_under(os.path.abspath(args.repo))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
