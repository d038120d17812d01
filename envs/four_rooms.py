"""Four Rooms (Sutton, Precup & Singh 1999), the 13x13 layout used by Option-Critic and by MLSH.

Cells: the 104 free cells of ``LAYOUT``, numbered in row-major order (Option-Critic's state
numbering). Actions: 0 up, 1 down, 2 left, 3 right (no stay action). Observation: float32 one-hot
of the agent's cell (the goal is not observed). Reward 1 on every step that ends in the goal cell;
never terminates; 100-step episodes. The task is the goal cell. Two task distributions:

- ``four_rooms`` (the paper's task, ``mlsh/FourRooms-v0``): the agent starts in the east hallway,
  cell 62 (row 7, col 9), the doorway into the bottom-right room; the goal is drawn uniformly
  from ``PAPER_GOALS`` = {68, 80, 90, 103}, four cells of that room. (The released MLSH code drew
  from this set and then overwrote the draw with 103; we draw for real.)
- ``four_rooms_uniform`` (``mlsh/FourRoomsUniform-v0``): the agent starts at cell 45 (row 5,
  col 5), the bottom-right corner of the top-left room; the goal is uniform over the other 103
  cells. A harder task: a master switching between 4 fixed sub-policies every 25 steps is capped
  far below the flat oracle here (``optimal_master_return`` computes the cap of a given set).

Either env accepts any goal cell other than its start.

Slip rule (exact, both variants): each step draws c uniformly from 0..35. If c < 12 (probability
exactly 1/3) the agent moves to the free 4-neighbour number ``c % n`` (in up, down, left, right
order) of its current cell, where n in 1..4 is the number of free neighbours (12 is divisible by
every n, so the neighbour is exactly uniform; it may be the intended one), whatever the action.
Otherwise it moves one cell in the chosen direction, or stays if that cell is a wall. (Option-
Critic's rule. The original MLSH code slipped after the intended move, from the new cell, and only
when that move was not blocked; its observation was a bare integer; we copy neither.) Without a
stay action the agent can hold a goal cell only by pushing into a wall, so goals next to a wall
are worth more than open ones.

Natively vectorised: one precomputed table ``NEXT[cell, action, c]`` makes a step a single gather.
``optimal_master_return`` is the exact best return a master can reach over given sub-policies
(dynamic programming over the macro-MDP of (cell, decision time)).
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
START_CELL = (5, 5)  # the uniform variant's start
START = CELL_INDEX[START_CELL]  # 45
PAPER_START = 62  # the paper's start: the east hallway, (7, 9)
PAPER_GOALS = (68, 80, 90, 103)  # four cells of the bottom-right room
DIRECTIONS = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])  # up, down, left, right
NUM_DRAWS = 36  # c in 0..35 per step
NUM_SLIP = 12  # c < 12: slip (probability 12/36 = 1/3)
GOALS = tuple(i for i in range(NUM_CELLS) if i != START)  # the uniform variant's goals


def goal_cells(start: int) -> tuple[int, ...]:
    """The valid goals of an env starting in ``start``: every cell but the start."""
    return tuple(i for i in range(NUM_CELLS) if i != start)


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
    """E agents on the grid; per-sub-env draws pre-drawn in blocks from each sub-env's Generator.

    ``start`` is the start cell (the paper's east hallway; the uniform variant subclasses it)."""

    start = PAPER_START
    default_task = 0

    def __init__(self, num_envs: int) -> None:
        super().__init__(num_envs)
        E = self.num_envs
        self.observation_space = spaces.Box(0.0, 1.0, (NUM_CELLS,), np.float32)
        self.action_space = spaces.Discrete(4)
        self.pos = np.full(E, self.start, dtype=np.int64)
        self._draws = np.zeros((E, _BLOCK), dtype=np.int64)
        self._next = np.zeros(E, dtype=np.int64)  # next unused column of _draws, per sub-env
        self._rows = np.arange(E) * _BLOCK

    def validate_task(self, task: Any) -> int:
        return check_int_task(task, goal_cells(self.start), f"a goal cell index in 0..{NUM_CELLS - 1} other than "
                                                            f"the start cell {self.start}")

    def _refill(self, idx: np.ndarray) -> None:
        for i in idx:
            self._draws[i] = self.rngs[i].integers(NUM_DRAWS, size=_BLOCK)
        self._next[idx] = 0

    def reset_envs(self, idx: np.ndarray) -> None:
        self.pos[idx] = self.start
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


class FourRoomsUniformCore(FourRoomsCore):
    start = START


class FourRoomsEnv(CoreEnv):
    """Four Rooms (start in the east hallway) as a single gymnasium env (the batched core with one sub-env)."""

    core_cls = FourRoomsCore


class FourRoomsVectorEnv(CoreVectorEnv):
    """Four Rooms (start in the east hallway), natively vectorised in numpy, same-step autoreset."""

    core_cls = FourRoomsCore
    default_episode_steps = 100


class FourRoomsUniformEnv(FourRoomsEnv):
    """Four Rooms with the start at cell 45, single env."""

    core_cls = FourRoomsUniformCore


class FourRoomsUniformVectorEnv(FourRoomsVectorEnv):
    """Four Rooms with the start at cell 45, vectorised."""

    core_cls = FourRoomsUniformCore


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


def oracle_return(task: int | None = None, episode_length: int = 100, start: int = START,
                  goals: tuple[int, ...] = GOALS) -> float:
    """Exact expected return of the optimal policy that knows the goal (finite-horizon DP with the
    slip) from ``start``: for one goal ``task``, or averaged uniformly over ``goals`` when ``task`` is None.
    The defaults are the uniform variant's start and goals."""
    V, _ = _solve(int(episode_length))
    if task is None:
        return float(V[list(goals), 0, start].mean())
    return float(V[check_int_task(task, goal_cells(start), f"a goal cell other than {start}"), 0, start])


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


# ------------------------------------------------------------------ the optimal-master ceiling


def macro_outcomes(policy: np.ndarray, reward: np.ndarray, transitions: np.ndarray, steps: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """What running one memoryless sub-policy for ``steps`` steps does, from every start state, exactly.

    ``policy[s, a]``: its action probabilities; ``reward[..., s']``: the reward on arriving in s' (a
    leading axis evaluates several reward functions at once); ``transitions[s, a, s']``: the dynamics.
    Returns (R[..., s], M[s, s']): the expected reward summed over the steps, and the distribution of
    the state after them."""
    chain = np.einsum("sa,sat->st", policy, transitions)
    r = np.asarray(reward, dtype=np.float64).T  # (S, ...): E[reward of the step j+1 | s] = chain^(j+1) r
    R = np.zeros_like(r)
    for _ in range(steps):
        r = chain @ r
        R += r
    return R.T, np.linalg.matrix_power(chain, steps)


def optimal_master_return(policies: np.ndarray, reward: np.ndarray, transitions: np.ndarray, start: int,
                          macro_duration: int, episode_length: int) -> float | np.ndarray:
    """The exact best expected episode return of a master that picks one of K fixed sub-policies
    every ``macro_duration`` steps (from step 0; the last macro step is cut at the episode's end),
    seeing the state at its decisions: backward dynamic programming over (state, decision time).

    ``policies[k, s, a]``: the sub-policies' action probabilities (memoryless in the state);
    ``reward[s']`` (or ``reward[g, s']`` for several tasks at once: then one return per task).
    Generic over tabular tasks; for Four Rooms see ``four_rooms_ceiling``."""
    policies = np.asarray(policies, dtype=np.float64)
    if policies.ndim != 3 or not np.allclose(policies.sum(-1), 1.0):
        raise ValueError(f"policies must be (K, states, actions) probabilities summing to 1 over actions, "
                         f"got shape {policies.shape}")
    if macro_duration < 1 or episode_length < 1:
        raise ValueError(f"macro_duration and episode_length must be >= 1, got {macro_duration}, {episode_length}")
    reward = np.asarray(reward, dtype=np.float64)
    outcomes: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    V = np.zeros(reward.shape)
    for t0 in reversed(range(0, episode_length, macro_duration)):
        n = min(macro_duration, episode_length - t0)
        if n not in outcomes:
            outcomes[n] = [macro_outcomes(p, reward, transitions, n) for p in policies]
        V = np.max([R + V @ M.T for R, M in outcomes[n]], axis=0)
    return V[..., start] if V.ndim > 1 else float(V[start])


def sub_policy_probs(sub: Any, samples: int = 4000, seed: int = 0) -> np.ndarray:
    """The action probabilities (104, 4) of a Four Rooms sub-policy (any learner), as it acts when frozen
    (``training=False``), estimated from ``samples`` draws per cell (exact for a deterministic one).
    Acts on a copy, so the learner's own RNG is left as it was."""
    import copy

    learner = copy.deepcopy(sub)
    for name in ("_rng", "_act_rng"):  # the built-in learners' sampling RNGs: seeded for a repeatable estimate
        if isinstance(getattr(learner, name, None), np.random.Generator):
            setattr(learner, name, np.random.default_rng(seed))
    obs = np.repeat(_EYE, samples, axis=0)
    actions, _ = learner.act(obs, np.zeros(len(obs), dtype=np.int64), False)
    actions = np.asarray(actions, dtype=np.int64).reshape(NUM_CELLS, samples)
    return np.stack([(actions == a).mean(1) for a in range(4)], axis=1)


def four_rooms_ceiling(subs: list[Any], goals: Any, start: int = PAPER_START, macro_duration: int = 25,
                       episode_length: int = 100, samples: int = 4000) -> np.ndarray:
    """The optimal-master ceiling of a learned φ on Four Rooms goals: for each goal, the best expected
    return any master over these frozen sub-policies can reach (``optimal_master_return`` on their action
    probabilities from ``sub_policy_probs``)."""
    policies = np.stack([sub_policy_probs(s, samples, seed=k) for k, s in enumerate(subs)])
    goals = np.atleast_1d(np.asarray(goals, dtype=np.int64))
    return optimal_master_return(policies, _EYE[goals].astype(np.float64), TRANSITIONS, start,
                                 macro_duration, episode_length)


class FourRoomsTasks(TaskDistribution):
    """The paper's Four Rooms: start in the east hallway (cell 62), goal uniform over {68, 80, 90, 103}."""

    name = "four_rooms"
    env_id = "mlsh/FourRooms-v0"
    start = PAPER_START
    defaults = TaskDefaults(episode_length=100, macro_duration=25, num_subs=4, warmup=20, joint=30,
                            rollout_steps=2000, envs_per_group=20)

    def task_set(self) -> list[int]:
        return list(PAPER_GOALS)

    def oracle_return(self, task: int | None = None) -> float:
        return oracle_return(task, self.defaults.episode_length, self.start, tuple(self.task_set()))

    def describe(self, task: Any) -> str:
        r, c = CELLS[int(task)]
        return f"goal cell {int(task)} (row {r}, col {c})"


class FourRoomsUniformTasks(FourRoomsTasks):
    """Four Rooms with the start at cell 45 and the goal uniform over the other 103 cells."""

    name = "four_rooms_uniform"
    env_id = "mlsh/FourRoomsUniform-v0"
    start = START

    def task_set(self) -> list[int]:
        return [int(g) for g in GOALS]
