"""ES: centred ranks, the population's mapping onto env ids, missing partners, learning, numpy only."""
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from mlsh_learners.es import ES, centred_ranks
from mlsh_core.learner import LearnerContext, check_learner_fits
from mlsh_core.views import View

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)


def make(space=gym.spaces.Discrete(4), num_envs=8, seed=0, **config):
    ctx = LearnerContext(role="sub", index=0, num_envs=num_envs, macro_duration=5, warmup=2, joint=1, rollout_steps=40)
    return ES(OBS, space, ctx, config, seed)


def view(obs, actions, rewards, env_ids, extras=None):
    n = len(rewards)
    return View(obs=obs, actions=actions, rewards=np.asarray(rewards, np.float32), next_obs=obs,
                terminated=np.zeros(n, bool), ends=np.ones(n, bool), durations=np.ones(n, np.int64),
                env_ids=np.asarray(env_ids, np.int64), extras=extras or {})


def test_centred_ranks_span_half_and_share_ties():
    np.testing.assert_allclose(centred_ranks(np.array([3.0, 1.0, 2.0])), [0.5, -0.5, 0.0])
    np.testing.assert_allclose(centred_ranks(np.zeros(6)), np.zeros(6))  # no signal, no step
    np.testing.assert_allclose(centred_ranks(np.array([0.0, 0.0, 1.0, 0.0])), [-1 / 6, -1 / 6, 0.5, -1 / 6])


def test_es_is_a_sub_policy_learner_for_discrete_and_box():
    check_learner_fits(ES, "sub", gym.spaces.Box(-1, 1, (2,)))
    with pytest.raises(ValueError, match="'es' cannot be the master"):
        check_learner_fits(ES, "master", gym.spaces.Discrete(3))
    with pytest.raises(ValueError, match="option fitness of learner .es. .sub. must be one of"):
        make(fitness="nope")


def test_env_ids_act_with_antithetic_members_and_warmup_acts_with_the_mean():
    es = make(space=gym.spaces.Box(-np.inf, np.inf, (2,)), hidden_sizes=(), noise_std=0.5)  # linear: out = x W + b
    x = np.random.default_rng(0).normal(size=(1, 3)).astype(np.float32)
    w, b = es.parameters()["w0"], es.parameters()["b0"]
    mean_out = x @ w + b
    np.testing.assert_allclose(es.act(x, np.array([5]), False)[0], mean_out, rtol=1e-5)
    outs = np.concatenate([es.act(x, np.array([e]), True)[0] for e in range(8)])
    np.testing.assert_allclose((outs[0::2] + outs[1::2]) / 2, np.repeat(mean_out, 4, 0), atol=1e-5)  # ± pairs
    assert np.abs(outs[0::2] - outs[1::2]).min() > 1e-3  # each pair perturbs
    assert len({tuple(np.round(o, 5)) for o in outs[0::2]}) == 4  # distinct members
    batch = es.act(np.repeat(x, 8, 0), np.arange(8), True)[0]  # one call, per-row members
    np.testing.assert_allclose(batch, outs, rtol=1e-5, atol=1e-6)


def test_default_is_a_deterministic_linear_policy_and_sampling_is_an_option():
    es = make()  # defaults: hidden_sizes () and argmax actions on Discrete
    assert es.num_params == (3 + 1) * 4 and set(es.parameters()) == {"w0", "b0"}
    x = np.random.default_rng(2).normal(size=(50, 3)).astype(np.float32)
    p = es.parameters()
    np.testing.assert_array_equal(es.act(x, np.zeros(50, np.int64), False)[0], (x @ p["w0"] + p["b0"]).argmax(1))
    sampled = make(stochastic=True, output_init_scale=0.01)  # near-uniform logits: sampling varies
    assert len(set(sampled.act(np.repeat(x[:1], 50, 0), np.zeros(50, np.int64), False)[0].tolist())) > 1


