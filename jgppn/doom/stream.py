"""Reading a 3D dataset's shards from disk in blocks, for epochs too large for the device.

The paper's 10k mazes of 15×15 at 64×64 are 110 GB of uint8 images; ``fit_doom(...,
stream_mazes=M)`` (:mod:`jgppn.doom.fit`) runs each epoch as blocks of ``M`` mazes read
by :func:`stream_blocks`, one block ahead in a thread (:func:`prefetch`). Pure numpy.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from .dataset import load_manifest


def _load_shard(directory, entry: dict, keys) -> dict:
    path = os.path.join(os.fspath(directory), entry["file"])
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: shard missing (build not finished?)")
    with np.load(path) as shard:
        return {key: shard[key] for key in keys}


def stream_blocks(directory, split: str, block_mazes: int, batch: int, rng,
                  keys=("images", "mazes", "goal_maps", "actions")):
    """Yield dicts of numpy arrays, each a whole number of batches (``block_mazes`` mazes,
    the last possibly fewer), reading one shard at a time: shards in ``rng``'s order (None:
    file order, no shuffling), mazes shuffled within a block, a remainder carried on; only
    the final partial batch is dropped (``batch`` 1 keeps every maze)."""
    entries = load_manifest(directory)["shards"][split]
    order = np.arange(len(entries)) if rng is None else rng.permutation(len(entries))
    buffer: dict[str, list] = {k: [] for k in keys}
    have = 0

    def cut(count):
        nonlocal have
        joined = {k: np.concatenate(v) for k, v in buffer.items()}
        if rng is not None:
            perm = rng.permutation(len(joined["mazes"]))
            joined = {k: v[perm] for k, v in joined.items()}
        for k in keys:
            buffer[k] = [joined[k][count:]]
        have = len(joined["mazes"]) - count
        return {k: v[:count] for k, v in joined.items()}

    for i in order:
        shard = _load_shard(directory, entries[i], keys)
        for k in keys:
            buffer[k].append(shard[k])
        have += len(shard["mazes"])
        del shard
        while have >= block_mazes:
            yield cut(block_mazes)
    last = (have // batch) * batch
    if last:
        yield cut(last)


def prefetch(iterator):
    """Run ``iterator`` one item ahead in a thread (reading shards while the device trains)."""
    sentinel = object()
    slot: list = []
    ready = threading.Semaphore(0)
    free = threading.Semaphore(1)

    def work():
        try:
            for item in iterator:
                free.acquire()
                slot.append(item)
                ready.release()
        except BaseException as err:  # re-raised in the consumer
            free.acquire()
            slot.append(err)
            ready.release()
            return
        free.acquire()
        slot.append(sentinel)
        ready.release()

    threading.Thread(target=work, daemon=True).start()
    while True:
        ready.acquire()
        item = slot.pop()
        free.release()
        if item is sentinel:
            return
        if isinstance(item, BaseException):
            raise item
        yield item
