"""The hierarchical rollout: one group's vector env, its master, the shared sub-policies. Plain numpy.

The master acts at each env's macro boundary (every N steps, and at the first step of every
episode); the active sub-policy acts every step. Each env keeps its own macro clock, so an episode
that ends inside a macro step closes that macro step there. Every rollout starts from a fresh reset
of all envs (seeded from the group's RNG), which makes a group's iteration a pure function of its
seeds and parameters (exact resume, and a unit another process can run).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import gymnasium as gym
import numpy as np

from mlsh_core.learner import Learner


@dataclass
class Rollout:
    """Time-major (T, E, ...) record of one group's iteration."""

    obs: np.ndarray  # (T, E, *obs) observation before acting
    actions: np.ndarray  # (T, E, *act) sub-policy (primitive) actions
    rewards: np.ndarray  # (T, E)
    next_obs: np.ndarray  # (T, E, *obs) true successor (the final observation where an episode ended)
    terminated: np.ndarray  # (T, E) bool
    truncated: np.ndarray  # (T, E) bool: time limit (not the rollout's end)
    sub_choice: np.ndarray  # (T, E) int: the sub-policy that acted
    macro_start: np.ndarray  # (T, E) bool: the master chose at this step
    master_random: np.ndarray  # (T, E) bool: the choice was replaced by a uniformly random one
    env_ids: np.ndarray  # (E,) int
    num_subs: int
    sub_extras: dict[str, np.ndarray] = field(default_factory=dict)  # (T, E, ...) from the acting sub
    master_extras: dict[str, np.ndarray] = field(default_factory=dict)  # (T, E, ...) valid at macro starts
    # For advantage estimation across switches: value of next_obs under the sub-policy active at t,
    # filled only where the next row is not this env's successor (episode end, rollout end).
    sub_bootstrap_values: np.ndarray | None = None
    episode_returns: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return int(self.rewards.size)


def _assign(store: dict[str, np.ndarray], extras: dict[str, np.ndarray], t: int, rows: np.ndarray,
            shape: tuple[int, int]) -> None:
    """Write per-row ``extras`` into the (T, E, ...) ``store`` at step ``t``, rows ``rows`` (mask or indices)."""
    for key, value in extras.items():
        value = np.asarray(value)
        if key not in store:
            store[key] = np.zeros(shape + value.shape[1:], dtype=value.dtype)
        store[key][t, rows] = value


