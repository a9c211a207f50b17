"""Independent plain-Python references for the tests: transition rules written out by hand
from the original implementation's description (not from jgppn.worlds.mechanisms), BFS distances
and policy rollouts."""

from __future__ import annotations

from collections import deque

import numpy as np

NEWS_STEPS = [(-1, 0), (0, 1), (0, -1), (1, 0)]  # N, E, W, S
MOORE_STEPS = NEWS_STEPS + [(-1, 1), (-1, -1), (1, 1), (1, -1)]  # NE, NW, SE, SW
HEADING = [(-1, 0), (0, 1), (0, -1), (1, 0)]  # orientation N, E, W, S
RIGHT = {0: 1, 1: 3, 2: 0, 3: 2}  # N->E, E->S, W->N, S->W
LEFT = {0: 2, 1: 0, 2: 3, 3: 1}  # N->W, E->N, W->S, S->E

NUM_ACTIONS = {"news": 4, "moore": 8, "diffdrive": 3}
NUM_ORIENTATIONS = {"news": 1, "moore": 1, "diffdrive": 4}


def step(mechanism: str, maze: np.ndarray, state: tuple, action: int) -> tuple:
    """Next state of ``(o, y, x)``; a move into a wall or off the grid stays in place."""
    o, y, x = state
    size = maze.shape[0]
    if mechanism == "diffdrive":
        if action == 1:
            return RIGHT[o], y, x
        if action == 2:
            return LEFT[o], y, x
        dy, dx = HEADING[o]
    else:
        dy, dx = (NEWS_STEPS if mechanism == "news" else MOORE_STEPS)[action]
    ny, nx = y + dy, x + dx
    if 0 <= ny < size and 0 <= nx < size and maze[ny, nx] == 1:
        return o, ny, nx
    return o, y, x


def bfs_distances(mechanism: str, maze: np.ndarray, goal: tuple) -> np.ndarray:
    """Shortest distances to ``goal`` from every state; -1 for walls and no path."""
    num_o, size = NUM_ORIENTATIONS[mechanism], maze.shape[0]
    predecessors = {}
    for o in range(num_o):
        for y in range(size):
            for x in range(size):
                if maze[y, x] != 1:
                    continue
                for a in range(NUM_ACTIONS[mechanism]):
                    nxt = step(mechanism, maze, (o, y, x), a)
                    if nxt != (o, y, x):
                        predecessors.setdefault(nxt, []).append((o, y, x))
    dist = -np.ones((num_o, size, size), dtype=np.int64)
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        s = queue.popleft()
        for p in predecessors.get(s, []):
            if dist[p] < 0:
                dist[p] = dist[s] + 1
                queue.append(p)
    return dist


def rollout_distance(mechanism: str, maze, goal: tuple, actions, start: tuple) -> int:
    """Steps to the goal following ``actions`` [O, S, S] from ``start``; -1 if never."""
    state, seen, steps = start, set(), 0
    while state != goal:
        if state in seen:
            return -1
        seen.add(state)
        state = step(mechanism, maze, state, int(actions[state]))
        steps += 1
    return steps


def rollout_metrics(mechanism: str, maze, goal: tuple, actions, reachable_only=False):
    """%Opt and %Suc fractions of one maze by explicit rollouts from every free state."""
    dist = bfs_distances(mechanism, maze, goal)
    num_o, size = dist.shape[0], maze.shape[0]
    optimal = success = total = 0
    for o in range(num_o):
        for y in range(size):
            for x in range(size):
                if maze[y, x] != 1:
                    continue
                best = dist[o, y, x]
                if reachable_only and best < 0:
                    continue
                total += 1
                got = rollout_distance(mechanism, maze, goal, actions, (o, y, x))
                optimal += got == best  # both -1 (no path) counts as optimal, as the original
                success += got >= 0
    return optimal / total, success / total


def rollout_spl(mechanism: str, maze, goal: tuple, actions, empty: float = 1.0) -> float:
    """SPL of one maze by explicit rollouts: the mean of ``S * l / max(p, l)`` over the free
    states with a path that are not the goal (``l`` BFS distance, ``p`` rollout steps, ``S``
    whether the rollout arrives); ``empty`` when there is no such state."""
    dist = bfs_distances(mechanism, maze, goal)
    terms = []
    for state in zip(*np.nonzero(dist > 0), strict=True):
        state = tuple(int(v) for v in state)
        got = rollout_distance(mechanism, maze, goal, actions, state)
        terms.append(0.0 if got < 0 else dist[state] / max(got, dist[state]))
    return float(np.mean(terms)) if terms else empty


def room_graph_is_spanning_tree(maze: np.ndarray) -> bool:
    """For a maze without decimation: rooms at odd indices joined by exactly rooms-1 carved
    wall cells, all rooms connected, and nothing else free."""
    size = maze.shape[0]
    rooms = [(y, x) for y in range(1, size, 2) for x in range(1, size, 2)]
    free = {(int(y), int(x)) for y, x in zip(*np.nonzero(maze), strict=True)}
    if not set(rooms) <= free:
        return False
    corridors = free - set(rooms)
    for y, x in corridors:  # a carved wall sits between two rooms, on one odd index
        if (y % 2) == (x % 2):
            return False
    if len(corridors) != len(rooms) - 1:
        return False
    seen, queue = {rooms[0]}, deque([rooms[0]])
    while queue:
        y, x = queue.popleft()
        for dy, dx in NEWS_STEPS:
            n = (y + dy, x + dx)
            if n in free and n not in seen:
                seen.add(n)
                queue.append(n)
    return seen == free
