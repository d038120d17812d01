"""The meta-loop: G groups, each on its own task with its own master; K sub-policies shared by all.

Per iteration every group collects D steps and updates its master; the groups in their joint phase
hand their sub-policy views to the shared φ, which is updated once from all of them (task-mixed
updates). A group that has done W+U iterations on a task samples a new one and gets a fresh master.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import shlex
import signal
import sys
import threading
import time
import tracemalloc
from importlib import metadata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from mlsh_core import checkpoint, registry, rundir, schedule
from mlsh_core.group import Group, GroupResult, finish_iterations
from mlsh_core.learner import (MASTER_OBS, BlindMaster, Learner, LearnerContext, check_learner_fits, check_switch_mode,
                               update_all)
from mlsh_core.logs import MetricsCSV, Progress, TensorBoardWriter, format_value, truncate_events
from mlsh_core.rollout import collect_rollouts
from mlsh_core.env_workers import EnvWorkers
from mlsh_core.tasks import (SAMPLING_MODES, TaskDistribution, TaskSampler, check_same_spaces, preset_opts,
                             preset_settings)
from mlsh_core.views import MASTER_REWARDS, SWITCH_MODES, View

CHECKPOINT_NAME = "checkpoint.mlsh"
MAX_SEED = 2**63 - 1
MEMORY_FRACTION = 0.8  # of the memory available now that a run's layout may need


@dataclass
class RunConfig:
    task: str = "moving_bandits"
    preset: str = "default"  # "default": the task's tuned settings; "paper": the paper's table
    master: str = "ppo-torch"
    sub: str = "ppo-torch"
    num_subs: int | None = None  # None: the task's default
    macro_duration: int | None = None
    warmup: int | None = None
    joint: int | None = None
    rollout_steps: int | None = None  # D per group and iteration
    groups: int = 8
    envs_per_group: int | None = None
    total_steps: int | None = None
    seed: int = 0
    random_choice_prob: float = 0.1  # the original replaced 10% of master choices at random
    switch_mode: str = "truncate"
    stagger: bool = True
    task_sampling: str = "balanced"
    master_obs: str = "full"  # "none": the master sees a constant, so its choice is one per task (a bandit)
    # "relative": a master's reward is less its sub-policy's mean over all groups (views.relative_master_rewards)
    master_reward: str = "env"
    gamma: float = 0.99  # used by the core only for advantages across switches
    lam: float = 0.98
    checkpoint_every: int = 10
    env_workers: int = 0  # processes stepping the groups' envs in parallel; 0: in the trainer's process
    # where the groups run (mlsh_core.engines); none of these changes a run's numbers
    engine: str = "local"  # "local": this process; "ray": Ray actors, on this machine or a cluster
    workers: int | None = None  # Ray actors hosting the groups; None: one per CPU of the cluster, at most G
    ray_address: str | None = None  # None: start a local Ray instance; "auto" or "ray://HOST:PORT": join one
    max_restarts: int = 3  # lost Ray workers restarted in all before the run stops (status 1)
    worker_timeout: float = 600.0  # seconds a Ray worker's iteration may take before it counts as lost
    master_opts: dict[str, Any] = field(default_factory=dict)
    sub_opts: dict[str, Any] = field(default_factory=dict)
    task_opts: dict[str, Any] = field(default_factory=dict)
    # True once the preset's learner options are merged into master_opts/sub_opts (every saved config):
    # a resumed run keeps its own options, not the tuned options of a later version of its task
    opts_resolved: bool = False

    def resolved(self, tasks: TaskDistribution) -> "RunConfig":
        """Fill in the preset's settings of the task where none is given, and check every setting;
        ValueError names the bad one. Learner options given win over the preset's."""
        d = tasks.defaults
        preset = preset_settings(d, self.preset)
        master_opts, sub_opts = self.master_opts, self.sub_opts
        if not self.opts_resolved:
            master_opts = {**preset_opts(d, self.preset, "master", self.master), **master_opts}
            sub_opts = {**preset_opts(d, self.preset, "sub", self.sub), **sub_opts}
        cfg = dataclasses.replace(
            self, **{name: preset[name] if getattr(self, name) is None else getattr(self, name) for name in preset},
            master_opts=master_opts, sub_opts=sub_opts, opts_resolved=True)
        for name in ("num_subs", "macro_duration", "joint", "rollout_steps", "groups",
                     "envs_per_group", "total_steps", "checkpoint_every"):
            value = getattr(cfg, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if isinstance(cfg.env_workers, bool) or not isinstance(cfg.env_workers, int) or cfg.env_workers < 0:
            raise ValueError(f"env_workers must be an integer >= 0 (0: step the envs in this process), "
                             f"got {cfg.env_workers!r}")
        _check_engine(cfg)
        if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool) or not 0 <= cfg.seed <= MAX_SEED:
            raise ValueError(f"seed must be an integer in 0..{MAX_SEED}, got {cfg.seed!r}")
        # W=0 is the paper's no-warmup ablation: every iteration is joint, φ trains under a fresh master
        if not isinstance(cfg.warmup, int) or isinstance(cfg.warmup, bool) or cfg.warmup < 0:
            raise ValueError(f"warmup must be a non-negative integer (0: no warmup), got {cfg.warmup!r}")
        if not isinstance(cfg.random_choice_prob, (int, float)) or not 0.0 <= cfg.random_choice_prob <= 1.0:
            raise ValueError(f"random_choice_prob must be in [0, 1], got {cfg.random_choice_prob}")
        if cfg.switch_mode not in SWITCH_MODES:
            raise ValueError(f"switch_mode must be one of {', '.join(SWITCH_MODES)}, got {cfg.switch_mode!r}")
        if cfg.task_sampling not in SAMPLING_MODES:
            raise ValueError(f"task_sampling must be one of {', '.join(SAMPLING_MODES)}, got {cfg.task_sampling!r}")
        if cfg.master_obs not in MASTER_OBS:
            raise ValueError(f"master_obs must be one of {', '.join(MASTER_OBS)}, got {cfg.master_obs!r}")
        if cfg.master_reward not in MASTER_REWARDS:
            raise ValueError(f"master_reward must be one of {', '.join(MASTER_REWARDS)}, got {cfg.master_reward!r}")
        if cfg.master_reward != "env" and cfg.engine != "local":
            raise ValueError(f"master_reward={cfg.master_reward!r} pools every group's rollout in one process, "
                             f"which engine {cfg.engine!r} does not; use engine local (env_workers may step the envs)")
        return cfg

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


