"""PPOTorch: protocol conformance, numpy/torch parity, determinism, state round trips, learning sanity."""
from __future__ import annotations

import copy
import dataclasses
import json
import time

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import mlsh_backends.torch as bt  # noqa: E402
import mlsh_learners.ppo_torch as ppo_module  # noqa: E402
from mlsh_learners.ppo_torch import PPOTorch  # noqa: E402
from mlsh_core.learner import Learner, LearnerContext, check_learner_fits  # noqa: E402
from mlsh_core.views import View, gae  # noqa: E402

OBS_SPACE = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)


def make(role: str = "master", action_space: gym.Space = gym.spaces.Discrete(5), config: dict | None = None,
         seed: int = 0, obs_space: gym.Space = OBS_SPACE) -> PPOTorch:
    ctx = LearnerContext(role=role, index=0, num_envs=8, macro_duration=10, warmup=9, joint=1, rollout_steps=2000)
    return PPOTorch(obs_space, action_space, ctx, config or {}, seed)


def make_view(obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, *, next_obs: np.ndarray | None = None,
              terminated: np.ndarray | None = None, ends: np.ndarray | None = None,
              extras: dict | None = None) -> View:
    n = len(rewards)
    return View(obs=obs, actions=actions, rewards=np.asarray(rewards, dtype=np.float32),
                next_obs=obs if next_obs is None else next_obs,
                terminated=np.ones(n, bool) if terminated is None else terminated,
                ends=np.ones(n, bool) if ends is None else ends, durations=np.ones(n, np.int64),
                env_ids=np.zeros(n, np.int64), extras=extras or {})


