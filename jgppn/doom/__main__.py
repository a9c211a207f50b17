"""Command line: ``python -m jgppn.doom build ...`` (3D dataset) and ``info DIR``."""

from __future__ import annotations

import argparse
import sys


def _build(args) -> int:
    from .dataset import build_doom_dataset

    manifest = build_doom_dataset(
        args.out, args.mechanism, args.size, args.train, args.valid, args.test,
        seed=args.seed, image_size=args.image_size, shard_size=args.shard_size,
        wall_views=args.wall_views, textures=args.textures, workers=args.workers,
        progress=not args.quiet)
    shards = [e for split in manifest["shards"].values() for e in split]
    print(f"{args.out}: {sum(e['complete'] for e in shards)}/{len(shards)} shards complete")
    return 0


def _info(args) -> int:
    import os

    from .dataset import load_manifest

    manifest = load_manifest(args.dir)
    print(manifest["config"])
    for split, shards in manifest["shards"].items():
        files = [os.path.join(args.dir, e["file"]) for e in shards]
        have = [f for f in files if os.path.exists(f)]
        size = sum(os.path.getsize(f) for f in have)
        mazes = sum(e["count"] for e, f in zip(shards, files, strict=True) if f in have)
        per = f", {size / mazes / 1e6:.2f} MB a maze" if mazes else ""
        print(f"  {split}: {len(have)}/{len(files)} shards, {mazes} mazes, "
              f"{size / 1e9:.2f} GB{per}")
    return 0


def main(argv=None) -> int:
    from jgppn.worlds.data import add_build_flags

    parser = argparse.ArgumentParser(prog="python -m jgppn.doom",
                                     description="3D ViZDoom maze datasets")
    commands = parser.add_subparsers(dest="command", required=True)
    build = commands.add_parser("build", help="render a 3D dataset (resumable)")
    add_build_flags(build, train=1000, valid=200, test=200)
    build.add_argument("--image-size", type=int, default=64)
    build.add_argument("--shard-size", type=int, default=64, help="mazes per shard file")
    build.add_argument("--wall-views", default="inside", choices=["inside", "black"])
    build.add_argument("--textures", default="fixed", choices=["fixed", "random"])
    build.add_argument("--workers", type=int, default=None, help="default: one per core")
    build.add_argument("--out", required=True)
    build.add_argument("--quiet", action="store_true", help="no progress bar")
    info = commands.add_parser("info", help="what a 3D dataset directory holds")
    info.add_argument("dir")
    args = parser.parse_args(argv)
    try:
        return {"build": _build, "info": _info}[args.command](args)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
