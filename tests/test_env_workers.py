"""Env worker processes: a run's metrics do not depend on where its envs step; worker failures are clear."""
import numpy as np
import pytest

from mlsh_core.env_workers import SPIN_SECONDS, EnvWorkerError, EnvWorkers, spin_seconds
from mlsh_core.trainer import MetaTrainer, RunConfig
from mlsh_envs.moving_bandits import MovingBanditsTasks


def _rows(cfg: RunConfig) -> list[dict]:
    rows: list[dict] = []
    t = MetaTrainer(cfg)
    try:
        t.train(on_iteration=rows.extend)
        subs = [s.parameters() for s in t.subs]
    finally:
        t.close()
    return [{k: v for k, v in r.items() if k != "time"} for r in rows], subs


@pytest.mark.torch
def test_workers_give_the_same_run_as_the_local_envs():
    pytest.importorskip("torch")
    base = dict(task="moving_bandits", groups=3, warmup=1, joint=1, rollout_steps=200, envs_per_group=4,
                total_steps=4 * 3 * 200, seed=5, master_opts={"epochs": 1}, sub_opts={"epochs": 1})
    local, local_subs = _rows(RunConfig(**base))
    assert len(local) == 12
    # φ was updated: the views travelled too
    assert any("sub0/policy_loss" in r and float(r["sub0/active_steps"]) > 0 for r in local)
    for workers in (1, 2):  # 1: groups 0 and 2 in the worker, one message for both; 2: group 2 stays here
        remote, remote_subs = _rows(RunConfig(**base, env_workers=workers))
        assert local == remote
        for a, b in zip(local_subs, remote_subs):
            np.testing.assert_equal(a, b)


def test_the_trainers_process_keeps_one_slot_of_groups():
    workers = EnvWorkers(2)
    try:
        assert [workers.slot(g) for g in range(6)] == [0, 1, 2, 0, 1, 2]
        assert workers.make_vec(MovingBanditsTasks(), 2, group=2) is None  # slot 2: stepped by the trainer
        assert workers.make_vec(MovingBanditsTasks(), 2, group=3) is not None
    finally:
        workers.close()


def test_processes_poll_their_pipes_only_with_a_core_each():
    assert spin_seconds(0) == SPIN_SECONDS  # the trainer alone always has a core
    assert spin_seconds(10**6) == 0.0  # more processes than cores: sleep on the pipe, leave the core


def test_groups_of_one_worker_step_together_or_alone():
    """Two groups in one worker: stepped together (one message) or one alone, and a reset between
    steps, each group gets its own env's results."""
    tasks = MovingBanditsTasks()
    workers = EnvWorkers(1)
    try:
        remote = [workers.make_vec(tasks, 2, group=g) for g in (0, 2)]
        local = [tasks.make_vec(2) for _ in range(2)]
        for i, (r, loc) in enumerate(zip(remote, local)):
            np.testing.assert_array_equal(r.reset(seed=i, options={"task": i})[0],
                                          loc.reset(seed=i, options={"task": i})[0])
        rng = np.random.default_rng(0)
        for t in range(40):
            acts = [rng.integers(5, size=2) for _ in range(2)]
            if t % 3 == 0:  # one group alone: its step goes when it is collected
                out = [remote[0].step(acts[0])]
                want = [local[0].step(acts[0])]
            else:
                for r, a in zip(remote, acts):
                    r.step_async(a)
                if t % 5 == 0:  # a reset of group 0 while both steps are in flight: they are kept
                    remote[1].reset(seed=9, options={"task": 1})
                    local[1].step(acts[1])
                    local[1].reset(seed=9, options={"task": 1})
                    out, want = [remote[0].step_wait()], [local[0].step(acts[0])]
                    remote[1].step_wait()
                else:
                    out = [r.step_wait() for r in reversed(remote)][::-1]
                    want = [loc.step(a) for loc, a in zip(local, acts)]
            for got, exp in zip(out, want):
                for x, y in zip(got[:4], exp[:4]):
                    np.testing.assert_array_equal(x, y)
        with pytest.raises(EnvWorkerError, match="group 0 stepped again"):
            remote[0].step_async(acts[0])
            remote[0].step_async(acts[0])
    finally:
        workers.close()


def test_a_remote_vector_env_steps_like_the_local_one():
    tasks = MovingBanditsTasks()
    workers = EnvWorkers(2)
    try:
        remote = workers.make_vec(tasks, 3, group=1)  # slot 1 of 3: a worker
        local = tasks.make_vec(3)
        assert remote.single_observation_space == local.single_observation_space
        assert remote.metadata["autoreset_mode"] == local.metadata["autoreset_mode"]
        o1, _ = remote.reset(seed=7, options={"task": 1})
        o2, _ = local.reset(seed=7, options={"task": 1})
        np.testing.assert_array_equal(o1, o2)
        rng = np.random.default_rng(0)
        for _ in range(60):  # past an episode's end: same-step autoreset in both
            a = rng.integers(5, size=3)
            remote.step_async(a)
            r1 = remote.step_wait()
            r2 = local.step(a)
            for x, y in zip(r1[:4], r2[:4]):
                np.testing.assert_array_equal(x, y)
        remote.close()
        local.close()
    finally:
        workers.close()


def test_an_env_error_in_a_worker_names_the_group_and_the_cause():
    workers = EnvWorkers(1)
    try:
        env = workers.make_vec(MovingBanditsTasks(), 2, group=4)
        with pytest.raises(EnvWorkerError, match="group 4.*task"):
            env.reset(seed=0, options={"task": 7})  # not a Moving Bandits task
    finally:
        workers.close()


def test_a_dead_worker_is_reported_not_waited_for():
    workers = EnvWorkers(1)
    try:
        env = workers.make_vec(MovingBanditsTasks(), 2, group=0)
        workers._procs[0].kill()
        workers._procs[0].join()
        with pytest.raises(EnvWorkerError, match="group 0"):
            env.reset(seed=0)
    finally:
        workers.close()


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_env_workers_must_be_a_count(bad):
    with pytest.raises(ValueError, match="env_workers"):
        RunConfig(task="moving_bandits", env_workers=bad).resolved(MovingBanditsTasks())
