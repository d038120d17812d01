"""DQN: the gamma^N bootstrap of macro transitions, double-DQN learning, epsilon schedule, fresh masters."""
import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("torch")
pytestmark = pytest.mark.torch

from mlsh_learners.dqn import DQN  # noqa: E402
from mlsh_core.learner import LearnerContext, check_learner_fits  # noqa: E402
from mlsh_core.trainer import MetaTrainer, RunConfig  # noqa: E402
from mlsh_core.views import View  # noqa: E402

OBS = gym.spaces.Box(0.0, 1.0, (2,), np.float32)


def make(role="master", warmup=8, seed=0, **config):
    ctx = LearnerContext(role=role, index=0, num_envs=4, macro_duration=3, warmup=warmup, joint=1, rollout_steps=12)
    return DQN(OBS, gym.spaces.Discrete(2), ctx, config, seed)


def view(obs, actions, rewards, next_obs, terminated, durations):
    n = len(rewards)
    return View(obs=np.asarray(obs, np.float32), actions=np.asarray(actions, np.int64),
                rewards=np.asarray(rewards, np.float32), next_obs=np.asarray(next_obs, np.float32),
                terminated=np.asarray(terminated, bool), ends=np.ones(n, bool), durations=np.asarray(durations),
                env_ids=np.zeros(n, np.int64))


def test_dqn_refuses_box_actions_with_a_clear_error():
    with pytest.raises(ValueError, match=r"learner 'dqn' cannot act in Box.*supports action spaces: Discrete"):
        check_learner_fits(DQN, "sub", gym.spaces.Box(-1, 1, (2,)))
    ctx = LearnerContext("sub", 0, 2, 1, 1, 1, 10)
    with pytest.raises(ValueError, match="dqn needs a Discrete action space"):
        DQN(OBS, gym.spaces.Box(-1, 1, (2,)), ctx, {}, 0)


def test_macro_transitions_bootstrap_with_gamma_to_the_duration():
    """s0 --(macro step of 3 env steps, reward sum 0)--> s1 --(1 step, reward 1, terminal)--> end.

    Q(s0, a) must converge to 0 + 0.9^3 * 1 (not 0.9 * 1: the bootstrap spans the macro step's N steps)."""
    dqn = make(gamma=0.9, learning_starts=1, batch_size=16, replay_ratio=16, target_update_interval=10, lr=3e-3)
    s0, s1 = [1.0, 0.0], [0.0, 1.0]
    batch = view([s0, s0, s1, s1], [0, 1, 0, 1], [0.0, 0.0, 1.0, 1.0], [s1, s1, s1, s1],
                 [False, False, True, True], [3, 3, 1, 1])
    np.testing.assert_allclose(dqn.buffer["discounts"][:0], [])  # nothing stored yet
    for _ in range(150):
        dqn.update(batch)
    np.testing.assert_allclose(dqn.buffer["discounts"][:4], [0.9 ** 3, 0.9 ** 3, 0.0, 0.0], rtol=1e-6)
    q = dqn.act(np.array([s0, s1], np.float32), np.zeros(2, np.int64), False)[1]["value"]
    assert abs(q[0] - 0.729) < 0.05 and abs(q[1] - 1.0) < 0.05, q


def test_dqn_learns_a_contextual_choice_and_acts_greedily():
    dqn = make(learning_starts=8, replay_ratio=8)
    rng = np.random.default_rng(0)
    for _ in range(40):
        state = rng.integers(2, size=16)
        obs = np.eye(2, dtype=np.float32)[state]
        actions, _ = dqn.act(obs, np.arange(16) % 4, True)
        dqn.update(view(obs, actions, (actions == 1 - state).astype(np.float32), obs, np.ones(16, bool),
                        np.ones(16, np.int64)))
    np.testing.assert_array_equal(dqn.act(np.eye(2, dtype=np.float32), np.zeros(2), False)[0], [1, 0])


def test_epsilon_decays_within_the_warmup_then_stays_final():
    dqn = make(warmup=8, learning_starts=10**6)  # schedule over ceil(8 / 4) = 2 updates
    one = view([[1, 0]], [0], [0.0], [[1, 0]], [False], [3])
    seen = [dqn.epsilon()]
    for _ in range(4):
        seen.append(dqn.update(one)["epsilon"])
    np.testing.assert_allclose(seen, [1.0, 0.525, 0.05, 0.05, 0.05])
    assert dqn.epsilon(training=False) == 0.05
    assert make(exploration_updates=4).epsilon() == 1.0


def test_replay_ratio_sets_gradient_steps_per_new_transition():
    dqn = make(learning_starts=1, batch_size=8, replay_ratio=2.0)
    out = dqn.update(view([[1, 0]] * 20, [0] * 20, [1.0] * 20, [[1, 0]] * 20, [True] * 20, [1] * 20))
    assert out["grad_steps"] == math.ceil(2.0 * 20 / 8) and math.isfinite(out["loss"])


def test_each_master_instance_starts_with_an_empty_buffer():
    a = make()
    a.update(view([[1, 0]] * 5, [0] * 5, [1.0] * 5, [[1, 0]] * 5, [True] * 5, [1] * 5))
    b = make()
    assert a.state()["size"] == 5 and b.state()["size"] == 0 and b.epsilon() == 1.0


def test_dqn_master_in_the_trainer_gets_fresh_instances_per_task():
    trainer = MetaTrainer(RunConfig(task="four_rooms", master="dqn", sub="ppo-torch", groups=1, envs_per_group=4,
                                    rollout_steps=100, warmup=1, joint=1, total_steps=600, stagger=False))
    masters = []
    for _ in range(3):
        trainer.step()
        masters.append(trainer.groups[0].master)
    # a task lasts W + U = 2 iterations; the next task's master is built when the last one ends
    assert masters[0] is not masters[1] and masters[1] is masters[2]
    # D=100 over 4 envs is 25 steps each = one macro step (N=25): 4 transitions per iteration, not carried over
    assert masters[0].state()["size"] == 8 and masters[2].state()["size"] == 4
    trainer.close()