def test_envs_per_member_groups_consecutive_env_ids():
    es = make(num_envs=8, envs_per_member=2)
    assert es.num_pairs == 2
    pair, sign = es.members(np.arange(8))
    np.testing.assert_array_equal(pair, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(sign, [1, 1, -1, -1, 1, 1, -1, -1])
    obs = np.zeros((4, 3), np.float32)  # member + of pair 0 scores the mean of env ids 0 and 1
    out = es.update(view(obs, np.zeros(4, np.int64), [1.0, 0.0, 0.0, 0.0], [0, 1, 2, 3]))
    assert out["pairs"] == 1.0 and out["fitness_max"] == 0.5
    with pytest.raises(ValueError, match="envs_per_member"):
        make(envs_per_member=0)


def test_pairs_missing_a_partner_are_dropped():
    es = make()
    obs = np.zeros((3, 3), np.float32)
    before = es.state()
    out = es.update(view(obs, np.zeros(3, np.int64), [1.0, 2.0, 3.0], [0, 2, 4]))  # only + members
    assert out["pairs"] == 0.0
    np.testing.assert_array_equal(es.state()["mean"], before["mean"])
    assert es.state()["generation_seed"] == before["generation_seed"]  # the same generation acts again
    out = es.update(view(obs, np.zeros(3, np.int64), [1.0, 0.0, 3.0], [0, 1, 4]))  # pair 0 complete, 2 alone
    assert out["pairs"] == 1.0 and not np.array_equal(es.state()["mean"], before["mean"])


def test_segment_fitness_is_mean_reward_per_active_step_episode_fitness_reads_the_env_return():
    es = make()
    obs = np.zeros((4, 3), np.float32)
    ids, fit = es.fitness(view(obs, np.zeros(4, np.int64), [1.0, 0.0, 3.0, 5.0], [0, 0, 1, 1]))
    np.testing.assert_array_equal(ids, [0, 1])
    np.testing.assert_allclose(fit, [0.5, 4.0])
    episode = make(fitness="episode")
    extras = {"env_return": np.array([7.0, 7.0, 2.0, 2.0], np.float32)}
    np.testing.assert_allclose(episode.fitness(view(obs, np.zeros(4, np.int64), [1, 0, 3, 5], [0, 0, 1, 1],
                                                    extras))[1], [7.0, 2.0])
    with pytest.raises(ValueError, match="env_return"):
        episode.fitness(view(obs, np.zeros(4, np.int64), [1, 0, 3, 5], [0, 0, 1, 1]))


def _generation(es, obs, reward_fn, num_envs):
    ids = np.arange(num_envs)
    actions, _ = es.act(np.repeat(obs, num_envs, 0), ids, True)
    es.update(view(np.repeat(obs, num_envs, 0), actions, reward_fn(actions), ids))
    return reward_fn(es.act(obs, np.zeros(1, np.int64), False)[0])[0]


def test_es_climbs_a_box_objective():
    target = np.array([0.6, -0.3], np.float32)
    es = make(space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32), num_envs=40, lr=0.03, noise_std=0.05)
    obs = np.ones((1, 3), np.float32)
    reward = lambda a: -np.square(a - target).sum(axis=1)  # noqa: E731
    first = reward(es.act(obs, np.zeros(1, np.int64), False)[0])[0]
    for _ in range(150):
        last = _generation(es, obs, reward, 40)
    assert first < -0.3 and last > -0.01, (first, last)


def test_es_learns_a_discrete_contextual_choice():
    es = make(space=gym.spaces.Discrete(3), num_envs=60, lr=0.05, noise_std=0.1)
    contexts = np.eye(3, dtype=np.float32)
    correct = np.array([2, 0, 1])
    for _ in range(60):
        ids = np.arange(60)
        obs = contexts[ids % 3]
        actions, _ = es.act(obs, ids, True)
        es.update(view(obs, actions, (actions == correct[ids % 3]).astype(np.float32), ids))
    np.testing.assert_array_equal(es.act(contexts, np.arange(3), False)[0], correct)


def test_resume_restores_the_current_population():
    a = make()
    x = np.random.default_rng(1).normal(size=(8, 3)).astype(np.float32)
    a.update(view(x, np.zeros(8, np.int64), np.arange(8.0), np.arange(8)))
    b = make(seed=9)
    b.load_state(a.state())
    np.testing.assert_array_equal(a.act(x, np.arange(8), True)[0], b.act(x, np.arange(8), True)[0])
    v = view(x, np.zeros(8, np.int64), np.arange(8.0)[::-1], np.arange(8))
    assert a.update(v) == b.update(v)
    np.testing.assert_array_equal(a.state()["mean"], b.state()["mean"])


def test_es_trains_in_the_hierarchy_without_torch():
    code = """
import sys
sys.modules['torch'] = None  # any torch import now fails
from mlsh_core import registry
registry.BUILTIN['mlsh.learners']['random-choice'] = 'mlsh_learners.baseline_masters:RandomChoice'
from mlsh_core.trainer import MetaTrainer, RunConfig
t = MetaTrainer(RunConfig(task='four_rooms', master='random-choice', sub='es', groups=2, envs_per_group=4,
                          rollout_steps=200, warmup=1, joint=2, total_steps=2400, stagger=False))
before = t.subs[0].state()['mean'].copy()
t.train()
print(t.env_steps, any(s.state()['adam_t'] > 0 for s in t.subs),
      'torch' in sys.modules and sys.modules['torch'] is not None)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2400", "True", "False"]  # all steps, some ES step taken, no torch