def random_view(learner: PPOTorch, n: int = 100, seed: int = 1, obs_dim: int = 6) -> View:
    """A multi-step view (segments of 10, some terminated) from the learner's own actions."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(2.0, 3.0, (n, obs_dim)).astype(np.float32)
    actions, _ = learner.act(obs, np.zeros(n, np.int64), True)
    ends = np.zeros(n, bool)
    ends[9::10] = True
    terminated = ends & (rng.random(n) < 0.5)
    return make_view(obs, actions, rng.random(n), next_obs=np.roll(obs, -1, axis=0), terminated=terminated, ends=ends)


def torch_forward(learner: PPOTorch, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        x = torch.as_tensor(learner.normalize(obs))
        return learner.policy(x).numpy(), learner.value(x).squeeze(-1).numpy()


def assert_same_arrays(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# ---------------------------------------------------------------------------------------------- protocol

def test_spec_and_protocol() -> None:
    assert issubclass(PPOTorch, Learner)
    assert PPOTorch.spec.name == "ppo-torch"
    assert PPOTorch.spec.roles == ("master", "sub")
    for role in ("master", "sub"):
        check_learner_fits(PPOTorch, role, gym.spaces.Discrete(3))
        check_learner_fits(PPOTorch, role, gym.spaces.Box(-1, 1, (2,)))
    with pytest.raises(ValueError):
        check_learner_fits(PPOTorch, "sub", gym.spaces.MultiBinary(3))


def test_default_config_follows_the_paper() -> None:
    master, sub = PPOTorch.default_config("master"), PPOTorch.default_config("sub")
    assert master["lr"] == 0.01 and master["minibatch_size"] == 64
    assert sub["lr"] == 3e-4 and sub["minibatch_size"] == 0 and sub["num_minibatches"] == 15
    for cfg in (master, sub):
        got = (cfg["clip_coef"], cfg["epochs"], cfg["ent_coef"], cfg["gamma"], cfg["lam"])
        assert got == (0.2, 10, 0.0, 0.99, 0.98)
        assert cfg["clip_vloss"] and cfg["obs_clip"] == 5.0
        assert tuple(cfg["hidden_sizes"]) == (64, 64)
    assert sub["normalize_obs"] and not master["normalize_obs"]  # a fresh master commits faster unnormalised
    assert master["policy_init_gain"] == sub["policy_init_gain"] == "auto"


def test_auto_policy_head_gain_by_role_and_action_space() -> None:
    from mlsh_backends.common import policy_head_gain

    discrete, box = gym.spaces.Discrete(5), gym.spaces.Box(-1, 1, (8,))
    assert policy_head_gain("auto", "sub", discrete) == 1.0  # distinct Discrete sub-policies at the start
    assert policy_head_gain("auto", "sub", box) == 0.01  # Gaussian sub-policies: the usual near-zero mean
    assert policy_head_gain("auto", "master", discrete) == 0.01
    assert policy_head_gain(0.5, "sub", box) == 0.5


def test_policy_init_gain_sets_the_spread_of_initial_action_preferences() -> None:
    obs = np.random.default_rng(0).normal(size=(256, 6)).astype(np.float32)
    spreads = []
    for gain in (0.01, 1.0):
        pi = make(config={"policy_init_gain": gain})
        logits = pi.policy(torch.as_tensor(pi.normalize(obs)))
        spreads.append(float(logits.detach().std()))
    assert spreads[1] > 20 * spreads[0]


def test_unknown_or_bad_config_raises() -> None:
    with pytest.raises(ValueError, match="unknown option"):
        make(config={"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="adv_norm"):
        make(config={"adv_norm": "sometimes"})
    with pytest.raises(ValueError, match="Box observation"):
        make(obs_space=gym.spaces.Discrete(4))


# ---------------------------------------------------------------------------------------------- acting

@pytest.mark.parametrize("n", [1, 5, 16, 17, 40])
def test_numpy_act_matches_torch_forward_discrete(n: int) -> None:
    learner = make()
    learner.update(random_view(learner, 64))  # a non-trivial normaliser and trained weights
    obs = np.random.default_rng(2).normal(2.0, 3.0, (n, 6)).astype(np.float32)
    logits, values = torch_forward(learner, obs)
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = learner.state()["numpy_rng"]
    actions, extras = learner.act(obs, np.zeros(n, np.int64), True)
    assert actions.dtype == np.int64 and actions.shape == (n,)
    assert extras["value"].dtype == np.float32
    np.testing.assert_allclose(extras["value"], values, rtol=1e-5, atol=1e-5)
    cdf = np.cumsum(torch.softmax(torch.as_tensor(logits, dtype=torch.float64), -1).numpy(), axis=1)
    expected = (cdf < rng.random((n, 1))).sum(1)
    np.testing.assert_array_equal(actions, expected)


@pytest.mark.parametrize("n", [1, 40])
def test_numpy_act_matches_torch_forward_box(n: int) -> None:
    learner = make("sub", gym.spaces.Box(-1, 1, (3,), np.float64), config={"init_log_std": -0.5})
    obs = np.random.default_rng(2).normal(size=(n, 6)).astype(np.float32)
    mean, values = torch_forward(learner, obs)
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = learner.state()["numpy_rng"]
    actions, extras = learner.act(obs, np.zeros(n, np.int64), False)
    assert actions.dtype == np.float32 and actions.shape == (n, 3)
    expected = mean + np.exp(-0.5) * rng.standard_normal((n, 3), dtype=np.float32)
    np.testing.assert_allclose(actions, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(extras["value"], values, rtol=1e-5, atol=1e-5)


def test_backend_numpy_forward_and_stacking_match_torch() -> None:
    gen = bt.make_generator(3)
    a, b = bt.mlp([4, 32, 32, 3], out_gain=0.01, generator=gen), bt.mlp([4, 32, 32, 1], generator=gen)
    x = np.random.default_rng(0).normal(size=(7, 4)).astype(np.float32)
    with torch.no_grad():
        ta, tb = a(torch.as_tensor(x)).numpy(), b(torch.as_tensor(x)).numpy()
    la, lb = bt.mlp_numpy_layers(a), bt.mlp_numpy_layers(b)
    np.testing.assert_allclose(bt.numpy_mlp_forward(la, x), ta, atol=1e-6)
    np.testing.assert_allclose(bt.numpy_mlp_forward(bt.stack_mlps_numpy(la, lb), x), np.hstack([ta, tb]), atol=1e-6)
    w = a[0].weight.detach().numpy()  # orthogonal rows, gain sqrt(2)
    np.testing.assert_allclose(w.T @ w, 2.0 * np.eye(4), atol=1e-5)


def test_discrete_with_nonzero_start_and_multidim_obs() -> None:
    obs_space = gym.spaces.Box(-1, 1, (2, 3), np.float32)
    learner = make(action_space=gym.spaces.Discrete(3, start=1), obs_space=obs_space)
    obs = np.random.default_rng(0).uniform(-1, 1, (50, 2, 3)).astype(np.float32)
    actions, _ = learner.act(obs, np.zeros(50, np.int64), True)
    assert set(actions.tolist()) <= {1, 2, 3} and len(set(actions.tolist())) > 1
    stats = learner.update(make_view(obs, actions, (actions == 2).astype(np.float32)))
    assert np.isfinite(stats["policy_loss"])


# ---------------------------------------------------------------------------------------------- determinism

def test_same_seed_same_learner_and_global_rngs_untouched() -> None:
    torch_state, numpy_state = torch.get_rng_state(), np.random.get_state()
    a, b, c = make(seed=7), make(seed=7), make(seed=8)
    assert_same_arrays(a.parameters(), b.parameters())
    assert not np.array_equal(a.parameters()["policy.0.weight"], c.parameters()["policy.0.weight"])
    obs = np.random.default_rng(0).normal(size=(20, 6)).astype(np.float32)
    for _ in range(3):
        (xa, ea), (xb, eb) = a.act(obs, np.zeros(20, np.int64), True), b.act(obs, np.zeros(20, np.int64), True)
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(ea["value"], eb["value"])
    assert a.update(random_view(a)) == b.update(random_view(b))
    assert_same_arrays(a.parameters(), b.parameters())
    assert torch.equal(torch.get_rng_state(), torch_state)
    new_numpy_state = np.random.get_state()
    assert new_numpy_state[0] == numpy_state[0] and np.array_equal(new_numpy_state[1], numpy_state[1])


def test_parameters_round_trip() -> None:
    a, b = make("sub", gym.spaces.Box(-1, 1, (2,)), seed=1), make("sub", gym.spaces.Box(-1, 1, (2,)), seed=2)
    a.update(random_view(a))
    params = a.parameters()
    assert "log_std" in params and all(v.dtype == np.float32 for v in params.values())
    b.load_parameters(params)
    assert_same_arrays(b.parameters(), params)
    params["log_std"][:] = 99.0  # the returned arrays are copies
    assert not np.any(a.parameters()["log_std"] == 99.0)
    obs = np.random.default_rng(0).normal(size=(4, 6)).astype(np.float32)
    b.load_state({**b.state(), "obs_rms": a.state()["obs_rms"]})  # same normaliser: acting must agree
    values_a, values_b = a.act(obs, np.zeros(4), False)[1]["value"], b.act(obs, np.zeros(4), False)[1]["value"]
    np.testing.assert_array_equal(values_a, values_b)
    with pytest.raises(ValueError, match="missing"):
        b.load_parameters({k: v for k, v in a.parameters().items() if k != "log_std"})
    bad = a.parameters()
    bad["policy.0.weight"] = bad["policy.0.weight"][:, :3]
    with pytest.raises(ValueError, match="shape"):
        b.load_parameters(bad)


def _walk_leaves(tree, path=""):
    if isinstance(tree, dict):
        for k, v in tree.items():
            assert isinstance(k, str), f"non-string key at {path}"
            yield from _walk_leaves(v, f"{path}/{k}")
    else:
        yield path, tree


@pytest.mark.parametrize("action_space", [gym.spaces.Discrete(5), gym.spaces.Box(-1, 1, (2,))])
def test_state_round_trip_continues_identically(action_space: gym.Space) -> None:
    a, b = make("sub", action_space, seed=3), make("sub", action_space, seed=4)
    for i in range(2):
        a.update(random_view(a, seed=10 + i))
    state = a.state()
    for path, leaf in _walk_leaves(state):
        assert isinstance(leaf, np.ndarray) or json.dumps(leaf), path
    b.load_state(state)
    obs = np.random.default_rng(5).normal(size=(30, 6)).astype(np.float32)
    for _ in range(2):
        (xa, ea), (xb, eb) = a.act(obs, np.zeros(30), True), b.act(obs, np.zeros(30), True)
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(ea["value"], eb["value"])
        view = random_view(a, seed=20)
        random_view(b, seed=20)  # keep b's acting RNG in step with a's
        assert a.update(view) == b.update(view)
        assert_same_arrays(a.parameters(), b.parameters())
    # the state is a snapshot, not a live alias
    state["parameters"]["value.0.bias"][:] = 5.0
    assert not np.any(a.parameters()["value.0.bias"] == 5.0)


# ---------------------------------------------------------------------------------------------- update

def test_empty_view_changes_nothing() -> None:
    learner = make()
    before = learner.state()
    empty = make_view(np.zeros((0, 6), np.float32), np.zeros(0, np.int64), np.zeros(0))
    assert learner.update(empty) == {}
    after = learner.state()
    assert_same_arrays(before["parameters"], after["parameters"])
    np.testing.assert_array_equal(before["torch_rng"], after["torch_rng"])
    assert before["obs_rms"]["count"] == after["obs_rms"]["count"]


def test_update_returns_the_diagnostics() -> None:
    learner = make()
    stats = learner.update(random_view(learner))
    assert set(stats) == {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance"}
    assert all(isinstance(v, float) and np.isfinite(v) for v in stats.values())


def test_gae_runs_on_recomputed_values_after_the_normaliser_update(monkeypatch) -> None:
    learner = make()
    view = random_view(learner, 50)
    seen = {}

    def spy(rewards, values, next_values, terminated, ends, gamma, lam):
        seen.update(values=values, next_values=next_values, gamma=gamma, lam=lam)
        return gae(rewards, values, next_values, terminated, ends, gamma, lam)

    from mlsh_learners import ppo_common

    monkeypatch.setattr(ppo_common, "gae", spy)
    probe = make()  # same seed: same weights; its normaliser updated the way update() must do it first
    probe.obs_rms.update(view.obs)
    _, values = torch_forward(probe, view.obs)
    _, next_values = torch_forward(probe, view.next_obs)
    learner.update(view)
    np.testing.assert_allclose(seen["values"], values, atol=1e-6)
    np.testing.assert_allclose(seen["next_values"], next_values, atol=1e-6)
    assert (seen["gamma"], seen["lam"]) == (0.99, 0.98)


def test_act_time_extras_are_not_trusted() -> None:
    """The executed action's log-prob and value are recomputed (the core may swap a master's choice)."""
    a, b = make(seed=5), make(seed=5)
    view = random_view(a)
    random_view(b)
    n = len(view)
    lying = make_view(view.obs, view.actions, view.rewards, next_obs=view.next_obs, terminated=view.terminated,
                      ends=view.ends, extras={"value": np.full(n, 100.0, np.float32),
                                              "log_prob": np.zeros(n, np.float32)})
    assert a.update(view) == b.update(lying)
    assert_same_arrays(a.parameters(), b.parameters())


def test_given_advantages_and_returns_are_used() -> None:
    n = 200
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 6)).astype(np.float32)
    actions = rng.integers(0, 2, n)
    advantages = np.where(actions == 1, 1.0, -1.0).astype(np.float32)
    extras = {"advantages": advantages, "returns": np.zeros(n, np.float32)}
    a, b, c = make(action_space=gym.spaces.Discrete(2)), make(action_space=gym.spaces.Discrete(2)), \
        make(action_space=gym.spaces.Discrete(2))
    # the rewards say action 0 is right, the given advantages say action 1: the advantages must win
    rewards = (actions == 0).astype(np.float32)
    a.update(make_view(obs, actions, rewards, extras=extras))
    b.update(make_view(obs, actions, 1 - rewards, extras=extras))  # rewards are ignored when advantages are given
    c.update(make_view(obs, actions, rewards))
    assert_same_arrays(a.parameters(), b.parameters())
    logits_a, _ = torch_forward(a, obs)
    logits_c, _ = torch_forward(c, obs)
    assert np.mean(logits_a[:, 1] > logits_a[:, 0]) > 0.9
    assert np.mean(logits_c[:, 0] > logits_c[:, 1]) > 0.9
    with pytest.raises(ValueError, match="partner"):
        c.update(make_view(obs, actions, rewards, extras={"advantages": advantages}))


@pytest.mark.parametrize("role,n,steps_per_epoch", [("master", 2000, 31), ("master", 200, 3), ("master", 10, 1),
                                                    ("sub", 300, 15), ("sub", 7, 7)])
def test_minibatch_count(role: str, n: int, steps_per_epoch: int) -> None:
    learner = make(role, config={"epochs": 2})
    learner.update(random_view(learner, n))
    steps = {float(t) for t in learner.optimizer.steps}
    assert steps == {2.0 * steps_per_epoch}


def test_non_finite_inputs_and_losses_raise() -> None:
    learner = make()
    view = random_view(learner)
    before = learner.state()
    bad = make_view(view.obs, view.actions, np.where(np.arange(len(view)) == 3, np.nan, view.rewards))
    with pytest.raises(FloatingPointError, match="rewards"):
        learner.update(bad)
    assert before["obs_rms"]["count"] == learner.state()["obs_rms"]["count"]  # refused before any change
    huge = make_view(view.obs, view.actions, np.full(len(view), 1e30, np.float32))
    with pytest.raises(FloatingPointError, match="loss"):
        learner.update(huge)


# ---------------------------------------------------------------------------------------------- the fast update path
# The update calls the networks functionally, clips with the foreach ops directly and calls the fused
# Adam kernel itself; each must compute exactly what the plain PyTorch formulation computes.

def _two_mlps(seed: int = 0):
    gen = bt.make_generator(seed)
    return bt.mlp([6, 32, 32, 3], out_gain=0.01, generator=gen), bt.mlp([6, 32, 32, 1], generator=gen)


def test_mlp_weights_are_the_orthogonal_init_and_leave_the_global_rng_alone() -> None:
    """``mlp``'s layers skip torch's default init: the weights are exactly the orthogonal init from the given
    generator (what skip_init plus orthogonal_ gave), biases zero, and torch's global RNG does not move."""
    before = torch.get_rng_state()
    net = bt.mlp([6, 32, 3], out_gain=0.01, generator=bt.make_generator(7))
    assert torch.equal(torch.get_rng_state(), before)
    assert isinstance(net[0], torch.nn.Linear) and isinstance(net[1], torch.nn.Tanh)
    gen = bt.make_generator(7)
    for layer, (n_in, n_out, gain) in zip(bt.mlp_layers(net), [(6, 32, np.sqrt(2)), (32, 3, 0.01)]):
        want = torch.empty(n_out, n_in)
        torch.nn.init.orthogonal_(want, gain=gain, generator=gen)
        assert torch.equal(layer[0].detach(), want) and not layer[1].detach().any()


