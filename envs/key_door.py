"""Key-Door: Moving Bandits plus a key that must be visited before the correct goal pays.

Same world, actions and reach as ``envs.moving_bandits``. At every reset two goals and a key are
drawn uniformly in [0, 400]^2. The agent picks the key up on the first step that ends within reach
of it (squared distance < 2500); from then on (that step included) it gets reward 1 on every step
that ends within reach of the correct goal. The task is the correct goal's index (0 or 1), never
observed. Never terminates; 100-step episodes. Observation: float32
[agent x, y, goal1 x, y, goal2 x, y, key x, y] / 400 followed by the has-key flag (0/1).
"""
from __future__ import annotations

import functools
from typing import Any

import numpy as np

from mlsh_envs.base import CoreEnv, CoreVectorEnv, fill_disc
from mlsh_envs.moving_bandits import MOVES, REACH2, SIZE, START, PointGoalCore, _PX, approach_action
from mlsh_core.tasks import TaskDefaults, TaskDistribution

KEY = 2  # index of the key among the drawn points (after the two goals)


class KeyDoorCore(PointGoalCore):
    """Points: goal 1, goal 2, key; one flag column: has the key."""

    num_points = 3
    num_flags = 1

    def __init__(self, num_envs: int, substeps: int = 1) -> None:
        super().__init__(num_envs, substeps=substeps)
        self.has_key = np.zeros(self.num_envs, dtype=bool)

    def reset_envs(self, idx: np.ndarray) -> None:
        super().reset_envs(idx)
        self.has_key[idx] = False

    def rewards(self) -> np.ndarray:
        self.has_key |= self.near(KEY)
        return (self.has_key & self.near(self.task)).astype(np.float64)

    def observe(self) -> np.ndarray:
        self._obs[:, -1] = self.has_key
        return super().observe()

    def draw_points(self, img: np.ndarray, i: int) -> None:
        super().draw_points(img, i)
        if not self.has_key[i]:
            row, col = self._to_px(self.points[i, KEY])
            fill_disc(img, row, col, np.sqrt(REACH2) * _PX, (220, 170, 0), ring=2.0)
            fill_disc(img, row, col, 5.0, (220, 170, 0))

    def agent_color(self, i: int) -> tuple[int, int, int]:
        return (220, 170, 0) if self.has_key[i] else (30, 30, 200)


class KeyDoorEnv(CoreEnv):
    """Key-Door as a single gymnasium env (the batched core with one sub-env)."""

    core_cls = KeyDoorCore


class KeyDoorVectorEnv(CoreVectorEnv):
    """Key-Door, natively vectorised: all sub-envs in one pymunk Space, same-step autoreset."""

    core_cls = KeyDoorCore
    default_episode_steps = 100


def _targets(agent_has_key: np.ndarray, goals: np.ndarray, key: np.ndarray, task: np.ndarray) -> np.ndarray:
    return np.where(agent_has_key[:, None], goals[np.arange(len(task)), task], key)


def oracle_action(obs: np.ndarray, task: int | np.ndarray) -> np.ndarray | int:
    """The action of a policy that knows the task: walk to the key, then to the correct goal.

    ``obs``: one observation (9,) or a batch (n, 9); ``task``: 0/1, scalar or per row.
    """
    o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    single = np.ndim(obs) == 1
    task = np.broadcast_to(np.asarray(task, dtype=np.int64), (o.shape[0],))
    xy = o[:, :8] * SIZE
    target = _targets(o[:, 8] > 0.5, xy[:, 2:6].reshape(-1, 2, 2), xy[:, 6:8], task)
    a = approach_action(xy[:, :2], target)
    return int(a[0]) if single else a


@functools.lru_cache(maxsize=None)
def oracle_return(episode_length: int = 100, episodes: int = 100_000, seed: int = 0) -> float:
    """Expected episode return of ``oracle_action``: deterministic Monte Carlo in plain numpy (see
    ``envs.moving_bandits.oracle_return`` for why clipping matches the pymunk walls)."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, SIZE, size=(episodes, 3, 2))
    task = rng.integers(2, size=episodes)
    goals, key = points[:, :2], points[:, KEY]
    goal = goals[np.arange(episodes), task]
    pos = np.tile(START, (episodes, 1))
    has_key = np.zeros(episodes, dtype=bool)
    total = 0.0
    for _ in range(episode_length):
        pos = np.clip(pos + MOVES[approach_action(pos, _targets(has_key, goals, key, task))], 0.0, SIZE)
        dk, dg = pos - key, pos - goal
        has_key |= dk[:, 0] ** 2 + dk[:, 1] ** 2 < REACH2
        total += float(np.count_nonzero(has_key & (dg[:, 0] ** 2 + dg[:, 1] ** 2 < REACH2)))
    return total / episodes


class KeyDoorTasks(TaskDistribution):
    """Task = index of the correct goal (0 or 1), uniformly."""

    name = "key_door"
    env_id = "mlsh/KeyDoor-v0"
    defaults = TaskDefaults(episode_length=100, macro_duration=10, num_subs=3, warmup=9, joint=1,
                            rollout_steps=2000, envs_per_group=20)

    def task_set(self) -> list[int]:
        return [0, 1]

    def oracle_return(self) -> float:
        return oracle_return(self.defaults.episode_length)

    def describe(self, task: Any) -> str:
        return f"key, then goal {task}"
