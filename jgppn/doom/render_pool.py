"""Parallel ViZDoom rendering (:mod:`jgppn.doom.render`): a pool of pinned worker processes.

Each worker holds one :class:`~jgppn.doom.render.DoomRenderer` and renders chunks of mazes;
:class:`RenderPool` hands them out and gathers the images in order, and
:func:`render_mazes` renders mazes with a pool made for the call (or in this process). The
pool sits above :mod:`jgppn.doom.render`, which does not import it.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.util
import os
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .render import DoomRenderer


_WORKER: DoomRenderer | None = None


def _init_worker(cores, renderer_kwargs) -> None:
    """Pool initializer: pin this process (and the engine it spawns) to one core."""
    global _WORKER
    from .render import DoomRenderer

    core = cores.get()
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    _WORKER = DoomRenderer(**renderer_kwargs)
    multiprocessing.util.Finalize(_WORKER, _WORKER.close, exitpriority=10)


def _render_chunk(args) -> np.ndarray:
    mazes, textures = args
    return _WORKER.render_batch(mazes, textures)


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def _chunks(n: int, size: int) -> Iterator[slice]:
    for start in range(0, n, size):
        yield slice(start, min(n, start + size))


class RenderPool:
    """Worker processes that each hold one ``DoomRenderer`` (use as a context manager).

    Workers are *spawned* (not forked: the parent may run JAX threads), so a script that
    creates a pool needs the usual ``if __name__ == "__main__":`` guard.

    ``workers`` processes (default: one per available core), each pinned to its own core
    (``pin``) before it starts ViZDoom, whose engine process inherits the pinning. Keyword
    arguments go to ``DoomRenderer``. Reuse one pool for many calls to ``render``.
    """

    def __init__(self, workers: int | None = None, *, pin: bool = True, **renderer_kwargs):
        cores = available_cores()
        self.workers = len(cores) if workers is None else int(workers)
        if self.workers < 1:
            raise ValueError(f"a render pool needs at least one worker, got {self.workers}")
        self.image_size = int(renderer_kwargs.get("image_size", 64))
        ctx = multiprocessing.get_context("spawn")  # no fork: the parent may run JAX threads
        queue = ctx.Queue()
        for k in range(self.workers):
            queue.put(cores[k % len(cores)] if pin else None)
        self._pool = ctx.Pool(self.workers, _init_worker, (queue, renderer_kwargs))

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(terminate=exc_type is not None)

    def close(self, terminate: bool = False) -> None:
        """Stop the workers (after their current work unless ``terminate``)."""
        if self._pool is None:
            return
        if terminate:
            self._pool.terminate()
        else:
            self._pool.close()
        self._pool.join()
        self._pool = None

    def submit(
        self,
        mazes,
        *,
        chunk_size: int = 8,
        wall_textures: Sequence[str | None] | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> Callable[[], np.ndarray]:
        """Start rendering mazes ``[N, S, S]``; returns ``wait()`` → ``uint8 [N, 4, S, S, 3,
        H, W]``, in order. The workers start at once, so the caller can work meanwhile.

        Mazes go out in chunks of ``chunk_size`` (one WAD and one ~0.2 s game start per
        chunk); ``progress(n)`` is called (inside ``wait``) with the mazes done per chunk.
        """
        mazes = np.asarray(mazes, np.uint8)
        textures = list(wall_textures) if wall_textures is not None else [None] * len(mazes)
        tasks = [(mazes[s], textures[s]) for s in _chunks(len(mazes), chunk_size)]
        pending = [self._pool.apply_async(_render_chunk, (task,)) for task in tasks]
        size = self.image_size

        def wait() -> np.ndarray:
            out = np.empty((len(mazes), 4, *mazes.shape[1:], 3, size, size), np.uint8)
            done = 0
            for result in pending:
                images = result.get()
                out[done:done + len(images)] = images
                done += len(images)
                if progress is not None:
                    progress(len(images))
            return out

        return wait

    def render(self, mazes, **kwargs) -> np.ndarray:
        """All views of mazes ``[N, S, S]`` → ``uint8 [N, 4, S, S, 3, H, W]`` (see
        ``submit`` for the keyword arguments)."""
        return self.submit(mazes, **kwargs)()


def render_mazes(
    mazes,
    image_size: int = 64,
    workers: int | None = None,
    *,
    chunk_size: int = 8,
    wall_textures: Sequence[str | None] | None = None,
    progress: Callable[[int], None] | None = None,
    pin: bool = True,
    **renderer_kwargs,
) -> np.ndarray:
    """All views of mazes ``[N, S, S]`` → ``uint8 [N, 4, S, S, 3, H, W]``, in parallel.

    ``workers`` pinned processes (default: one per available core; 0 = in this process), see
    ``RenderPool``; other keyword arguments go to ``DoomRenderer``.
    """
    from .render import DoomRenderer

    kwargs = {"image_size": image_size, **renderer_kwargs}
    mazes = np.asarray(mazes, np.uint8)
    if len(mazes) == 0:
        return np.empty((0, 4, *mazes.shape[1:], 3, image_size, image_size), np.uint8)
    if workers == 0:
        textures = list(wall_textures) if wall_textures is not None else [None] * len(mazes)
        parts = []
        with DoomRenderer(**kwargs) as renderer:
            for s in _chunks(len(mazes), chunk_size):
                parts.append(renderer.render_batch(mazes[s], textures[s]))
                if progress is not None:
                    progress(len(parts[-1]))
        return np.concatenate(parts)
    workers = min(workers or len(available_cores()), -(-len(mazes) // chunk_size))
    with RenderPool(workers, pin=pin, **kwargs) as pool:
        return pool.render(mazes, chunk_size=chunk_size, wall_textures=wall_textures,
                           progress=progress)
