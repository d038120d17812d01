"""The hierarchical rollout: each group's vector env and master, the shared sub-policies. Plain numpy.

The master acts at each env's macro boundary (every N steps, and at the first step of every
episode); the active sub-policy acts every step. Each env keeps its own macro clock, so an episode
that ends inside a macro step closes that macro step there. Every rollout starts from a fresh reset
of all envs (seeded from the group's RNG), which makes a group's iteration a pure function of its
seeds and parameters (exact resume, and a unit another process can run).

Acting streams: a sub-policy shared by several groups acts once per step over all their rows, but
each group's rows draw their randomness from that group's own stream for that sub-policy
(``RolloutJob.sub_rngs``, part of the group's state), through ``RowStreams`` handed to the learner
with ``Learner.use_acting_rng``. So a group's rollout does not depend on which other groups share
the batch: the same run gives the same numbers with its groups in one process or spread over
machines, while the batching that keeps the rollout fast stays. A learner that does not implement
``use_acting_rng`` keeps drawing from its own generator (the same run then needs the same layout).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from mlsh_core.env_workers import RemoteVectorEnv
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


@dataclass
class RolloutJob:
    """One group's part of a collection: its env (on its task), its master, its RNG and its flags."""

    env: gym.vector.VectorEnv
    master: Learner
    task: object
    rng: np.random.Generator
    env_ids: np.ndarray
    random_choice_prob: float = 0.0
    train_master: bool = True
    train_subs: bool = False
    bootstrap_sub_values: bool = False
    # this group's acting stream for each sub-policy (filled in order on first use, from stream_seed);
    # None: its rows draw from the sub-policies' own generators
    sub_rngs: list[np.random.Generator] | None = None
    stream_seed: int = 0


def acting_streams(seed: int, num_subs: int, have: Sequence[np.random.Generator] = ()) -> list[np.random.Generator]:
    """A group's acting stream for each of ``num_subs`` sub-policies: child k of ``SeedSequence(seed)``
    (the ones in ``have`` are kept, so a group's streams survive a change of K only where they exist)."""
    out = list(have[:num_subs])
    out += [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,))) for k in range(len(out), num_subs)]
    return out


class RowStreams:
    """Stands in for a sub-policy's numpy Generator during one batched ``act``: a draw whose first axis is
    the batch's rows takes each group's rows, in order, from that group's own stream.

    ``segments`` is ``[(generator, rows), ...]`` in row order, set by the rollout before each call. Only
    row-aligned draws are possible (``random``, ``standard_normal`` and ``integers`` whose size starts with
    the number of rows): a learner that draws a number of values that depends on the batch's contents
    (e.g. only for the rows that explore) would make a group's draws depend on the others.
    """

    __slots__ = ("segments", "rows", "who")

    def __init__(self, who: str) -> None:
        self.segments: list[tuple[np.random.Generator, int]] = []
        self.rows = 0
        self.who = who

    def set(self, segments: list[tuple[np.random.Generator, int]], rows: int | None = None) -> None:
        """The next call's segments; ``rows``, their total, if the caller has it."""
        self.segments = segments
        self.rows = sum(n for _, n in segments) if rows is None else rows

    def _draw(self, method: str, size: int | tuple[int, ...] | None, **kwargs) -> np.ndarray:
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size or ())
        if not shape or shape[0] != self.rows:
            raise ValueError(f"{self.who} drew {method}(size={size}) in act on a batch of {self.rows} rows; with "
                             "per-group acting streams every draw must be row-aligned (size starting with the "
                             "number of rows)")
        if len(self.segments) == 1:
            return getattr(self.segments[0][0], method)(size=shape, **kwargs)
        rest = shape[1:]
        return np.concatenate([getattr(gen, method)(size=(n,) + rest, **kwargs) for gen, n in self.segments])

    def random(self, size: int | tuple[int, ...] | None = None, dtype: Any = np.float64) -> np.ndarray:
        return self._draw("random", size, dtype=dtype)

    def standard_normal(self, size: int | tuple[int, ...] | None = None, dtype: Any = np.float64) -> np.ndarray:
        return self._draw("standard_normal", size, dtype=dtype)

    def integers(self, low: int, high: int | None = None, size: int | tuple[int, ...] | None = None,
                 dtype: Any = np.int64, endpoint: bool = False) -> np.ndarray:
        return self._draw("integers", size, low=low, high=high, dtype=dtype, endpoint=endpoint)


