"""The meta-loop with scripted learners: task-mixed φ updates, staggering, state round trip, NaN stops."""
import math

import numpy as np
import pytest

from conftest import ScriptedLearner
from mlsh_core import registry
from mlsh_core.trainer import MetaTrainer, RunConfig, TrainingError


@pytest.fixture(autouse=True)
def _names(scripted_names):
    """The scripted learner and the count task, by name."""


def _cfg(**kw):
    base = dict(task="count", master="scripted", sub="scripted", groups=3, warmup=2, joint=1, rollout_steps=12,
                envs_per_group=2, total_steps=10_000, seed=1)
    return RunConfig(**{**base, **kw})


def test_stagger_puts_one_group_at_a_time_in_its_joint_phase_and_keeps_phi_busy():
    t = MetaTrainer(_cfg())
    updates_per_iteration = []
    for _ in range(9):
        before = [len(s.views) for s in t.subs]
        results, _ = t.step()
        joint = [r.group for r in results if r.phase == "joint"]
        got = [len(s.views) - b for s, b in zip(t.subs, before)]
        updates_per_iteration.append((joint, got))
    # W=2, U=1, G=3: offsets 0, 1, 2 -> from iteration 2 on exactly one group is in its joint phase
    assert [j for j, _ in updates_per_iteration] == [[], [], [0], [1], [2], [0], [1], [2], [0]]
    for _, got in updates_per_iteration[2:]:
        assert sum(got) >= 1
    assert t.env_steps == 9 * 3 * 12
    t.close()


