"""The optimal-master ceiling: the macro-MDP dynamic programming against brute force over every master
on a tiny random MDP, and against the real Four Rooms env."""
from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

from mlsh_envs import four_rooms


def _brute_force(policies, reward, transitions, start, n, length):
    """Max over every deterministic master (decision index, state) -> sub-policy of its exact return,
    each computed step by step on the joint (state, active sub-policy) distribution."""
    K, S, _ = policies.shape
    decisions = list(range(0, length, n))
    best = -np.inf
    for choice in itertools.product(range(K), repeat=S * len(decisions)):
        table = np.array(choice).reshape(len(decisions), S)
        d = np.zeros(S)
        d[start] = 1.0
        total = 0.0
        joint = None
        for t in range(length):
            if t % n == 0:
                joint = np.zeros((S, K))
                joint[np.arange(S), table[t // n]] = d
            step = np.zeros((S, K))
            for k in range(K):
                chain = np.einsum("sa,sat->st", policies[k], transitions)
                step[:, k] = joint[:, k] @ chain
            joint = step
            d = joint.sum(1)
            total += d @ reward
        best = max(best, total)
    return best


@pytest.mark.parametrize("n,length", [(2, 5), (3, 6), (1, 3)])
def test_optimal_master_matches_brute_force_on_a_tiny_mdp(n, length):
    rng = np.random.default_rng(n * 10 + length)
    S, A, K = 3, 2, 2
    transitions = rng.dirichlet(np.ones(S), size=(S, A))
    policies = rng.dirichlet(np.ones(A), size=(K, S))
    reward = rng.random(S)
    dp = four_rooms.optimal_master_return(policies, reward, transitions, 0, n, length)
    assert dp == pytest.approx(_brute_force(policies, reward, transitions, 0, n, length), rel=1e-9)
    both = four_rooms.optimal_master_return(policies, np.stack([reward, 1 - reward]), transitions, 0, n, length)
    assert both[0] == pytest.approx(dp) and both[1] == pytest.approx(
        _brute_force(policies, 1 - reward, transitions, 0, n, length), rel=1e-9)
    # a master that may switch more often can only do better; one sub-policy fixes the return
    assert four_rooms.optimal_master_return(policies, reward, transitions, 0, 1, length) >= dp - 1e-12
    one = four_rooms.optimal_master_return(policies[:1], reward, transitions, 0, n, length)
    assert one == pytest.approx(four_rooms.optimal_master_return(policies[:1], reward, transitions, 0, length, length))


def test_optimal_master_rejects_bad_policies():
    with pytest.raises(ValueError, match="probabilities"):
        four_rooms.optimal_master_return(np.ones((2, 3, 2)), np.zeros(3), np.ones((3, 2, 3)) / 3, 0, 2, 4)


class _TableSub:
    """A frozen Four Rooms sub-policy that plays action ``table[cell]`` (a stand-in for a learner)."""

    def __init__(self, table):
        self.table = np.asarray(table)

    def act(self, obs, env_ids, training):
        return self.table[obs.argmax(1)], {}


def test_ceiling_of_one_sub_policy_is_its_return_in_the_real_env():
    table = np.random.default_rng(0).integers(4, size=four_rooms.NUM_CELLS)
    table[[62, 71, 80]] = 1  # head down from the hallway into the bottom-right room
    sub = _TableSub(table)
    np.testing.assert_array_equal(four_rooms.sub_policy_probs(sub, samples=3), np.eye(4)[table])
    goal = 80
    (ceiling,) = four_rooms.four_rooms_ceiling([sub], goal, samples=2)
    vec = gym.make_vec("mlsh/FourRooms-v0", num_envs=500)
    obs, _ = vec.reset(seed=0, options={"task": goal})
    total = np.zeros(500)
    for _ in range(100):
        obs, rew, *_ = vec.step(sub.act(obs, None, False)[0])
        total += rew
    assert total.mean() == pytest.approx(ceiling, abs=4 * total.std() / np.sqrt(500) + 1e-9)


def test_ceiling_of_goal_specialists_reaches_the_oracle_and_is_below_it():
    # one sub-policy per paper goal, each the optimal stationary (first-step) policy for its goal
    _, A = four_rooms._solve(100)
    subs = [_TableSub(A[g, 0]) for g in four_rooms.PAPER_GOALS]
    ceilings = four_rooms.four_rooms_ceiling(subs, four_rooms.PAPER_GOALS, samples=1)
    for g, c in zip(four_rooms.PAPER_GOALS, ceilings):
        oracle = four_rooms.oracle_return(g, start=62, goals=(g,))
        assert 0.9 * oracle < c <= oracle + 1e-9
