"""The loop the tabular agents share: a gymnasium vector env with one-hot observations, one agent.

An agent has ``act(states) -> actions`` and ``learn(states, actions, rewards, next_states, terminated,
ended)``, one entry per sub-env; ``next_states`` is the true successor (the final observation where an
episode ended, not the reset one), ``ended`` marks the end of an episode (terminated or truncated).
"""
from __future__ import annotations

from typing import Any

import numpy as np


def run(agent: Any, env: Any, steps: int, task: Any = None, seed: int = 0) -> list[float]:
    """``steps`` env steps in all (across sub-envs) from a fresh reset on ``task``; the episode returns."""
    E = env.num_envs
    obs, _ = env.reset(seed=seed, options=None if task is None else {"task": task})
    states = obs.argmax(1)
    ret, returns = np.zeros(E), []
    for _ in range(-(-steps // E)):
        actions = agent.act(states)
        obs, rew, term, trunc, info = env.step(actions)
        ended = term | trunc
        nxt = obs.argmax(1)
        successors = nxt.copy()
        if ended.any():
            finals = info["final_obs"]
            for i in np.flatnonzero(ended):
                successors[i] = np.asarray(finals[i]).argmax()
        agent.learn(states, actions, rew, successors, term, ended)
        ret += rew
        returns += ret[ended].tolist()
        ret[ended] = 0.0
        states = nxt
    return returns
