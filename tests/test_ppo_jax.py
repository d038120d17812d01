"""PPOJax: equality with ppo-torch (act and update), parameter and state exchange, compile counts, mixed runs.

Jit compiles cost seconds each, so the tests share learners' configurations (the compiled functions
are cached per configuration and shape) and keep their views to a few sizes.
"""
from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("jax")
pytest.importorskip("optax")
pytestmark = [pytest.mark.jax]

import mlsh_backends.jax as bj  # noqa: E402
import mlsh_learners.ppo_jax as ppo_jax  # noqa: E402
from mlsh_learners.ppo_jax import PPOJax  # noqa: E402
from mlsh_core import registry  # noqa: E402
from mlsh_core.learner import LearnerContext, check_learner_fits  # noqa: E402
from mlsh_core.views import View  # noqa: E402

OBS_SPACE = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
BOX = gym.spaces.Box(-1, 1, (3,), np.float32)
# (role, action space, config): a master (lr 0.003: at its default 0.01, 50 Adam steps on random advantages
# amplify float32 rounding across the clip's kink, to 2e-2 in the parameters on an AVX2 CPU, 1e-6 at 0.003);
# a Box sub-policy with an entropy bonus and per-minibatch advantage normalisation; a Discrete sub-policy
# (normalised observations) without value or gradient clipping
CASES = [("master", gym.spaces.Discrete(5), {"lr": 0.003}),
         ("sub", BOX, {"ent_coef": 0.01, "adv_norm": "minibatch", "init_log_std": -0.5}),
         ("sub", gym.spaces.Discrete(4), {"clip_vloss": False, "max_grad_norm": 0.0})]
CASE_IDS = ["master-discrete", "sub-box-entropy", "sub-discrete-noclip"]


def make(cls=PPOJax, role="master", action_space=gym.spaces.Discrete(5), config=None, seed=0):
    ctx = LearnerContext(role=role, index=0, num_envs=8, macro_duration=10, warmup=9, joint=1, rollout_steps=2000)
    return cls(OBS_SPACE, action_space, ctx, config or {}, seed)


