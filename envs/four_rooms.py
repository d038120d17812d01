"""Four Rooms (Sutton, Precup & Singh 1999), the 13x13 layout used by Option-Critic and by MLSH.

Cells: the 104 free cells of ``LAYOUT``, numbered in row-major order (Option-Critic's state
numbering: cell 62 is the east doorway). The agent always starts in ``START_CELL`` = (row 5,
col 5), the bottom-right corner of the top-left room (cell 45); the task is the goal cell index
(0..103, never the start). Actions: 0 up, 1 down, 2 left, 3 right. Observation: float32 one-hot of
the agent's cell (the goal is not observed). Reward 1 on every step that ends in the goal cell;
never terminates; 100-step episodes.

Slip rule (exact): each step draws c uniformly from 0..35. If c < 12 (probability exactly 1/3)
the agent moves to the free 4-neighbour number ``c % n`` (in up, down, left, right order) of its
current cell, where n in 1..4 is the number of free neighbours (12 is divisible by every n, so the
neighbour is exactly uniform; it may be the intended one), whatever the action. Otherwise it moves
one cell in the chosen direction, or stays if that cell is a wall. (Option-Critic's rule. The
original MLSH code slipped after the intended move, from the new cell, and only when that move
was not blocked; its observation was a bare integer and its goal fixed; we don't copy those.)

Natively vectorised: one precomputed table ``NEXT[cell, action, c]`` makes a step a single gather.
"""
from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces

from mlsh_envs.base import Core, CoreEnv, CoreVectorEnv, blank, check_int_task, fill_disc, fill_rect
from mlsh_core.tasks import TaskDefaults, TaskDistribution

LAYOUT = """\
wwwwwwwwwwwww
w     w     w
w     w     w
w           w
w     w     w
w     w     w
ww wwww     w
w     www www
w     w     w
w     w     w
w           w
w     w     w
wwwwwwwwwwwww"""

WALLS = np.array([[ch == "w" for ch in line] for line in LAYOUT.splitlines()])
CELLS = np.argwhere(~WALLS)  # (104, 2) (row, col), row-major
NUM_CELLS = len(CELLS)
CELL_INDEX = {(int(r), int(c)): i for i, (r, c) in enumerate(CELLS)}
START_CELL = (5, 5)
START = CELL_INDEX[START_CELL]
DIRECTIONS = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])  # up, down, left, right
NUM_DRAWS = 36  # c in 0..35 per step
NUM_SLIP = 12  # c < 12: slip (probability 12/36 = 1/3)
GOALS = tuple(i for i in range(NUM_CELLS) if i != START)


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """NEXT[cell, action, c] (the successor) and P[cell, action, cell'] (transition probabilities)."""
    move = np.empty((NUM_CELLS, 4), dtype=np.int64)
    nxt = np.empty((NUM_CELLS, 4, NUM_DRAWS), dtype=np.int64)
    for s, (r, c) in enumerate(CELLS):
        free = []
        for a, (dr, dc) in enumerate(DIRECTIONS):
            cell = (int(r + dr), int(c + dc))
            move[s, a] = CELL_INDEX.get(cell, s)
            if cell in CELL_INDEX:
                free.append(CELL_INDEX[cell])
        for a in range(4):
            nxt[s, a, :] = move[s, a]
            nxt[s, a, :NUM_SLIP] = [free[k % len(free)] for k in range(NUM_SLIP)]
    prob = np.zeros((NUM_CELLS, 4, NUM_CELLS))
    for s in range(NUM_CELLS):
        for a in range(4):
            np.add.at(prob[s, a], nxt[s, a], 1.0 / NUM_DRAWS)
    return nxt, prob


NEXT, TRANSITIONS = _tables()
_NEXT_FLAT = NEXT.reshape(-1)
_EYE = np.eye(NUM_CELLS, dtype=np.float32)
_BLOCK = 128  # draws per sub-env per refill (a sub-env's stream does not depend on episode length)
_CELL_PX = 16


