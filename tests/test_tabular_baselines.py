"""Option-Critic and Actor-Critic (benchmarks/baselines): each learns a fixed Four Rooms goal on a tiny budget."""
from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import mlsh_envs  # noqa: F401 - registers the env ids

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from baselines.actor_critic import ActorCritic  # noqa: E402
from baselines.option_critic import OptionCritic  # noqa: E402
from baselines.tabular import run  # noqa: E402

GOAL = 68  # two cells from the start, by the wall: the optimal policy gets about 51


@pytest.mark.parametrize("cls", [OptionCritic, ActorCritic])
def test_learns_a_fixed_goal_on_a_tiny_budget(cls):
    env = gym.make_vec("mlsh/FourRooms-v0", num_envs=10)
    agent = cls(104, 4, seed=0)
    first = np.mean(run(agent, env, 1000, task=GOAL, seed=0))
    for i in range(6):
        run(agent, env, 1000, task=GOAL, seed=i + 1)
    last = np.mean(run(agent, env, 2000, task=GOAL, seed=99))
    assert first < 12 and last > 25 and last > 2 * first


def test_random_start_of_a_fresh_agent_and_same_seed_same_run():
    env = gym.make_vec("mlsh/FourRooms-v0", num_envs=4)
    a, b = OptionCritic(104, 4, seed=3), OptionCritic(104, 4, seed=3)
    assert run(a, env, 850, task=GOAL, seed=1) == run(b, env, 850, task=GOAL, seed=1)
    assert a.q_omega == b.q_omega and a.theta == b.theta
    # mid-episode (850 steps over 4 envs), every sub-env runs an option
    assert set(a.option) <= set(range(4))


@pytest.mark.parametrize("cls,kwargs,match", [
    (OptionCritic, {"num_options": 0}, "num_options"), (OptionCritic, {"epsilon": 2.0}, "epsilon"),
    (ActorCritic, {"lr_actor": 0.0}, "learning rates"), (ActorCritic, {"gamma": 1.5}, "gamma")])
def test_bad_settings_raise(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(104, 4, **kwargs)
