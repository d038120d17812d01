"""RL² (Duan et al. 2016), the recurrent meta-learning baseline of the paper's Moving Bandits figure.

A GRU policy trained with PPO on *trials*: a trial is ``episodes_per_trial`` consecutive episodes of
one task. The hidden state is kept across the episodes of a trial, so the policy can work out within
the trial which task it is on (in Moving Bandits: which of the two shown goals pays), and it is reset
to zero between trials. Each step the network sees the observation, the previous action (one-hot),
the previous reward and whether the previous step ended an episode. The return it maximises is the
whole trial's (no cut at episode ends inside a trial); the trial's end is terminal.

Reads top to bottom like CleanRL's ``ppo_atari_lstm.py``: config, network, trials (the rollout),
the PPO update over whole trials (back-propagation through the trial), meta-training, and
evaluation on one task (weights frozen, or fine-tuned with the same update on that task only). Discrete action spaces only.

    agent = RL2(tasks, RL2Config(), seed=0)
    agent.train(total_steps=2_000_000)
    curve = agent.finetune(task, iterations=9)   # mean episode return per iteration (weights frozen)
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

from mlsh_core.tasks import Task, TaskDistribution, TaskSampler


# ------------------------------------------------------------------------------------------ config
@dataclass
class RL2Config:
    episodes_per_trial: int = 2  # one episode to find out which goal pays, one to use it (and the first's rest)
    envs: int = 20  # trials in parallel per task; envs * trial steps = 2000 = MLSH's D per group
    tasks_per_iteration: int = 8  # one task per vector env and iteration, like MLSH's G groups
    episode_length: int | None = None  # None: the task's
    hidden: int = 64
    lr: float = 1e-3
    epochs: int = 4
    minibatches: int = 2  # split by trials: each minibatch is whole sequences (a GRU pass costs ~ the same at 20 or 40)
    gamma: float = 0.99
    lam: float = 0.95
    clip_coef: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    reward_scale: float = 0.1  # for the value targets only (returns of ~100 per trial); inputs see the raw reward

    def check(self) -> None:
        for name in ("episodes_per_trial", "envs", "tasks_per_iteration", "hidden", "epochs", "minibatches"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"RL2Config.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.minibatches > self.envs * self.tasks_per_iteration:
            raise ValueError(f"RL2Config.minibatches ({self.minibatches}) cannot exceed the trials per iteration "
                             f"({self.envs * self.tasks_per_iteration})")


# ----------------------------------------------------------------------------------------- network
def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias: float = 0.0) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


class RL2Net(nn.Module):
    """[obs, one-hot previous action, previous reward, previous done] -> tanh layer -> GRU -> policy, value."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int) -> None:
        super().__init__()
        self.obs_dim, self.n_actions, self.hidden = obs_dim, n_actions, hidden
        self.encoder = nn.Sequential(layer_init(nn.Linear(obs_dim + n_actions + 2, hidden)), nn.Tanh())
        self.gru = nn.GRU(hidden, hidden)
        for name, param in self.gru.named_parameters():
            if "bias" in name:
                nn.init.constant_(param, 0.0)
            else:
                nn.init.orthogonal_(param, 1.0)
        self.actor = layer_init(nn.Linear(hidden, n_actions), std=0.01)
        self.critic = layer_init(nn.Linear(hidden, 1), std=1.0)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x`` (T, B, inputs), ``h`` (1, B, hidden) -> logits (T, B, A), values (T, B), last hidden."""
        out, h = self.gru(self.encoder(x), h)
        return self.actor(out), self.critic(out).squeeze(-1), h

    def inputs(self, obs: np.ndarray, prev_action: np.ndarray, prev_reward: np.ndarray,
               prev_done: np.ndarray) -> torch.Tensor:
        one_hot = np.eye(self.n_actions, dtype=np.float32)[prev_action]
        x = np.concatenate([obs.reshape(len(obs), -1).astype(np.float32), one_hot,
                            prev_reward[:, None].astype(np.float32), prev_done[:, None].astype(np.float32)], axis=1)
        return torch.from_numpy(x)


# ------------------------------------------------------------------------------------------ trials
@dataclass
class Trials:
    """One iteration's experience: B = tasks x envs trials of T steps each, time-major."""

    x: torch.Tensor  # (T, B, inputs)
    actions: torch.Tensor  # (T, B)
    logp: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    episode_returns: list[list[float]]  # per task, the returns of its finished episodes
    hidden: torch.Tensor | None = None  # (T, B, hidden) before each step, when asked for


