"""Can one flat policy walk straight at a Twowalk goal? The heading a single PPO policy learns.

MLSH's Twowalk sub-policies often head for the diagonal between the two goal groups, even where the
masters route the groups to different sub-policies. This tells the two possible causes apart: if a
flat policy trained on one goal alone (no hierarchy, no mixing of goals) also walks the diagonal, the
body and the reward make that course the easy one; if it walks at its goal, the sub-policies' mixed
experience is what pulls them together.

Trains ``ppo-torch`` (the sub-policies' config, ``--opt`` on top) on one fixed goal of ``ant_twowalk``
for ``--total-steps``, ``--rollout-steps`` per update over ``--envs`` envs, then forces it for
``--episodes`` whole episodes and prints its mean displacement per macro step (200 env steps):

    python benchmarks/ant_flat_heading.py --goal 0 10 --total-steps 1800000 --opt policy_init_gain=0.1 \
        --task-opt reward=axis --task-opt max_speed=0.6
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mlsh_core import registry  # noqa: E402
from mlsh_core.cli import key_values  # noqa: E402
from mlsh_tools import render  # noqa: E402
from mlsh_tools.flat import FlatPolicy  # noqa: E402

MACRO = 200  # Twowalk's N: the displacement is reported per macro step, as for the sub-policies


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--goal", type=float, nargs=2, default=[0.0, 10.0], metavar=("X", "Y"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-steps", type=int, default=1_800_000)
    p.add_argument("--envs", type=int, default=4)
    p.add_argument("--rollout-steps", type=int, default=4000, help="env steps per update, over all envs")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--opt", action="append", metavar="KEY=VALUE", help="ppo-torch options (role sub)")
    p.add_argument("--task-opt", action="append", metavar="KEY=VALUE", help="ant_twowalk env options")
    p.add_argument("--out", type=Path, help="write the result as JSON here")
    args = p.parse_args()

    tasks = registry.load_task("ant_twowalk")(**key_values(args.task_opt, "--task-opt"))
    learner = registry.load_learner("ppo-torch")
    flat = FlatPolicy(tasks, learner, envs=args.envs, rollout_steps=args.rollout_steps,
                      config=key_values(args.opt, "--opt"), seed=args.seed)
    goal = [float(v) for v in args.goal]
    iterations = -(-args.total_steps // (flat.steps * args.envs))
    start, returns = time.perf_counter(), []
    try:
        for i in range(iterations):
            returns.append(flat.iteration([goal])[0])
            if (i + 1) % 25 == 0:
                print(f"iteration {i + 1}/{iterations}  return {np.nanmean(returns[-25:]):.1f}", flush=True)
        seconds = time.perf_counter() - start
        env, infos = tasks.make_env(), []
        try:
            moved = render.displacements(env, [flat.policy], MACRO, goal, episodes=args.episodes, seed=args.seed,
                                         final_infos=infos)[0][:, :2]
        finally:
            env.close()
    finally:
        flat.close()
    m = moved.mean(axis=0)
    heading, goal_angle = math.degrees(math.atan2(m[1], m[0])), math.degrees(math.atan2(goal[1], goal[0]))
    falls = float(np.mean([info.get("falls", 0) for _, info in infos]))
    env_steps = iterations * flat.steps * args.envs
    result = {"goal": goal, "goal_angle": goal_angle, "seed": args.seed, "env_steps": env_steps,
              "seconds": seconds, "mean": m.tolist(), "length": float(np.linalg.norm(m)), "heading": heading,
              "macro_steps": len(moved), "falls_per_episode": falls, "opts": args.opt, "task_opts": args.task_opt,
              "return_first_10": float(np.nanmean(returns[:10])), "return_last_10": float(np.nanmean(returns[-10:]))}
    print(f"\ntrained {result['env_steps']} env steps in {seconds:.0f} s")
    print("| goal | goal angle | seed | env steps | length (m per macro step) | heading | off by | falls per episode "
          "| return, first and last 10 updates |")
    print("|---|---|---|---|---|---|---|---|---|")
    off = abs((heading - goal_angle + 180) % 360 - 180)
    print(f"| ({goal[0]:g}, {goal[1]:g}) | {goal_angle:.0f}° | {args.seed} | {result['env_steps']} | "
          f"{result['length']:.2f} | {heading:.0f}° | {off:.0f}° | {falls:.1f} | "
          f"{result['return_first_10']:.1f} → {result['return_last_10']:.1f} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
