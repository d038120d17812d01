"""The RL² baseline (benchmarks/baselines/rl2.py): it learns, and its hidden state lives for one trial."""
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.torch
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from baselines.rl2 import RL2, RL2Config  # noqa: E402

from mlsh_core.tasks import TaskDefaults, TaskDistribution  # noqa: E402


class PickEnv(gym.Env):
    """Each step pick one of 3 arms; reward 1 for the task's arm. Observation: a constant."""

    def __init__(self, episode_length=4):
        self.observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(3)
        self.episode_length, self.task, self.t = episode_length, 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and "task" in options:
            self.task = options["task"]
        self.t = 0
        return np.ones(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.ones(1, np.float32), float(action == self.task), False, self.t >= self.episode_length, {}


class PickTasks(TaskDistribution):
    name, env_id = "pick", "test/Pick-v0"
    defaults = TaskDefaults(episode_length=4, macro_duration=2, num_subs=2, warmup=1, joint=1)

    def __init__(self, arms=(2,)):
        super().__init__()
        self.arms = list(arms)

    def task_set(self):
        return self.arms

    def make_env(self, **kwargs):
        return PickEnv()

    def make_vec(self, num_envs):
        return gym.vector.SyncVectorEnv([PickEnv for _ in range(num_envs)],
                                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def test_rl2_learns_a_fixed_goal_on_a_tiny_budget():
    torch.set_num_threads(1)
    agent = RL2(PickTasks(), RL2Config(envs=8, tasks_per_iteration=2, lr=3e-3), seed=0)
    first = np.mean(agent.iteration([2, 2]))
    agent.train(total_steps=12 * 2 * 8 * 8)  # 12 iterations of 2 tasks x 8 trials x 8 steps
    curve = agent.finetune(2, iterations=2)
    assert first < 2.0  # random: 4/3 per 4-step episode
    assert min(curve) > 3.5, curve  # the right arm nearly every step
    agent.close()


def test_hidden_state_is_kept_across_a_trials_episodes_and_reset_between_trials():
    agent = RL2(PickTasks(arms=(0, 1, 2)), RL2Config(envs=3, tasks_per_iteration=2, episodes_per_trial=3), seed=1)
    L, T = 4, 12
    first, second = agent.collect([0, 1], record_hidden=True), agent.collect([2, 0], record_hidden=True)
    for batch in (first, second):
        assert batch.hidden.shape == (T, 6, agent.cfg.hidden)
        assert torch.all(batch.hidden[0] == 0)  # every trial starts from zero, whatever came before
        assert torch.all(batch.hidden[1:].abs().sum(-1) > 0)  # and is never reset inside it
        # the hidden state at the second episode's start continues the first episode's
        with torch.no_grad():
            _, _, h = agent.net(batch.x[:L], torch.zeros(1, 6, agent.cfg.hidden))
        assert torch.allclose(h[0], batch.hidden[L], atol=1e-5)
        # inputs: previous done is 1 exactly at the first step of each later episode; previous reward
        done = batch.x[:, :, -1]
        assert torch.all(done[[L, 2 * L]] == 1) and done.sum() == 2 * 6
        one_hot = batch.x[1:, :, 1:4].argmax(-1)
        assert torch.equal(one_hot, batch.actions[:-1])
    assert len(first.episode_returns[0]) == 3 * 3  # 3 envs x 3 episodes per trial, per task


def test_rl2_refuses_continuous_actions_and_bad_settings():
    class BoxTasks(PickTasks):
        def make_vec(self, num_envs):
            env = super().make_vec(num_envs)
            env.single_action_space = gym.spaces.Box(-1, 1, (2,))
            return env

    with pytest.raises(ValueError, match="Discrete action space"):
        RL2(BoxTasks())
    with pytest.raises(ValueError, match="episodes_per_trial must be >= 1"):
        RL2(PickTasks(), RL2Config(episodes_per_trial=0))
