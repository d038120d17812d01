"""Masters that learn nothing, registered like any learner: ``fixed-choice`` (always sub-policy ``choice``)
and ``random-choice`` (a uniformly random sub-policy at every macro step).

``fixed-choice`` over one sub-policy makes a hierarchy an ordinary flat policy (the paper's flat
baselines, ``mlsh_tools.flat``); ``random-choice`` is the floor a learned master must beat: it scores
the sub-policies without any task knowledge.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mlsh_core.learner import Learner, LearnerSpec


class _NonLearningMaster(Learner):
    """A master baseline that learns nothing: no parameters, no update, no state beyond what it adds."""

    def update(self, view):
        return {}

    def parameters(self):
        return {}

    def load_parameters(self, params):
        pass

    def state(self):
        return {}

    def load_state(self, state):
        pass


class FixedChoice(_NonLearningMaster):
    """A master that always chooses sub-policy ``choice`` and learns nothing (flat baselines, probes)."""

    spec = LearnerSpec("fixed-choice", ("master",), (gym.spaces.Discrete,), "always the same sub-policy (a baseline)",
                       option_help={"choice": "the sub-policy index it always picks"}, learns=False)

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        return {"choice": 0}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not self.action_space.contains(self.config["choice"]):
            raise ValueError(f"fixed-choice option choice must be a sub-policy index in {self.action_space}, "
                             f"got {self.config['choice']!r}")

    def act(self, obs, env_ids, training):
        return np.full(obs.shape[0], self.config["choice"], dtype=np.int64), {}


class RandomChoice(_NonLearningMaster):
    """A master that picks a uniformly random sub-policy at every macro step and learns nothing.

    The floor a learned master must beat: it scores the sub-policies without any task knowledge.
    Its own RNG is seeded from ``seed``, so a run stays deterministic.
    """

    spec = LearnerSpec("random-choice", ("master",), (gym.spaces.Discrete,),
                       "a uniformly random sub-policy at every macro step (a baseline)", learns=False)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._rng = np.random.default_rng(self.seed)

    def act(self, obs, env_ids, training):
        return self._rng.integers(int(self.action_space.n), size=obs.shape[0]).astype(np.int64), {}

    def use_acting_rng(self, rng: Any) -> Any:
        own, self._rng = self._rng, rng
        return own

    def state(self):
        return {"rng": self._rng.bit_generator.state}

    def load_state(self, state):
        self._rng.bit_generator.state = state["rng"]
