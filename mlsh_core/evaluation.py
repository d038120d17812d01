"""Evaluation on unseen tasks: φ frozen, a fresh master per task, trained for I iterations.

The score of a run is the fresh master's return curve: its mean over the I iterations (the
agent's return over its whole lifetime on the task, the paper's objective) and its last value.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mlsh_core.group import Group, GroupResult, finish_iterations
from mlsh_core.rollout import collect_rollouts
from mlsh_core.tasks import TaskDistribution, check_same_spaces
from mlsh_core.trainer import MetaTrainer

EVAL_TASKS = 20  # unseen tasks in an evaluation
EVAL_SEED = 12345  # seed of the unseen tasks (not a training seed)


@dataclass
class EvalResult:
    task_name: str
    tasks: list
    returns: np.ndarray  # (num_tasks, iterations) mean episode return per iteration
    oracle: float | None

    @property
    def mean(self) -> np.ndarray:
        return self.returns.mean(axis=0)

    @property
    def std(self) -> np.ndarray:
        return self.returns.std(axis=0)

    def summary(self) -> dict[str, float]:
        out = {"lifetime_mean": float(self.returns.mean()), "final_mean": float(self.mean[-1])}
        if self.oracle:
            per_task = self.returns.mean(axis=1) / self.oracle
            out.update(lifetime_fraction=float(per_task.mean()), final_fraction=float(self.mean[-1] / self.oracle),
                       lifetime_fraction_min=float(per_task.min()))
        return out


def evaluate(trainer: MetaTrainer, num_tasks: int = EVAL_TASKS, iterations: int | None = None, seed: int = EVAL_SEED,
             random_choice_prob: float = 0.0, tasks: TaskDistribution | None = None) -> EvalResult:
    """Train a fresh master on each of ``num_tasks`` tasks drawn with ``seed`` (not the training seed).

    ``iterations`` defaults to the paper's W of the task (9 on Moving Bandits): the fine-tuning
    lifetime of the paper's protocol, the same whatever W the run trained with (so a W=0 or W=2 run
    is scored like a W=9 one). ``tasks`` evaluates on another distribution (transfer, e.g. φ from
    ``ant_twowalk`` on ``ant_obstacle``): its spaces must equal the run's; the run's N is kept (φ was
    trained for it), and D and E come from the new task's defaults.
    """
    cfg = trainer.cfg
    envs, steps = cfg.envs_per_group, cfg.rollout_steps
    if tasks is None:
        tasks = trainer.tasks
    elif tasks.name != trainer.tasks.name:
        check_transfer(trainer, tasks)
        envs, steps = tasks.defaults.envs_per_group, tasks.defaults.rollout_steps
    iterations = tasks.defaults.warmup if iterations is None else iterations
    if num_tasks < 1 or iterations < 1:
        raise ValueError(f"need at least one task and one iteration, got tasks={num_tasks} iterations={iterations}")
    rng = np.random.default_rng(seed)
    sampled = [tasks.sample(rng) for _ in range(num_tasks)]
    results = train_fresh_masters(trainer, tasks, sampled, iterations, rng, envs=envs, steps=steps,
                                  random_choice_prob=random_choice_prob)
    curves = np.array([[r.episode_return_mean for r in row] for row in results], dtype=float).T
    return EvalResult(tasks.name, sampled, curves, tasks.oracle_return())


def train_fresh_masters(trainer: MetaTrainer, tasks: TaskDistribution, task_list: list, iterations: int,
                        rng: np.random.Generator, *, envs: int, steps: int,
                        random_choice_prob: float) -> list[list[GroupResult]]:
    """A fresh master per task of ``task_list`` over the trainer's frozen φ, all tasks in lockstep for
    ``iterations`` iterations (each group's seed drawn from ``rng``, in task order): each iteration's
    results, one per task."""
    cfg = trainer.cfg
    groups = [Group(i, tasks, trainer.make_master, envs=envs, steps_per_iteration=steps,
                    macro_duration=cfg.macro_duration, warmup=iterations, joint=1, first_warmup=iterations,
                    random_choice_prob=random_choice_prob, switch_mode=cfg.switch_mode, gamma=cfg.gamma,
                    lam=cfg.lam, seed=int(rng.integers(2**31)), new_tasks=False) for i in range(len(task_list))]
    results = []
    try:
        for g, task in zip(groups, task_list):
            g.start_task(task)
        for _ in range(iterations):  # φ frozen: every group stays in warmup
            rollouts = collect_rollouts([g.begin_iteration() for g in groups], trainer.subs, steps=groups[0].steps,
                                        macro_duration=cfg.macro_duration)
            results.append(finish_iterations(groups, rollouts))
    finally:
        for g in groups:
            g.close()
    return results


def check_transfer(trainer: MetaTrainer, tasks: TaskDistribution) -> None:
    """The sub-policies of ``trainer`` can act on ``tasks`` only if its spaces equal the run's (same body)."""
    env = tasks.make_env()
    try:
        spaces = (env.observation_space, env.action_space)
    finally:
        env.close()
    if spaces != (trainer.obs_space, trainer.act_space):
        raise ValueError(f"task {tasks.name!r} has spaces {spaces}, but the run's sub-policies were trained on "
                         f"{trainer.tasks.name!r} with {(trainer.obs_space, trainer.act_space)}; transfer needs the "
                         "same observation and action spaces (the same body)")
    check_same_spaces(tasks, np.random.default_rng(0))


def write_eval(result: EvalResult, out: Path, prefix: str = "eval") -> list[Path]:
    """``eval.csv`` (one row per iteration: mean, std, min, max over tasks) and ``eval.json`` (every curve and
    the summary); ``mlsh_tools.plots.plot_eval`` draws ``eval.png``."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{prefix}.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "return_mean", "return_std", "return_min", "return_max", "oracle"])
        for i in range(result.returns.shape[1]):
            col = result.returns[:, i]
            w.writerow([i, f"{col.mean():.4f}", f"{col.std():.4f}", f"{col.min():.4f}", f"{col.max():.4f}",
                        "" if result.oracle is None else f"{result.oracle:.4f}"])
    data = {"task": result.task_name, "tasks": result.tasks, "returns": result.returns.tolist(), **result.summary()}
    (out / f"{prefix}.json").write_text(json.dumps(_strict_json(data), indent=2, allow_nan=False))
    return [path, out / f"{prefix}.json"]


def _strict_json(obj: Any) -> Any:
    """``obj`` with NaN and infinities as null: strict JSON readers reject the bare NaN Python writes."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict_json(v) for v in obj]
    return obj


def format_eval(result: EvalResult) -> str:
    lines = [f"fresh master on {len(result.tasks)} unseen {result.task_name} tasks, sub-policies frozen",
             f"{'iter':>4} {'mean':>8} {'std':>7}" + (f" {'/oracle':>8}" if result.oracle else "")]
    for i, (m, s) in enumerate(zip(result.mean, result.std)):
        lines.append(f"{i:>4} {m:>8.2f} {s:>7.2f}" + (f" {m / result.oracle:>8.3f}" if result.oracle else ""))
    lines.append("  ".join(f"{k}={v:.3f}" for k, v in result.summary().items()))
    return "\n".join(lines)