def random_view(learner, n=300, seed=1) -> View:
    """Segments of 10 rows, some terminated, with the learner's own actions."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(2.0, 3.0, (n, 6)).astype(np.float32)
    actions, _ = learner.act(obs, np.zeros(n, np.int64), True)
    ends = np.zeros(n, bool)
    ends[9::10] = ends[-1] = True
    return View(obs=obs, actions=actions, rewards=rng.random(n).astype(np.float32), next_obs=np.roll(obs, -1, axis=0),
                terminated=ends & (rng.random(n) < 0.5), ends=ends, durations=np.ones(n, np.int64),
                env_ids=np.zeros(n, np.int64))


def torch_or_skip():
    return pytest.importorskip("torch", reason="the equality tests need torch (the torch extra)")


def fix_permutations(learners, n, epochs=10, seed=0):
    """The same minibatch order for every learner: each gets these permutations in its own array type."""
    torch = torch_or_skip()
    perms = [np.random.default_rng([seed, e]).permutation(n) for e in range(epochs)]
    for learner in learners:
        as_torch = type(learner).__name__ == "PPOTorch"
        learner._epoch_permutations = (lambda k, t=as_torch: [torch.as_tensor(p) for p in perms] if t else perms)


def torch_log_prob_value(learner, obs, actions):
    torch = torch_or_skip()
    with torch.no_grad():
        x = torch.as_tensor(learner.normalize(obs))
        a = learner._actions_tensor(actions, len(obs))
        log_prob, _ = learner._log_prob_entropy(x, a)
        return log_prob.numpy(), learner._values(x).numpy()


def assert_close_params(a, b, atol):
    assert list(a) == list(b)  # the same names in the same order
    for k in a:
        assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype == np.float32, k
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=atol, err_msg=k)


# ---------------------------------------------------------------------------------------------- protocol

def test_registered_and_fits_both_roles_and_spaces():
    assert registry.load_learner("ppo-jax") is PPOJax
    for role in ("master", "sub"):
        check_learner_fits(PPOJax, role, gym.spaces.Discrete(3))
        check_learner_fits(PPOJax, role, BOX)
    with pytest.raises(ValueError, match="action spaces"):
        check_learner_fits(PPOJax, "sub", gym.spaces.MultiBinary(3))


def test_bad_config_and_spaces_raise():
    with pytest.raises(ValueError, match="unknown option"):
        make(config={"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="adv_norm"):
        make(config={"adv_norm": "sometimes"})
    with pytest.raises(ValueError, match="Box observation"):
        PPOJax(gym.spaces.Discrete(4), gym.spaces.Discrete(2), make().context, {}, 0)
    learner = make(action_space=gym.spaces.Discrete(3))
    obs = np.zeros((4, 6), np.float32)
    view = View(obs=obs, actions=np.array([0, 1, 2, 3]), rewards=np.zeros(4, np.float32), next_obs=obs,
                terminated=np.ones(4, bool), ends=np.ones(4, bool), durations=np.ones(4, np.int64),
                env_ids=np.zeros(4, np.int64))
    with pytest.raises(ValueError, match="outside"):
        learner.update(view)


def test_bucket_grid():
    assert [bj.bucket(n) for n in (1, 16, 17, 65, 130, 2000)] == [1, 16, 18, 72, 144, 2048]
    sizes = np.arange(1, 5000)
    padded = np.array([bj.bucket(int(n)) for n in sizes])
    assert np.all(padded >= sizes) and np.all(padded <= 1.125 * sizes) and len(np.unique(padded)) < 120
    coarse = np.array([bj.bucket(int(n), 2) for n in sizes])
    assert np.all(coarse >= sizes) and np.all(coarse <= 1.5 * sizes) and len(np.unique(coarse)) < 30
    with pytest.raises(ValueError, match="power of 2"):
        bj.bucket(10, 3)


# ---------------------------------------------------------------------------------------------- equality with torch

@pytest.mark.torch
@pytest.mark.parametrize("role,space,config", CASES, ids=CASE_IDS)
def test_act_and_update_equal_ppo_torch(role, space, config):
    """From the same parameters (through numpy), batch and minibatch order: the same act and the same update."""
    torch_or_skip()
    from mlsh_learners.ppo_torch import PPOTorch

    reference, learner = make(PPOTorch, role, space, config, seed=3), make(PPOJax, role, space, config, seed=11)
    learner.load_parameters(reference.parameters())
    view = random_view(reference, 300)

    def check_act(tol):
        rng = np.random.default_rng(5)
        for n in (1, 8, 40, 200):  # the stacked numpy, separate numpy and jitted paths
            obs = rng.normal(2.0, 3.0, (n, 6)).astype(np.float32)
            learner._rng.bit_generator.state = reference._rng.bit_generator.state
            (a_t, x_t), (a_j, x_j) = reference.act(obs, np.arange(n), True), learner.act(obs, np.arange(n), True)
            assert a_j.dtype == a_t.dtype and a_j.shape == a_t.shape
            if isinstance(space, gym.spaces.Discrete):
                np.testing.assert_array_equal(a_j, a_t)
            else:
                np.testing.assert_allclose(a_j, a_t, atol=tol)
            np.testing.assert_allclose(x_j["value"], x_t["value"], rtol=tol, atol=tol)
            for got, want in zip(learner.log_prob_value(obs, a_t), torch_log_prob_value(reference, obs, a_t)):
                np.testing.assert_allclose(got, want, rtol=tol, atol=tol)

    check_act(1e-5)  # the same parameters: forward rounding only
    fix_permutations([reference, learner], len(view))
    stats_t, stats_j = reference.update(view), learner.update(view)
    assert stats_j.keys() == stats_t.keys()
    for k in stats_t:
        np.testing.assert_allclose(stats_j[k], stats_t[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert_close_params(learner.parameters(), reference.parameters(), atol=2e-5)
    np.testing.assert_allclose(learner.obs_rms.mean, reference.obs_rms.mean)
    check_act(2e-4)  # after the update: parameters equal to ~1e-5, a non-trivial normaliser for the subs


@pytest.mark.torch
def test_parameters_and_state_move_between_backends():
    """ppo-torch -> ppo-jax -> ppo-torch parameters are exact; a ppo-torch state resumes in ppo-jax."""
    torch_or_skip()
    from mlsh_learners.ppo_torch import PPOTorch

    role, space, config = CASES[1]
    t, j = make(PPOTorch, role, space, config, seed=4), make(PPOJax, role, space, config, seed=9)
    assert {k: v.shape for k, v in j.parameters().items()} == {k: v.shape for k, v in t.parameters().items()}
    view = random_view(t, 300)
    fix_permutations([t], len(view))
    t.update(view)
    j.load_state(t.state())  # parameters, Adam moments and step, obs statistics, acting RNG
    assert_close_params(j.parameters(), t.parameters(), atol=0)
    back = make(PPOTorch, role, space, config, seed=5)
    back.load_parameters(j.parameters())
    assert_close_params(back.parameters(), t.parameters(), atol=0)
    obs = np.random.default_rng(2).normal(size=(8, 6)).astype(np.float32)
    np.testing.assert_allclose(j.act(obs, np.arange(8), True)[0], t.act(obs, np.arange(8), True)[0], atol=1e-5)
    view2 = random_view(t, 300, seed=2)
    fix_permutations([t, j], len(view2), seed=1)
    stats_t, stats_j = t.update(view2), j.update(view2)  # the second update needs the transferred Adam state
    for k in stats_t:
        np.testing.assert_allclose(stats_j[k], stats_t[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert_close_params(j.parameters(), t.parameters(), atol=2e-5)


def test_ppo_jax_state_resumes_in_ppo_torch(tmp_path):
    """The reverse: a ppo-jax state (through the real checkpoint format) continues as ppo-torch."""
    torch_or_skip()
    from mlsh_learners.ppo_torch import PPOTorch
    from mlsh_core import checkpoint

    role, space, config = CASES[0]
    j, t = make(PPOJax, role, space, config, seed=3), make(PPOTorch, role, space, config, seed=8)
    fresh = make(PPOJax, role, space, config, seed=3)
    t.load_state(fresh.state())  # a never-stepped Adam state loads too
    view = random_view(j, 300)
    fix_permutations([j], len(view))
    j.update(view)
    checkpoint.save(tmp_path / "j.mlsh", {"learner": j.state()})
    t.load_state(checkpoint.load(tmp_path / "j.mlsh")["learner"])
    assert_close_params(t.parameters(), j.parameters(), atol=0)
    view2 = random_view(j, 300, seed=2)
    fix_permutations([t, j], len(view2), seed=1)
    stats_j, stats_t = j.update(view2), t.update(view2)
    for k in stats_t:
        np.testing.assert_allclose(stats_t[k], stats_j[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert_close_params(t.parameters(), j.parameters(), atol=2e-5)


# ---------------------------------------------------------------------------------------------- jit and state

def test_view_sizes_of_one_bucket_compile_once():
    learner = make()  # the default master: shares the compiled functions with the equality test's
    learner.update(random_view(learner, 300))
    def compiled():  # how many shapes each jitted function has compiled for
        return {name: getattr(ppo_jax, name)._cache_size() for name in ("_update", "_evaluate")}

    counts = compiled()
    learner.update(random_view(learner, 290, seed=2))  # 290 and 300 rows (5 minibatches of 58-60): one bucket
    assert compiled() == counts
    learner.act(np.zeros((170, 6), np.float32), np.arange(170), True)  # acting is numpy: no compile
    assert compiled() == counts


def test_state_round_trip_resumes_exactly_box(tmp_path):
    """The conformance test (tests/test_learners.py) covers Discrete; the same for Box, through a checkpoint."""
    from mlsh_core import checkpoint

    role, space, config = CASES[1]
    a = make(PPOJax, role, space, config)
    a.update(random_view(a, 300))
    b = make(PPOJax, role, space, config, seed=8)
    checkpoint.save(tmp_path / "l.mlsh", {"learner": a.state()})
    b.load_state(checkpoint.load(tmp_path / "l.mlsh")["learner"])
    view = random_view(a, 300, seed=4)
    random_view(b, 300, seed=4)
    assert a.update(view) == b.update(view)
    assert_close_params(a.parameters(), b.parameters(), atol=0)


def test_non_finite_loss_raises_and_keeps_the_earlier_steps():
    learner = make()
    view = random_view(learner, 300)
    before = learner.parameters()
    huge = View(**{**view.__dict__, "rewards": np.full(len(view), 1e30, np.float32)})
    with pytest.raises(FloatingPointError, match="loss"):
        learner.update(huge)
    assert all(np.all(np.isfinite(v)) for v in learner.parameters().values())
    assert learner.parameters().keys() == before.keys()
    bad = View(**{**view.__dict__, "obs": np.where(np.arange(len(view))[:, None] == 3, np.nan, view.obs)})
    with pytest.raises(FloatingPointError, match="obs"):
        learner.update(bad)


def test_works_without_torch():
    code = """