ENGINES = ("local", "ray")


def _check_engine(cfg: RunConfig) -> None:
    if cfg.engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {cfg.engine!r}")
    if cfg.workers is not None and (isinstance(cfg.workers, bool) or not isinstance(cfg.workers, int)
                                    or cfg.workers < 1):
        raise ValueError(f"workers must be a positive integer (or None: one per CPU), got {cfg.workers!r}")
    if isinstance(cfg.max_restarts, bool) or not isinstance(cfg.max_restarts, int) or cfg.max_restarts < 0:
        raise ValueError(f"max_restarts must be an integer >= 0, got {cfg.max_restarts!r}")
    if (isinstance(cfg.worker_timeout, bool) or not isinstance(cfg.worker_timeout, (int, float))
            or not math.isfinite(cfg.worker_timeout) or cfg.worker_timeout <= 0):
        raise ValueError(f"worker_timeout must be a positive number of seconds, got {cfg.worker_timeout!r}")
    if cfg.ray_address is not None and (not isinstance(cfg.ray_address, str) or not cfg.ray_address.strip()):
        raise ValueError(f"ray_address must be 'auto', 'ray://HOST:PORT' or HOST:PORT, got {cfg.ray_address!r}")


class TrainingError(RuntimeError):
    """Training stopped (non-finite reward or loss); the message says which checkpoint is kept."""


