"""Re-views of hand-built rollouts: macro sums, the sub-policy split, episode ends, bootstraps, GAE."""
import numpy as np
import pytest

from conftest import CountTasks, make_learner
from mlsh_core.rollout import Rollout, collect_rollout
from mlsh_core.views import gae, master_view, rollout_advantages, sub_policy_views


def _rollout(T=6, E=1, choice=None, starts=None, rewards=None, terminated=None, truncated=None, extras=None):
    obs = np.arange(T * E, dtype=np.float32).reshape(T, E, 1)
    return Rollout(obs=obs, actions=np.zeros((T, E), np.int64),
                   rewards=np.asarray(rewards, np.float32).reshape(T, E),
                   next_obs=obs + 100, terminated=np.asarray(terminated or [0] * T * E, bool).reshape(T, E),
                   truncated=np.asarray(truncated or [0] * T * E, bool).reshape(T, E),
                   sub_choice=np.asarray(choice, np.int64).reshape(T, E),
                   macro_start=np.asarray(starts, bool).reshape(T, E), env_ids=np.arange(E), num_subs=2,
                   sub_extras=extras or {})


def test_master_view_sums_rewards_per_macro_step_and_ends_at_episode_and_rollout_end():
    # N=3; the episode is truncated at t=4 (inside the second macro step), a new macro starts at t=5
    r = _rollout(choice=[0, 0, 0, 1, 1, 0], starts=[1, 0, 0, 1, 0, 1], rewards=[1, 2, 3, 4, 5, 6],
                 truncated=[0, 0, 0, 0, 1, 0])
    v = master_view(r)
    np.testing.assert_array_equal(v.rewards, [6, 9, 6])
    np.testing.assert_array_equal(v.actions, [0, 1, 0])
    np.testing.assert_array_equal(v.obs[:, 0], [0, 3, 5])
    np.testing.assert_array_equal(v.next_obs[:, 0], [102, 104, 105])  # the obs after each macro's last step
    np.testing.assert_array_equal(v.durations, [3, 2, 1])
    np.testing.assert_array_equal(v.ends, [False, True, True])  # episode end, rollout end
    np.testing.assert_array_equal(v.terminated, [False, False, False])


def test_master_view_terminated_inside_macro_and_multiple_envs_stay_separate():
    T, E = 4, 2  # env 0: macros at 0 and 2; env 1 terminates at t=1, restarts at t=2
    r = _rollout(T, E, choice=[[0, 1], [0, 1], [1, 0], [1, 0]], starts=[[1, 1], [0, 0], [1, 1], [0, 0]],
                 rewards=[[1, 10], [2, 20], [3, 30], [4, 40]], terminated=[[0, 0], [0, 1], [0, 0], [0, 0]])
    v = master_view(r)
    np.testing.assert_array_equal(v.env_ids, [0, 0, 1, 1])
    np.testing.assert_array_equal(v.rewards, [3, 7, 30, 70])
    np.testing.assert_array_equal(v.terminated, [False, False, True, False])
    np.testing.assert_array_equal(v.ends, [False, True, True, True])


def test_sub_policy_views_split_by_active_sub_and_cut_at_switches():
    r = _rollout(choice=[0, 0, 1, 1, 0, 0], starts=[1, 0, 1, 0, 1, 0], rewards=[1, 2, 3, 4, 5, 6],
                 truncated=[0, 0, 0, 0, 0, 0])
    v0, v1 = sub_policy_views(r)
    np.testing.assert_array_equal(v0.rewards, [1, 2, 5, 6])
    np.testing.assert_array_equal(v1.rewards, [3, 4])
    np.testing.assert_array_equal(v0.ends, [False, True, False, True])
    np.testing.assert_array_equal(v1.ends, [False, True])
    np.testing.assert_array_equal(v0.obs[:, 0], [0, 1, 4, 5])  # each sees exactly its own steps
    np.testing.assert_array_equal(v1.obs[:, 0], [2, 3])
    assert (v0.durations == 1).all()


def test_same_sub_chosen_twice_is_one_segment():
    r = _rollout(choice=[1, 1, 1, 1, 1, 1], starts=[1, 0, 0, 1, 0, 0], rewards=[1] * 6)
    v0, v1 = sub_policy_views(r)
    assert len(v0) == 0
    np.testing.assert_array_equal(v1.ends, [0, 0, 0, 0, 0, 1])


def _gae_loop(r, v, nv, term, ends, gamma, lam):
    """Direct transcription of the GAE definition per segment."""
    n, adv = len(r), np.zeros(len(r))
    for i in range(n):
        total, coef, j = 0.0, 1.0, i
        while True:
            delta = r[j] + gamma * nv[j] * (1 - term[j]) - v[j]
            total += coef * delta
            if ends[j] or term[j] or j == n - 1:
                break
            coef *= gamma * lam
            j += 1
        adv[i] = total
    return adv


