"""Re-views of a rollout as pure functions: what the master sees, what each sub-policy sees.

A ``View`` is a flat batch of transitions in env-major, time-ascending order, so each env's rows
for one learner form contiguous segments. ``ends[i]`` marks the last row of a segment: row i+1 is
not the successor of row i (episode end, rollout end, a switch to another sub-policy). Where a row
ends a segment without terminating, a learner bootstraps from ``next_obs`` (a time-limit, a macro
boundary or the rollout's end are all artificial truncations).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from mlsh_core.rollout import Rollout

SWITCH_MODES = ("truncate", "across")
MASTER_REWARDS = ("env", "relative")  # what the masters learn from: the env's reward, or relative_master_rewards


@dataclass
class View:
    obs: np.ndarray  # (n, *obs)
    actions: np.ndarray  # (n, *act)
    rewards: np.ndarray  # (n,) float32; for the master, the undiscounted sum over the macro step
    next_obs: np.ndarray  # (n, *obs)
    terminated: np.ndarray  # (n,) bool
    ends: np.ndarray  # (n,) bool: last row of a contiguous segment
    durations: np.ndarray  # (n,) int: env steps the transition spans (N, or fewer at an episode's end)
    env_ids: np.ndarray  # (n,) int
    # act-time extras, and what the core computed for this learner ("advantages"/"returns", "env_return")
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @staticmethod
    def concatenate(views: list["View"]) -> "View":
        views = [v for v in views if len(v)]
        if not views:
            raise ValueError("no transitions to concatenate")
        keys = set(views[0].extras)
        if any(set(v.extras) != keys for v in views):
            raise ValueError("views with different extras cannot be concatenated")
        cat = lambda name: np.concatenate([getattr(v, name) for v in views])  # noqa: E731
        return View(obs=cat("obs"), actions=cat("actions"), rewards=cat("rewards"), next_obs=cat("next_obs"),
                    terminated=cat("terminated"), ends=cat("ends"), durations=cat("durations"),
                    env_ids=cat("env_ids"),
                    extras={k: np.concatenate([v.extras[k] for v in views]) for k in keys})


def _env_major(a: np.ndarray) -> np.ndarray:
    """(T, E, ...) -> (E*T, ...) with each env's steps contiguous."""
    return np.swapaxes(a, 0, 1).reshape((-1,) + a.shape[2:])


def master_view(rollout: Rollout) -> View:
    """One transition per macro step: obs at its start, the chosen sub-policy, the sum of its rewards,
    the observation after its last step, terminated if the episode terminated inside it."""
    T, E = rollout.rewards.shape
    start = _env_major(rollout.macro_start)
    idx = np.flatnonzero(start)  # every env's step 0 is a start, so segments never straddle envs
    end = np.append(idx[1:], E * T)  # exclusive
    last = end - 1
    done = _env_major(rollout.terminated | rollout.truncated)
    rollout_end = (last % T) == T - 1
    return View(
        obs=_env_major(rollout.obs)[idx],
        actions=_env_major(rollout.sub_choice)[idx],
        rewards=np.add.reduceat(_env_major(rollout.rewards), idx).astype(np.float32),
        next_obs=_env_major(rollout.next_obs)[last],
        terminated=_env_major(rollout.terminated)[last],
        ends=done[last] | rollout_end,
        durations=(end - idx).astype(np.int64),
        env_ids=np.repeat(rollout.env_ids, T)[idx],
        extras={k: _env_major(v)[idx] for k, v in rollout.master_extras.items()},
    )