def collect_rollout(env: gym.vector.VectorEnv, master: Learner, subs: Sequence[Learner], *, task,
                    steps: int, macro_duration: int, rng: np.random.Generator, env_ids: np.ndarray,
                    random_choice_prob: float = 0.0, train_master: bool = True, train_subs: bool = False,
                    bootstrap_sub_values: bool = False) -> Rollout:
    """Run ``steps`` vector steps of the hierarchy on ``env`` (E envs) put on ``task``.

    ``random_choice_prob``: probability that the master's choice is replaced by a uniformly random
    sub-policy (the original used 0.1); the replaced choice is what the master learns from.
    ``train_subs``: whether this experience will train the sub-policies (passed to their ``act``).
    ``bootstrap_sub_values``: also record the active sub-policy's ``value`` extra of the successor
    where an env's sequence is cut (needed to run advantage estimation across switches).
    """
    job = RolloutJob(env, master, task, rng, np.asarray(env_ids), random_choice_prob, train_master, train_subs,
                     bootstrap_sub_values)
    return collect_rollouts([job], subs, steps=steps, macro_duration=macro_duration)[0]


def collect_rollouts(jobs: Sequence[RolloutJob], subs: Sequence[Learner], *, steps: int,
                     macro_duration: int) -> list[Rollout]:
    """Run several groups in lockstep: each group's env and master apart, each sub-policy once per step
    over the rows of all groups where it is active (split by ``train_subs``, unless its ``act`` ignores the
    flag: ``LearnerSpec.act_reads_training``).

    Batching the shared sub-policies across groups is what keeps the rollout near the env's own
    speed: an ``act`` call costs tens of µs whatever its batch, so G groups would pay G times more.
    Each group's own randomness (resets, random choices) comes from its own RNG, so a group's rollout
    depends on the others only through the sub-policies' shared RNG streams.
    """
    _check_autoreset(jobs)
    b = _Batch(jobs, steps, len(subs))
    N = macro_duration
    streams = _Streams(jobs, subs, b)
    calls: list[tuple[int, bool, np.ndarray, list | None]] = []  # change only when a master acts
    try:
        for t in range(steps):
            if t >= b.next_due:  # some env's macro step starts now (most steps, none does)
                need = b.due <= t
                _master_choices(b, need, t)
                b.start_buf[t] = need
                b.due[need] = t + N
                b.next_due = int(b.due.min())
                calls = _act_calls(b, subs, streams)
            for k, flag, rows, segments in calls:
                if segments is not None:
                    streams.rows[k].set(segments, rows.size)
                a, extras = subs[k].act(b.obs[rows], b.env_ids[rows], flag)
                b.actions[rows] = np.asarray(a).reshape(b.act_rows_shape)
                _assign(b.sub_extras, extras, t, rows, (b.T, b.E))
            b.obs_buf[t], b.act_buf[t], b.choice_buf[t] = b.obs, b.actions, b.choice
            _step_envs(b, t)
            if b.boot is not None:
                term, trunc = b.term_buf[t], b.trunc_buf[t]
                cut = (trunc & ~term if t < steps - 1 else ~term) & b.boot_rows
                _bootstrap(b.boot, subs, b.choice, b.next_obs_buf[t], b.env_ids, cut, t, streams)
    finally:
        streams.restore()
    return [_group_rollout(b, job, sl) for job, sl in zip(jobs, b.slices)]


def _act_calls(b: "_Batch", subs: Sequence[Learner], streams: "_Streams"
               ) -> list[tuple[int, bool, np.ndarray, list | None]]:
    """The sub-policies' act calls of a step, (k, training, rows, segments): one per sub-policy over its
    rows, split by whether a row's group trains the sub-policies unless its ``act`` ignores the flag."""
    calls = []
    for k, sub in enumerate(subs):
        mine = b.choice == k
        if not sub.spec.act_reads_training:
            if (rows := np.flatnonzero(mine)).size:
                calls.append((k, bool(b.train_rows[rows].any()), rows, streams.segments(k, rows)))
            continue
        for flag in (False, True):
            if (rows := np.flatnonzero(mine & (b.train_rows == flag))).size:
                calls.append((k, flag, rows, streams.segments(k, rows)))
    return calls


