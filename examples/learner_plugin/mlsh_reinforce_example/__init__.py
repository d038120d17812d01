"""REINFORCE with a linear softmax policy in numpy: a complete mlsh learner from outside the project.

Either level, Discrete actions. ``update`` computes each row's discounted return-to-go within its
segment (a segment end cuts it, as the view's ``ends`` say; a master's macro transition of N steps is
discounted by gamma^N), subtracts the batch mean as a baseline, and takes one Adam step on
log pi(a|s) * advantage.
"""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from mlsh_core import Learner, LearnerContext, LearnerSpec, View


class Reinforce(Learner):
    spec = LearnerSpec(name="reinforce", roles=("master", "sub"), action_spaces=(gym.spaces.Discrete,),
                       description="REINFORCE, linear softmax policy, numpy (example plugin)")

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        return {"lr": 0.05 if role == "master" else 0.01, "gamma": 0.99}

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, context: LearnerContext,
                 config: Mapping[str, Any], seed: int) -> None:
        super().__init__(observation_space, action_space, context, config, seed)
        self._obs_dim = int(np.prod(observation_space.shape))
        self._n = int(action_space.n)
        self._rng = np.random.default_rng(seed)  # our own RNG: runs are deterministic
        self.w = np.zeros((self._obs_dim + 1, self._n))  # last row: bias
        self._m, self._v, self._t = np.zeros_like(self.w), np.zeros_like(self.w), 0

    def _probs(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(obs, np.float64).reshape(-1, self._obs_dim)
        x = np.hstack([x, np.ones((x.shape[0], 1))])
        logits = x @ self.w
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        return x, p / p.sum(axis=1, keepdims=True)

    def act(self, obs, env_ids, training):
        _, p = self._probs(obs)
        u = self._rng.random(p.shape[0])[:, None]
        actions = np.minimum((p.cumsum(axis=1) < u).sum(axis=1), self._n - 1).astype(np.int64)
        return actions + int(self.action_space.start), {}

    def update(self, view: View) -> dict[str, float]:
        n = len(view)
        if n == 0:
            return {}
        gamma = float(self.config["gamma"])
        returns = np.zeros(n)
        carry = 0.0
        for i in range(n - 1, -1, -1):  # returns-to-go, cut at segment ends and terminations
            if view.ends[i] or view.terminated[i]:
                carry = 0.0
            carry = float(view.rewards[i]) + gamma ** float(view.durations[i]) * carry
            returns[i] = carry
        adv = returns - returns.mean()
        x, p = self._probs(view.obs)
        onehot = np.eye(self._n)[np.asarray(view.actions, np.int64).reshape(n) - int(self.action_space.start)]
        grad = x.T @ ((onehot - p) * adv[:, None]) / n  # gradient of mean log pi(a|s) * advantage
        self._t += 1
        self._m = 0.9 * self._m + 0.1 * grad
        self._v = 0.999 * self._v + 0.001 * grad ** 2
        step = float(self.config["lr"]) * np.sqrt(1 - 0.999 ** self._t) / (1 - 0.9 ** self._t)
        self.w += step * self._m / (np.sqrt(self._v) + 1e-8)
        entropy = float(-(p * np.log(p + 1e-12)).sum(axis=1).mean())
        return {"return_mean": float(returns.mean()), "entropy": entropy}

    def parameters(self) -> dict[str, np.ndarray]:
        return {"w": self.w.copy()}

    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        w = np.asarray(params["w"], np.float64)
        if w.shape != self.w.shape:
            raise ValueError(f"parameter 'w' has shape {w.shape}, expected {self.w.shape}")
        self.w = w.copy()

    def state(self) -> dict[str, Any]:
        return {"w": self.w.copy(), "m": self._m.copy(), "v": self._v.copy(), "t": self._t,
                "rng": self._rng.bit_generator.state}

    def load_state(self, state: Mapping[str, Any]) -> None:
        self.w, self._m, self._v = (np.array(state[k], np.float64) for k in ("w", "m", "v"))
        self._t = int(state["t"])
        self._rng.bit_generator.state = state["rng"]