def test_one_phi_update_mixes_the_joint_groups_tasks():
    t = MetaTrainer(_cfg(stagger=False))
    for _ in range(3):
        results, _ = t.step()
    assert all(r.phase == "joint" for r in results)
    views = [s.views[-1] for s in t.subs if s.views]
    assert sum(len(v) for v in views) == 3 * 12  # every step of every joint group, once
    env_ids = np.concatenate([v.env_ids for v in views])
    assert set((env_ids // 2).tolist()) == {0, 1, 2}  # one update holds all three groups' experience
    tasks = np.concatenate([v.obs[:, 1] for v in views])  # CountEnv observes its task
    assert set(tasks.tolist()) == {float(r.task) for r in results} and len({r.task for r in results}) > 1
    t.close()


def test_switch_mode_across_needs_declared_values_and_advantages(monkeypatch):
    """Refused before training: a sub-policy learner that returns no value, or that ignores the advantages."""
    import gymnasium as gym

    for name, act_extras, view_extras, message in (("novalue", (), ("advantages",), "'value' extra"),
                                                   ("noadv", ("value",), (), "does not use them")):
        cls = type(name, (ScriptedLearner,), {"spec": ScriptedLearner.spec.__class__(
            name, ("sub",), (gym.spaces.Discrete,), act_extras=act_extras, view_extras=view_extras)})
        monkeypatch.setattr(f"conftest.{name}", cls, raising=False)
        monkeypatch.setitem(registry.BUILTIN["mlsh.learners"], name, f"conftest:{name}")
        registry.available.cache_clear()
        MetaTrainer(_cfg(sub=name)).close()  # truncate: fine
        with pytest.raises(ValueError, match=message):
            MetaTrainer(_cfg(sub=name, switch_mode="across"))


def test_learners_are_told_whether_the_core_reads_their_acting_value():
    """Only --switch-mode across reads a sub-policy's "value" extra (GAE over the whole rollout)."""
    for mode, subs_read in (("truncate", False), ("across", True)):
        t = MetaTrainer(_cfg(switch_mode=mode))
        t.step()  # a group makes its master when it starts a task
        assert [s.context.act_values for s in t.subs] == [subs_read] * len(t.subs)
        masters = [g.master for g in t.groups if g.master is not None]
        assert masters and not any(m.context.act_values for m in masters)
        t.close()


def test_env_return_is_computed_only_for_a_learner_that_reads_it(monkeypatch):
    import gymnasium as gym

    cls = type("plain", (ScriptedLearner,), {"spec": ScriptedLearner.spec.__class__(
        "plain", ("master", "sub"), (gym.spaces.Discrete,), act_extras=("value",))})
    monkeypatch.setattr("conftest.plain", cls, raising=False)
    monkeypatch.setitem(registry.BUILTIN["mlsh.learners"], "plain", "conftest:plain")
    registry.available.cache_clear()
    for sub, expected in (("plain", False), ("scripted", True)):
        t = MetaTrainer(_cfg(sub=sub, stagger=False))
        for _ in range(3):
            t.step()
        assert all(("env_return" in s.views[-1].extras) == expected for s in t.subs if s.views)
        t.close()


def test_bad_settings_name_the_setting():
    for field in ("macro_duration", "num_subs", "rollout_steps"):
        with pytest.raises(ValueError, match=field):
            MetaTrainer(_cfg(**{field: 0}))
    with pytest.raises(ValueError, match="warmup must be a non-negative integer"):
        MetaTrainer(_cfg(warmup=-1))
    with pytest.raises(registry.UnknownNameError, match="valid: .*count"):
        MetaTrainer(_cfg(task="nope"))
    registry.BUILTIN["mlsh.learners"]["no-backend"] = "no_such_backend.learner:Learner"
    registry.available.cache_clear()
    try:
        with pytest.raises(registry.UnknownNameError,
                           match="'no-backend' .* cannot be imported.*is its package installed"):
            MetaTrainer(_cfg(master="no-backend"))
    finally:
        del registry.BUILTIN["mlsh.learners"]["no-backend"]
        registry.available.cache_clear()


def test_role_and_action_space_are_checked_before_training(monkeypatch):
    import gymnasium as gym

    class BoxOnly(ScriptedLearner):
        spec = ScriptedLearner.spec.__class__("boxonly", ("sub",), (gym.spaces.Box,))

    monkeypatch.setattr("conftest.BoxOnly", BoxOnly, raising=False)
    monkeypatch.setitem(registry.BUILTIN["mlsh.learners"], "boxonly", "conftest:BoxOnly")
    registry.available.cache_clear()
    with pytest.raises(ValueError, match="cannot be the master"):
        MetaTrainer(_cfg(master="boxonly"))
    with pytest.raises(ValueError, match="action spaces: Box"):
        MetaTrainer(_cfg(sub="boxonly"))


def test_nan_reward_stops_training_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    t = MetaTrainer(_cfg(total_steps=3 * 36, checkpoint_every=1), tmp_path)
    t.train()
    saved = (tmp_path / "checkpoint.mlsh").read_bytes()
    t2 = MetaTrainer.from_checkpoint(tmp_path, total_steps=10 * 36)
    import conftest

    original = conftest.CountEnv.step

    def bad_step(self, action):
        obs, r, term, trunc, info = original(self, action)
        return obs, (math.nan if self.t == 3 else r), term, trunc, info

    monkeypatch.setattr(conftest.CountEnv, "step", bad_step)
    with pytest.raises(TrainingError, match="non-finite reward"):
        t2.train()
    assert (tmp_path / "checkpoint.mlsh").read_bytes() == saved
    assert MetaTrainer.from_checkpoint(tmp_path).iteration == 3


def test_nan_loss_stops_training(tmp_path, monkeypatch):
    monkeypatch.setattr(ScriptedLearner, "update", lambda self, view: {"loss": float("nan")})
    with pytest.raises(TrainingError, match="non-finite loss"):
        MetaTrainer(_cfg(), tmp_path).train()


def test_state_round_trip_and_resume_equal_uninterrupted(tmp_path):
    full = MetaTrainer(_cfg(total_steps=6 * 36), tmp_path / "full")
    full.train()
    part = MetaTrainer(_cfg(total_steps=3 * 36), tmp_path / "part")
    part.train()
    resumed = MetaTrainer.from_checkpoint(tmp_path / "part", total_steps=6 * 36)
    assert resumed.iteration == 3
    resumed.train()
    assert (tmp_path / "full" / "metrics.csv").read_text() == (tmp_path / "part" / "metrics.csv").read_text()
    np.testing.assert_equal(full.state()["groups"], resumed.state()["groups"])


def test_no_warmup_runs_every_iteration_joint():
    """W=0, the paper's no-warmup ablation: accepted, and φ trains from a fresh master's first iteration."""
    t = MetaTrainer(_cfg(warmup=0))
    for _ in range(3):
        results, _ = t.step()
        assert all(r.phase == "joint" and r.iteration_in_task == 0 for r in results)
    assert all(r.task_count == 3 for r in results)  # W+U = 1: a new task every iteration
    assert sum(len(v) for s in t.subs for v in s.views) == 3 * 3 * 12
    t.close()


def test_master_on_the_sub_policies_timescale():
    """N=1: accepted; the master decides every step, so its view has one row per env step."""
    t = MetaTrainer(_cfg(macro_duration=1))
    t.step()
    master = t.groups[0].master
    assert len(master.views[-1]) == 12
    t.close()


def test_stratified_sampling_keeps_every_iterations_groups_spread(monkeypatch):
    from conftest import CountTasks

    monkeypatch.setattr(CountTasks, "task_set", lambda self: [0, 1, 2, 3, 4, 5], raising=False)
    monkeypatch.setattr(CountTasks, "stratum", lambda self, task: "even" if task % 2 == 0 else "odd", raising=False)
    t = MetaTrainer(_cfg(groups=4, task_sampling="stratified"))
    for _ in range(14):  # W+U = 3: every group takes 4 or more tasks, staggered
        results, _ = t.step()
        assert sorted(r.task % 2 for r in results) == [0, 0, 1, 1]
    assert max(g.task_count for g in t.groups) >= 4
    t.close()


def _resumed_equals_whole(tmp_path, **kw) -> MetaTrainer:
    """A run of 6 iterations' steps against one of 3 resumed to 6: the same metrics and groups' state.
    Returns the resumed trainer."""
    whole = MetaTrainer(_cfg(**kw, total_steps=6 * 36), tmp_path / "whole")
    whole.train()
    part = MetaTrainer(_cfg(**kw, total_steps=3 * 36), tmp_path / "part")
    part.train()
    resumed = MetaTrainer.from_checkpoint(tmp_path / "part", total_steps=6 * 36)
    resumed.train()
    assert (tmp_path / "whole" / "metrics.csv").read_text() == (tmp_path / "part" / "metrics.csv").read_text()
    np.testing.assert_equal(whole.state()["groups"], resumed.state()["groups"])
    return resumed


def test_master_obs_none_gives_the_masters_a_constant_and_changes_nothing_else(tmp_path):
    from mlsh_core.learner import BlindMaster

    with pytest.raises(ValueError, match="master_obs must be one of full, none"):
        MetaTrainer(_cfg(master_obs="joints"))
    full, blind = MetaTrainer(_cfg()), MetaTrainer(_cfg(master_obs="none"))
    for _ in range(2):  # W+U = 3: each group's first master, with its views
        full.step()
        blind.step()
    for g_full, g_blind in zip(full.groups, blind.groups):
        assert isinstance(g_blind.master, BlindMaster) and not isinstance(g_full.master, BlindMaster)
        assert g_blind.master.observation_space == full.obs_space
        assert g_blind.master.inner.observation_space.shape == (1,)
        seen, want = g_blind.master.inner.views[-1], g_full.master.views[-1]
        assert seen.obs.shape == (len(want), 1) and not seen.obs.any() and not seen.next_obs.any()
        assert np.abs(want.obs).sum() > 0  # the full master did see the state
        for name in ("actions", "rewards", "terminated", "ends", "durations", "env_ids"):
            np.testing.assert_array_equal(getattr(seen, name), getattr(want, name), err_msg=name)
    full.close()
    blind.close()
    # a blind run resumes exactly, as blind
    resumed = _resumed_equals_whole(tmp_path, master_obs="none")
    assert isinstance(resumed.groups[0].master, BlindMaster)


def test_relative_master_reward_changes_only_the_masters_rewards_and_resumes_exactly(tmp_path):
    from mlsh_core.views import relative_master_rewards

    with pytest.raises(ValueError, match="master_reward must be one of env, relative"):
        MetaTrainer(_cfg(master_reward="regret"))
    with pytest.raises(ValueError, match="engine local"):
        MetaTrainer(_cfg(master_reward="relative", engine="ray"))
    env, rel = MetaTrainer(_cfg()), MetaTrainer(_cfg(master_reward="relative"))
    for _ in range(2):
        env.step()
        rel.step()
    seen = [g.master.views[-1] for g in rel.groups]
    want = relative_master_rewards([g.master.views[-1] for g in env.groups], env.cfg.num_subs)
    assert any(np.abs(w.rewards - e.master.views[-1].rewards).max() > 0 for w, e in zip(want, env.groups))
    for s, w in zip(seen, want):  # the scripted masters act alike, so the rollouts are the same
        for name in ("obs", "actions", "rewards", "terminated", "ends", "durations", "env_ids"):
            np.testing.assert_array_equal(getattr(s, name), getattr(w, name), err_msg=name)
    env.close()
    rel.close()
    assert _resumed_equals_whole(tmp_path, master_reward="relative").cfg.master_reward == "relative"