def test_functional_mlp_forward_matches_the_module_bit_for_bit() -> None:
    policy, value = _two_mlps()
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(37, 6)).astype(np.float32))
    params, grads = [*policy.parameters(), *value.parameters()], []
    for forward in (lambda m: m(x), lambda m: bt.mlp_forward(bt.mlp_layers(m), x)):
        for p in params:
            p.grad = None
        out_p, out_v = forward(policy), forward(value)
        (out_p.square().sum() + out_v.sum()).backward()
        grads.append((out_p.detach(), out_v.detach(), [p.grad.clone() for p in params]))
    (pa, va, ga), (pb, vb, gb) = grads
    assert torch.equal(pa, pb) and torch.equal(va, vb)
    assert all(torch.equal(a, b) for a, b in zip(ga, gb))


@pytest.mark.parametrize("max_norm", [1e-3, 1e6])  # clipped, and left alone
def test_clip_grad_norm_matches_torch_bit_for_bit(max_norm: float) -> None:
    rng = np.random.default_rng(0)
    shapes = [(64, 6), (64,), (64, 64), (64,), (3, 64), (3,)]
    grads = [torch.as_tensor(rng.normal(size=s).astype(np.float32)) for s in shapes]
    params = [torch.nn.Parameter(torch.zeros(s)) for s in shapes]
    for p, g in zip(params, grads):
        p.grad = g.clone()
    expected_norm = torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)
    ours = [g.clone() for g in grads]
    norm = bt.clip_grad_norm(ours, max_norm)
    assert torch.equal(norm, expected_norm)
    assert all(torch.equal(a, p.grad) for a, p in zip(ours, params))


