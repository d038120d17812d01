"""What lets a run's groups run anywhere with the same numbers: per-group acting streams, the learners'
acting state, and the engine setting (the Ray engine itself: test_ray.py)."""
import sys

import numpy as np
import pytest

from mlsh_core import cli
from mlsh_core.rollout import RowStreams, acting_streams
from mlsh_core.trainer import MetaTrainer, RunConfig

TINY = dict(task="moving_bandits", groups=3, envs_per_group=2, rollout_steps=120, warmup=0, joint=2, seed=5,
            total_steps=10_000)


def test_row_streams_draw_each_groups_rows_from_its_own_stream():
    a, b = acting_streams(1, 2), acting_streams(2, 2)
    rs = RowStreams("test")
    rs.set([(a[0], 3), (b[0], 2)])
    u = rs.random(5)
    z = rs.standard_normal((5, 2), dtype=np.float32)
    i = rs.integers(4, size=5)
    a2, b2 = acting_streams(1, 2), acting_streams(2, 2)
    expect_u = np.concatenate([a2[0].random(3), b2[0].random(2)])
    expect_z = np.concatenate([a2[0].standard_normal((3, 2), dtype=np.float32),
                               b2[0].standard_normal((2, 2), dtype=np.float32)])
    expect_i = np.concatenate([a2[0].integers(4, size=3), b2[0].integers(4, size=2)])
    assert np.array_equal(u, expect_u) and np.array_equal(z, expect_z) and np.array_equal(i, expect_i)
    with pytest.raises(ValueError, match="row-aligned"):
        rs.integers(4, size=2)  # e.g. one draw per exploring row only: would depend on the other groups
    assert acting_streams(1, 3, a)[:2] == a  # existing streams are kept


@pytest.mark.torch
@pytest.mark.parametrize("switch_mode", ["truncate", "across"])
def test_a_group_in_lockstep_acts_as_it_would_alone(switch_mode):
    """The batched rollout of G groups gives each group what running it alone gives (its own streams)."""
    pytest.importorskip("torch")
    together = MetaTrainer(RunConfig(**TINY, switch_mode=switch_mode))
    alone = MetaTrainer(RunConfig(**TINY, switch_mode=switch_mode))
    try:
        for _ in range(2):
            results, _ = together.step()
            solo = [g.run_iteration(alone.subs) for g in alone.groups]
            alone._update_subs(solo)
            for r, s in zip(results, solo):
                assert r.episodes > 0 and r.episode_return_mean == s.episode_return_mean
                assert repr(r.master_metrics) == repr(s.master_metrics)  # exact, NaN diagnostics included
                for v, w in zip(r.sub_views, s.sub_views):
                    assert np.array_equal(v.actions, w.actions) and np.array_equal(v.obs, w.obs)
                    for key in v.extras:
                        assert np.array_equal(v.extras[key], w.extras[key]), key
        assert [g.state()["sub_rngs"] for g in together.groups] == [g.state()["sub_rngs"] for g in alone.groups]
    finally:
        together.close()
        alone.close()


LEARNERS = [pytest.param("ppo-torch", marks=pytest.mark.torch), pytest.param("dqn", marks=pytest.mark.torch),
            pytest.param("ppo-jax", marks=pytest.mark.jax), "es"]


@pytest.mark.parametrize("sub", LEARNERS)
def test_a_copy_loaded_with_acting_state_acts_as_the_trained_learner(sub):
    """What the Ray engine broadcasts each iteration: after two φ updates, a fresh copy that loads the
    acting state acts exactly as the trained sub-policy under the same stream (both training flags)."""
    pytest.importorskip({"ppo-torch": "torch", "dqn": "torch", "ppo-jax": "jax", "es": "numpy"}[sub])
    trainer = MetaTrainer(RunConfig(**{**TINY, "master": "random-choice", "sub": sub}))
    try:
        trainer.step()
        trainer.step()
        obs = np.random.default_rng(0).normal(size=(7,) + trainer.obs_space.shape).astype(np.float32)
        ids = np.arange(7)
        for k, trained in enumerate(trainer.subs):
            copy = trainer.make_sub(k, 12345)
            copy.load_acting_state(trained.acting_state())
            for training in (False, True):
                outs = []
                for learner in (trained, copy):
                    own = learner.use_acting_rng(np.random.default_rng(9))
                    assert own is not None
                    outs.append(learner.act(obs, ids, training))
                    learner.use_acting_rng(own)
                (a, ea), (b, eb) = outs
                assert np.array_equal(a, b) and ea.keys() == eb.keys()
                assert all(np.array_equal(ea[key], eb[key]) for key in ea)
    finally:
        trainer.close()


def test_baseline_masters_hand_over_their_stream():
    from mlsh_learners.baseline_masters import FixedChoice, RandomChoice
    from mlsh_core.learner import LearnerContext
    import gymnasium as gym

    ctx = LearnerContext("master", 0, 2, 5, 1, 1, 10)
    space, obs = gym.spaces.Discrete(3), np.zeros((4, 2), np.float32)
    rc = RandomChoice(gym.spaces.Box(-1, 1, (2,)), space, ctx, {}, 0)
    own = rc.use_acting_rng(np.random.default_rng(4))
    assert np.array_equal(rc.act(obs, np.arange(4), True)[0], np.random.default_rng(4).integers(3, size=4))
    assert isinstance(own, np.random.Generator)
    assert FixedChoice(gym.spaces.Box(-1, 1, (2,)), space, ctx, {}, 0).use_acting_rng(own) is None  # draws nothing


def test_group_state_keeps_its_acting_streams_and_reads_an_old_checkpoint():
    pytest.importorskip("torch")
    trainer = MetaTrainer(RunConfig(**TINY))
    try:
        trainer.step()
        state = trainer.groups[1].state()
        assert len(state["sub_rngs"]) == trainer.cfg.num_subs
        other = MetaTrainer(RunConfig(**TINY))
        try:
            other.groups[1].load_state(state)
            assert [g.random() for g in other.groups[1].sub_rngs] == [g.random() for g in trainer.groups[1].sub_rngs]
            old = {k: v for k, v in state.items() if k != "sub_rngs"}  # written before acting streams
            other.groups[1].load_state(old)
            assert other.groups[1].sub_rngs == []  # they start again from the group's seed
        finally:
            other.close()
    finally:
        trainer.close()


@pytest.mark.parametrize("bad, match", [(dict(engine="spark"), "engine must be one of local, ray"),
                                        (dict(workers=0), "workers must be a positive integer"),
                                        (dict(max_restarts=-1), "max_restarts must be an integer >= 0"),
                                        (dict(worker_timeout=0), "worker_timeout must be a positive")])
def test_engine_settings_are_checked(bad, match):
    with pytest.raises(ValueError, match=match):
        MetaTrainer(RunConfig(**{**TINY, **bad}))


def test_engine_ray_without_the_extra_exits_2_naming_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    status = cli.main(["--task", "moving_bandits", "--engine", "ray", "--groups", "2", "--total-steps", "100",
                       "--out", str(tmp_path / "run"), "--eval-tasks", "0"])
    err = capsys.readouterr().err
    assert status == 2
    assert "--engine ray needs ray" in err and "pip install 'mlsh[ray]'" in err
    assert not (tmp_path / "run").exists()