class RL2:
    """The RL² agent: its network, optimizer, one vector env per task slot, and its RNG streams."""

    def __init__(self, tasks: TaskDistribution, cfg: RL2Config | None = None, seed: int = 0) -> None:
        self.tasks, self.cfg = tasks, cfg or RL2Config()
        self.cfg.check()
        self.episode_length = self.cfg.episode_length or tasks.defaults.episode_length
        self.trial_steps = self.cfg.episodes_per_trial * self.episode_length
        root = np.random.SeedSequence(seed)
        torch_seed, env_seed, task_seed = (int(s.generate_state(1)[0]) for s in root.spawn(3))
        self.gen = torch.Generator().manual_seed(torch_seed)
        self.rng = np.random.default_rng(env_seed)
        self.sampler = TaskSampler(tasks, np.random.default_rng(task_seed))
        self.envs: list[gym.vector.VectorEnv] = []
        probe = self._env(0)
        if not isinstance(probe.single_action_space, gym.spaces.Discrete):
            raise ValueError(f"RL2 needs a Discrete action space, {tasks.name!r} has {probe.single_action_space}")
        obs_dim = int(np.prod(probe.single_observation_space.shape))
        torch.manual_seed(torch_seed)  # the network's initial weights
        self.net = RL2Net(obs_dim, int(probe.single_action_space.n), self.cfg.hidden)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.cfg.lr, eps=1e-5, fused=True)
        self.env_steps = 0

    def _env(self, slot: int) -> gym.vector.VectorEnv:
        while len(self.envs) <= slot:
            self.envs.append(self.tasks.make_vec(self.cfg.envs))
        return self.envs[slot]

    def collect(self, tasks: list[Task], record_hidden: bool = False) -> Trials:
        """One trial in each of the ``envs`` sub-envs of one vector env per task; hidden state starts at zero."""
        cfg, net, T = self.cfg, self.net, self.trial_steps
        envs = [self._env(i) for i in range(len(tasks))]
        E, B = cfg.envs, cfg.envs * len(tasks)
        obs = np.concatenate([env.reset(seed=int(self.rng.integers(2**31)), options={"task": task})[0]
                              for env, task in zip(envs, tasks)])
        prev_a, prev_r, prev_d = np.zeros(B, np.int64), np.zeros(B, np.float32), np.zeros(B, bool)
        h = torch.zeros(1, B, net.hidden)
        xs, acts, logps, vals, rews = [], [], [], [], np.zeros((T, B), np.float32)
        hiddens = []
        running = np.zeros(B)
        finished: list[list[float]] = [[] for _ in tasks]
        with torch.no_grad():
            for t in range(T):
                x = net.inputs(obs, prev_a, prev_r, prev_d)
                if record_hidden:
                    hiddens.append(h[0].clone())
                logits, value, h = net(x[None], h)
                dist = torch.distributions.Categorical(logits=logits[0])
                a = torch.multinomial(dist.probs, 1, generator=self.gen)[:, 0]
                xs.append(x)
                acts.append(a)
                logps.append(dist.log_prob(a))
                vals.append(value[0])
                a_np = a.numpy()
                nxt, done = [], np.zeros(B, bool)
                for i, env in enumerate(envs):
                    sl = slice(i * E, (i + 1) * E)
                    o, r, term, trunc, _ = env.step(a_np[sl])
                    nxt.append(o)
                    rews[t, sl] = r
                    done[sl] = np.logical_or(term, trunc)
                obs = np.concatenate(nxt)
                running += rews[t]
                for j in np.flatnonzero(done):
                    finished[j // E].append(float(running[j]))
                    running[j] = 0.0
                prev_a, prev_r, prev_d = a_np, rews[t], done
        self.env_steps += T * B
        values = torch.stack(vals)
        rewards = torch.from_numpy(rews) * cfg.reward_scale
        # GAE over the whole trial: episode ends inside a trial are not cut; the trial's end is terminal
        adv = torch.zeros_like(values)
        last = torch.zeros(B)
        for t in reversed(range(T)):
            next_value = values[t + 1] if t + 1 < T else torch.zeros(B)
            delta = rewards[t] + cfg.gamma * next_value - values[t]
            last = delta + cfg.gamma * cfg.lam * last
            adv[t] = last
        return Trials(torch.stack(xs), torch.stack(acts), torch.stack(logps), values, adv, adv + values, finished,
                      torch.stack(hiddens) if record_hidden else None)

    # ------------------------------------------------------------------------------------ update
    def update(self, batch: Trials, net: RL2Net | None = None, optimizer: torch.optim.Optimizer | None = None
               ) -> dict[str, float]:
        """PPO epochs over minibatches of whole trials (the GRU re-run from a zero state through each)."""
        cfg = self.cfg
        net, optimizer = net or self.net, optimizer or self.optimizer
        B = batch.x.shape[1]
        parts = min(cfg.minibatches, B)
        stats: dict[str, float] = {}
        for _ in range(cfg.epochs):
            for mb in torch.randperm(B, generator=self.gen).chunk(parts):
                logits, value, _ = net(batch.x[:, mb], torch.zeros(1, len(mb), net.hidden))
                dist = torch.distributions.Categorical(logits=logits)
                logp = dist.log_prob(batch.actions[:, mb])
                ratio = torch.exp(torch.clamp(logp - batch.logp[:, mb], -20.0, 20.0))
                adv = batch.advantages[:, mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                v_loss = 0.5 * ((value - batch.returns[:, mb]) ** 2).mean()
                entropy = dist.entropy().mean()
                loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                optimizer.step()
                stats = {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(), "entropy": entropy.item()}
        return stats

    # ------------------------------------------------------------------------------ meta-training
    def iteration(self, tasks: list[Task]) -> list[float]:
        """Collect one trial per env on each task, update once; mean episode return per task."""
        batch = self.collect(tasks)
        self.update(batch)
        return [float(np.mean(r)) if r else float("nan") for r in batch.episode_returns]

    def train(self, total_steps: int, on_iteration: Callable[[int, list[float]], None] | None = None) -> None:
        """Meta-train on trials of tasks dealt like MLSH's (balanced over a finite task set)."""
        i = 0
        while self.env_steps < total_steps:
            rets = self.iteration([self.sampler() for _ in range(self.cfg.tasks_per_iteration)])
            if on_iteration:
                on_iteration(i, rets)
            i += 1

    # ------------------------------------------------------------------------------ fine-tuning
    def finetune(self, task: Task, iterations: int, learn: bool = False) -> list[float]:
        """RL² on ``task`` alone for ``iterations`` iterations of one trial per env (envs x trial steps env
        steps each): the mean episode return of each iteration. RL² adapts inside each trial through its
        hidden state; with ``learn`` a copy (fresh Adam) also takes a PPO update per iteration, as the
        shared policy is fine-tuned. The agent is unchanged either way."""
        net = copy.deepcopy(self.net)
        optimizer = torch.optim.Adam(net.parameters(), lr=self.cfg.lr, eps=1e-5, fused=True)
        own, self.net = self.net, net
        curve = []
        try:
            for _ in range(iterations):
                batch = self.collect([task])
                if learn:
                    self.update(batch, net, optimizer)
                curve.append(float(np.mean(batch.episode_returns[0])))
        finally:
            self.net = own
        return curve

    def state(self) -> dict[str, Any]:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(), "env_steps": self.env_steps}

    def close(self) -> None:
        for env in self.envs:
            env.close()
