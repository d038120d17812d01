"""A trained run's sub-policies on unseen or new tasks, against flat PPO baselines. Prints a table, draws the curves.

Methods (``--methods``), all on the same tasks with the same env steps per task (``--iterations`` of the
target task's D over its E envs; returns are per episode):

- ``mlsh``: a fresh master per task, trained with φ frozen (``mlsh eval``). With ``--task OTHER`` a
  transfer, e.g. φ from ``ant_twowalk`` on the sparse ``ant_obstacle``, or from ``humanoid_walk_crawl`` on
  ``humanoid_combination``.
- ``single``: one PPO policy from scratch per task.
- ``shared``: one PPO policy trained on the run's own task distribution (``--shared-steps``, default the
  run's own env steps, in the run's layout of G groups), then fine-tuned per task: the paper's shared-policy
  transfer row. Its trained state is kept in ``--out`` and reused by later calls.

Each method's result is kept in ``--out`` as JSON (a rerun skips it; ``--redo`` runs it again).

    python benchmarks/transfer.py --run runs/twowalk-s0 --task ant_obstacle --tasks 3
    python benchmarks/transfer.py --run runs/twowalk-s0 --tasks 6                  # unseen Twowalk goals
    python benchmarks/transfer.py --run runs/walkcrawl --task humanoid_combination --methods mlsh shared single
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

from mlsh_core import checkpoint, registry  # noqa: E402
from mlsh_core.cli import key_values  # noqa: E402
from mlsh_core.evaluation import evaluate  # noqa: E402
from mlsh_core.trainer import MetaTrainer  # noqa: E402
from mlsh_tools.flat import FlatPolicy, fine_tune_curves  # noqa: E402

FLAT_CONFIG = {"policy_init_gain": 0.01}  # PPO's usual Gaussian/categorical head for the flat baselines
LABELS = {"mlsh": "MLSH: fresh master on φ", "single": "single PPO from scratch", "shared": "shared PPO, fine-tuned"}


def shared_policy(trainer: MetaTrainer, steps: int, out: Path, seed: int, learner: type) -> tuple[FlatPolicy, dict]:
    """A flat PPO policy trained on the run's own task distribution for ``steps`` env steps (kept in ``out``)."""
    cfg = trainer.cfg
    flat = FlatPolicy(trainer.tasks, learner, envs=cfg.envs_per_group, rollout_steps=cfg.rollout_steps,
                      config=FLAT_CONFIG, seed=seed, groups=cfg.groups)
    iterations = max(1, steps // (flat.steps * cfg.envs_per_group * cfg.groups))
    path = out / f"shared-{trainer.tasks.name}-{iterations}.mlsh"
    if path.exists():
        saved = checkpoint.load(path)
        flat.policy.load_state(saved["policy"])
        return flat, saved["info"]
    start, returns = time.time(), []
    flat.train_shared(iterations, lambda i, rets: returns.append(float(np.nanmean(rets))))
    info = {"iterations": iterations, "env_steps": iterations * flat.steps * cfg.envs_per_group * cfg.groups,
            "train_s": time.time() - start, "train_returns": returns}
    checkpoint.save(path, {"policy": flat.policy.state(), "info": info})
    return flat, info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a trained run folder (its checkpoint is only read)")
    p.add_argument("--task", default=None, help="another task with the same spaces (default: the run's own)")
    p.add_argument("--tasks", type=int, default=3, help="tasks (or, for a one-task course, master seeds)")
    p.add_argument("--iterations", type=int, default=None, help="default: the task's W")
    p.add_argument("--methods", nargs="+", choices=sorted(LABELS), default=["mlsh", "single"])
    p.add_argument("--shared-steps", type=int, default=None, help="the shared policy's training env steps "
                   "(default: the run's own)")
    p.add_argument("--seed", type=int, default=12345, help="seed of the tasks and of the baselines")
    p.add_argument("--task-opt", action="append", metavar="KEY=VALUE", help="env options of --task's envs "
                   "(given, they replace the run's own, which another task may not take)")
    p.add_argument("--out", default=None, help="figure, JSON and the shared policy (default: the run folder)")
    p.add_argument("--redo", action="store_true", help="run every method again, ignoring kept results")
    a = p.parse_args()
    import torch

    torch.set_num_threads(1)
    trainer = MetaTrainer.from_checkpoint(a.run)
    target_opts = key_values(a.task_opt, "--task-opt") if a.task_opt else trainer.cfg.task_opts
    tasks = trainer.tasks if a.task is None else registry.load_task(a.task)(**target_opts)
    d = tasks.defaults if a.task else trainer.cfg
    envs, steps = d.envs_per_group, d.rollout_steps
    iterations = a.iterations or (tasks.defaults.warmup if a.task else trainer.cfg.warmup)
    out = Path(a.out or a.run)
    out.mkdir(parents=True, exist_ok=True)
    name, ppo = tasks.name, registry.load_learner("ppo-torch")
    task_list: list = []  # drawn by the MLSH evaluation, reused by the baselines
    results, notes = {}, {}
    for method in ["mlsh"] + [m for m in a.methods if m != "mlsh"]:  # mlsh draws the tasks the others reuse
        path = out / f"transfer-{name}-{method}-{a.tasks}x{iterations}.json"
        if path.exists() and not a.redo:
            saved = json.loads(path.read_text())
            results[method], notes[method], task_list = np.asarray(saved["returns"]), saved["info"], saved["tasks"]
            continue
        start = time.time()
        info: dict = {}
        if method == "mlsh":
            ev = evaluate(trainer, a.tasks, iterations, a.seed, tasks=None if a.task is None else tasks)
            curves, task_list = ev.returns, ev.tasks
            info["phi_env_steps"] = trainer.env_steps
        elif method == "single":
            curves = fine_tune_curves(tasks, ppo, task_list, iterations, envs=envs, rollout_steps=steps,
                                      config=FLAT_CONFIG, seeds=[a.seed + i for i in range(len(task_list))])
        else:
            base, info = shared_policy(trainer, a.shared_steps or trainer.env_steps, out, a.seed, ppo)
            curves = fine_tune_curves(tasks, ppo, task_list, iterations, envs=envs, rollout_steps=steps,
                                      config=FLAT_CONFIG, seeds=[a.seed + i for i in range(len(task_list))], start=base)
            base.close()
        info["wall_s"] = time.time() - start
        results[method], notes[method] = curves, info
        path.write_text(json.dumps({"task": name, "tasks": task_list, "iterations": iterations,
                                    "returns": curves.tolist(), "info": info}, indent=1))
    trainer.close()
    results = {m: results[m] for m in ["mlsh"] + [m for m in a.methods if m != "mlsh"] if m in a.methods}
    rows = []
    for m, curves in results.items():
        trained = (f"{notes[m]['phi_env_steps']:,} (φ)" if m == "mlsh" else
                   f"{notes[m]['env_steps']:,}" if m == "shared" else "0")
        rows.append((LABELS[m], float(curves.mean()), float(curves[:, -1].mean()),
                     float((curves > 0).any(axis=1).mean()), trained, round(notes[m]["wall_s"])))
    print(f"\n{name}: {len(task_list)} tasks x {iterations} iterations of {steps} steps ({envs} envs) each; "
          f"φ from {trainer.tasks.name}")
    print(markdown_table(["method", "mean return over the iterations", "last iteration",
                          "share of tasks with any reward > 0", "env steps trained before", "wall s"], rows))
    x = np.arange(1, iterations + 1) * steps
    png = plot_curves({LABELS[m]: c for m, c in results.items()}, out / f"transfer-{name}.png",
                      xlabel="env steps on the task", ylabel="episode return",
                      title=f"{name}: φ from {trainer.tasks.name} against flat PPO", x={LABELS[m]: x for m in results})
    if png:
        print(f"wrote {png}")


if __name__ == "__main__":
    main()
