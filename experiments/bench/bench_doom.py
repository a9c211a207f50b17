"""ViZDoom rendering throughput and dataset size on disk.

    python -m experiments.bench.bench_doom [--mazes 16] [--size 15]

Prints: views/s of one worker (one pinned core; rendering vs. resizing), mazes/s with 1 and 2
worker processes (with and without the pool's start-up), and compressed bytes per maze at
64×64 and smaller image sizes. Mazes are the paper's (decimation d ~ U(0, 1)).
"""

from __future__ import annotations

import argparse
import io
import os
import time

import numpy as np


def _mazes(num: int, size: int, seed: int = 0) -> np.ndarray:
    import jax

    from jgppn.worlds.mazes import generate_mazes

    return np.asarray(generate_mazes(jax.random.key(seed), num, size, "news")[0], np.uint8)


def _load() -> str:
    return "load average " + " ".join(f"{v:.1f}" for v in os.getloadavg())


def bench_one_worker(mazes: np.ndarray, image_size: int = 64) -> dict:
    """Views/s on one pinned core, in this process: total, and the two parts."""
    from jgppn.doom import render

    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})
    try:
        with render.DoomRenderer(image_size) as renderer:
            renderer.render_batch(mazes[:1])  # warm up
            start = time.perf_counter()
            renderer.render_batch(mazes)
            total = time.perf_counter() - start
            frames = np.zeros((len(mazes) * 4 * mazes.shape[1] ** 2, 3, 120, 160), np.uint16)
            start = time.perf_counter()
            render.area_resize(frames, image_size, image_size)
            resize = time.perf_counter() - start
    finally:
        os.sched_setaffinity(0, cores)
    views = len(mazes) * 4 * mazes.shape[1] ** 2
    return {"views/s": views / total, "resize views/s": views / resize,
            "engine views/s (incl. game starts)": views / (total - resize)}


def bench_workers(mazes: np.ndarray, workers: int, image_size: int = 64) -> dict:
    """Mazes/s with ``workers`` pinned processes (steady state) and the pool's start-up (s:
    spawning the workers and each one's first small render)."""
    from jgppn.doom.render_pool import RenderPool

    start = time.perf_counter()
    with RenderPool(workers, image_size=image_size) as pool:
        chunk = max(1, len(mazes) // (2 * workers))
        pool.render(mazes[:workers], chunk_size=1)  # start every worker's engine once
        ready = time.perf_counter()
        pool.render(mazes, chunk_size=chunk)
        done = time.perf_counter()
    return {"mazes/s": len(mazes) / (done - ready), "start-up s": ready - start}


def bytes_per_maze(mazes: np.ndarray, image_sizes=(64, 32, 16)) -> dict[int, tuple[int, int]]:
    """{image size: (compressed, raw) bytes per maze} of ``np.savez_compressed`` shards."""
    from jgppn.doom.render import DoomRenderer

    out = {}
    for image_size in image_sizes:
        with DoomRenderer(image_size) as renderer:
            images = renderer.render_batch(mazes)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, images=images, mazes=mazes)
        out[image_size] = (buffer.tell() // len(mazes), images.nbytes // len(mazes))
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mazes", type=int, default=16, help="mazes per measurement")
    parser.add_argument("--size", type=int, default=15)
    args = parser.parse_args(argv)
    mazes = _mazes(args.mazes, args.size)
    views = 4 * args.size**2
    print(f"{args.size}x{args.size} NEWS mazes, {views} views each, 160x120 -> 64x64; "
          f"{len(os.sched_getaffinity(0))} cores; {_load()}")
    one = bench_one_worker(mazes)
    print("one worker (one core): " + ", ".join(f"{k} {v:.0f}" for k, v in one.items())
          + f"  -> {one['views/s'] / views:.2f} mazes/s")
    for workers in (1, 2):
        result = bench_workers(mazes, workers)
        print(f"{workers} worker(s): " + ", ".join(f"{k} {v:.2f}" for k, v in result.items()))
    sizes = bytes_per_maze(mazes[: max(4, args.mazes // 4)])
    for image_size, (packed, raw) in sizes.items():
        print(f"{image_size}x{image_size}: {packed / 1e6:.2f} MB a maze compressed "
              f"({raw / 1e6:.2f} MB raw, {raw / packed:.1f}x); 10k mazes: "
              f"{packed * 1e4 / 1e9:.1f} GB")
    print(_load())


if __name__ == "__main__":
    main()