def collect_rollout(env: gym.vector.VectorEnv, master: Learner, subs: Sequence[Learner], *, task,
                    steps: int, macro_duration: int, rng: np.random.Generator, env_ids: np.ndarray,
                    random_choice_prob: float = 0.0, train_master: bool = True, train_subs: bool = False,
                    bootstrap_sub_values: bool = False) -> Rollout:
    """Run ``steps`` vector steps of the hierarchy on ``env`` (E envs) put on ``task``.

    ``random_choice_prob``: probability that the master's choice is replaced by a uniformly random
    sub-policy (the original used 0.1); the replaced choice is what the master learns from.
    ``bootstrap_sub_values``: also record the active sub-policy's ``value`` extra of the successor
    where an env's sequence is cut (needed to run advantage estimation across switches).
    """
    mode = env.metadata.get("autoreset_mode")
    if mode not in (gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.SAME_STEP.value):
        raise ValueError(f"the rollout needs a vector env with autoreset_mode=SAME_STEP, got {mode!r}; build it "
                         "with TaskDistribution.make_vec or gym.make_vec(..., vector_kwargs={'autoreset_mode': "
                         "gymnasium.vector.AutoresetMode.SAME_STEP})")
    E, T, K, N = env.num_envs, steps, len(subs), macro_duration
    obs, _ = env.reset(seed=int(rng.integers(2**31)), options={"task": task})
    obs_shape, act_space = env.single_observation_space.shape, env.single_action_space
    obs_buf = np.zeros((T, E) + obs_shape, dtype=np.float32)
    next_obs_buf = np.zeros_like(obs_buf)
    act_buf = np.zeros((T, E) + act_space.shape, dtype=act_space.dtype)
    rew_buf = np.zeros((T, E), dtype=np.float32)
    term_buf = np.zeros((T, E), dtype=bool)
    trunc_buf = np.zeros((T, E), dtype=bool)
    choice_buf = np.zeros((T, E), dtype=np.int64)
    start_buf = np.zeros((T, E), dtype=bool)
    random_buf = np.zeros((T, E), dtype=bool)
    sub_extras: dict[str, np.ndarray] = {}
    master_extras: dict[str, np.ndarray] = {}
    boot = np.full((T, E), np.nan, dtype=np.float32) if bootstrap_sub_values else None

    macro_pos = np.zeros(E, dtype=np.int64)
    choice = np.zeros(E, dtype=np.int64)
    ep_return = np.zeros(E, dtype=np.float64)
    ep_len = np.zeros(E, dtype=np.int64)
    episode_returns: list[float] = []
    episode_lengths: list[int] = []
    actions = np.zeros((E,) + act_space.shape, dtype=act_space.dtype)

    act_rows_shape = (-1,) + act_space.shape
    groups: list[tuple[int, np.ndarray]] = []  # (k, rows where sub k acts): changes only when the master acts
    for t in range(T):
        need = macro_pos == 0
        if need.any():
            picked, extras = master.act(obs[need], env_ids[need], train_master)
            picked = np.asarray(picked, dtype=np.int64).reshape(-1)
            swap = rng.random(picked.shape[0]) < random_choice_prob
            picked = np.where(swap, rng.integers(K, size=picked.shape[0]), picked)
            choice[need] = picked
            random_buf[t, need] = swap
            _assign(master_extras, extras, t, need, (T, E))
            groups = [(k, rows) for k in range(K) if (rows := np.flatnonzero(choice == k)).size]
        for k, rows in groups:
            a, extras = subs[k].act(obs[rows], env_ids[rows], train_subs)
            actions[rows] = np.asarray(a).reshape(act_rows_shape)
            _assign(sub_extras, extras, t, rows, (T, E))
        obs_buf[t], act_buf[t], choice_buf[t], start_buf[t] = obs, actions, choice, need
        obs, reward, terminated, truncated, info = env.step(actions)
        done = terminated | truncated
        # the successor is the new observation except where an episode ended (there: its final one)
        next_obs_buf[t], rew_buf[t], term_buf[t], trunc_buf[t] = obs, reward, terminated, truncated
        ep_return += reward
        ep_len += 1
        macro_pos += 1
        final = None
        if done.any():
            final = np.stack(info["final_obs"][done])
            next_obs_buf[t, done] = final
            for e in np.flatnonzero(done):
                episode_returns.append(float(ep_return[e]))
                episode_lengths.append(int(ep_len[e]))
            ep_return[done], ep_len[done] = 0.0, 0
            macro_pos[done] = 0
        macro_pos[macro_pos >= N] = 0
        if boot is not None:
            successor = obs.copy()  # in the env's dtype, as the sub-policies act on it
            if final is not None:
                successor[done] = final
            cut = truncated & ~terminated if t < T - 1 else ~terminated
            _bootstrap(boot, subs, choice, successor, env_ids, cut, t)

    return Rollout(obs=obs_buf, actions=act_buf, rewards=rew_buf, next_obs=next_obs_buf, terminated=term_buf,
                   truncated=trunc_buf, sub_choice=choice_buf, macro_start=start_buf, master_random=random_buf,
                   env_ids=np.asarray(env_ids), num_subs=K, sub_extras=sub_extras, master_extras=master_extras,
                   sub_bootstrap_values=boot, episode_returns=episode_returns, episode_lengths=episode_lengths)


def _bootstrap(boot: np.ndarray, subs: Sequence[Learner], choice: np.ndarray, successor: np.ndarray,
               env_ids: np.ndarray, cut: np.ndarray, t: int) -> None:
    for k, sub in enumerate(subs):
        mask = cut & (choice == k)
        if mask.any():
            _, extras = sub.act(successor[mask], env_ids[mask], False)
            if "value" not in extras:
                raise ValueError(f"advantages across switches need the sub-policy learner "
                                 f"{type(sub).spec.name!r} to return a 'value' extra from act")
            boot[t, mask] = extras["value"]
