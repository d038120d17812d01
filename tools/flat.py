"""Flat baselines from the paper, built on the same rollout: a single policy acting every step.

A ``fixed-choice`` master over one sub-policy makes a hierarchy an ordinary flat policy; its sub-policy
view is then the policy's whole experience. The paper compares against a shared policy trained on the
whole task distribution, and a single policy trained from scratch on each task.
"""
from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np

from mlsh_core.learner import Learner, LearnerContext
from mlsh_core.rollout import collect_rollout
from mlsh_core.tasks import Task, TaskDistribution
from mlsh_core.views import View, sub_policy_views
from mlsh_learners.baseline_masters import FixedChoice


class FlatPolicy:
    """One learner acting every step, trained on tasks drawn by ``next_task`` (one per group-iteration)."""

    def __init__(self, tasks: TaskDistribution, learner_cls: type[Learner], *, envs: int, rollout_steps: int,
                 config: dict[str, Any] | None = None, seed: int = 0, groups: int = 1) -> None:
        self.tasks, self.envs, self.groups = tasks, envs, groups
        self.steps = -(-rollout_steps // envs)
        self.rng = np.random.default_rng(seed)
        self.env = tasks.make_vec(envs)
        obs_space, act_space = self.env.single_observation_space, self.env.single_action_space
        ctx = LearnerContext(role="sub", index=0, num_envs=envs * groups, macro_duration=1, warmup=0, joint=1,
                             rollout_steps=rollout_steps)
        self.policy = learner_cls(obs_space, act_space, ctx, config or {}, int(self.rng.integers(2**31)))
        self.master = FixedChoice(obs_space, gym.spaces.Discrete(1), ctx, {}, 0)

    def iteration(self, tasks: list[Task]) -> list[float]:
        """Collect one rollout per task (as parallel groups would) and update once; mean return per task."""
        views, returns = [], []
        for g, task in enumerate(tasks):
            rollout = collect_rollout(self.env, self.master, [self.policy], task=task, steps=self.steps,
                                      macro_duration=self.steps, rng=self.rng,
                                      env_ids=np.arange(self.envs) + g * self.envs, train_subs=True)
            views.append(sub_policy_views(rollout)[0])
            returns.append(float(np.mean(rollout.episode_returns)) if rollout.episode_returns else float("nan"))
        self.policy.update(View.concatenate(views))
        return returns

    def train_shared(self, iterations: int, on_iteration: Callable[[int, list[float]], None] | None = None) -> None:
        """The paper's shared-policy baseline: every iteration, ``groups`` fresh tasks from the distribution."""
        for i in range(iterations):
            rets = self.iteration([self.tasks.sample(self.rng) for _ in range(self.groups)])
            if on_iteration:
                on_iteration(i, rets)

    def close(self) -> None:
        self.env.close()


def fine_tune_curves(tasks: TaskDistribution, learner_cls: type[Learner], task_list: list[Task], iterations: int, *,
                     envs: int, rollout_steps: int, config: dict[str, Any] | None = None,
                     seeds: list[int] | None = None, start: FlatPolicy | None = None) -> np.ndarray:
    """A flat policy's return curve on each task of ``task_list``: ``iterations`` updates of ``rollout_steps``
    env steps each, over ``envs`` envs of ``tasks``. From scratch (seed ``seeds[i]`` for task i, default i), or,
    with ``start``, fine-tuned from a copy of that trained policy (the shared-policy baseline; ``tasks`` may be
    another distribution with the same spaces: a transfer). Returns (len(task_list), iterations)."""
    seeds = list(range(len(task_list))) if seeds is None else seeds
    if len(seeds) != len(task_list):
        raise ValueError(f"need one seed per task: {len(task_list)} tasks, {len(seeds)} seeds")
    curves = np.zeros((len(task_list), iterations))
    for i, (task, seed) in enumerate(zip(task_list, seeds)):
        flat = FlatPolicy(tasks, learner_cls, envs=envs, rollout_steps=rollout_steps, config=config, seed=seed)
        try:
            if start is not None:
                flat.policy.load_state(start.policy.state())
            curves[i] = [flat.iteration([task])[0] for _ in range(iterations)]
        finally:
            flat.close()
    return curves
