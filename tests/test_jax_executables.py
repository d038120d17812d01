"""ppo-jax's compiled executables on disk: loaded instead of compiled, the same bits, and safe when broken."""
from __future__ import annotations

import functools

import numpy as np
import pytest

jax = pytest.importorskip("jax")
pytestmark = [pytest.mark.jax]

import gymnasium as gym  # noqa: E402

import mlsh_backends.jax as backend  # noqa: E402
from mlsh_backends.jax.executables import DiskCachedJit  # noqa: E402
from mlsh_core.learner import LearnerContext  # noqa: E402


@functools.partial(jax.jit, static_argnames="scale")
def _affine(x, tree, scale):
    return {"y": jax.numpy.tanh(x @ tree["w"]) * scale + tree["b"], "n": x.sum()}


def _args(rows: int = 5):
    rng = np.random.default_rng(0)
    return (rng.normal(size=(rows, 3)).astype(np.float32),
            {"w": rng.normal(size=(3, 4)).astype(np.float32), "b": np.ones(4, np.float32)})


def _same(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(backend, "COMPILATION_CACHE", str(tmp_path))
    return tmp_path / "executables"


def _no_compile(*args, **kwargs):
    raise AssertionError("compiled although the executable was on disk")


def test_a_new_process_loads_the_executable_instead_of_compiling(folder, monkeypatch):
    first = DiskCachedJit(_affine)
    out = first(*_args(), scale=2.0)
    assert _same(out, _affine(*_args(), scale=2.0))
    assert len(list(folder.glob("*.bin"))) == 1
    fresh = DiskCachedJit(_affine)  # nothing in memory, as in a new process
    monkeypatch.setattr(fresh, "_compile", _no_compile)
    assert _same(fresh(*_args(), scale=2.0), out)
    assert _same(fresh(*_args(), scale=2.0), out)  # then from memory


def test_each_shape_and_static_value_has_its_own_executable(folder):
    cached = DiskCachedJit(_affine)
    for rows, scale in ((5, 2.0), (6, 2.0), (5, 3.0), (5, 2.0)):
        assert _same(cached(*_args(rows), scale=scale), _affine(*_args(rows), scale=scale))
    assert len(list(folder.glob("*.bin"))) == 3


@pytest.mark.parametrize("damage", [b"", b"not a pickle", None])
def test_a_broken_entry_is_compiled_again_and_replaced(folder, monkeypatch, damage):
    DiskCachedJit(_affine)(*_args(), scale=2.0)
    (entry,) = folder.glob("*.bin")
    if damage is None:  # a readable entry whose executable fails when it runs
        import mlsh_backends.jax.executables as executables

        class Failing:
            def __call__(self, *args):
                raise RuntimeError("NOT_FOUND: Function wrapped_broadcast not found")
        monkeypatch.setattr(executables, "_load", lambda path: Failing())
    else:
        entry.write_bytes(damage)
    again = DiskCachedJit(_affine)
    assert _same(again(*_args(), scale=2.0), _affine(*_args(), scale=2.0))
    monkeypatch.undo()
    monkeypatch.setattr(backend, "COMPILATION_CACHE", str(folder.parent))
    reloaded = DiskCachedJit(_affine)
    monkeypatch.setattr(reloaded, "_compile", _no_compile)
    assert _same(reloaded(*_args(), scale=2.0), _affine(*_args(), scale=2.0))


def test_with_the_cache_off_it_is_plain_jit(tmp_path, monkeypatch):
    monkeypatch.setattr(backend, "COMPILATION_CACHE", None)
    cached = DiskCachedJit(_affine)
    monkeypatch.setattr(cached, "_compile", _no_compile)
    assert _same(cached(*_args(), scale=2.0), _affine(*_args(), scale=2.0))


def test_ppo_jax_updates_the_same_from_a_loaded_executable(folder, monkeypatch):
    from mlsh_learners import ppo_jax
    from mlsh_core.views import View

    def learner():
        ctx = LearnerContext(role="sub", index=0, num_envs=8, macro_duration=10, warmup=1, joint=1, rollout_steps=96)
        return ppo_jax.PPOJax(gym.spaces.Box(-np.inf, np.inf, (3,), np.float32), gym.spaces.Discrete(4), ctx,
                              {"minibatch_size": 32, "epochs": 2}, seed=7)

    rng = np.random.default_rng(1)
    obs = rng.normal(size=(90, 3)).astype(np.float32)
    ends = np.zeros(90, bool)
    ends[29::30] = True
    view = View(obs=obs, actions=rng.integers(4, size=90), rewards=rng.random(90).astype(np.float32),
                next_obs=np.roll(obs, -1, 0), terminated=ends, ends=ends, durations=np.ones(90, np.int64),
                env_ids=np.zeros(90, np.int64))
    results = []
    for compile_allowed in (True, False):
        for cached in (ppo_jax._evaluate_cached, ppo_jax._update_cached):
            monkeypatch.setattr(cached, "_executables", {})  # a new process: nothing in memory
            if not compile_allowed:
                monkeypatch.setattr(cached, "_compile", _no_compile)
        one = learner()
        results.append((one.update(view), one.parameters()))
    (metrics_a, params_a), (metrics_b, params_b) = results
    assert list(metrics_a) == list(metrics_b)
    assert np.array_equal(list(metrics_a.values()), list(metrics_b.values()), equal_nan=True)
    assert _same(params_a, params_b)
    assert len(list(folder.glob("*.bin"))) == 2  # the evaluate and the update
