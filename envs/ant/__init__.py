"""The Ant tasks of MLSH (MuJoCo, the ``mujoco`` extra): task distributions and gymnasium ids.

Importing this module registers the ids with string entry points and does not import mujoco, so
``mlsh list`` and the CLI stay fast and work without the extra; ``envs.ant.env`` (imported when an
env is made) needs it. No vector entry point: ``make_vec`` falls back to SyncVectorEnv with
same-step autoreset, which is what MuJoCo envs want on one or two cores.

Settings (the paper's, where it gives them): 1000-step episodes (2000 for the obstacle course),
N=200, W=20, U=40. K is not stated for the 3D tasks; ours: K=2 for Twowalk and Bandits (two goal
directions: one sub-policy each) and for the obstacle course (its φ comes from Twowalk, so K must
match), K=4 for the maze (mazes can need all four directions; the paper shows up, right, down
learned). D=2000 steps per group and iteration with 2 envs per group (1 for the obstacle course):
every rollout starts from a reset, so each env runs exactly one whole episode per iteration (the
master sees whole episodes and every iteration logs a return), and a group is two MuJoCo envs
stepped in one process, cheapest on 1-2 cores (AsyncVectorEnv was measured slower here).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mlsh_core.tasks import TaskDefaults, TaskDistribution

# Mirrors envs.ant.env (kept here so this module needs no mujoco).
_EDGE = 10.0
_TWOWALK_OFFSETS = (0.0, 2.5, 5.0)

_ENVS = {
    "mlsh/AntTwowalk-v0": ("AntTwowalkEnv", 1000),
    "mlsh/AntMaze-v0": ("AntMazeEnv", 1000),
    "mlsh/AntObstacle-v0": ("AntObstacleEnv", 2000),
    "mlsh/AntBandits-v0": ("AntBanditsEnv", 1000),
}

for _id, (_name, _steps) in _ENVS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=f"mlsh_envs.ant.env:{_name}", max_episode_steps=_steps)

_TOTAL = 10_000_000  # about an hour per run at ~3k env steps/s through the whole loop on one core


class AntTwowalkTasks(TaskDistribution):
    """Task = the goal point [x, y]: three points on the top edge (y = 10 m, x = 0, 2.5, 5) and three
    on the right edge (x = 10 m, y = 0, 2.5, 5); the ant starts at the origin."""

    name = "ant_twowalk"
    env_id = "mlsh/AntTwowalk-v0"
    # The faster master of Moving Bandits (clip 1.0, lr 0.03) also routes Twowalk's goal groups to
    # different sub-policies, where the paper's (clip 0.2, lr 0.01) ran them in the same proportion on
    # both (docs/results.md, "Why one sub-policy lags"); --preset paper gives the paper's.
    defaults = TaskDefaults(episode_length=1000, macro_duration=200, num_subs=2, warmup=20, joint=40,
                            rollout_steps=2000, envs_per_group=2, total_steps=_TOTAL,
                            tuned_opts={("master", "ppo-torch"): {"clip_coef": 1.0, "lr": 0.03},
                                        ("master", "ppo-jax"): {"clip_coef": 1.0, "lr": 0.03}})

    def task_set(self) -> list[list[float]]:
        return ([[o, _EDGE] for o in _TWOWALK_OFFSETS] + [[_EDGE, o] for o in _TWOWALK_OFFSETS])

    def stratum(self, task: Any) -> str:
        return "top" if task[1] >= task[0] else "right"

    def describe(self, task: Any) -> str:
        return f"goal ({task[0]:g}, {task[1]:g}) on the {self.stratum(task)} edge"


class AntBanditsTasks(TaskDistribution):
    """Task = the index of the correct goal: 0 for (5, 0), 1 for (0, 5) (the original's AntBandits)."""

    name = "ant_bandits"
    env_id = "mlsh/AntBandits-v0"
    defaults = TaskDefaults(episode_length=1000, macro_duration=200, num_subs=2, warmup=20, joint=40,
                            rollout_steps=2000, envs_per_group=2, total_steps=_TOTAL)

    def task_set(self) -> list[int]:
        return [0, 1]

    def describe(self, task: Any) -> str:
        return f"goal {task}: {[(5, 0), (0, 5)][int(task)]}"


class AntMazeTasks(TaskDistribution):
    """Task = a maze on the 5x5 grid of 4 m tiles: {"goal": [row, col], "blocks": [[row, col], ...]}:
    the goal at least 4 tile-steps (Manhattan) from the start tile (0, 0), 4-8 random blocks, always
    solvable (``envs.ant.env.sample_maze``)."""

    name = "ant_maze"
    env_id = "mlsh/AntMaze-v0"
    defaults = TaskDefaults(episode_length=1000, macro_duration=200, num_subs=4, warmup=20, joint=40,
                            rollout_steps=2000, envs_per_group=2, total_steps=_TOTAL)

    def sample(self, rng: np.random.Generator) -> dict[str, list]:
        from mlsh_envs.ant.env import sample_maze  # needs mujoco, like every Ant env

        return sample_maze(rng)

    def describe(self, task: Any) -> str:
        return f"goal tile {task['goal']}, blocks {task['blocks']}"


class AntObstacleTasks(TaskDistribution):
    """The obstacle course (one task, 0): a transfer task for sub-policies from ``ant_twowalk``
    (K=2, same 27-value observation). Train a master on it with φ frozen, or MLSH on it directly."""

    name = "ant_obstacle"
    env_id = "mlsh/AntObstacle-v0"
    defaults = TaskDefaults(episode_length=2000, macro_duration=200, num_subs=2, warmup=20, joint=40,
                            rollout_steps=2000, envs_per_group=1, total_steps=_TOTAL)

    def task_set(self) -> list[int]:
        return [0]

    def describe(self, task: Any) -> str:
        return "obstacle course: bottom left to the top-right goal region"


__all__ = ["AntBanditsTasks", "AntMazeTasks", "AntObstacleTasks", "AntTwowalkTasks"]
