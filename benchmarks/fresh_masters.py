"""Fresh masters over a run's frozen φ, one row per master setting: how fast each commits, and to what.

Trains a fresh master per task for ``--iterations`` iterations with the run's layout (envs per group, D,
N) and its training share of random choices, φ frozen, once per ``--variant`` (master options over the
run's own), all variants on the same tasks and master seeds. Prints, per variant, the mean return,
the master's entropy after its 1st and 10th update, and each task's share of steps on sub-policy 0 over
the last 5 iterations: what routing a master of those settings gives the sub-policies in training.
A variant's ``master_obs=full`` or ``master_obs=none`` sets what its masters observe (``--master-obs``),
whatever the run's masters saw.

    python benchmarks/fresh_masters.py --run runs/tw-s0 --task-json '[[2.5, 10], [10, 2.5]]' \\
        --variant run= --variant paper=clip_coef=0.2,lr=0.01 --variant ent=ent_coef=0.05 \\
        --variant blind=master_obs=none
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mlsh_core.cli import key_values  # noqa: E402
from mlsh_core.evaluation import train_fresh_masters  # noqa: E402
from mlsh_core.trainer import MetaTrainer  # noqa: E402


def parse_variant(text: str) -> tuple[str, dict]:
    """``name=k=v,k=v`` (``name=`` for the run's own master) -> (name, options)."""
    name, _, opts = text.partition("=")
    if not name:
        raise SystemExit(f"--variant {text!r}: give NAME=KEY=VALUE,KEY=VALUE (or NAME= for the run's master)")
    return name, key_values([o for o in opts.split(",") if o], "--variant")


def fresh_masters(run: Path, tasks: list, opts: dict, iterations: int, seed: int) -> dict[str, np.ndarray]:
    """(iterations, tasks) arrays of return, share of sub-policy 0 and master entropy after the update."""
    opts = dict(opts)
    master_obs = opts.pop("master_obs", None)
    base = MetaTrainer.from_checkpoint(run)
    master_opts = {**base.cfg.master_opts, **opts}
    base.close()
    trainer = MetaTrainer.from_checkpoint(run, master_opts=master_opts)
    try:
        if master_obs is not None:  # after loading: the run's own masters were built (and saved) as it ran them
            trainer.cfg = dataclasses.replace(trainer.cfg, master_obs=master_obs).resolved(trainer.tasks)  # checks it
        cfg = trainer.cfg
        results = train_fresh_masters(trainer, trainer.tasks, tasks, iterations, np.random.default_rng(seed),
                                      envs=cfg.envs_per_group, steps=cfg.rollout_steps,
                                      random_choice_prob=cfg.random_choice_prob)
    finally:
        trainer.close()
    out = {"return": [[r.episode_return_mean for r in row] for row in results],
           "share0": [[r.sub_shares[0] for r in row] for row in results],
           "entropy": [[r.master_metrics.get("entropy", np.nan) for r in row] for row in results]}
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, required=True, help="a trained run folder (its checkpoint is only read)")
    p.add_argument("--task-json", required=True, help="the tasks, as a JSON list (e.g. Twowalk goals)")
    p.add_argument("--variant", action="append", required=True, metavar="NAME=KEY=VALUE,...")
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--seed", type=int, default=7, help="seed of the masters (the same for every variant)")
    args = p.parse_args()
    tasks = json.loads(args.task_json)
    if not isinstance(tasks, list) or not tasks:
        raise SystemExit("--task-json must be a non-empty JSON list of tasks")
    if args.iterations < 10:
        raise SystemExit(f"--iterations must be at least 10 (the table reports the 10th update), got {args.iterations}")
    print(f"fresh masters on {args.run}'s frozen φ: {len(tasks)} tasks x {args.iterations} iterations")
    print("| master | options | mean return | last 5 iterations | entropy after update 1 | after update 10 | "
          "share of sub-policy 0 over the last 5 iterations, by task | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, opts in map(parse_variant, args.variant):
        start = time.perf_counter()
        m = fresh_masters(args.run, tasks, opts, args.iterations, args.seed)
        shares = " / ".join(f"{s:.2f}" for s in m["share0"][-5:].mean(axis=0))
        text = ", ".join(f"{k}={v}" for k, v in opts.items()) or "the run's"
        print(f"| {name} | {text} | {m['return'].mean():.1f} | {m['return'][-5:].mean():.1f} | "
              f"{np.nanmean(m['entropy'][0]):.3f} | {np.nanmean(m['entropy'][9]):.3f} | {shares} | "
              f"{time.perf_counter() - start:.0f} |", flush=True)
    print(f"tasks: {json.dumps(tasks)}; a uniform choice of 2 has entropy {np.log(2):.3f}")


if __name__ == "__main__":
    main()