class _Streams:
    """The groups' acting streams, handed to each sub-policy that supports them for this collection."""

    def __init__(self, jobs: Sequence[RolloutJob], subs: Sequence[Learner], b: "_Batch") -> None:
        K = len(subs)
        for job in jobs:
            if job.sub_rngs is not None and len(job.sub_rngs) < K:
                job.sub_rngs[:] = acting_streams(job.stream_seed, K, job.sub_rngs)
        self.rows: list[RowStreams | None] = []
        self.own: list[Any] = []  # each sub-policy's own generator, put back at the end
        for sub in subs:
            rs = RowStreams(f"sub-policy learner {type(sub).__name__}")
            own = sub.use_acting_rng(rs)
            self.rows.append(rs if own is not None else None)
            self.own.append(own)
        self.subs = subs
        self.row_group = np.concatenate([np.full(sl.stop - sl.start, g) for g, sl in enumerate(b.slices)])
        self.gens = [[own if job.sub_rngs is None else job.sub_rngs[k] for job in jobs]
                     for k, own in enumerate(self.own)]

    def segments(self, k: int, rows: np.ndarray) -> list[tuple[np.random.Generator, int]] | None:
        """(stream, count) of the groups' runs in ``rows`` (ascending: each group's rows are contiguous)."""
        if self.rows[k] is None:
            return None
        groups, counts = np.unique(self.row_group[rows], return_counts=True)
        gens = self.gens[k]
        return [(gens[g], int(n)) for g, n in zip(groups.tolist(), counts.tolist())]

    def restore(self) -> None:
        for sub, own in zip(self.subs, self.own):
            if own is not None:
                sub.use_acting_rng(own)


def _check_autoreset(jobs: Sequence[RolloutJob]) -> None:
    for job in jobs:
        mode = job.env.metadata.get("autoreset_mode")
        if mode not in (gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.SAME_STEP.value):
            raise ValueError(f"the rollout needs a vector env with autoreset_mode=SAME_STEP, got {mode!r}; build "
                             "it with TaskDistribution.make_vec or gym.make_vec(..., vector_kwargs={'autoreset_mode':"
                             " gymnasium.vector.AutoresetMode.SAME_STEP})")


class _Batch:
    """All groups' envs side by side (E rows in all, group g at ``slices[g]``): the running state of the
    hierarchy (observations, macro clocks, choices, episode sums) and the (T, E) records. Building it
    resets every env on its group's task, seeded from the group's RNG."""

    def __init__(self, jobs: Sequence[RolloutJob], steps: int, num_subs: int) -> None:
        self.jobs = jobs
        sizes = [job.env.num_envs for job in jobs]
        bounds = np.concatenate([[0], np.cumsum(sizes)])
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        E, T = int(bounds[-1]), steps
        self.E, self.T, self.K = E, T, num_subs
        first = jobs[0].env
        obs_shape, act_space = first.single_observation_space.shape, first.single_action_space
        self.obs = np.zeros((E,) + obs_shape, dtype=np.float32)
        for job, sl in zip(jobs, self.slices):
            self.obs[sl], _ = job.env.reset(seed=int(job.rng.integers(2**31)), options={"task": job.task})
        self.env_ids = np.concatenate([np.asarray(job.env_ids) for job in jobs])
        self.remote = tuple(g for g, job in enumerate(jobs) if isinstance(job.env, RemoteVectorEnv))
        self.step_order = sorted(range(len(jobs)), key=lambda g: g in self.remote)  # this process's groups first
        self.train_rows = np.concatenate([np.full(n, job.train_subs) for job, n in zip(jobs, sizes)])
        self.boot_rows = np.concatenate([np.full(n, job.bootstrap_sub_values) for job, n in zip(jobs, sizes)])

        self.obs_buf = np.zeros((T, E) + obs_shape, dtype=np.float32)
        self.next_obs_buf = np.zeros_like(self.obs_buf)
        self.act_buf = np.zeros((T, E) + act_space.shape, dtype=act_space.dtype)
        self.rew_buf = np.zeros((T, E), dtype=np.float32)
        self.term_buf = np.zeros((T, E), dtype=bool)
        self.trunc_buf = np.zeros((T, E), dtype=bool)
        self.choice_buf = np.zeros((T, E), dtype=np.int64)
        self.start_buf = np.zeros((T, E), dtype=bool)
        self.sub_extras: dict[str, np.ndarray] = {}
        self.master_extras: dict[str, np.ndarray] = {}
        self.boot = np.full((T, E), np.nan, dtype=np.float32) if self.boot_rows.any() else None

        # each env's macro clock: the step at which its next macro step starts (every N steps, and at the
        # step after an episode ends), and the earliest of them
        self.due = np.zeros(E, dtype=np.int64)
        self.next_due = 0
        self.choice = np.zeros(E, dtype=np.int64)
        self.ep_return = np.zeros(E, dtype=np.float64)
        self.ep_start = np.zeros(E, dtype=np.int64)  # the step at which each env's episode began
        self.episodes: list[tuple[int, float, int]] = []  # (row, return, length)
        self.actions = np.zeros((E,) + act_space.shape, dtype=act_space.dtype)
        self.act_rows_shape = (-1,) + act_space.shape


