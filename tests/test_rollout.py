"""The hierarchical rollout: macro clocks, episode ends inside a macro step, random replacement, autoreset."""
import gymnasium as gym
import numpy as np
import pytest

from conftest import CountEnv, CountTasks, make_learner
from mlsh_core.rollout import collect_rollout


def _run(episode_length=7, terminate_at=None, steps=14, N=3, p=0.0, seed=0):
    env = CountTasks(episode_length=episode_length, terminate_at=terminate_at).make_vec(2)
    master = make_learner("master")
    master.rule = lambda obs, ids: ids % 2  # env 0 -> sub 0, env 1 -> sub 1
    subs = [make_learner(action=0), make_learner(action=2)]
    r = collect_rollout(env, master, subs, task=4, steps=steps, macro_duration=N, rng=np.random.default_rng(seed),
                        env_ids=np.array([10, 11]), random_choice_prob=p)
    return r, master, subs


def test_master_acts_every_n_steps_and_at_each_episode_start():
    r, master, _ = _run(episode_length=7)
    # episode of 7 with N=3: macro starts at 0, 3, 6, then a new episode at 7, 10, 13
    assert np.flatnonzero(r.macro_start[:, 0]).tolist() == [0, 3, 6, 7, 10, 13]
    assert r.truncated[:, 0].nonzero()[0].tolist() == [6, 13]
    np.testing.assert_array_equal(r.sub_choice[:, 0], 0)
    np.testing.assert_array_equal(r.sub_choice[:, 1], 1)
    np.testing.assert_array_equal(r.actions[:, 1], 2)  # sub 1 acts in env 1
    assert r.episode_lengths == [7, 7, 7, 7] and len(r.episode_returns) == 4


def test_episode_that_terminates_inside_a_macro_step_closes_it():
    r, _, _ = _run(episode_length=50, terminate_at=5, steps=10)
    assert r.terminated[:, 0].nonzero()[0].tolist() == [4, 9]
    assert np.flatnonzero(r.macro_start[:, 0]).tolist() == [0, 3, 5, 8]


def test_final_observation_is_the_true_successor_and_reset_obs_follows():
    r, _, _ = _run(episode_length=7)
    np.testing.assert_allclose(r.next_obs[6, 0], [0.07, 4])  # final obs, not the reset one
    np.testing.assert_allclose(r.obs[7, 0], [0.0, 4])  # the task survives autoreset
    np.testing.assert_allclose(r.next_obs[2, 0], r.obs[3, 0])


def test_random_replacement_rate_and_only_at_macro_starts():
    r, _, _ = _run(steps=700, p=0.5, seed=1)
    # env 0's master always says 0 and env 1's 1: a replacement draws any of the K=2 sub-policies, so
    # p/K = 1/4 of the choices differ from the master's, and only where a macro step starts
    changed = r.sub_choice != np.array([0, 1])
    assert 0.18 < changed[r.macro_start].mean() < 0.32
    switched = np.vstack([np.zeros((1, 2), bool), r.sub_choice[1:] != r.sub_choice[:-1]])
    assert not (switched & ~r.macro_start).any()


def test_rollout_is_deterministic_under_the_rng():
    a, _, _ = _run(steps=100, p=0.3, seed=5)
    b, _, _ = _run(steps=100, p=0.3, seed=5)
    np.testing.assert_array_equal(a.sub_choice, b.sub_choice)
    np.testing.assert_array_equal(a.rewards, b.rewards)


def test_next_step_autoreset_is_refused_with_advice():
    env = gym.vector.SyncVectorEnv([CountEnv, CountEnv])  # gymnasium's default NEXT_STEP
    with pytest.raises(ValueError, match="SAME_STEP"):
        collect_rollout(env, make_learner("master"), [make_learner(), make_learner()], task=0, steps=3,
                        macro_duration=3, rng=np.random.default_rng(0), env_ids=np.arange(2))


def test_bootstrap_values_recorded_where_sequences_are_cut():
    env = CountTasks(episode_length=7).make_vec(2)
    r = collect_rollout(env, make_learner("master"), [make_learner(value=3.0), make_learner(value=5.0)], task=0,
                        steps=10, macro_duration=3, rng=np.random.default_rng(0), env_ids=np.arange(2),
                        bootstrap_sub_values=True)
    boot = r.sub_bootstrap_values[:, 0]
    assert np.flatnonzero(~np.isnan(boot)).tolist() == [6, 9]  # time-limit truncation and the rollout's end
    assert boot[6] == 3.0


