"""Tabular one-step Actor-Critic (Sutton & Barto, ch. 13.5): a softmax policy over action preferences
θ[s][a] and a state-value critic V[s], both updated every step from the TD error. The flat baseline
Option-Critic is compared against. Tables are plain Python lists (cheaper per element than numpy).
"""
from __future__ import annotations

import math
import random

import numpy as np


class ActorCritic:
    """Defaults follow Option-Critic's Four Rooms experiment (Bacon et al. 2017: critic lr 0.5, actor lr
    0.25, γ 0.99) and, like ``OptionCritic``, a softmax temperature of 1 instead of 0.01 (on two goals,
    2 seeds, 20k steps each: mean return 20.0 at 0.01, 20.8 at 0.1, 42.6 at 1)."""

    def __init__(self, num_states: int, num_actions: int, *, lr_critic: float = 0.5, lr_actor: float = 0.25,
                 temperature: float = 1.0, gamma: float = 0.99, seed: int = 0) -> None:
        if min(lr_critic, lr_actor, temperature) <= 0 or not 0 <= gamma <= 1:
            raise ValueError(f"learning rates and temperature must be > 0 and gamma in [0, 1], got "
                             f"{lr_critic}, {lr_actor}, {temperature}, {gamma}")
        self.lr_critic, self.lr_actor, self.temperature, self.gamma = lr_critic, lr_actor, temperature, gamma
        self.prefs = [[0.0] * num_actions for _ in range(num_states)]
        self.values = [0.0] * num_states
        self.rng = random.Random(seed)

    def probs(self, s: int) -> list[float]:
        z = self.prefs[s]
        top = max(z)
        e = [math.exp((v - top) / self.temperature) for v in z]
        total = sum(e)
        return [v / total for v in e]

    def act(self, states: np.ndarray) -> np.ndarray:
        out = []
        for s in states.tolist():
            u, acc, a = self.rng.random(), 0.0, len(self.prefs[s]) - 1
            for k, pk in enumerate(self.probs(s)):
                acc += pk
                if u < acc:
                    a = k
                    break
            out.append(a)
        return np.array(out, dtype=np.int64)

    def learn(self, states, actions, rewards, next_states, terminated, ended) -> None:
        V = self.values
        for s, a, r, s2, term in zip(states.tolist(), actions.tolist(), rewards.tolist(), next_states.tolist(),
                                     terminated.tolist()):
            delta = (r if term else r + self.gamma * V[s2]) - V[s]  # a time limit still bootstraps
            V[s] += self.lr_critic * delta
            # ∇ log π(a|s) for softmax(θ/τ) is (onehot(a) - π) / τ
            step = self.lr_actor * delta / self.temperature
            pref = self.prefs[s]
            for k, pk in enumerate(self.probs(s)):
                pref[k] += step * ((k == a) - pk)