def test_fused_adam_matches_torch_adam_and_its_state() -> None:
    """FusedAdam steps as torch.optim.Adam(fused=True), bit for bit, across a resume from its state, and skips
    parameters without a gradient as Adam does."""
    rng = np.random.default_rng(0)
    shapes = [(8, 6), (8,), (2, 8), (2,)]
    init = [rng.normal(size=s).astype(np.float32) for s in shapes]

    def params() -> list[torch.nn.Parameter]:
        return [torch.nn.Parameter(torch.as_tensor(a.copy())) for a in init]
    pa, pb = params(), params()
    oa, ob = torch.optim.Adam(pa, lr=0.01, eps=1e-5, fused=True), bt.FusedAdam(pb, lr=0.01, eps=1e-5)
    for i in range(6):
        if i == 3:  # a resume: a fresh optimizer loaded from the state
            state = ob.state()
            pb = [torch.nn.Parameter(p.detach().clone()) for p in pb]
            ob = bt.FusedAdam(pb, lr=0.01, eps=1e-5)
            ob.load_state(*state)
        grads = [rng.normal(size=s).astype(np.float32) for s in shapes]
        for j, (p, q, g) in enumerate(zip(pa, pb, grads)):
            p.grad, q.grad = (None, None) if (i == 4 and j == 1) else (torch.as_tensor(g.copy()), torch.as_tensor(g))
        oa.step()
        ob.step()
        assert all(torch.equal(p, q) for p, q in zip(pa, pb)), f"step {i}"
    sa = oa.state_dict()["state"]
    for j in range(len(shapes)):
        assert torch.equal(sa[j]["step"], ob.steps[j]) and sa[j]["step"].dtype == ob.steps[j].dtype
        assert torch.equal(sa[j]["exp_avg"], ob.exp_avg[j]) and torch.equal(sa[j]["exp_avg_sq"], ob.exp_avg_sq[j])
    before = ob.state()
    with pytest.raises(ValueError, match="shape"):  # the last moment is wrong: nothing changes
        ob.load_state(1, [np.zeros(s) for s in shapes], [np.zeros(s) for s in shapes[:-1]] + [np.zeros(3)])
    after = ob.state()
    assert after[0] == before[0]
    assert all(np.array_equal(a, b) for a, b in zip(after[1] + after[2], before[1] + before[2]))
    with pytest.raises(ValueError, match="CPU float32"):
        bt.FusedAdam([torch.zeros(2, dtype=torch.float64)], lr=0.01)