import sys; sys.modules['torch'] = None  # any torch import now fails
import numpy as np, gymnasium as gym
from mlsh_learners.ppo_jax import PPOJax
from mlsh_core.learner import LearnerContext
from mlsh_core.views import View
ctx = LearnerContext('sub', 0, 4, 5, 1, 1, 40)
l = PPOJax(gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.Discrete(2), ctx, {'epochs': 2}, 0)
obs = np.random.default_rng(0).normal(size=(40, 3)).astype(np.float32)
a, _ = l.act(obs, np.arange(40), True)
v = View(obs, a, (a == 1).astype(np.float32), obs, np.ones(40, bool), np.ones(40, bool), np.ones(40, np.int64),
         np.zeros(40, np.int64), np.zeros(40, np.int64))
print(sorted(l.update(v)), sys.modules['torch'])
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "policy_loss" in res.stdout and res.stdout.strip().endswith("None")


# ---------------------------------------------------------------------------------------------- mixed backends

@pytest.mark.torch
@pytest.mark.parametrize("master,sub", [("ppo-jax", "ppo-torch"), ("ppo-torch", "ppo-jax")])
def test_mixed_backends_train_checkpoint_and_resume(tmp_path, master, sub):
    torch_or_skip()
    from mlsh_core.cli import main

    tiny = ["--task", "moving_bandits", "--master", master, "--sub", sub, "--groups", "2", "--envs-per-group", "2",
            "--rollout-steps", "100", "--warmup", "2", "--joint", "1", "--checkpoint-every", "1", "--seed", "3",
            "--eval-tasks", "0"]
    assert main([*tiny, "--total-steps", "1200", "--out", str(tmp_path / "full")]) == 0
    assert main([*tiny, "--total-steps", "600", "--out", str(tmp_path / "part")]) == 0
    assert main(["--resume", str(tmp_path / "part"), "--total-steps", "1200", "--eval-tasks", "0"]) == 0
    full = (tmp_path / "full" / "metrics.csv").read_text()
    assert full == (tmp_path / "part" / "metrics.csv").read_text()
    header = full.splitlines()[0].split(",")
    assert len(full.splitlines()) == 1 + 6 * 2
    assert any(c.startswith("sub") and c.endswith("/policy_loss") for c in header)


