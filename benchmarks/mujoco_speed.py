"""Env steps per second of every 3D task beside gymnasium's Ant-v5 / Humanoid-v5, random actions.

Discovers the tasks from the registry (names starting with ``ant_`` or ``humanoid_``), builds each
with ``TaskDistribution.make_env()`` (gym.make, with the registered time limit), puts it on a task
(each task in its own row where a distribution has at most 4, e.g. walk and crawl), and steps it with
uniformly random actions drawn up front (so the loop times the env, not the sampler), resetting
whenever an episode terminates or truncates, exactly as for the reference env. Runs are interleaved
(reference, task, reference, task, ...) and each env's best of ``--repeats`` runs is kept, which
makes the ratio robust to other processes on the machine. Run it on one core:

    taskset -c 1 python benchmarks/mujoco_speed.py [--steps 20000] [--repeats 3]
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mlsh_core import registry  # noqa: E402

REFERENCES = {"ant_": "Ant-v5", "humanoid_": "Humanoid-v5"}
TARGET = 0.9


def steps_per_second(env: gym.Env, steps: int, seed: int, task: Any = None) -> float:
    """Random-action steps per second, resets included (as a rollout would do them), on ``task`` if given."""
    space = env.action_space
    rng = np.random.default_rng(seed)
    actions = rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(space.dtype)
    env.reset(seed=seed, options=None if task is None else {"task": task})
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()  # the task stays
    return steps / (time.perf_counter() - start)


def task_rows(name: str) -> list[tuple[str, Any]]:
    """(label, task) rows for a distribution: each task apart where there are at most 4 (walk and crawl
    differ in speed), else one task drawn with seed 0 (the tasks of one body differ only in markers)."""
    tasks = registry.load_task(name)()
    task_set = tasks.task_set()
    if task_set is not None and len(task_set) <= 4:
        return [(f"{name} [{tasks.describe(t)}]" if len(task_set) > 1 else name, t) for t in task_set]
    return [(name, tasks.sample(np.random.default_rng(0)))]


def discover() -> list[tuple[str, str]]:
    """(task name, reference env id) for every registered 3D task that loads."""
    found = []
    for name in sorted(registry.available("mlsh.tasks")):
        ref = next((r for prefix, r in REFERENCES.items() if name.startswith(prefix)), None)
        if ref is None:
            continue
        try:
            registry.load_task(name)
        except Exception as exc:  # noqa: BLE001 - a missing task is reported, not fatal
            warnings.warn(f"skipping {name}: {exc}", stacklevel=2)
            continue
        found.append((name, ref))
    return found


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20_000, help="env steps per timed run")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per env (best kept)")
    p.add_argument("--tasks", nargs="*", help="only these task names")
    args = p.parse_args(argv)
    tasks = [t for t in discover() if not args.tasks or t[0] in args.tasks]
    if not tasks:
        print("no 3D tasks found", file=sys.stderr)
        return 1
    refs = sorted({ref for _, ref in tasks})
    rows = [(label, name, ref, task) for name, ref in tasks for label, task in task_rows(name)]
    envs = {ref: (gym.make(ref), None) for ref in refs}
    envs.update({label: (registry.load_task(name)().make_env(), task) for label, name, _, task in rows})
    best = {key: 0.0 for key in envs}
    for rep in range(args.repeats):
        for key, (env, task) in envs.items():
            steps_per_second(env, min(1000, args.steps), seed=rep, task=task)  # warm up caches
            best[key] = max(best[key], steps_per_second(env, args.steps, seed=rep, task=task))
    for env, _ in envs.values():
        env.close()
    print(f"random actions, {args.steps} steps per run, best of {args.repeats}, resets included")
    width = max(22, *(len(label) for label, *_ in rows))
    print(f"| {'env':<{width}} | {'steps/s':>8} | {'reference':<12} | {'ratio':>5} |")
    print(f"|{'-' * (width + 2)}|{'-' * 10}|{'-' * 14}|{'-' * 7}|")
    for ref in refs:
        print(f"| {ref:<{width}} | {best[ref]:>8.0f} | {'':<12} | {'':>5} |")
    below = []
    for label, _, ref, _ in rows:
        ratio = best[label] / best[ref]
        if ratio < TARGET:
            below.append(label)
        print(f"| {label:<{width}} | {best[label]:>8.0f} | {ref:<12} | {ratio:>5.2f} |")
    if below:
        print(f"below {TARGET:.0%} of the reference: {', '.join(below)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