def test_ppo_torch_never_imports_torch_dynamo() -> None:
    """torch.optim's first call imports torch._dynamo (2-3 s); a whole ppo-torch update and resume must not."""
    import subprocess
    import sys
    code = ("import sys, numpy as np, gymnasium as gym\n"
            "from mlsh_learners.ppo_torch import PPOTorch\n"
            "from mlsh_core.learner import LearnerContext\n"
            "from mlsh_core.views import View\n"
            "ctx = LearnerContext(role='sub', index=0, num_envs=4, macro_duration=10, warmup=1, joint=1, "
            "rollout_steps=64)\n"
            "obs_space = gym.spaces.Box(-1, 1, (3,), np.float32)\n"
            "a = PPOTorch(obs_space, gym.spaces.Discrete(2), ctx, {}, 0)\n"
            "o = np.zeros((64, 3), np.float32)\n"
            "acts, _ = a.act(o, np.zeros(64, np.int64), True)\n"
            "ends = np.zeros(64, bool); ends[-1] = True\n"
            "v = View(obs=o, actions=acts, rewards=np.ones(64, np.float32), next_obs=o, terminated=ends, ends=ends, "
            "durations=np.ones(64, np.int64), env_ids=np.zeros(64, np.int64))\n"
            "a.update(v); PPOTorch.update_many([a, a], [v, v]); a.load_state(a.state())\n"
            "print('torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_keepdim_and_detached_entropy_give_the_same_numbers() -> None:
    rng = np.random.default_rng(0)
    logits = torch.as_tensor(rng.normal(size=(9, 4)).astype(np.float32), dtype=torch.float32).requires_grad_()
    actions = torch.as_tensor(rng.integers(0, 4, 9))
    lp, ent = bt.categorical_log_prob_entropy(logits, actions)
    lp_k, ent_k = bt.categorical_log_prob_entropy(logits, actions, entropy_grad=False, keepdim=True)
    assert lp_k.shape == ent_k.shape == (9, 1) and not ent_k.requires_grad and lp_k.requires_grad
    assert torch.equal(lp_k[:, 0], lp) and torch.equal(ent_k[:, 0], ent)
    mean = logits[:, :2]
    log_std = torch.nn.Parameter(torch.tensor([0.1, -0.3]))
    acts = torch.as_tensor(rng.normal(size=(9, 2)).astype(np.float32))
    lp, ent = bt.diag_gaussian_log_prob_entropy(mean, log_std, acts)
    lp_k, ent_k = bt.diag_gaussian_log_prob_entropy(mean, log_std, acts, entropy_grad=False, keepdim=True)
    assert lp_k.shape == ent_k.shape == (9, 1) and not ent_k.requires_grad
    assert torch.equal(lp_k[:, 0], lp) and torch.equal(ent_k[:, 0], ent)


@pytest.mark.parametrize("action_space,config", [
    (gym.spaces.Discrete(5), {}),
    (gym.spaces.Discrete(3), {"clip_vloss": False, "ent_coef": 0.01, "adv_norm": "minibatch", "max_grad_norm": 0.0}),
    (gym.spaces.Box(-1, 1, (2,)), {"ent_coef": 0.01}),
    (gym.spaces.Box(-1, 1, (2,)), {"minibatch_size": 16}),
])
def test_update_equals_the_plain_torch_formulation(monkeypatch, action_space: gym.Space, config: dict) -> None:
    """The same update with nn.Module calls, nn.utils.clip_grad_norm_ and torch.optim.Adam: bit for bit."""
    fast, plain = make("sub", action_space, config=config, seed=3), make("sub", action_space, config=config, seed=3)
    view = random_view(fast, 150)
    random_view(plain, 150)
    stats = [fast.update(view) for _ in range(2)]
    modules = {id(plain.policy[0].weight): plain.policy, id(plain.value[0].weight): plain.value}
    with monkeypatch.context() as m:
        m.setattr(ppo_module, "mlp_forward", lambda layers, x: modules[id(layers[0][0])](x))
        m.setattr(ppo_module, "clip_grad_norm",
                  lambda grads, max_norm: torch.nn.utils.clip_grad_norm_(plain._params, max_norm, foreach=True))
        torch_adam = torch.optim.Adam(plain._params, lr=plain.optimizer.lr, eps=plain.optimizer.eps, fused=True)
        m.setattr(plain.optimizer, "step", torch_adam.step)
        reference = [plain.update(view) for _ in range(2)]
    assert stats == reference
    assert_same_arrays(fast.parameters(), plain.parameters())
    sa, sb = fast.state()["optimizer"], torch_adam.state_dict()["state"]
    assert sa["step"] == int(sb[0]["step"]) > 0
    for moment in ("exp_avg", "exp_avg_sq"):
        assert_same_arrays(sa[moment], {k: sb[i][moment].numpy() for i, k in enumerate(sa[moment])})


# ---------------------------------------------------------------------------------------------- learning sanity

def test_learns_a_contextual_bandit_discrete() -> None:
    """One-step bandit: the right action of Discrete(2) is the sign of the observation."""
    learner = make("master", gym.spaces.Discrete(2), seed=0, obs_space=gym.spaces.Box(-1, 1, (1,), np.float32))
    rng = np.random.default_rng(0)
    start, accuracy = time.perf_counter(), 0.0
    for _ in range(15):
        obs = rng.uniform(-1, 1, (256, 1)).astype(np.float32)
        actions, _ = learner.act(obs, np.zeros(256, np.int64), True)
        accuracy = float(np.mean(actions == (obs[:, 0] > 0)))
        if accuracy > 0.95:
            break
        learner.update(make_view(obs, actions, (actions == (obs[:, 0] > 0)).astype(np.float32)))
    assert accuracy > 0.95
    assert time.perf_counter() - start < 10


def test_moves_the_gaussian_mean_toward_the_target_box() -> None:
    target = np.array([0.7, -0.5], np.float32)
    learner = make("sub", gym.spaces.Box(-1, 1, (2,), np.float32), seed=0)
    rng = np.random.default_rng(0)
    probe = rng.uniform(-1, 1, (256, 6)).astype(np.float32)
    initial = np.abs(torch_forward(learner, probe)[0].mean(0) - target).max()
    for _ in range(6):
        obs = rng.uniform(-1, 1, (512, 6)).astype(np.float32)
        actions, _ = learner.act(obs, np.zeros(512, np.int64), True)
        learner.update(make_view(obs, actions, -((actions - target) ** 2).sum(1)))
    final = np.abs(torch_forward(learner, probe)[0].mean(0) - target).max()
    assert final < 0.5 * initial


def test_out_of_range_actions_are_refused() -> None:
    learner = make(action_space=gym.spaces.Discrete(3))
    obs = np.zeros((4, 6), np.float32)
    with pytest.raises(ValueError, match="outside"):
        learner.update(make_view(obs, np.array([0, 1, 2, 3]), np.zeros(4)))


def test_load_state_keeps_this_learners_lr() -> None:
    a, b = make(), make(config={"lr": 1e-3})
    a.update(random_view(a))
    b.load_state(a.state())
    assert b.optimizer.lr == 1e-3


# ---------------------------------------------------------------------------------------------- with the core

@pytest.mark.parametrize("switch_mode", ["truncate", "across"])
def test_trains_on_the_cores_views(switch_mode: str) -> None:
    """A real hierarchical rollout (CartPole, 2 sub-policies, N=5) feeds both levels' updates."""
    from mlsh_core.rollout import collect_rollout
    from mlsh_core.views import master_view, sub_policy_views

    env = gym.make_vec("CartPole-v1", num_envs=3, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    obs_space, act_space = env.single_observation_space, env.single_action_space
    ctx = LearnerContext(role="master", index=0, num_envs=3, macro_duration=5, warmup=1, joint=1, rollout_steps=60)
    master = PPOTorch(obs_space, gym.spaces.Discrete(2), ctx, {}, seed=0)
    subs = [PPOTorch(obs_space, act_space, dataclasses.replace(ctx, role="sub", index=k), {}, seed=k + 1)
            for k in range(2)]
    rollout = collect_rollout(env, master, subs, task=None, steps=60, macro_duration=5,
                              rng=np.random.default_rng(0), env_ids=np.arange(3), random_choice_prob=0.1,
                              train_subs=True, bootstrap_sub_values=switch_mode == "across")
    env.close()
    stats = master.update(master_view(rollout))
    assert np.isfinite(stats["policy_loss"]) and np.isfinite(stats["value_loss"])
    for sub, view in zip(subs, sub_policy_views(rollout, switch_mode, gamma=0.99, lam=0.98)):
        stats = sub.update(view)
        assert len(view) == 0 or np.isfinite(stats["value_loss"])


def test_old_torch_optimizer_layout_with_a_one_element_step_still_loads() -> None:
    """Runs saved before the named Adam layout kept torch's state_dict, whose step count was sometimes
    stored with shape (1,): such a checkpoint resumes with the same moments and step count."""
    box = gym.spaces.Box(-1, 1, (2,), np.float32)
    a, b = make("sub", box, seed=3), make("sub", box, seed=4)
    a.update(random_view(a, seed=10))
    state = copy.deepcopy(a.state())
    named = state["optimizer"]
    indexed = {str(i): {"step": np.asarray([named["step"]], np.float32), "exp_avg": named["exp_avg"][k],
                        "exp_avg_sq": named["exp_avg_sq"][k]} for i, k in enumerate(a.parameters())}
    state["optimizer"] = {"state": indexed, "param_groups": [{"lr": 3e-4}]}
    b.load_state(state)
    assert b.state()["optimizer"]["step"] == named["step"] > 0
    assert_same_arrays(b.state()["optimizer"]["exp_avg"], named["exp_avg"])
    state["optimizer"]["state"]["0"]["step"] = np.zeros(3)
    with pytest.raises(ValueError, match="step count must be one number"):
        b.load_state(state)


# ---------------------------------------------------------------------------------------------- update_many

UPDATE_MANY_CASES = [("master", gym.spaces.Discrete(5), {"epochs": 4}),
                     ("sub", gym.spaces.Box(-1, 1, (3,), np.float32),
                      {"ent_coef": 0.01, "adv_norm": "minibatch", "init_log_std": -0.5, "epochs": 2}),
                     ("sub", gym.spaces.Discrete(4), {"clip_vloss": False, "max_grad_norm": 0.0, "epochs": 2})]


@pytest.mark.parametrize("role,space,config", UPDATE_MANY_CASES, ids=["master", "sub-box-entropy", "sub-noclip"])
def test_update_many_equals_the_loop(role: str, space: gym.Space, config: dict) -> None:
    """Learners updated together (stacked parameters, views of different sizes padded to one) end where each
    alone ends: parameters, Adam moments and step, statistics, RNG streams and metrics, to float32 rounding."""
    looped = [make(role, space, config, seed=s) for s in (1, 2, 3)]
    batched = [make(role, space, config, seed=s) for s in (1, 2, 3)]
    views = [random_view(a, n, seed=n) for a, n in zip(looped, (300, 250, 130))]
    for a, b in zip(looped, batched):  # the views' sampling moved the loop's acting RNG: move the batch's alike
        b._rng.bit_generator.state = a._rng.bit_generator.state
    for _ in range(2):  # the second round starts from Adam state the first one left
        want = [a.update(v) for a, v in zip(looped, views)]
        got = PPOTorch.update_many(batched, views)
        for w, g in zip(want, got):
            assert w.keys() == g.keys()
            for k in w:
                np.testing.assert_allclose(g[k], w[k], rtol=1e-4, atol=1e-5, err_msg=k)
        for a, b in zip(looped, batched):
            sa, sb = a.state(), b.state()
            for k, v in sa["parameters"].items():
                np.testing.assert_allclose(sb["parameters"][k], v, rtol=0, atol=5e-5, err_msg=k)
            assert sa["optimizer"]["step"] == sb["optimizer"]["step"] > 0
            for k, v in sa["optimizer"]["exp_avg"].items():
                np.testing.assert_allclose(sb["optimizer"]["exp_avg"][k], v, rtol=0, atol=1e-5, err_msg=k)
            np.testing.assert_array_equal(sa["torch_rng"], sb["torch_rng"])
            assert sa["numpy_rng"] == sb["numpy_rng"]
            np.testing.assert_array_equal(a.obs_rms.mean, b.obs_rms.mean)
        for a, b in zip(looped, batched):  # the next round from the same parameters (rounding does not compound)
            b.load_state(a.state())
    empty = views[1]
    empty = make_view(empty.obs[:0], empty.actions[:0], empty.rewards[:0])
    before = batched[1].parameters()
    metrics = PPOTorch.update_many(batched, [views[0], empty, views[2]])
    assert metrics[1] == {} and metrics[0] and metrics[2]
    assert_same_arrays(batched[1].parameters(), before)


@pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "gaussian"])
@pytest.mark.parametrize("ent_coef,clip_vloss", [(0.0, True), (0.05, False)], ids=["plain", "entropy-noclip"])
def test_stacked_gradients_equal_autograd(discrete: bool, ent_coef: float, clip_vloss: bool) -> None:
    """The stacked update's hand-written gradients equal autograd's backward of the same loss, with ratios
    and values on both sides of the clip, log ratios past LOG_RATIO_BOUND, and masked padding rows."""
    L, n, dim, k = 3, 40, 5, 4
    g = torch.Generator().manual_seed(0)

    def layers(out: int) -> list:
        sizes = [dim, 16, 16, out]
        return [((torch.randn(L, o, i, generator=g) * 0.5).requires_grad_(), (torch.randn(L, o, generator=g) * 0.1)
                 .requires_grad_()) for i, o in zip(sizes, sizes[1:])]
    policy, value = layers(k), layers(1)
    log_std = None if discrete else (torch.randn(L, k, generator=g) * 0.3).requires_grad_()
    obs = torch.randn(L, n, dim, generator=g)
    actions = torch.randint(0, k, (L, n), generator=g) if discrete else torch.randn(L, n, k, generator=g)
    with torch.no_grad():  # old log-probs near the current ones: ratios on both sides of the clip
        head = ppo_module._bmm_mlp(policy, obs)
        current = (bt.categorical_log_prob_entropy(head, actions) if discrete else
                   bt.diag_gaussian_log_prob_entropy(head, log_std.unsqueeze(1), actions))[0]
    old_log_prob = current + torch.randn(L, n, generator=g) * 0.3
    old_log_prob[:, :3] += 30.0  # log ratio below -LOG_RATIO_BOUND: no gradient through the bound
    old_values, adv, returns = (torch.randn(L, n, generator=g) for _ in range(3))
    m = torch.ones(L, n)
    m[1, 25:] = 0.0  # a shorter view's padding
    count = m.sum(1).clamp(min=1.0)
    hp = ppo_module._Hyper(clip=0.2, ent_coef=ent_coef, vf_coef=0.5, max_grad_norm=0.5, clip_vloss=clip_vloss,
                           minibatch_adv_norm=False)
    leaves = [t for pair in policy + value for t in pair] + ([] if discrete else [log_std])
    with torch.no_grad():
        (loss, *_), grads = ppo_module._stacked_loss_and_grads(policy, value, log_std, obs, actions, old_log_prob,
                                                                old_values, adv, returns, m, count, hp)

    def mean(x: torch.Tensor) -> torch.Tensor:
        return (x * m).sum(1) / count

    def forward(layers: list, x: torch.Tensor) -> torch.Tensor:  # the plain formulation, for autograd
        for i, (w, b) in enumerate(layers):
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            x = torch.tanh(x) if i < len(layers) - 1 else x
        return x
    head = forward(policy, obs)
    if discrete:
        log_prob, entropy = bt.categorical_log_prob_entropy(head, actions)
    else:
        log_prob, entropy = bt.diag_gaussian_log_prob_entropy(head, log_std.unsqueeze(1), actions)
    log_ratio = (log_prob - old_log_prob).clamp(-ppo_module.LOG_RATIO_BOUND, ppo_module.LOG_RATIO_BOUND)
    ratio = log_ratio.exp()
    assert ((ratio - 1).abs() > 0.2).any() and ((ratio - 1).abs() < 0.2).any()
    want = mean(torch.max(-adv * ratio, -adv * ratio.clamp(0.8, 1.2)))
    new_values = forward(value, obs).squeeze(-1)
    errors = (new_values - returns).square()
    if clip_vloss:
        assert ((new_values - old_values).abs() > 0.2).any()
        clipped = old_values + (new_values - old_values).clamp(-0.2, 0.2)
        errors = torch.max(errors, (clipped - returns).square())
    want = want + 0.5 * 0.5 * mean(errors) - ent_coef * mean(entropy)
    want.sum().backward()
    np.testing.assert_allclose(loss.numpy(), want.detach().numpy(), rtol=1e-5, atol=1e-6)
    assert len(grads) == len(leaves)
    for i, (got, leaf) in enumerate(zip(grads, leaves)):
        assert got.shape == leaf.shape
        np.testing.assert_allclose(got.numpy(), leaf.grad.numpy(), rtol=1e-4, atol=1e-6, err_msg=f"leaf {i}")