def test_update_many_equals_the_loop():
    """Learners updated together (vmapped, views of different sizes padded to one) end where each alone ends:
    parameters, Adam state, statistics, RNG streams and the returned metrics, to float32 rounding."""
    role, space, config = CASES[0]
    looped = [make(PPOJax, role, space, config, seed=s) for s in (1, 2, 3)]
    batched = [make(PPOJax, role, space, config, seed=s) for s in (1, 2, 3)]
    views = [random_view(lr, n, seed=n) for lr, n in zip(looped, (300, 250, 130))]
    for a, b in zip(looped, batched):  # the views' sampling moved the loop's acting RNG: move the batch's alike
        b._rng.bit_generator.state = a._rng.bit_generator.state
    want = [lr.update(v) for lr, v in zip(looped, views)]
    got = PPOJax.update_vmapped(batched, views)
    for w, g in zip(want, got):
        assert w.keys() == g.keys()
        for k in w:
            np.testing.assert_allclose(g[k], w[k], rtol=1e-5, atol=1e-6, err_msg=k)
    for a, b in zip(looped, batched):
        assert_close_params(b.parameters(), a.parameters(), atol=5e-6)
        sa, sb = a.state(), b.state()
        assert sa["optimizer"]["step"] == sb["optimizer"]["step"] > 0
        for k in sa["optimizer"]["exp_avg"]:
            np.testing.assert_allclose(sb["optimizer"]["exp_avg"][k], sa["optimizer"]["exp_avg"][k], atol=1e-6)
        assert sa["shuffle_rng"] == sb["shuffle_rng"] and sa["numpy_rng"] == sb["numpy_rng"]
        np.testing.assert_allclose(b.obs_rms.mean, a.obs_rms.mean)
    # an empty view changes nothing and returns {}, as update does; the others are still updated together
    before = batched[1].parameters()
    v = views[1]
    empty = View(v.obs[:0], v.actions[:0], v.rewards[:0], v.next_obs[:0], v.terminated[:0], v.ends[:0],
                 v.durations[:0], v.env_ids[:0])
    metrics = PPOJax.update_vmapped(batched, [views[0], empty, views[2]])
    assert metrics[1] == {} and metrics[0] and metrics[2]
    assert_close_params(batched[1].parameters(), before, atol=0)