class Interrupted(Exception):
    """Training was stopped by Ctrl-C (SIGINT); the message says which checkpoint is kept."""


class EnvironmentFault(OSError):
    """The machine refused a write (disk full, permission, read-only); the message says what is kept."""


def build_tasks(cfg: RunConfig) -> TaskDistribution:
    """The task distribution with its env options; ValueError names options its envs do not take."""
    cls = registry.load_task(cfg.task)
    if not isinstance(cfg.task_opts, dict):
        raise ValueError(f"task options must be a mapping of KEY to VALUE, got {cfg.task_opts!r}")
    try:
        tasks = cls(**cfg.task_opts)
        if cfg.task_opts:  # env options reach the env only when it is made: make one now to check them
            tasks.make_env().close()
    except TypeError as exc:
        raise ValueError(f"task {cfg.task!r} does not take the option(s) {cfg.task_opts}: {exc}") from exc
    return tasks


def available_memory() -> int | None:
    """Bytes of memory available now (Linux /proc/meminfo), or None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _state_bytes(obj: Any) -> int:
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(_state_bytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_state_bytes(v) for v in obj)
    return 8


LEARNER_OVERHEAD = 256 * 1024  # a learner's objects beyond its arrays (modules, optimizer), a rough floor
ENV_OVERHEAD = 64 * 1024  # an env's objects beyond what tracemalloc sees (a rough floor)


def memory_estimate(cfg: RunConfig, env_bytes: int, master_bytes: int, sub_bytes: int, obs_size: int,
                    act_size: int) -> dict[str, int]:
    """Bytes a run's layout needs, by part: its envs, one iteration's rollout (buffers plus the views cut
    from them) and its learners (K sub-policies and G masters)."""
    envs = cfg.groups * cfg.envs_per_group
    rows = envs * -(-cfg.rollout_steps // cfg.envs_per_group)
    return {"envs": envs * max(env_bytes, ENV_OVERHEAD),
            "rollouts": 3 * rows * (8 * (obs_size + act_size) + 64),
            "learners": cfg.num_subs * (sub_bytes + LEARNER_OVERHEAD) + cfg.groups * (master_bytes + LEARNER_OVERHEAD)}


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


class MetaTrainer:
    def __init__(self, cfg: RunConfig, out: str | Path | None = None) -> None:
        """Check every setting and build the run (nothing is written: ``train`` writes into ``out``).
        ValueError names a bad setting, and a layout that needs more memory than the machine has."""
        self.tasks = build_tasks(cfg)
        self.cfg = cfg = cfg.resolved(self.tasks)
        self.out = Path(out) if out is not None else None
        self.master_cls = registry.load_learner(cfg.master)
        self.sub_cls = registry.load_learner(cfg.sub)
        for cls, role, opts in ((self.master_cls, "master", cfg.master_opts), (self.sub_cls, "sub", cfg.sub_opts)):
            if not isinstance(opts, dict):
                raise ValueError(f"{role} options must be a mapping of KEY to VALUE, got {opts!r}")
            cls.check_options(role, opts)
        probe = self.tasks.make_env()
        tracing = not tracemalloc.is_tracing()
        if tracing:
            tracemalloc.start()
        try:  # the second env: the first one also paid for imports and registrations
            before = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            self.tasks.make_env().close()
            env_bytes = tracemalloc.get_traced_memory()[1] - before
        finally:
            if tracing:
                tracemalloc.stop()
        self.obs_space, self.act_space = probe.observation_space, probe.action_space
        probe.close()
        self.master_space = gym.spaces.Discrete(cfg.num_subs)
        check_learner_fits(self.master_cls, "master", self.master_space)
        check_learner_fits(self.sub_cls, "sub", self.act_space)
        check_switch_mode(self.sub_cls, cfg.switch_mode)
        check_same_spaces(self.tasks, np.random.default_rng(cfg.seed))
        self.iteration = 0
        self.env_steps = 0
        self.last_checkpoint: tuple[int, int] | None = None  # (iteration, env steps) of the checkpoint on disk
        self._checkpoint_stat: tuple[int, int, int] | None = None  # the checkpoint file this run was loaded from
        self._stop_requested = False
        # one master and one sub-policy first: they check the options against the spaces, and measure
        # what a learner of each role holds, for the memory check before the whole layout is built
        self._check_memory(env_bytes, 0, 0)  # a floor first, before building learners of a huge layout
        self._check_memory(env_bytes, self._probe_bytes(self.make_master(0, 0)),
                           self._probe_bytes(self.make_sub(0, 0)))
        # one seed sequence for the whole run: groups and sub-policies get independent streams
        root = np.random.SeedSequence(cfg.seed)
        group_seeds, sub_seeds, task_seed = root.spawn(3)
        self.task_sampler = TaskSampler(self.tasks, np.random.default_rng(task_seed), cfg.task_sampling,
                                        cfg.groups)
        self.subs = [self.make_sub(k, int(s.generate_state(1)[0] % 2**31))
                     for k, s in enumerate(sub_seeds.spawn(cfg.num_subs))]
        self._offsets = schedule.stagger_offsets(cfg.groups, cfg.warmup, cfg.joint, cfg.stagger)
        self._group_seeds = [int(s.generate_state(1)[0] % 2**31) for s in group_seeds.spawn(cfg.groups)]
        self.vector_steps = -(-cfg.rollout_steps // cfg.envs_per_group)  # steps of each env per iteration
        self.env_workers = None
        self.groups = self._build_groups()
        self.command: str | None = None  # the command line config.json records (default: the process's)

    def _build_groups(self) -> list[Group]:
        """This process's groups: all of them (an engine that runs them elsewhere builds none here)."""
        cfg = self.cfg
        self.env_workers = EnvWorkers(min(cfg.env_workers, cfg.groups)) if cfg.env_workers else None
        return [self.make_group(g, self.task_sampler) for g in range(cfg.groups)]

    def make_group(self, g: int, next_task: Callable[[], Any]) -> Group:
        """Group ``g`` of this run as it starts (its seed, its stagger offset), drawing tasks from ``next_task``."""
        cfg = self.cfg
        return Group(g, self.tasks, self.make_master, envs=cfg.envs_per_group, steps_per_iteration=cfg.rollout_steps,
                     macro_duration=cfg.macro_duration, warmup=cfg.warmup, joint=cfg.joint,
                     first_warmup=cfg.warmup + self._offsets[g], random_choice_prob=cfg.random_choice_prob,
                     switch_mode=cfg.switch_mode, gamma=cfg.gamma, lam=cfg.lam, seed=self._group_seeds[g],
                     next_task=next_task, sub_env_return="env_return" in self.sub_cls.spec.view_extras,
                     make_vec=None if self.env_workers is None else functools.partial(self._remote_vec, g))

    def describe_engine(self) -> str:
        """Where the groups run, for the line a run prints at its start."""
        if self.env_workers is not None:
            return (f"engine local: this process, its envs stepped here and in {self.cfg.env_workers} env worker "
                    "processes")
        return "engine local: this process"

    @staticmethod
    def _probe_bytes(learner: Learner) -> int:
        return _state_bytes(learner.state())

    def _check_memory(self, env_bytes: int, master_bytes: int, sub_bytes: int) -> None:
        c = self.cfg
        parts = memory_estimate(c, env_bytes, master_bytes, sub_bytes, int(np.prod(self.obs_space.shape)),
                                int(np.prod(self.act_space.shape or (1,))))
        need, have = sum(parts.values()), available_memory()
        if have is not None and need > MEMORY_FRACTION * have:
            detail = ", ".join(f"{k} {_gib(v)}" for k, v in parts.items())
            raise ValueError(f"this layout needs about {_gib(need)} ({detail}) with groups={c.groups} "
                             f"(--groups), envs_per_group={c.envs_per_group} (--envs-per-group), num_subs="
                             f"{c.num_subs} (--num-subs), rollout_steps={c.rollout_steps} (--rollout-steps), but "
                             f"{_gib(have)} is available; lower them")

    def _remote_vec(self, group: int, num_envs: int) -> gym.vector.VectorEnv:
        """Group ``group``'s env in its worker, or here for the groups of this process's own slot."""
        assert self.env_workers is not None
        env = self.env_workers.make_vec(self.tasks, num_envs, group)
        return self.tasks.make_vec(num_envs) if env is None else env

    # -- learners ---------------------------------------------------------------------------------
    def _context(self, role: str, index: int, num_envs: int) -> LearnerContext:
        c = self.cfg
        return LearnerContext(role=role, index=index, num_envs=num_envs, macro_duration=c.macro_duration,
                              warmup=c.warmup, joint=c.joint, rollout_steps=c.rollout_steps,
                              act_values=role == "sub" and c.switch_mode == "across")

    def make_master(self, group: int, seed: int) -> Learner:
        context = self._context("master", group, self.cfg.envs_per_group)
        if self.cfg.master_obs == "none":
            inner = self.master_cls(BlindMaster.OBS_SPACE, self.master_space, context, self.cfg.master_opts, seed)
            return BlindMaster(inner, self.obs_space)
        return self.master_cls(self.obs_space, self.master_space, context, self.cfg.master_opts, seed)

    def make_sub(self, k: int, seed: int) -> Learner:
        return self.sub_cls(self.obs_space, self.act_space,
                            self._context("sub", k, self.cfg.groups * self.cfg.envs_per_group), self.cfg.sub_opts, seed)

    # -- one iteration ----------------------------------------------------------------------------
    def step(self) -> tuple[list[GroupResult], list[dict[str, float]]]:
        """One meta-iteration: every group's rollout and master update, then one φ update."""
        jobs = [g.begin_iteration() for g in self.groups]
        rollouts = collect_rollouts(jobs, self.subs, steps=self.groups[0].steps, macro_duration=self.cfg.macro_duration)
        results = finish_iterations(self.groups, rollouts, self.cfg.master_reward)
        return results, self._update_subs(results)

    def _update_subs(self, results: list[GroupResult]) -> list[dict[str, float]]:
        """The one φ update of an iteration from the joint groups' views (in group order), the finite checks,
        and the counters: the part of an iteration that stays in this process whatever the engine."""
        sub_metrics: list[dict[str, float]] = [{} for _ in self.subs]
        joint = [r for r in results if r.phase == schedule.JOINT]
        due = [(k, View.concatenate(views)) for k in range(len(self.subs))
               if (views := [r.sub_views[k] for r in joint if len(r.sub_views[k])])]
        if due:  # all sub-policies in one update_many call (stacked parameters where the learner has them)
            for (k, _), m in zip(due, update_all([self.subs[k] for k, _ in due], [v for _, v in due])):
                sub_metrics[k] = m
        if joint:  # how much of the joint groups' experience each sub-policy got (why one may lag)
            for k, m in enumerate(sub_metrics):
                m["active_steps"] = float(sum(len(r.sub_views[k]) for r in joint))
        for r in results:
            _check_finite(r.master_metrics, f"master of group {r.group}", self.master_cls.spec.diagnostics)
        for k, m in enumerate(sub_metrics):
            _check_finite(m, f"sub-policy {k}", self.sub_cls.spec.diagnostics)
        self.iteration += 1
        self.env_steps += sum(r.env_steps for r in results)
        return sub_metrics

    def rows(self, results: list[GroupResult], sub_metrics: list[dict[str, float]]) -> list[dict[str, Any]]:
        subs = {f"sub{k}/{name}": v for k, m in enumerate(sub_metrics) for name, v in m.items()}
        return [{"iteration": self.iteration - 1, "group": r.group, "task": json.dumps(r.task),
                 "task_count": r.task_count, "phase": r.phase, "iteration_in_task": r.iteration_in_task,
                 "env_steps": self.env_steps, "episode_return_mean": r.episode_return_mean, "episodes": r.episodes,
                 **{f"master/{k}": v for k, v in r.master_metrics.items()},
                 **{f"share/sub{k}": v for k, v in enumerate(r.sub_shares)}, **subs} for r in results]

    # -- state ------------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        spaces = {"observation": checkpoint.space_state(self.obs_space),
                  "action": checkpoint.space_state(self.act_space)}
        return {"config": self.cfg.to_json(), "iteration": self.iteration, "env_steps": self.env_steps,
                "spaces": spaces if None not in spaces.values() else None,
                "task_sampler": self.task_sampler.state(), "subs": [s.state() for s in self.subs],
                "groups": [g.state() for g in self.groups]}

    def load_state(self, state: dict[str, Any]) -> None:
        self.iteration, self.env_steps = int(state["iteration"]), int(state["env_steps"])
        self.task_sampler.load_state(state["task_sampler"])
        for sub, s in zip(self.subs, state["subs"]):
            sub.load_state(s)
        for group, s in zip(self.groups, state["groups"]):
            group.load_state(s)

    def save(self) -> None:
        assert self.out is not None
        checkpoint.save(self.out / CHECKPOINT_NAME, self.state())
        self.last_checkpoint = (self.iteration, self.env_steps)

    @staticmethod
    def _stat(path: Path) -> tuple[int, int, int]:
        st = path.stat()
        return st.st_ino, st.st_size, st.st_mtime_ns

    @classmethod
    def from_checkpoint(cls, run_dir: str | Path, **overrides: Any) -> "MetaTrainer":
        """The run in ``run_dir`` at its checkpoint; CheckpointError names what is wrong with it (its settings,
        its layout, or parameters that are not finite numbers of the learners' shapes)."""
        run_dir = Path(run_dir)
        path = run_dir / CHECKPOINT_NAME
        state = checkpoint.load(path)
        stat = cls._stat(path)

        def bad(why: str) -> checkpoint.CheckpointError:
            return checkpoint.CheckpointError(f"checkpoint {path} {why}; resume from an intact mlsh checkpoint")

        config = state.get("config")
        if not isinstance(config, dict):
            raise bad("has no config")
        # a checkpoint from before presets took the paper's settings; its config has them filled in
        config.setdefault("preset", "paper")
        config.setdefault("opts_resolved", True)  # a saved config's learner options are complete
        try:
            cfg = RunConfig(**{**config, **overrides})
        except TypeError as exc:
            raise bad(f"has an incompatible config ({exc})") from exc
        target = cls
        if cls is MetaTrainer and cfg.engine != "local":  # the run's engine (a resume may change it)
            from mlsh_core.engines import trainer_class

            target = trainer_class(cfg.engine)
        try:
            trainer = target(cfg, run_dir)
        except ValueError as exc:
            raise bad(f"has settings this version refuses ({exc})") from exc
        c = trainer.cfg
        for key, n in (("subs", c.num_subs), ("groups", c.groups)):
            if not isinstance(state.get(key), list) or len(state[key]) != n:
                have = len(state[key]) if isinstance(state.get(key), list) else "no"
                trainer.close()
                raise bad(f"holds {have} {key} but its config says {n}")
        shapes = {k: v.shape for k, v in trainer.subs[0].parameters().items()}
        try:
            trainer.load_state(state)
            if not (isinstance(trainer.iteration, int) and trainer.iteration >= 0 and trainer.env_steps >= 0):
                raise ValueError(f"iteration {trainer.iteration} and env_steps {trainer.env_steps} must be >= 0")
            learners = [("sub-policy", k, s, shapes) for k, s in enumerate(trainer.subs)]
            learners += [("master of group", g.index, g.master, None) for g in trainer.groups if g.master is not None]
            for who, index, learner, want in learners:
                _check_parameters(learner.parameters(), want, f"{who} {index}")
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            trainer.close()
            raise bad(f"has a state this run cannot use ({type(exc).__name__}: {exc})") from exc
        trainer.last_checkpoint = (trainer.iteration, trainer.env_steps)
        trainer._checkpoint_stat = stat
        return trainer

    def close(self) -> None:
        for g in self.groups:
            g.close()
        if self.env_workers is not None:
            self.env_workers.close()
            self.env_workers = None

    # -- the loop ---------------------------------------------------------------------------------
    def kept(self) -> str:
        """What is true about the checkpoint on disk, for the message of a run that stops early."""
        if self.out is None:
            return "no checkpoint is written (no run folder)"
        if self.last_checkpoint is None:
            return (f"no checkpoint was written yet (the first comes at iteration {self.cfg.checkpoint_every}); "
                    "nothing to resume")
        it, steps = self.last_checkpoint
        return (f"the checkpoint of iteration {it} ({steps} env steps) in {self.out} is kept; continue with "
                f"'mlsh --resume {self.out}'")

    def train(self, on_iteration: Callable[[list[dict[str, Any]]], bool | None] | None = None,
              overwrite: bool = False) -> bool:
        """Iterate until ``total_steps`` env steps in all, logging and checkpointing into ``out``, which this
        process locks. A new run refuses a folder holding a run unless ``overwrite`` (RunFolderError).
        ``on_iteration(rows)`` is called after every iteration with its metrics rows (one per group);
        returning True stops training there (a checkpoint is written first). Returns whether it stopped so.
        Ctrl-C stops after the current iteration with a checkpoint (a second one at once) and raises
        Interrupted; a refused write raises EnvironmentFault; a non-finite loss raises TrainingError."""
        if self.out is None:
            return self._train(on_iteration)
        with rundir.locked(self.out):
            checkpoint.remove_orphans(self.out)
            if self._checkpoint_stat is None:
                found = rundir.holds_run(self.out)
                if found and not overwrite:
                    raise rundir.RunFolderError(f"{self.out} holds a run ({', '.join(found)}); continue it with "
                                                "--resume, or replace it with --overwrite")
                if found:
                    rundir.clear_run(self.out)
            elif self._stat(self.out / CHECKPOINT_NAME) != self._checkpoint_stat:
                raise rundir.RunFolderError(f"the checkpoint in {self.out} was rewritten by another process after "
                                            "this one read it; resume again")
            try:
                return self._train(on_iteration)
            except OSError as exc:
                if exc.errno not in rundir.FAULT_ERRNOS:
                    raise
                where = exc.filename or self.out
                raise EnvironmentFault(exc.errno, f"{exc.strerror} ({where}); {self.kept()}") from exc

    def _interrupt(self, signum: int, frame: Any) -> None:
        if self._stop_requested:
            raise KeyboardInterrupt
        self._stop_requested = True
        print("\n[mlsh] stopping after this iteration with a checkpoint (Ctrl-C again to stop now)",
              file=sys.stderr, flush=True)

    def _train(self, on_iteration: Callable[[list[dict[str, Any]]], bool | None] | None) -> bool:
        cfg = self.cfg
        csv_log = tb = None
        if self.out is not None:
            write_run_record(self.out, self)
            csv_log = MetricsCSV(self.out / "metrics.csv", keep_until_iteration=self.iteration)
            truncate_events(self.out / "tensorboard", self.env_steps)
            tb = TensorBoardWriter(self.out / "tensorboard")
        progress = Progress(cfg.total_steps, initial=min(self.env_steps, cfg.total_steps))
        start, start_steps = time.time(), self.env_steps
        handler = None
        if threading.current_thread() is threading.main_thread():
            handler = signal.signal(signal.SIGINT, self._interrupt)
        self._stop_requested = False
        try:
            while self.env_steps < cfg.total_steps:
                before = self.env_steps
                try:
                    results, sub_metrics = self.step()
                except FloatingPointError as exc:
                    raise TrainingError(f"training stopped at iteration {self.iteration}: {exc}; "
                                        f"{self.kept()}") from exc
                rows = self.rows(results, sub_metrics)
                stop = bool(on_iteration(rows)) if on_iteration is not None else False
                if csv_log is not None:
                    csv_log.append([{k: format_value(v) for k, v in r.items()} for r in rows])
                    tb.scalars(self.env_steps, _tb_scalars(rows, time.time() - start, self.env_steps - start_steps))
                    if (stop or self.iteration % cfg.checkpoint_every == 0 or self.env_steps >= cfg.total_steps
                            or self._stop_requested):
                        tb.flush()
                        self.save()
                rets = [r["episode_return_mean"] for r in rows if not math.isnan(r["episode_return_mean"])]
                progress.update(self.env_steps - before,
                                f"iter {self.iteration} return {np.mean(rets) if rets else float('nan'):.2f}")
                if self._stop_requested:
                    raise Interrupted(f"stopped by Ctrl-C after iteration {self.iteration}; {self.kept()}")
                if stop:
                    return True
            return False
        except KeyboardInterrupt:
            raise Interrupted(f"stopped by Ctrl-C in iteration {self.iteration}; {self.kept()}") from None
        finally:
            if handler is not None:
                signal.signal(signal.SIGINT, handler)
            progress.close()
            if tb is not None:
                tb.close()


