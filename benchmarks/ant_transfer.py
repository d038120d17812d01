"""A trained run's sub-policies on unseen or new tasks, against a single PPO policy from scratch. Prints
a table and draws the curves.

MLSH: a fresh master per task, trained ``--iterations`` iterations with φ frozen (``mlsh eval``; with
``--task OTHER`` a transfer, e.g. φ from ``ant_twowalk`` on the sparse ``ant_obstacle``). Single: one
PPO policy from scratch per task, with the same env steps (the same iterations of the same D and E).
Both see the same tasks; returns are per episode.

    python benchmarks/ant_transfer.py --run runs/ant_twowalk-seed0 --task ant_obstacle --tasks 3
    python benchmarks/ant_transfer.py --run runs/ant_twowalk-seed0 --tasks 6      # unseen Twowalk goals
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from experiments.common import markdown_table, plot_curves  # noqa: E402

from mlsh_core import registry  # noqa: E402
from mlsh_tools.flat import FlatPolicy  # noqa: E402
from mlsh_core.evaluation import evaluate  # noqa: E402
from mlsh_core.trainer import MetaTrainer  # noqa: E402

FLAT_CONFIG = {"policy_init_gain": 0.01}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="a trained run folder (its checkpoint is only read)")
    p.add_argument("--task", default=None, help="another task with the same spaces (default: the run's own)")
    p.add_argument("--tasks", type=int, default=3, help="tasks (or, for a one-task course, master seeds)")
    p.add_argument("--iterations", type=int, default=None, help="default: the task's W")
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--out", default=None, help="figure and JSON (default: the run folder)")
    a = p.parse_args()
    start = time.time()
    trainer = MetaTrainer.from_checkpoint(a.run)
    tasks = trainer.tasks if a.task is None else registry.load_task(a.task)(**trainer.cfg.task_opts)
    d = tasks.defaults if a.task else trainer.cfg
    envs, steps = d.envs_per_group, d.rollout_steps
    iterations = a.iterations or (tasks.defaults.warmup if a.task else trainer.cfg.warmup)
    mlsh = evaluate(trainer, a.tasks, iterations, a.seed, tasks=None if a.task is None else tasks)
    mlsh_s = time.time() - start
    single = []
    learner = registry.load_learner("ppo-torch")
    for i, task in enumerate(mlsh.tasks):
        flat = FlatPolicy(tasks, learner, envs=envs, rollout_steps=steps, config=FLAT_CONFIG, seed=a.seed + i)
        single.append([flat.iteration([task])[0] for _ in range(iterations)])
        flat.close()
    single = np.asarray(single)
    trainer.close()
    name = tasks.name
    rows = [("MLSH (φ from " + trainer.tasks.name + ", fresh master)", float(mlsh.returns.mean()),
             float(mlsh.returns[:, -1].mean()), float((mlsh.returns > 0).any(axis=1).mean())),
            ("single PPO from scratch", float(single.mean()), float(single[:, -1].mean()),
             float((single > 0).any(axis=1).mean()))]
    print(f"\n{name}: {a.tasks} tasks x {iterations} iterations of {steps} steps ({envs} envs); "
          f"{time.time() - start:.0f} s (MLSH {mlsh_s:.0f} s)")
    print(markdown_table(["method", "mean return over the iterations", "last iteration",
                          "share of tasks with any reward > 0"], rows))
    out = Path(a.out or a.run)
    x = np.arange(1, iterations + 1) * steps
    png = plot_curves({"MLSH": mlsh.returns, "single PPO": single}, out / f"transfer-{name}.png",
                      xlabel="env steps on the task", ylabel="episode return",
                      title=f"{name}: fresh master on φ from {trainer.tasks.name} vs PPO from scratch",
                      x={"MLSH": x, "single PPO": x})
    (out / f"transfer-{name}.json").write_text(json.dumps(
        {"task": name, "tasks": mlsh.tasks, "iterations": iterations, "mlsh": mlsh.returns.tolist(),
         "single": single.tolist()}, indent=1))
    if png:
        print(f"wrote {png}")


if __name__ == "__main__":
    main()