@pytest.mark.parametrize("space", [gym.spaces.Discrete(2), gym.spaces.Discrete(5)], ids=["2-subs", "5-subs"])
def test_stacked_masters_do_not_depend_on_who_shares_the_call(space: gym.Space) -> None:
    """Masters updated all in one call, each alone, or split in two calls (as the Ray engine's workers split
    the groups) end with the same bits: parameters, Adam state, RNG streams and metrics. Views of
    different lengths make stacks of different plan shapes, and lone masters."""
    sizes = (120, 120, 37, 120, 250, 1, 120, 64)

    def run(parts: list[list[int]]) -> tuple[list[dict], list[dict]]:
        masters = [make("master", space, {"epochs": 3}, seed=s) for s in range(len(sizes))]
        views = [random_view(m, n, seed=s) for s, (m, n) in enumerate(zip(masters, sizes))]
        metrics: dict[int, dict] = {}
        for _ in range(2):
            for part in parts:
                metrics.update(zip(part, PPOTorch.update_many([masters[i] for i in part], [views[i] for i in part])))
        return [m.state() for m in masters], [metrics[i] for i in range(len(sizes))]

    whole_states, whole_metrics = run([list(range(8))])
    for parts in ([[i] for i in range(8)], [[0, 2, 4, 6], [1, 3, 5, 7]], [[7, 1, 0], [2, 3, 4, 5, 6]]):
        states, metrics = run(parts)
        np.testing.assert_equal(metrics, whole_metrics)  # exact; a NaN explained variance equals a NaN
        for a, b in zip(states, whole_states):
            assert_same_arrays(a["parameters"], b["parameters"])
            assert_same_arrays(a["optimizer"]["exp_avg"], b["optimizer"]["exp_avg"])
            assert_same_arrays(a["optimizer"]["exp_avg_sq"], b["optimizer"]["exp_avg_sq"])
            assert a["optimizer"]["step"] == b["optimizer"]["step"] and a["numpy_rng"] == b["numpy_rng"]
            np.testing.assert_array_equal(a["torch_rng"], b["torch_rng"])