def run_record(trainer: MetaTrainer) -> dict[str, Any]:
    """What ``config.json`` records: the settings, every learner option in effect (defaults included), the
    versions of the libraries that shape the numbers, and the command line."""
    cfg = trainer.cfg
    from mlsh_core import __version__

    versions: dict[str, str | None] = {"mlsh": __version__}
    for name in ("numpy", "gymnasium", "torch", "jax", "optax", "mujoco", "pymunk"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None  # not installed
    return {"config": cfg.to_json(),
            "learner_options": {"master": {**trainer.master_cls.default_config("master"), **cfg.master_opts},
                                "sub": {**trainer.sub_cls.default_config("sub"), **cfg.sub_opts}},
            "versions": versions, "command": trainer.command or shlex.join(sys.argv)}


def write_run_record(folder: Path, trainer: MetaTrainer) -> Path:
    path = Path(folder) / "config.json"
    path.write_text(json.dumps(run_record(trainer), indent=2, default=list))
    return path


def _check_finite(metrics: dict[str, float], who: str, diagnostics: tuple[str, ...] = ()) -> None:
    """A non-finite loss (or any quantity that feeds an update) stops the run; a diagnostic does not."""
    bad = {k: v for k, v in metrics.items() if k not in diagnostics and not math.isfinite(v)}
    if bad:
        raise FloatingPointError(f"non-finite loss from the {who}: {bad}")


def _check_parameters(params: dict[str, np.ndarray], shapes: dict[str, tuple] | None, who: str) -> None:
    """A learner's restored parameters must be finite numbers (of the fresh learner's shapes, where given)."""
    if shapes is not None and set(params) != set(shapes):
        raise ValueError(f"{who} has parameters {sorted(params)}, expected {sorted(shapes)}")
    for name, value in params.items():
        value = np.asarray(value)
        if value.dtype.kind not in "fiu":
            raise ValueError(f"{who} parameter {name} is {value.dtype}, not numbers")
        if shapes is not None and value.shape != shapes[name]:
            raise ValueError(f"{who} parameter {name} has shape {value.shape}, expected {shapes[name]}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{who} parameter {name} is not finite")


def _tb_scalars(rows: list[dict[str, Any]], wall: float, steps: int) -> dict[str, float]:
    out: dict[str, float] = {"time/steps_per_second": steps / max(wall, 1e-9)}
    for phase in (schedule.WARMUP, schedule.JOINT):
        rets = [r["episode_return_mean"] for r in rows
                if r["phase"] == phase and not math.isnan(r["episode_return_mean"])]
        if rets:
            out[f"return/{phase}"] = float(np.mean(rets))
    for key in {k for r in rows for k in r if "/" in k}:
        vals = [r[key] for r in rows if key in r and isinstance(r[key], (int, float))]
        if vals:
            out[key] = float(np.mean(vals))
    return out