class FourRoomsCore(Core):
    """E agents on the grid; per-sub-env draws pre-drawn in blocks from each sub-env's Generator."""

    default_task = 0

    def __init__(self, num_envs: int) -> None:
        super().__init__(num_envs)
        E = self.num_envs
        self.observation_space = spaces.Box(0.0, 1.0, (NUM_CELLS,), np.float32)
        self.action_space = spaces.Discrete(4)
        self.pos = np.full(E, START, dtype=np.int64)
        self._draws = np.zeros((E, _BLOCK), dtype=np.int64)
        self._next = np.zeros(E, dtype=np.int64)  # next unused column of _draws, per sub-env
        self._rows = np.arange(E) * _BLOCK

    def validate_task(self, task: Any) -> int:
        return check_int_task(task, GOALS, f"a goal cell index in 0..{NUM_CELLS - 1} other than the start "
                                           f"cell {START}")

    def _refill(self, idx: np.ndarray) -> None:
        for i in idx:
            self._draws[i] = self.rngs[i].integers(NUM_DRAWS, size=_BLOCK)
        self._next[idx] = 0

    def reset_envs(self, idx: np.ndarray) -> None:
        self.pos[idx] = START
        self._refill(idx)

    def step(self, actions: np.ndarray) -> np.ndarray:
        k = self._next
        if k.max() >= _BLOCK:
            self._refill(np.flatnonzero(k >= _BLOCK))
        c = self._draws.reshape(-1)[self._rows + k]
        self.pos = _NEXT_FLAT[(self.pos * 4 + actions) * NUM_DRAWS + c]
        k += 1
        return (self.pos == self.task).astype(np.float64)

    def observe(self) -> np.ndarray:
        return _EYE[self.pos]

    def agent_pixel(self, i: int) -> tuple[float, float]:
        row, col = CELLS[self.pos[i]]
        return (row + 0.5) * _CELL_PX, (col + 0.5) * _CELL_PX

    def render_frame(self, i: int) -> np.ndarray:
        n = _CELL_PX
        img = blank(WALLS.shape[0] * n, WALLS.shape[1] * n)
        for r, c in np.argwhere(WALLS):
            fill_rect(img, r * n, c * n, (r + 1) * n, (c + 1) * n, (90, 90, 90))
        gr, gc = CELLS[self.task]
        fill_rect(img, gr * n + 1, gc * n + 1, (gr + 1) * n - 1, (gc + 1) * n - 1, (40, 170, 60))
        ar, ac = CELLS[self.pos[i]]
        fill_disc(img, (ar + 0.5) * n, (ac + 0.5) * n, n * 0.35, (30, 30, 200))
        return img


class FourRoomsEnv(CoreEnv):
    """Four Rooms as a single gymnasium env (the batched core with one sub-env)."""

    core_cls = FourRoomsCore


class FourRoomsVectorEnv(CoreVectorEnv):
    """Four Rooms, natively vectorised in numpy, same-step autoreset."""

    core_cls = FourRoomsCore
    default_episode_steps = 100


@functools.lru_cache(maxsize=None)
def _solve(episode_length: int) -> tuple[np.ndarray, np.ndarray]:
    """Finite-horizon DP for every goal at once: (values V[g, t, s], greedy actions A[g, t, s])."""
    P = TRANSITIONS.reshape(NUM_CELLS * 4, NUM_CELLS)
    reward = np.eye(NUM_CELLS)  # reward[g, s'] = 1 on arriving in the goal
    V = np.zeros((NUM_CELLS, episode_length + 1, NUM_CELLS))
    A = np.zeros((NUM_CELLS, episode_length, NUM_CELLS), dtype=np.int8)
    for t in range(episode_length - 1, -1, -1):
        Q = ((reward + V[:, t + 1]) @ P.T).reshape(NUM_CELLS, NUM_CELLS, 4)
        V[:, t] = Q.max(-1)
        A[:, t] = Q.argmax(-1)
    V.setflags(write=False)
    A.setflags(write=False)
    return V, A


def oracle_return(task: int | None = None, episode_length: int = 100) -> float:
    """Exact expected return of the optimal policy that knows the goal (finite-horizon DP with the
    slip): for one goal ``task``, or averaged uniformly over all 103 goals when ``task`` is None."""
    V, _ = _solve(int(episode_length))
    if task is None:
        return float(V[list(GOALS), 0, START].mean())
    return float(V[check_int_task(task, GOALS, f"a goal cell other than {START}"), 0, START])


def oracle_action(obs: np.ndarray, task: int | np.ndarray, t: int | np.ndarray,
                  episode_length: int = 100) -> np.ndarray | int:
    """The optimal action for the one-hot ``obs`` ((104,) or (n, 104)) at step ``t`` of the
    episode (0-based; scalar or per row) with goal ``task`` (scalar or per row)."""
    _, A = _solve(int(episode_length))
    o = np.atleast_2d(obs)
    n = o.shape[0]
    cell = o.argmax(1)
    task = np.broadcast_to(np.asarray(task, dtype=np.int64), (n,))
    t = np.broadcast_to(np.asarray(t, dtype=np.int64), (n,))
    a = A[task, t, cell].astype(np.int64)
    return int(a[0]) if np.ndim(obs) == 1 else a


class FourRoomsTasks(TaskDistribution):
    """Task = goal cell, uniform over the 103 cells other than the start."""

    name = "four_rooms"
    env_id = "mlsh/FourRooms-v0"
    defaults = TaskDefaults(episode_length=100, macro_duration=25, num_subs=4, warmup=20, joint=30,
                            rollout_steps=2000, envs_per_group=20)

    def task_set(self) -> list[int]:
        return [int(g) for g in GOALS]

    def oracle_return(self, task: int | None = None) -> float:
        return oracle_return(task, self.defaults.episode_length)

    def describe(self, task: Any) -> str:
        r, c = CELLS[int(task)]
        return f"goal cell {int(task)} (row {r}, col {c})"