def test_blind_masters_ignore_the_observation_and_stay_stacked() -> None:
    """``--master-obs none``: a master's actions and updates do not depend on the observation, and blind masters
    updated in one call end where each alone ends."""
    from mlsh_core.learner import BlindMaster, update_all

    def blind(seed: int) -> BlindMaster:
        return BlindMaster(make("master", gym.spaces.Discrete(2), {"epochs": 3}, seed=seed,
                                obs_space=BlindMaster.OBS_SPACE), OBS_SPACE)

    views = [random_view(make("master", gym.spaces.Discrete(2), seed=s), n, seed=s) for s, n in ((1, 120), (2, 70))]
    other_obs = [dataclasses.replace(v, obs=v.obs * -3 + 1, next_obs=v.next_obs + 5) for v in views]
    a, b, c = [blind(1), blind(2)], [blind(1), blind(2)], [blind(1), blind(2)]
    looped = [m.update(v) for m, v in zip(a, views)]
    stacked = update_all(b, views)
    moved = update_all(c, other_obs)  # other observations, the same actions and rewards
    for i in range(2):
        assert a[i].inner.parameters()["policy.0.weight"].shape[1] == 1
        for k in looped[i]:
            np.testing.assert_allclose(stacked[i][k], looped[i][k], rtol=1e-4, atol=1e-5, err_msg=k)
        np.testing.assert_equal(moved[i], stacked[i])
        for k, v in a[i].parameters().items():
            np.testing.assert_allclose(b[i].parameters()[k], v, rtol=0, atol=5e-5, err_msg=k)
        assert_same_arrays(b[i].parameters(), c[i].parameters())
    obs = np.random.default_rng(0).normal(size=(50, 6)).astype(np.float32)
    x, y = blind(3), blind(3)
    np.testing.assert_array_equal(x.act(obs, np.zeros(50, np.int64), True)[0],
                                  y.act(obs * 10 - 4, np.zeros(50, np.int64), True)[0])