def test_gae_matches_direct_definition():
    rng = np.random.default_rng(0)
    n = 50
    r, v, nv = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    term, ends = rng.random(n) < 0.1, rng.random(n) < 0.2
    ends[-1] = True
    np.testing.assert_allclose(gae(r, v, nv, term, ends, 0.9, 0.8), _gae_loop(r, v, nv, term, ends, 0.9, 0.8),
                               rtol=1e-5, atol=1e-5)


def test_gae_bootstraps_truncation_but_not_termination():
    r = np.array([1.0, 1.0])
    adv_trunc = gae(r, np.zeros(2), np.array([0.0, 10.0]), np.array([False, False]), np.array([False, True]), 0.5, 1.0)
    adv_term = gae(r, np.zeros(2), np.array([0.0, 10.0]), np.array([False, True]), np.array([False, True]), 0.5, 1.0)
    np.testing.assert_allclose(adv_trunc, [1 + 0.5 * (1 + 5), 1 + 5])
    np.testing.assert_allclose(adv_term, [1.5, 1.0])


def test_advantages_across_switches_run_through_the_whole_rollout():
    T = 4
    values = np.array([1, 2, 3, 4], np.float32).reshape(T, 1)
    r = _rollout(T, 1, choice=[0, 0, 1, 1], starts=[1, 0, 1, 0], rewards=[1, 1, 1, 1], extras={"value": values})
    r.sub_bootstrap_values = np.array([np.nan, np.nan, np.nan, 5.0], np.float32).reshape(T, 1)
    adv, ret = rollout_advantages(r, gamma=1.0, lam=1.0)
    # lambda=1, gamma=1: advantage = sum of remaining rewards + bootstrap - value
    np.testing.assert_allclose(adv[:, 0], [4 + 5 - 1, 3 + 5 - 2, 2 + 5 - 3, 1 + 5 - 4])
    v0, v1 = sub_policy_views(r, "across", gamma=1.0, lam=1.0)
    np.testing.assert_allclose(v0.extras["advantages"], [8, 6])
    np.testing.assert_allclose(v1.extras["returns"], [7, 6])
    with pytest.raises(ValueError, match="switch_mode"):
        sub_policy_views(r, "sideways")


def test_views_of_a_real_rollout_cover_every_step_once():
    env = CountTasks().make_vec(2)
    master, subs = make_learner("master", None), [make_learner(), make_learner(action=2)]
    master.rule = lambda obs, ids: (obs[:, 0] * 100).astype(int) % 2
    r = collect_rollout(env, master, subs, task=3, steps=20, macro_duration=3, rng=np.random.default_rng(0),
                        env_ids=np.array([0, 1]))
    v0, v1 = sub_policy_views(r)
    assert len(v0) + len(v1) == r.steps
    mv = master_view(r)
    np.testing.assert_allclose(mv.rewards.sum(), r.rewards.sum(), rtol=1e-6)
    assert mv.durations.sum() == r.steps
    assert (mv.durations <= 3).all()


def test_relative_master_rewards_take_each_sub_policys_mean_rate_over_all_views():
    from mlsh_core.views import View, relative_master_rewards

    def view(actions, rewards, durations):
        n = len(actions)
        return View(obs=np.zeros((n, 1)), actions=np.array(actions), rewards=np.array(rewards, np.float32),
                    next_obs=np.zeros((n, 1)), terminated=np.zeros(n, bool), ends=np.ones(n, bool),
                    durations=np.array(durations), env_ids=np.zeros(n, np.int64))

    # sub-policy 0 earns 1 per step on the first task and 3 on the second: rate 2; sub-policy 1: 0.5 per step
    a, b = view([0, 1, 0], [10.0, 5.0, 5.0], [10, 10, 5]), view([0], [30.0], [10])
    ra, rb = relative_master_rewards([a, b], num_subs=3)
    rate0 = (10 + 5 + 30) / 25
    np.testing.assert_allclose(ra.rewards, [10 - 10 * rate0, 0.0, 5 - 5 * rate0], rtol=1e-6)
    np.testing.assert_allclose(rb.rewards, [30 - 10 * rate0], rtol=1e-6)
    assert ra.rewards.dtype == np.float32 and a.rewards[0] == 10.0  # the input views are not changed
    np.testing.assert_array_equal(ra.actions, a.actions)
    # a sub-policy better everywhere by the same margin gains nothing: both tasks' choices score alike
    c, d = view([0, 1], [20.0, 10.0], [10, 10]), view([0, 1], [40.0, 30.0], [10, 10])
    rc, rd = relative_master_rewards([c, d], num_subs=2)
    assert rc.rewards[0] - rc.rewards[1] == pytest.approx(0.0) and rd.rewards[0] - rd.rewards[1] == pytest.approx(0.0)
