"""The meta-loop: G groups, each on its own task with its own master; K sub-policies shared by all.

Per iteration every group collects D steps and updates its master; the groups in their joint phase
hand their sub-policy views to the shared φ, which is updated once from all of them (task-mixed
updates). A group that has done W+U iterations on a task samples a new one and gets a fresh master.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from mlsh_core import checkpoint, registry, schedule
from mlsh_core.group import Group, GroupResult
from mlsh_core.learner import Learner, LearnerContext, check_learner_fits
from mlsh_core.logs import MetricsCSV, Progress, TensorBoardWriter, format_value
from mlsh_core.rollout import collect_rollouts
from mlsh_core.tasks import (SAMPLING_MODES, TaskDistribution, TaskSampler, check_same_spaces, preset_opts,
                             preset_settings)
from mlsh_core.views import SWITCH_MODES, View

CHECKPOINT_NAME = "checkpoint.mlsh"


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
    gamma: float = 0.99  # used by the core only for advantages across switches
    lam: float = 0.98
    checkpoint_every: int = 10
    master_opts: dict[str, Any] = field(default_factory=dict)
    sub_opts: dict[str, Any] = field(default_factory=dict)
    task_opts: dict[str, Any] = field(default_factory=dict)

    def resolved(self, tasks: TaskDistribution) -> "RunConfig":
        """Fill in the preset's settings of the task where none is given, and check every setting;
        ValueError names the bad one. Learner options given win over the preset's."""
        d = tasks.defaults
        preset = preset_settings(d, self.preset)
        cfg = dataclasses.replace(
            self, **{name: preset[name] if getattr(self, name) is None else getattr(self, name) for name in preset},
            master_opts={**preset_opts(d, self.preset, "master", self.master), **self.master_opts},
            sub_opts={**preset_opts(d, self.preset, "sub", self.sub), **self.sub_opts})
        for name in ("num_subs", "macro_duration", "joint", "rollout_steps", "groups",
                     "envs_per_group", "total_steps", "checkpoint_every"):
            value = getattr(cfg, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        # W=0 is the paper's no-warmup ablation: every iteration is joint, φ trains under a fresh master
        if not isinstance(cfg.warmup, int) or cfg.warmup < 0:
            raise ValueError(f"warmup must be a non-negative integer (0: no warmup), got {cfg.warmup!r}")
        if not 0.0 <= cfg.random_choice_prob <= 1.0:
            raise ValueError(f"random_choice_prob must be in [0, 1], got {cfg.random_choice_prob}")
        if cfg.switch_mode not in SWITCH_MODES:
            raise ValueError(f"switch_mode must be one of {', '.join(SWITCH_MODES)}, got {cfg.switch_mode!r}")
        if cfg.task_sampling not in SAMPLING_MODES:
            raise ValueError(f"task_sampling must be one of {', '.join(SAMPLING_MODES)}, got {cfg.task_sampling!r}")
        return cfg

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class TrainingError(RuntimeError):
    """Training stopped (non-finite reward or loss); the last good checkpoint is untouched."""


def build_tasks(cfg: RunConfig) -> TaskDistribution:
    return registry.load_task(cfg.task)(**cfg.task_opts)


class MetaTrainer:
    def __init__(self, cfg: RunConfig, out: str | Path | None = None) -> None:
        self.tasks = build_tasks(cfg)
        self.cfg = cfg = cfg.resolved(self.tasks)
        self.out = Path(out) if out is not None else None
        self.master_cls = registry.load_learner(cfg.master)
        self.sub_cls = registry.load_learner(cfg.sub)
        probe = self.tasks.make_env()
        self.obs_space, self.act_space = probe.observation_space, probe.action_space
        probe.close()
        self.master_space = gym.spaces.Discrete(cfg.num_subs)
        check_learner_fits(self.master_cls, "master", self.master_space)
        check_learner_fits(self.sub_cls, "sub", self.act_space)
        check_same_spaces(self.tasks, np.random.default_rng(cfg.seed))
        # one seed sequence for the whole run: groups and sub-policies get independent streams
        root = np.random.SeedSequence(cfg.seed)
        group_seeds, sub_seeds, task_seed = root.spawn(3)
        self.task_sampler = TaskSampler(self.tasks, np.random.default_rng(task_seed), cfg.task_sampling)
        self.subs = [self.make_sub(k, int(s.generate_state(1)[0] % 2**31))
                     for k, s in enumerate(sub_seeds.spawn(cfg.num_subs))]
        offsets = schedule.stagger_offsets(cfg.groups, cfg.warmup, cfg.joint, cfg.stagger)
        self.groups = [
            Group(g, self.tasks, self.make_master, envs=cfg.envs_per_group, steps_per_iteration=cfg.rollout_steps,
                  macro_duration=cfg.macro_duration, warmup=cfg.warmup, joint=cfg.joint,
                  first_warmup=cfg.warmup + offsets[g], random_choice_prob=cfg.random_choice_prob,
                  switch_mode=cfg.switch_mode, gamma=cfg.gamma, lam=cfg.lam,
                  seed=int(s.generate_state(1)[0] % 2**31), next_task=self.task_sampler)
            for g, s in enumerate(group_seeds.spawn(cfg.groups))]
        self.iteration = 0
        self.env_steps = 0

    # -- learners ---------------------------------------------------------------------------------
    def _context(self, role: str, index: int, num_envs: int) -> LearnerContext:
        c = self.cfg
        return LearnerContext(role=role, index=index, num_envs=num_envs, macro_duration=c.macro_duration,
                              warmup=c.warmup, joint=c.joint, rollout_steps=c.rollout_steps)

    def make_master(self, group: int, seed: int) -> Learner:
        return self.master_cls(self.obs_space, self.master_space, self._context("master", group, self.cfg.envs_per_group),
                               self.cfg.master_opts, seed)

    def make_sub(self, k: int, seed: int) -> Learner:
        return self.sub_cls(self.obs_space, self.act_space,
                            self._context("sub", k, self.cfg.groups * self.cfg.envs_per_group), self.cfg.sub_opts, seed)

    # -- one iteration ----------------------------------------------------------------------------
    def step(self) -> tuple[list[GroupResult], list[dict[str, float]]]:
        """One meta-iteration: every group's rollout and master update, then one φ update."""
        jobs = [g.begin_iteration() for g in self.groups]
        rollouts = collect_rollouts(jobs, self.subs, steps=self.groups[0].steps, macro_duration=self.cfg.macro_duration)
        results = [g.finish_iteration(r) for g, r in zip(self.groups, rollouts)]
        sub_metrics: list[dict[str, float]] = [{} for _ in self.subs]
        joint = [r for r in results if r.phase == schedule.JOINT]
        for k, sub in enumerate(self.subs):
            views = [r.sub_views[k] for r in joint if len(r.sub_views[k])]
            if views:
                sub_metrics[k] = sub.update(View.concatenate(views))
        for r in results:
            _check_finite(r.master_metrics, f"master of group {r.group}")
        for k, m in enumerate(sub_metrics):
            _check_finite(m, f"sub-policy {k}")
        self.iteration += 1
        self.env_steps += sum(r.env_steps for r in results)
        return results, sub_metrics

    def rows(self, results: list[GroupResult], sub_metrics: list[dict[str, float]]) -> list[dict[str, Any]]:
        subs = {f"sub{k}/{name}": v for k, m in enumerate(sub_metrics) for name, v in m.items()}
        return [{"iteration": self.iteration - 1, "group": r.group, "task": json.dumps(r.task),
                 "task_count": r.task_count, "phase": r.phase, "iteration_in_task": r.iteration_in_task,
                 "env_steps": self.env_steps, "episode_return_mean": r.episode_return_mean, "episodes": r.episodes,
                 **{f"master/{k}": v for k, v in r.master_metrics.items()}, **subs} for r in results]

    # -- state ------------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {"config": self.cfg.to_json(), "iteration": self.iteration, "env_steps": self.env_steps,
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

    @classmethod
    def from_checkpoint(cls, run_dir: str | Path, **overrides: Any) -> "MetaTrainer":
        run_dir = Path(run_dir)
        state = checkpoint.load(run_dir / CHECKPOINT_NAME)
        # a checkpoint from before presets took the paper's settings; its config has them filled in
        state["config"].setdefault("preset", "paper")
        try:
            cfg = RunConfig(**{**state["config"], **overrides})
        except TypeError as exc:
            raise checkpoint.CheckpointError(f"checkpoint in {run_dir} has an incompatible config: {exc}") from exc
        trainer = cls(cfg, run_dir)
        trainer.load_state(state)
        return trainer

    def close(self) -> None:
        for g in self.groups:
            g.close()

    # -- the loop ---------------------------------------------------------------------------------
    def train(self, on_iteration: Callable[[list[dict[str, Any]]], None] | None = None) -> None:
        """Iterate until ``total_steps`` env steps in all, logging and checkpointing into ``out``."""
        cfg = self.cfg
        csv_log = tb = None
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(json.dumps(cfg.to_json(), indent=2))
            csv_log = MetricsCSV(self.out / "metrics.csv", keep_until_iteration=self.iteration)
            tb = TensorBoardWriter(self.out / "tensorboard")
        progress = Progress(cfg.total_steps, initial=min(self.env_steps, cfg.total_steps))
        start, start_steps = time.time(), self.env_steps
        try:
            while self.env_steps < cfg.total_steps:
                before = self.env_steps
                try:
                    results, sub_metrics = self.step()
                except FloatingPointError as exc:
                    raise TrainingError(f"training stopped at iteration {self.iteration}: {exc}; the last good "
                                        f"checkpoint is kept") from exc
                rows = self.rows(results, sub_metrics)
                if csv_log is not None:
                    csv_log.append([{k: format_value(v) for k, v in r.items()} for r in rows])
                    tb.scalars(self.env_steps, _tb_scalars(rows, time.time() - start, self.env_steps - start_steps))
                    if self.iteration % cfg.checkpoint_every == 0 or self.env_steps >= cfg.total_steps:
                        tb.flush()
                        self.save()
                if on_iteration is not None:
                    on_iteration(rows)
                rets = [r["episode_return_mean"] for r in rows if not math.isnan(r["episode_return_mean"])]
                progress.update(self.env_steps - before,
                                f"iter {self.iteration} return {np.mean(rets) if rets else float('nan'):.2f}")
        finally:
            progress.close()
            if tb is not None:
                tb.close()


def _check_finite(metrics: dict[str, float], who: str) -> None:
    bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
    if bad:
        raise FloatingPointError(f"non-finite loss from the {who}: {bad}")


def _tb_scalars(rows: list[dict[str, Any]], wall: float, steps: int) -> dict[str, float]:
    out: dict[str, float] = {"time/steps_per_second": steps / max(wall, 1e-9)}
    for phase in (schedule.WARMUP, schedule.JOINT):
        rets = [r["episode_return_mean"] for r in rows if r["phase"] == phase and not math.isnan(r["episode_return_mean"])]
        if rets:
            out[f"return/{phase}"] = float(np.mean(rets))
    for key in {k for r in rows for k in r if "/" in k}:
        vals = [r[key] for r in rows if key in r and isinstance(r[key], (int, float))]
        if vals:
            out[key] = float(np.mean(vals))
    return out