def _master_choices(b: _Batch, need: np.ndarray, t: int) -> None:
    """Each group's master picks a sub-policy for its envs at a macro boundary; some picks are replaced."""
    for job, sl in zip(b.jobs, b.slices):
        rows = np.flatnonzero(need[sl]) + sl.start
        if not rows.size:
            continue
        picked, extras = job.master.act(b.obs[rows], b.env_ids[rows], job.train_master)
        picked = np.asarray(picked, dtype=np.int64).reshape(-1)
        swap = job.rng.random(picked.shape[0]) < job.random_choice_prob
        b.choice[rows] = np.where(swap, job.rng.integers(b.K, size=picked.shape[0]), picked)
        _assign(b.master_extras, extras, t, rows, (b.T, b.E))


def _step_envs(b: _Batch, t: int) -> None:
    """Step every group's env and record step t; where an episode ended, its successor is the final
    observation (the env has already reset), its return is recorded and its macro clock restarts."""
    infos: list[tuple[slice, dict]] = []
    reward, terminated, truncated = b.rew_buf[t], b.term_buf[t], b.trunc_buf[t]  # written in place, once
    for i in b.remote:  # envs in worker processes start stepping now
        b.jobs[i].env.step_async(b.actions[b.slices[i]])
    for i in b.step_order:  # this process's own envs step while the workers step theirs
        job, sl = b.jobs[i], b.slices[i]
        if i in b.remote:
            o, r, te, tr, info = job.env.step_wait()
        else:
            o, r, te, tr, info = job.env.step(b.actions[sl])
        b.obs[sl], reward[sl], terminated[sl], truncated[sl] = o, r, te, tr
        infos.append((sl, info))
    b.next_obs_buf[t] = b.obs
    b.ep_return += reward
    done = terminated | truncated
    if done.any():  # one check for all groups; most steps end no episode
        for sl, info in infos:
            if (d := done[sl]).any():
                b.next_obs_buf[t, sl][d] = np.stack(info["final_obs"][d])
        for e in np.flatnonzero(done):
            b.episodes.append((int(e), float(b.ep_return[e]), t + 1 - int(b.ep_start[e])))
        b.ep_return[done], b.ep_start[done] = 0.0, t + 1
        b.due[done] = b.next_due = t + 1


def _group_rollout(b: _Batch, job: RolloutJob, sl: slice) -> Rollout:
    """One group's columns of the records."""
    mine = [(ret, length) for row, ret, length in b.episodes if sl.start <= row < sl.stop]
    return Rollout(
        obs=b.obs_buf[:, sl], actions=b.act_buf[:, sl], rewards=b.rew_buf[:, sl], next_obs=b.next_obs_buf[:, sl],
        terminated=b.term_buf[:, sl], truncated=b.trunc_buf[:, sl], sub_choice=b.choice_buf[:, sl],
        macro_start=b.start_buf[:, sl], env_ids=np.asarray(job.env_ids), num_subs=b.K,
        sub_extras={k: v[:, sl] for k, v in b.sub_extras.items()},
        master_extras={k: v[:, sl] for k, v in b.master_extras.items()},
        sub_bootstrap_values=None if not job.bootstrap_sub_values else b.boot[:, sl],
        episode_returns=[r for r, _ in mine], episode_lengths=[n for _, n in mine])


def _bootstrap(boot: np.ndarray, subs: Sequence[Learner], choice: np.ndarray, successor: np.ndarray,
               env_ids: np.ndarray, cut: np.ndarray, t: int, streams: _Streams) -> None:
    for k, sub in enumerate(subs):
        mask = cut & (choice == k)
        if mask.any():
            segments = streams.segments(k, np.flatnonzero(mask))
            if segments is not None:
                streams.rows[k].set(segments)
            _, extras = sub.act(successor[mask], env_ids[mask], False)
            if "value" not in extras:
                raise ValueError(f"advantages across switches need the sub-policy learner "
                                 f"{type(sub).spec.name!r} to return a 'value' extra from act")
            boot[t, mask] = extras["value"]