def relative_master_rewards(views: list[View], num_subs: int) -> list[View]:
    """The master views with each macro step's reward less what its sub-policy earned on average, over
    all ``views`` (all groups, so all tasks of this iteration): its mean reward per env step, times the
    macro step's duration. A sub-policy that is better everywhere then gains nothing over the other
    one; a master picks the sub-policy that does better on its task than it does elsewhere."""
    actions = np.concatenate([v.actions for v in views]).astype(np.int64)
    rewards = np.concatenate([v.rewards for v in views]).astype(np.float64)
    durations = np.concatenate([v.durations for v in views]).astype(np.float64)
    steps = np.bincount(actions, weights=durations, minlength=num_subs)
    earned = np.bincount(actions, weights=rewards, minlength=num_subs)
    rate = earned / np.maximum(steps, 1.0)  # only the sub-policies that ran are ever subtracted
    out = []
    for v in views:
        baseline = rate[v.actions.astype(np.int64)] * v.durations
        out.append(dataclasses.replace(v, rewards=(v.rewards - baseline).astype(np.float32)))
    return out


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
        ends: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """Generalised advantage estimation over flat segments (the reference implementation).

    ``next_values[i]`` is V(next_obs[i]); it is ignored where the row terminated. The λ-trace is cut
    at every segment end; a truncated end bootstraps from ``next_values``.
    """
    n = rewards.shape[0]
    adv = np.zeros(n, dtype=np.float64)
    nonterminal = 1.0 - terminated.astype(np.float64)
    carry = (1.0 - ends.astype(np.float64)) * nonterminal
    delta = rewards + gamma * next_values * nonterminal - values
    last = 0.0
    for i in range(n - 1, -1, -1):
        last = delta[i] + gamma * lam * carry[i] * last
        adv[i] = last
    return adv.astype(np.float32)


def rollout_advantages(rollout: Rollout, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over the whole step-level rollout, straight across sub-policy switches, as the original did:
    each step's value is the acting sub-policy's ``value`` extra. Returns (advantages, returns), (T, E)."""
    if "value" not in rollout.sub_extras or rollout.sub_bootstrap_values is None:
        raise ValueError("advantages across switches need sub-policy 'value' extras and bootstrap values; "
                         "collect the rollout with bootstrap_sub_values=True")
    T, E = rollout.rewards.shape
    values = rollout.sub_extras["value"].astype(np.float64)
    cut = rollout.terminated | rollout.truncated
    cut[-1] = True
    next_values = np.where(cut, np.nan_to_num(rollout.sub_bootstrap_values), np.roll(values, -1, axis=0))
    adv = gae(_env_major(rollout.rewards), _env_major(values), _env_major(next_values),
              _env_major(rollout.terminated), _env_major(cut), gamma, lam)
    adv = np.swapaxes(adv.reshape(E, T), 0, 1)
    return adv, (adv + values).astype(np.float32)


def sub_policy_views(rollout: Rollout, switch_mode: str = "truncate", gamma: float = 0.99,
                     lam: float = 0.98, env_return: bool = False) -> list[View]:
    """Per-step transitions split by the sub-policy that was active; each sees only its own slices.

    ``switch_mode="truncate"``: a switch to another sub-policy ends the segment (bootstrap from the
    sub-policy's own value of the next observation). ``"across"``: advantages and returns are
    computed over the whole rollout before the split (the original's behaviour) and handed over in
    ``extras``; ``gamma``/``lam`` are used only then. With ``env_return``, ``extras["env_return"]`` is
    every row's env's total reward over the rollout (all sub-policies together).
    """
    if switch_mode not in SWITCH_MODES:
        raise ValueError(f"switch_mode must be one of {SWITCH_MODES}, got {switch_mode!r}")
    T, E = rollout.rewards.shape
    choice = rollout.sub_choice
    next_choice = np.vstack([choice[1:], np.full((1, E), -1)])
    ends = rollout.terminated | rollout.truncated | (next_choice != choice)
    extras = dict(rollout.sub_extras)
    if env_return:  # each row's env's whole return over this rollout, whoever acted: a population learner
        # may score its members by it instead of by its own segments (es, fitness="episode")
        extras["env_return"] = np.broadcast_to(rollout.rewards.sum(axis=0, dtype=np.float64).astype(np.float32), (T, E))
    if switch_mode == "across":
        extras["advantages"], extras["returns"] = rollout_advantages(rollout, gamma, lam)
    flat = {name: _env_major(getattr(rollout, name)) for name in ("obs", "actions", "rewards", "next_obs",
                                                                   "terminated")}
    flat_choice, flat_ends = _env_major(choice), _env_major(ends)
    flat_extras = {k: _env_major(v) for k, v in extras.items()}
    env_ids = np.repeat(rollout.env_ids, T)
    views = []
    for k in range(rollout.num_subs):
        m = flat_choice == k
        views.append(View(obs=flat["obs"][m], actions=flat["actions"][m], rewards=flat["rewards"][m],
                          next_obs=flat["next_obs"][m], terminated=flat["terminated"][m], ends=flat_ends[m],
                          durations=np.ones(int(m.sum()), dtype=np.int64), env_ids=env_ids[m],
                          extras={key: v[m] for key, v in flat_extras.items()}))
    return views
