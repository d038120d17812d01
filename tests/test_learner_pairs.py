"""Every pair of registered learners (master x sub) on moving_bandits and four_rooms: a tiny training that
reaches the joint phase, or a clear error before training where the pair cannot work.

Learners whose backend does not import (e.g. ppo-jax without jax) are skipped with the reason; a new
learner is covered as soon as it is registered.
"""
import math

import gymnasium as gym
import pytest

from mlsh_core import registry
from mlsh_core.trainer import MetaTrainer, RunConfig

TASKS = ("moving_bandits", "four_rooms")
BACKEND_MARKS = {"ppo-torch": pytest.mark.torch, "dqn": pytest.mark.torch, "ppo-jax": pytest.mark.jax}


def _learners():
    out = {}
    for name in sorted(registry.available("mlsh.learners")):
        try:
            out[name] = registry.load_learner(name), None
        except Exception as exc:  # noqa: BLE001 - reported as the skip reason
            out[name] = None, f"{name} does not import: {exc}"
    return out


LEARNERS = _learners()


def _pairs():
    for task in TASKS:
        for master, (_, m_skip) in LEARNERS.items():
            for sub, (_, s_skip) in LEARNERS.items():
                marks = [BACKEND_MARKS[n] for n in {master, sub} if n in BACKEND_MARKS]
                if m_skip or s_skip:
                    marks.append(pytest.mark.skip(reason=m_skip or s_skip))
                yield pytest.param(task, master, sub, marks=marks, id=f"{task}-{master}-{sub}")


def _expected_refusal(task, master, sub):
    tasks = registry.load_task(task)()
    env = tasks.make_env()
    space = env.action_space
    env.close()
    m_cls, s_cls = LEARNERS[master][0], LEARNERS[sub][0]
    if "master" not in m_cls.spec.roles:
        return f"learner '{master}' cannot be the master"
    if not isinstance(gym.spaces.Discrete(tasks.defaults.num_subs), m_cls.spec.action_spaces):
        return f"learner '{master}' cannot act in"
    if "sub" not in s_cls.spec.roles:
        return f"learner '{sub}' cannot be the sub"
    if not isinstance(space, s_cls.spec.action_spaces):
        return f"learner '{sub}' cannot act in"
    return None


@pytest.mark.parametrize("task, master, sub", list(_pairs()))
def test_pair_trains_or_refuses_before_training(task, master, sub):
    cfg = RunConfig(task=task, master=master, sub=sub, groups=2, envs_per_group=4, rollout_steps=100, warmup=1,
                    joint=2, total_steps=600, stagger=False)
    refusal = _expected_refusal(task, master, sub)
    if refusal:
        with pytest.raises(ValueError, match=refusal):
            MetaTrainer(cfg)
        return
    trainer = MetaTrainer(cfg)
    sub_updates = 0
    try:
        while trainer.env_steps < cfg.total_steps:
            results, sub_metrics = trainer.step()
            assert all(math.isfinite(v) for r in results for v in r.master_metrics.values())
            sub_updates += sum(bool(m) for m in sub_metrics)
    finally:
        trainer.close()
    assert trainer.env_steps == 600 and sub_updates > 0  # the joint phase was reached and φ was updated


@pytest.mark.torch
@pytest.mark.mujoco
def test_dqn_on_a_box_task_is_refused_before_training():
    """A Discrete-only sub-policy learner on a Box task (the Ant): a clear error, before any env is stepped."""
    pytest.importorskip("mujoco")
    if LEARNERS["dqn"][0] is None:
        pytest.skip(LEARNERS["dqn"][1])
    with pytest.raises(ValueError, match=r"learner 'dqn' cannot act in Box\(.*as the sub .*supports action spaces: "
                                         r"Discrete"):
        MetaTrainer(RunConfig(task="ant_twowalk", master="ppo-torch", sub="dqn", groups=1, envs_per_group=1))
