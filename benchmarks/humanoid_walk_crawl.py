"""Humanoid Walk/Crawl: does one sub-policy walk forward and another crawl backward? Prints a table.

Meta-trains MLSH on ``humanoid_walk_crawl`` (or, with ``--analyse-only``, reads an existing run), then
plays each sub-policy forced for whole episodes on each task, and each task with a trained master of
a group that holds it: per (task, sub-policy) the mean return, episode length (an episode ends when the
body falls: below 1.0 m torso height walking, 0.25 m crawling) and the torso's x displacement over the
episode (walk pays +x, crawl pays -x). The table is written to ``--out``/walk_crawl.json too.

    python benchmarks/humanoid_walk_crawl.py --total-steps 2400000 --out runs/walkcrawl
    python benchmarks/humanoid_walk_crawl.py --analyse-only --out runs/walkcrawl
    python benchmarks/transfer.py --run runs/walkcrawl --task humanoid_combination --methods mlsh shared single
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from experiments.common import markdown_table  # noqa: E402

from mlsh_core.trainer import MetaTrainer, RunConfig  # noqa: E402
from mlsh_tools import render  # noqa: E402

TASKS = ("walk", "crawl")


def play(trainer: MetaTrainer, episodes: int, seed: int) -> list[dict]:
    """One row per (task, who): forced sub-policies, then a trained master of a group on that task."""
    cfg = trainer.cfg
    env = trainer.tasks.make_env()
    rows = []
    try:
        for task in TASKS:
            players: list[tuple[str, dict]] = [(f"sub-policy {k}", {"sub": k}) for k in range(cfg.num_subs)]
            group = next((g for g in trainer.groups if g.task == task and g.master is not None), None)
            if group is not None:
                players.append((f"master of group {group.index}", {"master": group.master,
                                                                  "master_env_id": int(group.env_ids[0])}))
            for who, how in players:
                rets, lengths, dx, steps_by_sub = [], [], [], np.zeros(cfg.num_subs)
                for e in range(episodes):
                    ep = render.episode(env, trainer.subs, cfg.macro_duration, task, seed=seed + e, render=False,
                                        position="agent_xy", **how)
                    pos = np.asarray(ep.positions)
                    rets.append(ep.ret)
                    lengths.append(len(ep.subs))
                    dx.append(float(pos[-1, 0] - pos[0, 0]))
                    steps_by_sub += np.bincount(ep.subs, minlength=cfg.num_subs)
                rows.append({"task": task, "who": who, "episodes": episodes, "return": float(np.mean(rets)),
                             "length": float(np.mean(lengths)), "dx": float(np.mean(dx)),
                             "dx_se": float(np.std(dx) / np.sqrt(episodes)),
                             "share_by_sub": (steps_by_sub / steps_by_sub.sum()).round(3).tolist()})
    finally:
        env.close()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/walkcrawl")
    p.add_argument("--total-steps", type=int, default=2_400_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=5, help="episodes per (task, sub-policy or master)")
    p.add_argument("--analyse-only", action="store_true", help="read the run in --out; train nothing")
    args = p.parse_args()
    out = Path(args.out)
    if args.analyse_only:
        trainer = MetaTrainer.from_checkpoint(out)
    elif (out / "checkpoint.mlsh").exists():
        trainer = MetaTrainer.from_checkpoint(out, total_steps=args.total_steps)
    else:
        trainer = MetaTrainer(RunConfig(task="humanoid_walk_crawl", seed=args.seed, total_steps=args.total_steps),
                              out)
    try:
        if not args.analyse_only:
            trainer.train()
        rows = play(trainer, args.episodes, seed=12345)
        steps = trainer.env_steps
    finally:
        trainer.close()
    print(f"\n{out}: {steps} env steps of meta-training; {args.episodes} episodes per row (1000 steps at most)")
    print(markdown_table(["task", "who acts", "return", "episode length", "torso dx (m)", "steps by sub-policy"],
                         [[r["task"], r["who"], f"{r['return']:.0f}", f"{r['length']:.0f}",
                           f"{r['dx']:+.2f} ± {r['dx_se']:.2f}", " / ".join(f"{s:.2f}" for s in r["share_by_sub"])]
                          for r in rows]))
    (out / "walk_crawl.json").write_text(json.dumps({"env_steps": steps, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
