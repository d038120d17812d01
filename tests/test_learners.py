"""Every registered learner: protocol conformance, parameter and checkpoint round trips, determinism."""
import gymnasium as gym
import numpy as np
import pytest

from mlsh_core import checkpoint, registry
from mlsh_core.learner import Learner, LearnerContext, check_learner_fits
from mlsh_core.views import View


def _loadable():
    names = []
    for name in sorted(registry.available("mlsh.learners")):
        try:
            registry.load_learner(name)
            names.append(name)
        except registry.UnknownNameError:
            names.append(pytest.param(name, marks=pytest.mark.skip(reason=f"{name}: its backend is not installed")))
    return names


OBS = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
CASES = {"master": gym.spaces.Discrete(3), "sub": gym.spaces.Discrete(5)}


def _make(cls, role, seed=0):
    ctx = LearnerContext(role=role, index=0, num_envs=8, macro_duration=5, warmup=2, joint=1, rollout_steps=80)
    return cls(OBS, CASES[role], ctx, {}, seed)


def _view(rng, n, space):
    obs = rng.uniform(-1, 1, (n, 6)).astype(np.float32)
    ends = np.zeros(n, bool)
    ends[9::10] = True
    ends[-1] = True
    return View(obs=obs, actions=rng.integers(space.n, size=n), rewards=rng.normal(size=n).astype(np.float32),
                next_obs=np.roll(obs, -1, axis=0), terminated=np.zeros(n, bool), ends=ends,
                durations=np.ones(n, np.int64), env_ids=np.repeat(np.arange(n // 10), 10)[:n])


@pytest.mark.parametrize("name", _loadable())
@pytest.mark.parametrize("role", ["master", "sub"])
def test_protocol_round_trips_and_determinism(name, role, tmp_path):
    cls = registry.load_learner(name)
    assert issubclass(cls, Learner) and cls.spec.name == name
    if role not in cls.spec.roles or not isinstance(CASES[role], cls.spec.action_spaces):
        pytest.skip(f"{name} does not take the {role} role with {CASES[role]}")
    check_learner_fits(cls, role, CASES[role])
    rng = np.random.default_rng(0)
    a, b = _make(cls, role), _make(cls, role)
    obs, ids = rng.uniform(-1, 1, (8, 6)).astype(np.float32), np.arange(8)
    act_a, extras = a.act(obs, ids, True)
    assert act_a.shape == (8,) and all(CASES[role].contains(int(x)) for x in act_a)
    assert all(np.asarray(v).shape[0] == 8 for v in extras.values())
    np.testing.assert_array_equal(act_a, b.act(obs, ids, True)[0])  # same seed, same actions

    params = a.parameters()
    assert all(isinstance(v, np.ndarray) for v in params.values())
    assert bool(params) == cls.spec.learns  # a learner has parameters; a fixed rule (a baseline) has none
    c = _make(cls, role, seed=1)
    c.load_parameters(params)
    for key, value in c.parameters().items():
        np.testing.assert_array_equal(value, params[key])

    losses = a.update(_view(rng, 40, CASES[role]))
    assert bool(losses) == cls.spec.learns, losses  # a learner reports what it did; a fixed rule reports nothing
    assert all(isinstance(v, float) and np.isfinite(v) for v in losses.values()), losses
    checkpoint.save(tmp_path / "l.mlsh", {"learner": a.state()})  # the real checkpoint format
    d = _make(cls, role, seed=7)
    d.load_state(checkpoint.load(tmp_path / "l.mlsh")["learner"])
    view = _view(np.random.default_rng(3), 40, CASES[role])
    assert a.update(view) == d.update(view)
    np.testing.assert_array_equal(a.act(obs, ids, True)[0], d.act(obs, ids, True)[0])
    for key, value in a.parameters().items():
        np.testing.assert_array_equal(value, d.parameters()[key])


@pytest.mark.parametrize("name", [n for n in _loadable() if getattr(n, "values", (n,))[0] in ("ppo-torch", "ppo-jax")])
def test_ppo_skips_the_acting_value_when_the_core_does_not_read_it(name):
    """With many rows (the unstacked path) and ``act_values=False``, act leaves the value out: the same
    actions, and the update, which recomputes its values, gives the same parameters."""
    cls = registry.load_learner(name)
    rng = np.random.default_rng(0)
    learners = []
    for act_values in (True, False):
        ctx = LearnerContext(role="sub", index=0, num_envs=64, macro_duration=5, warmup=2, joint=1,
                             rollout_steps=80, act_values=act_values)
        learners.append(cls(OBS, CASES["sub"], ctx, {}, 3))
    obs = rng.uniform(-1, 1, (64, 6)).astype(np.float32)
    (a, with_value), (b, without) = (lr.act(obs, np.arange(64), True) for lr in learners)
    np.testing.assert_array_equal(a, b)
    assert set(with_value) == {"value"} and with_value["value"].shape == (64,) and without == {}
    view = _view(rng, 80, CASES["sub"])
    for lr in learners:
        lr.update(view)
    p, q = (lr.parameters() for lr in learners)
    assert p.keys() == q.keys() and all(np.array_equal(p[k], q[k]) for k in p)
