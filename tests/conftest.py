"""Shared test fixtures: a scripted numpy learner and a tiny deterministic env."""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym
import numpy as np
import pytest

from mlsh_core.learner import Learner, LearnerSpec
from mlsh_core.tasks import TaskDefaults, TaskDistribution


class ScriptedLearner(Learner):
    """Acts by a fixed rule (a constant, or a function of env_ids) and records what it is given."""

    spec = LearnerSpec("scripted", ("master", "sub"), (gym.spaces.Discrete, gym.spaces.Box), act_extras=("value",),
                       view_extras=("advantages", "env_return"))

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        return {"action": 0, "value": 0.0}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.rule = None
        self.views: list = []
        self.calls = 0

    def act(self, obs, env_ids, training):
        self.calls += 1
        n = obs.shape[0]
        a = self.rule(obs, env_ids) if self.rule else np.full(n, self.config["action"])
        return np.asarray(a), {"value": np.full(n, self.config["value"], dtype=np.float32)}

    def update(self, view):
        self.views.append(view)
        return {"loss": float(len(view))}

    def parameters(self):
        return {"w": np.zeros(1)}

    def load_parameters(self, params):
        pass

    def state(self):
        return {"calls": self.calls}

    def load_state(self, state: Mapping[str, Any]) -> None:
        self.calls = state["calls"]


class CountEnv(gym.Env):
    """obs = [steps so far / 100, task]; reward = 1 + step index/10 + action; fixed episode length;
    terminates early at ``terminate_at`` if set."""

    metadata = {"render_modes": []}

    def __init__(self, episode_length: int = 7, terminate_at: int | None = None) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(3)
        self.episode_length, self.terminate_at = episode_length, terminate_at
        self.task, self.t = 0, 0

    def _obs(self):
        return np.array([self.t / 100, self.task], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and "task" in options:
            self.task = options["task"]
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        reward = 1.0 + self.t / 10 + float(action)
        self.t += 1
        terminated = self.terminate_at is not None and self.t >= self.terminate_at
        truncated = not terminated and self.t >= self.episode_length
        return self._obs(), reward, terminated, truncated, {}


class CountTasks(TaskDistribution):
    name = "count"
    env_id = "test/Count-v0"
    defaults = TaskDefaults(episode_length=7, macro_duration=3, num_subs=2, warmup=2, joint=1, rollout_steps=20,
                            envs_per_group=2, total_steps=200)

    def sample(self, rng):
        return int(rng.integers(5))

    def make_env(self, **kwargs):
        return CountEnv(**{**self.env_kwargs, **kwargs})

    def make_vec(self, num_envs):
        return gym.vector.SyncVectorEnv([lambda: CountEnv(**self.env_kwargs) for _ in range(num_envs)],
                                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def make_learner(role="sub", space=None, **config) -> ScriptedLearner:
    from mlsh_core.learner import LearnerContext

    ctx = LearnerContext(role=role, index=0, num_envs=2, macro_duration=3, warmup=2, joint=1, rollout_steps=20)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    return ScriptedLearner(obs_space, space or gym.spaces.Discrete(3), ctx, config, seed=0)


@pytest.fixture
def count_tasks():
    return CountTasks


@pytest.fixture
def scripted_names(monkeypatch):
    """Register ``scripted`` (ScriptedLearner) and ``count`` (CountTasks) by name for one test."""
    from mlsh_core import registry

    monkeypatch.setitem(registry.BUILTIN["mlsh.tasks"], "count", "conftest:CountTasks")
    monkeypatch.setitem(registry.BUILTIN["mlsh.learners"], "scripted", "conftest:ScriptedLearner")
    registry.available.cache_clear()
    yield
    registry.available.cache_clear()
