"""Corridor: an example third-party task distribution for mlsh (numpy and gymnasium only).

The agent walks a corridor of 2L+1 cells, starting in the middle. A task is which end holds the goal
(``"left"`` or ``"right"``, plain data); the goal is not observed, so a master must infer it from the
reward. Reaching the goal gives +1 and puts the agent back in the middle, so a policy that knows the
task collects one reward every L steps (the oracle return). Two sub-policies ("walk left", "walk
right") under a master that picks the right one every N steps solve every task: a small relative of
Moving Bandits.

Importing this module registers the gymnasium id (a string entry point); ``CorridorTasks`` is what
the ``mlsh.tasks`` entry point in pyproject.toml names.

Measured (200k steps, seed 0, 10 unseen tasks): ``mlsh --task corridor --master-opt clip_coef=1.0
--master-opt lr=0.03 --eval-tasks 10`` learns one sub-policy per end, and a fresh master reaches the
oracle (8.0) in its second iteration on all 10 tasks; with the PPO master defaults (clip 0.2, lr
0.01) both sub-policies learned to walk left (0.40 of the oracle), the collapse Moving Bandits shows
at those settings too.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mlsh_core import TaskDefaults, TaskDistribution

ENV_ID = "mlsh_corridor_example/Corridor-v0"
TASKS = ("left", "right")
HALF = 5  # L: cells from the middle to either end
EPISODE = 40

if ENV_ID not in gym.registry:  # importing twice must not register twice
    gym.register(id=ENV_ID, entry_point="mlsh_corridor_example:CorridorEnv", max_episode_steps=EPISODE)


class CorridorEnv(gym.Env):
    """Observation: the position in [-1, 1] (Box (1,)); actions: 0 = step left, 1 = step right."""

    metadata = {"render_modes": []}

    def __init__(self, half: int = HALF) -> None:
        self.half = int(half)
        if self.half < 1:
            raise ValueError(f"half must be >= 1, got {half}")
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.task, self.pos = TASKS[0], 0

    def _obs(self) -> np.ndarray:
        return np.array([self.pos / self.half], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options and "task" in options:  # the core puts an env on a task here; without it, keep the task
            if options["task"] not in TASKS:
                raise ValueError(f"corridor task must be one of {TASKS}, got {options['task']!r}")
            self.task = options["task"]
        self.pos = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.pos = int(np.clip(self.pos + (1 if int(action) == 1 else -1), -self.half, self.half))
        reward = 0.0
        if self.pos == (self.half if self.task == "right" else -self.half):
            reward, self.pos = 1.0, 0  # the goal: a reward, and back to the middle
        return self._obs(), reward, False, False, {}  # the time limit (max_episode_steps) truncates


class CorridorTasks(TaskDistribution):
    """Uniform over the two ends. A finite ``task_set`` lets the core deal tasks from a shuffled deck."""

    name = "corridor"
    env_id = ENV_ID
    defaults = TaskDefaults(episode_length=EPISODE, macro_duration=5, num_subs=2, warmup=2, joint=5,
                            rollout_steps=400, envs_per_group=4, total_steps=200_000)

    def task_set(self) -> list[str]:
        return list(TASKS)

    def oracle_return(self) -> float:
        return float(EPISODE // self.env_kwargs.get("half", HALF))

    def describe(self, task: str) -> str:
        return f"goal at the {task} end"
