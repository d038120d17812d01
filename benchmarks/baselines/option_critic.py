"""Tabular Option-Critic (Bacon, Harb & Precup 2017, Algorithm 1), as in its Four Rooms experiment.

Options ω each have a softmax intra-option policy π_ω(a|s) ∝ exp(θ[ω][s][a] / τ) and a sigmoid
termination β_ω(s) = σ(ϑ[ω][s]); the policy over options is ε-greedy in Q_Ω. Every step:
- critic, intra-option Q-learning: with U(s', ω) = (1 - β_ω(s')) Q_Ω(s', ω) + β_ω(s') max_ω' Q_Ω(s', ω'),
  the target r + γ U(s', ω) moves both Q_U(s, ω, a) and Q_Ω(s, ω);
- intra-option policy gradient: θ[ω][s] += α_θ ∇log π_ω(a|s) (Q_U(s, ω, a) - Q_Ω(s, ω)) (the baseline);
- termination gradient: ϑ[ω][s'] -= α_ϑ ∂β_ω(s')/∂ϑ (Q_Ω(s', ω) - max_ω' Q_Ω(s', ω') + ξ);
- the option ends with probability β_ω(s') and a new one is picked ε-greedily at s'.
Each sub-env of a vector env runs its own option; all share the tables, updated env by env. The
tables are plain Python lists: per-element numpy access would cost more than the arithmetic.
"""
from __future__ import annotations

import math
import random

import numpy as np


class OptionCritic:
    """Defaults are the paper's Four Rooms ones (4 options, critic lr 0.5, intra-option and termination lr
    0.25, ε 0.01, γ 0.99, termination margin ξ 0) except the softmax temperature: 1 instead of 0.01. With
    MLSH's reward (1 on every step in the goal, values up to about 50) 0.01 makes the first updates
    greedy; on two goals, 2 seeds, 20k steps each, the mean return was 23.4 at 0.01, 36.1 at 0.1, 36.6 at 1."""

    def __init__(self, num_states: int, num_actions: int, *, num_options: int = 4, lr_critic: float = 0.5,
                 lr_intra: float = 0.25, lr_term: float = 0.25, epsilon: float = 0.01, temperature: float = 1.0,
                 gamma: float = 0.99, margin: float = 0.0, seed: int = 0) -> None:
        if num_options < 1 or min(lr_critic, lr_intra, lr_term, temperature) <= 0 or not 0 <= epsilon <= 1:
            raise ValueError(f"need num_options >= 1, positive learning rates and temperature, epsilon in [0, 1]; "
                             f"got {num_options}, {lr_critic}, {lr_intra}, {lr_term}, {temperature}, {epsilon}")
        self.lr_critic, self.lr_intra, self.lr_term = lr_critic, lr_intra, lr_term
        self.epsilon, self.temperature, self.gamma, self.margin = epsilon, temperature, gamma, margin
        self.num_options, self.num_actions = num_options, num_actions
        self.q_omega = [[0.0] * num_options for _ in range(num_states)]
        self.q_u = [[[0.0] * num_actions for _ in range(num_options)] for _ in range(num_states)]
        self.theta = [[[0.0] * num_actions for _ in range(num_states)] for _ in range(num_options)]
        self.vartheta = [[0.0] * num_states for _ in range(num_options)]
        self.rng = random.Random(seed)
        self.option: list[int] = []  # per sub-env; -1: pick one at the next act

    def pi(self, w: int, s: int) -> list[float]:
        z = self.theta[w][s]
        top = max(z)
        e = [math.exp((v - top) / self.temperature) for v in z]
        total = sum(e)
        return [v / total for v in e]

    def beta(self, w: int, s: int) -> float:
        return 1.0 / (1.0 + math.exp(-self.vartheta[w][s]))

    def choose_option(self, s: int) -> int:
        if self.rng.random() < self.epsilon:
            return self.rng.randrange(self.num_options)
        q = self.q_omega[s]
        top = max(q)
        return self.rng.choice([w for w, v in enumerate(q) if v == top])  # ties broken at random

    def _sample(self, p: list[float]) -> int:
        u, acc = self.rng.random(), 0.0
        for a, pa in enumerate(p):
            acc += pa
            if u < acc:
                return a
        return len(p) - 1

    def act(self, states: np.ndarray) -> np.ndarray:
        states = [int(s) for s in states]
        if len(self.option) != len(states):
            self.option = [-1] * len(states)
        for i, s in enumerate(states):
            if self.option[i] < 0:
                self.option[i] = self.choose_option(s)
        return np.array([self._sample(self.pi(w, s)) for w, s in zip(self.option, states)], dtype=np.int64)

    def learn(self, states, actions, rewards, next_states, terminated, ended) -> None:
        rows = zip(states.tolist(), actions.tolist(), rewards.tolist(), next_states.tolist(), terminated.tolist(),
                   ended.tolist())
        for i, (s, a, r, s2, term, end) in enumerate(rows):
            w = self.option[i]
            b = self.beta(w, s2)
            q2 = self.q_omega[s2]
            best2 = max(q2)
            target = r if term else r + self.gamma * ((1.0 - b) * q2[w] + b * best2)  # a time limit bootstraps
            qo, qu = self.q_omega[s], self.q_u[s][w]
            qo[w] += self.lr_critic * (target - qo[w])
            qu[a] += self.lr_critic * (target - qu[a])
            # ∇ log π_ω(a|s) for softmax(θ/τ) is (onehot(a) - π) / τ
            step = self.lr_intra * (qu[a] - qo[w]) / self.temperature
            th = self.theta[w][s]
            for k, pk in enumerate(self.pi(w, s)):
                th[k] += step * ((k == a) - pk)
            if not term:
                self.vartheta[w][s2] -= self.lr_term * b * (1.0 - b) * (q2[w] - best2 + self.margin)
            if end:
                self.option[i] = -1  # a new episode picks a new option at its first state
            elif self.rng.random() < self.beta(w, s2):
                self.option[i] = self.choose_option(s2)
