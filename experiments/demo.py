"""The main job on a small built-in default: build a small dataset, print its statistics and a
rendered maze with its optimal policy.

    python -m experiments.demo [--mechanism news] [--size 15] [--out data/demo.npz]
"""

from __future__ import annotations

import argparse
import os

from jgppn.data import build_dataset, save_dataset
from jgppn.data import main as data_main


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mechanism", default="news")
    parser.add_argument("--size", type=int, default=15)
    parser.add_argument("--train", type=int, default=2000)
    parser.add_argument("--out", default=os.path.join("data", "demo.npz"))
    args = parser.parse_args(argv)
    dataset = build_dataset(0, args.mechanism, args.size, args.train, args.train // 5,
                            args.train // 5)
    save_dataset(dataset, args.out)
    print(f"built {args.out} in {dataset.meta['build_seconds']:.1f} s")
    return data_main(["info", args.out])


if __name__ == "__main__":
    raise SystemExit(main())
