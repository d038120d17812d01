"""The MLSH humanoid tasks: Walk/Crawl and the Walk/Crawl combination (MuJoCo, the ``mujoco`` extra).

Importing this module registers the gymnasium ids and defines the task distributions; it does not
import mujoco (``envs/humanoid/env.py`` does, when an env is made), so ``mlsh list`` stays fast and
works without the extra. The rules are in ``envs/humanoid/env.py``.

Settings: the paper's for its 3D tasks (episodes of 1000 steps, N=200, W=20, U=40). K is not stated
in the paper: K=2, one sub-policy per movement style of Walk/Crawl (walking, crawling), which is all
the combination needs. D=2000 steps per group and iteration with 2 envs per group, as for the Ant
tasks: every rollout starts from a reset, so each env runs one whole episode per iteration (the
master sees whole episodes, 5 decisions each).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym

from mlsh_core.tasks import TaskDefaults, TaskDistribution

EPISODE_STEPS = 1000
DEFAULT_SWITCH_X = 5.0  # the combination's walk distance (m); env.py uses it too
_DEFAULTS = TaskDefaults(episode_length=EPISODE_STEPS, macro_duration=200, num_subs=2, warmup=20, joint=40,
                         rollout_steps=2000, envs_per_group=2, total_steps=10_000_000)

_ENVS = {
    "mlsh/HumanoidWalkCrawl-v0": "mlsh_envs.humanoid.env:HumanoidWalkCrawlEnv",
    "mlsh/HumanoidCombination-v0": "mlsh_envs.humanoid.env:HumanoidCombinationEnv",
}
for _id, _entry in _ENVS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, max_episode_steps=EPISODE_STEPS)


class HumanoidWalkCrawlTasks(TaskDistribution):
    """Task = ``"walk"`` (forward, upright) or ``"crawl"`` (backward, under the ceiling), uniform."""

    name = "humanoid_walk_crawl"
    env_id = "mlsh/HumanoidWalkCrawl-v0"
    defaults = _DEFAULTS

    def task_set(self) -> list[str]:
        return ["walk", "crawl"]

    def describe(self, task: Any) -> str:
        return {"walk": "walk forward upright", "crawl": "crawl backward under the ceiling"}.get(task, str(task))


class HumanoidCombinationTasks(TaskDistribution):
    """The one transfer task ``"combination"``: walk forward to ``switch_x`` (an env option, default
    5 m), then crawl backward under the ceiling that comes down behind the body. Same spaces as
    Walk/Crawl, so sub-policies trained there transfer."""

    name = "humanoid_combination"
    env_id = "mlsh/HumanoidCombination-v0"
    defaults = _DEFAULTS

    def task_set(self) -> list[str]:
        return ["combination"]

    def describe(self, task: Any) -> str:
        x = self.env_kwargs.get("switch_x", DEFAULT_SWITCH_X)
        return f"walk forward to x > {x:g} m, then crawl backward under the ceiling" if task == "combination" \
            else str(task)


__all__ = ["HumanoidCombinationTasks", "HumanoidWalkCrawlTasks"]
