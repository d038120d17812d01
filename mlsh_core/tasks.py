"""Task distributions: a task is plain data; an env is put on a task through ``reset(options={"task": task})``."""
from __future__ import annotations

import abc
import json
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

    Subclasses set ``name``, ``env_id`` and ``defaults`` and implement ``sample`` or ``task_set``; the
    package that defines a subclass registers ``env_id`` with gymnasium when it is imported (as ``envs``
    does), so the core needs to know no task package. ``make_vec`` builds a gymnasium vector env with
    same-step autoreset, which is what the rollout expects.
    """

    name: str
    env_id: str
    defaults: TaskDefaults

    def __init__(self, **env_kwargs: Any) -> None:
        self.env_kwargs = env_kwargs

    def task_set(self) -> list[Task] | None:
        """The tasks, where the distribution is uniform over a finite set (enables balanced sampling)."""
        return None

    def sample(self, rng: np.random.Generator) -> Task:
        """Draw one task (plain data); by default uniformly from ``task_set()``."""
        tasks = self.task_set()
        if tasks is None:
            raise NotImplementedError(f"{type(self).__name__} must implement sample() or task_set()")
        return tasks[int(rng.integers(len(tasks)))]

    def make_env(self, **kwargs: Any) -> gym.Env:
        return gym.make(self.env_id, **{**self.env_kwargs, **kwargs})

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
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


SAMPLING_MODES = ("balanced", "independent")


class TaskSampler:
    """Draws the tasks of a run, for all groups.

    ``"balanced"`` deals from a shuffled deck of ``task_set()`` (reshuffled when used up): the marginal
    is still uniform, but groups that start together get different tasks, so the first φ updates
    already mix tasks. Without it, Moving Bandits often starts with most groups on one goal and both
    sub-policies learn that goal (the collapse users of the original code reported). ``"independent"``
    (or a distribution without a finite task set) draws i.i.d. with ``distribution.sample``.
    """

    def __init__(self, distribution: TaskDistribution, rng: np.random.Generator, mode: str = "balanced") -> None:
        if mode not in SAMPLING_MODES:
            raise ValueError(f"task sampling must be one of {', '.join(SAMPLING_MODES)}, got {mode!r}")
        self.distribution, self.rng = distribution, rng
        self.tasks = distribution.task_set() if mode == "balanced" else None
        self.deck: list[int] = []

    def __call__(self) -> Task:
        if self.tasks is None:
            return self.distribution.sample(self.rng)
        if not self.deck:
            self.deck = self.rng.permutation(len(self.tasks)).tolist()
        return self.tasks[self.deck.pop()]

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "deck": list(self.deck)}

    def load_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.deck = list(state["deck"])


def check_same_spaces(distribution: TaskDistribution, rng: np.random.Generator, samples: int = 8) -> None:
    """Every task of a distribution must present the same spaces (learners are built once for all) and be
    JSON data (tasks are logged and checkpointed)."""
    env = distribution.make_env()
    try:
        ref = (env.observation_space, env.action_space)
        for _ in range(samples):
            task = distribution.sample(rng)
            try:
                json.dumps(task)
            except TypeError as exc:
                raise ValueError(f"task {task!r} of {distribution.name!r} is not JSON data ({exc}); a task is plain "
                                 "data: numbers, strings, lists, dicts") from None
            env.reset(options={"task": task})
            if (env.observation_space, env.action_space) != ref:
                raise ValueError(f"task {task!r} of {distribution.name!r} changes the spaces from {ref} to "
                                 f"{(env.observation_space, env.action_space)}; all tasks must share them")
    finally:
        env.close()