def test_lockstep_groups_equal_solo_rollouts_and_batch_the_sub_policies():
    from mlsh_core.rollout import RolloutJob, collect_rollouts

    def job(task, seed, ids, train):
        master = make_learner("master")
        master.rule = lambda obs, env_ids: env_ids % 2
        return RolloutJob(CountTasks(episode_length=5).make_vec(2), master, task, np.random.default_rng(seed),
                          np.asarray(ids), random_choice_prob=0.3, train_subs=train)

    subs = [make_learner(action=0), make_learner(action=1)]
    together = collect_rollouts([job(1, 0, [0, 1], True), job(2, 1, [2, 3], False)], subs, steps=12, macro_duration=3)
    calls = sum(s.calls for s in subs)
    solo = [collect_rollouts([job(1, 0, [0, 1], True)], subs, steps=12, macro_duration=3)[0],
            collect_rollouts([job(2, 1, [2, 3], False)], subs, steps=12, macro_duration=3)[0]]
    for a, b in zip(together, solo):
        for name in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated", "sub_choice", "macro_start"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.episode_returns == b.episode_returns
    assert calls == sum(s.calls for s in subs) - calls  # flags differ: no batching possible, same calls
    # groups with the same flag share one call per sub-policy and step, instead of one per group
    before = sum(s.calls for s in subs)
    collect_rollouts([job(1, 0, [0, 1], True), job(2, 1, [2, 3], True)], subs, steps=12, macro_duration=3)
    assert sum(s.calls for s in subs) - before <= 12 * 2


def test_a_sub_policy_whose_act_ignores_training_acts_once_per_step_for_all_groups(monkeypatch):
    import dataclasses

    from conftest import ScriptedLearner
    from mlsh_core.rollout import RolloutJob, collect_rollouts

    def job(task, seed, ids, train):
        master = make_learner("master")
        master.rule = lambda obs, env_ids: np.zeros(len(env_ids), np.int64)  # everything to sub-policy 0
        return RolloutJob(CountTasks(episode_length=5).make_vec(2), master, task, np.random.default_rng(seed),
                          np.asarray(ids), train_subs=train)

    sub = make_learner(action=0)
    flags = []
    act = sub.act

    def recording_act(obs, ids, training):
        flags.append((len(ids), training))
        return act(obs, ids, training)
    sub.act = recording_act
    collect_rollouts([job(1, 0, [0, 1], True), job(2, 1, [2, 3], False)], [sub], steps=6, macro_duration=3)
    assert flags == [(2, False), (2, True)] * 6  # the default: one call per flag
    monkeypatch.setattr(ScriptedLearner, "spec", dataclasses.replace(ScriptedLearner.spec, act_reads_training=False))
    flags.clear()
    collect_rollouts([job(1, 0, [0, 1], True), job(2, 1, [2, 3], False)], [sub], steps=6, macro_duration=3)
    assert flags == [(4, True)] * 6  # one call over both groups' rows, training since one group trains


@pytest.mark.parametrize("learner", [pytest.param("ppo-torch", marks=pytest.mark.torch),
                                     pytest.param("ppo-jax", marks=pytest.mark.jax)])
def test_ppo_acts_the_same_whether_or_not_training_groups_share_its_call(monkeypatch, learner):
    import dataclasses

    from mlsh_core import registry
    from mlsh_core.learner import LearnerContext
    from mlsh_core.rollout import RolloutJob, collect_rollouts

    pytest.importorskip("torch" if learner == "ppo-torch" else "jax")
    cls = registry.load_learner(learner)
    assert not cls.spec.act_reads_training
    space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def run():
        ctx = LearnerContext(role="sub", index=0, num_envs=6, macro_duration=3, warmup=1, joint=1, rollout_steps=30)
        subs = [cls(space, gym.spaces.Discrete(3), dataclasses.replace(ctx, index=k), {}, seed=k) for k in range(2)]
        jobs = []
        for g, train in enumerate((True, False, True)):
            master = make_learner("master")
            master.rule = lambda obs, env_ids: env_ids % 2
            jobs.append(RolloutJob(CountTasks(episode_length=5).make_vec(2), master, g, np.random.default_rng(g),
                                   np.arange(2) + 2 * g, random_choice_prob=0.5, train_subs=train,
                                   sub_rngs=[], stream_seed=g))
        return collect_rollouts(jobs, subs, steps=15, macro_duration=3)

    merged = run()
    monkeypatch.setattr(cls, "spec", dataclasses.replace(cls.spec, act_reads_training=True))
    split = run()
    for a, b in zip(merged, split):
        for name in ("actions", "sub_choice", "rewards", "obs"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.sub_extras.keys() == b.sub_extras.keys()
        for key in a.sub_extras:
            np.testing.assert_array_equal(a.sub_extras[key], b.sub_extras[key], err_msg=key)
