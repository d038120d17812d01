"""Task distributions: a task is plain data; an env is put on a task through ``reset(options={"task": task})``."""
from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

Task = Any  # JSON-serialisable data (an int, a list, a dict of numbers)


@dataclass(frozen=True)
class TaskDefaults:
    """The paper's settings for a task family; the CLI uses them unless told otherwise."""

    episode_length: int
    macro_duration: int  # N
    num_subs: int  # K
    warmup: int  # W
    joint: int  # U
    rollout_steps: int = 2000  # D, per group and iteration
    envs_per_group: int = 8
    total_steps: int = 2_000_000  # what `mlsh --task X` trains for unless told otherwise


class TaskDistribution(abc.ABC):
    """A distribution over tasks that share one observation and one action space.

    Subclasses set ``name``, ``env_id`` and ``defaults`` and implement ``sample``. ``make_vec``
    builds a gymnasium vector env with same-step autoreset, which is what the rollout expects.
    """

    name: str
    env_id: str
    defaults: TaskDefaults

    def __init__(self, **env_kwargs: Any) -> None:
        self.env_kwargs = env_kwargs

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator) -> Task:
        """Draw one task (plain data)."""

    def make_env(self, **kwargs: Any) -> gym.Env:
        import envs  # noqa: F401  (registers the built-in ids; plugins register their own)

        return gym.make(self.env_id, **{**self.env_kwargs, **kwargs})

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        import envs  # noqa: F401

        spec = gym.spec(self.env_id)
        mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
        vector_kwargs = {} if mode == "vector_entry_point" else {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
        return gym.make_vec(self.env_id, num_envs=num_envs, vectorization_mode=mode,
                            vector_kwargs=vector_kwargs, **self.env_kwargs)

    def oracle_return(self) -> float | None:
        """Expected episode return of a policy that knows the task, where one is easy to compute."""
        return None

    def describe(self, task: Task) -> str:
        return str(task)


def check_same_spaces(distribution: TaskDistribution, rng: np.random.Generator, samples: int = 8) -> None:
    """Every task of a distribution must present the same spaces; learners are built once for all."""
    env = distribution.make_env()
    try:
        ref = (env.observation_space, env.action_space)
        for _ in range(samples):
            task = distribution.sample(rng)
            env.reset(options={"task": task})
            if (env.observation_space, env.action_space) != ref:
                raise ValueError(f"task {task!r} of {distribution.name!r} changes the spaces from {ref} to "
                                 f"{(env.observation_space, env.action_space)}; all tasks must share them")
    finally:
        env.close()
