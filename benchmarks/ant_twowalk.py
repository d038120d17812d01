"""Learning run on Ant Twowalk: do the sub-policies learn to move in different directions?

Meta-trains MLSH (ppo-torch at both levels unless told otherwise) on ``ant_twowalk`` for a wall-clock
or step budget, then measures, for each sub-policy, the displacement of the ant's torso over its
macro steps: forced for whole episodes (what each sub-policy does alone), and chosen by a trained
master. Prints a table (mean displacement vector, its length and angle, the spread) and the
cosine between the sub-policies' mean vectors, and draws them.

    python benchmarks/ant_twowalk.py --total-steps 3000000 --out runs/ant_twowalk-bench
    python benchmarks/ant_twowalk.py --total-steps 20000000 --minutes 60 ...   # a wall-clock budget
    python benchmarks/ant_twowalk.py --analyse-only --out runs/ant_twowalk-bench   # an existing run
    python benchmarks/ant_twowalk.py --task-opt observe_xy=true ...   # the torso's xy observed
    python benchmarks/ant_twowalk.py --compare runs/tw-s0 runs/tw-s1 runs/tw-s2 --figure docs/x.png

``--compare`` reads the runs' kept ``displacements.json`` and checks the forced sub-policies against
the targets: at least ``--min-metres`` per macro step each, and for each goal group (top edge, right
edge) one sub-policy whose mean direction lies within ``--max-degrees`` of the group's mean goal.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mlsh_tools import render  # noqa: E402
from mlsh_core.cli import key_values  # noqa: E402
from mlsh_core.learner import MASTER_OBS  # noqa: E402
from mlsh_core.trainer import MetaTrainer, RunConfig  # noqa: E402
from mlsh_core.views import MASTER_REWARDS  # noqa: E402


def train(args: argparse.Namespace) -> tuple[float, int, int]:
    """(wall seconds, env steps of the run, env steps trained by this call: fewer when it resumed)."""
    out = Path(args.out)
    changed: dict = {} if args.random_choice_prob is None else {"random_choice_prob": args.random_choice_prob}
    if args.task_sampling:
        changed["task_sampling"] = args.task_sampling
    if args.master_reward:
        changed["master_reward"] = args.master_reward
    if args.master_opt:  # a resumed run's masters take these at once (a learner's lr and clip are its config's)
        changed["master_opts"] = key_values(args.master_opt, "--master-opt")
    if args.sub_opt:  # e.g. policy_init_gain, which only a new run's sub-policies use
        changed["sub_opts"] = key_values(args.sub_opt, "--sub-opt")
    if (out / "checkpoint.mlsh").exists():
        if args.task_opt:  # a resumed run's envs are remade with these (its next iteration starts from a reset)
            changed["task_opts"] = key_values(args.task_opt, "--task-opt")
        trainer = MetaTrainer.from_checkpoint(out, total_steps=args.total_steps, env_workers=args.env_workers,
                                              **changed)
    else:
        cfg = RunConfig(task="ant_twowalk", master=args.master, sub=args.sub, seed=args.seed, **changed,
                        total_steps=args.total_steps, groups=args.groups, envs_per_group=args.envs_per_group,
                        rollout_steps=args.rollout_steps, warmup=args.warmup, joint=args.joint,
                        task_opts=key_values(args.task_opt, "--task-opt"), env_workers=args.env_workers,
                        master_obs=args.master_obs or "full")
        trainer = MetaTrainer(cfg, out)
    start, steps0 = time.perf_counter(), trainer.env_steps
    last = [start]

    def out_of_time(_rows: list) -> bool:  # stop where one more iteration as long as the last would overrun
        now = time.perf_counter()
        took, last[0] = now - last[0], now
        return args.minutes is not None and now - start + took > 60.0 * args.minutes
    try:
        trainer.train(out_of_time)
    finally:
        trainer.close()
    return time.perf_counter() - start, trainer.env_steps, trainer.env_steps - steps0


def analyse(out: Path, episodes: int, seed: int) -> dict:
    trainer = MetaTrainer.from_checkpoint(out)
    cfg = trainer.cfg
    env = trainer.tasks.make_env()
    rows = {}
    try:
        group = trainer.groups[0]
        for mode, master in (("forced", None), ("master", group.master)):
            infos: list = []
            moved = render.displacements(env, trainer.subs, cfg.macro_duration, group.task, master,
                                         episodes=episodes, seed=seed, master_env_id=int(group.env_ids[0]),
                                         final_infos=infos)
            rows[mode] = {k: v[:, :2] for k, v in moved.items()}
            rows[f"{mode}_falls"] = [(k, int(info.get("falls", 0))) for k, info in infos]
            rows[f"{mode}_leaps"] = [(k, int(info.get("leaps", 0))) for k, info in infos]
        rows["task"] = group.task
        rows["env_steps"] = trainer.env_steps
    finally:
        env.close()
        trainer.close()
    return rows


def report(rows: dict, out: Path) -> dict:
    summary = {"task_of_group0": rows["task"]}
    for mode in ("forced", "master"):
        print(f"\n{mode}: displacement of the torso over one macro step (N env steps), by sub-policy")
        print(f"{'sub':>3} {'macro steps':>11} {'mean dx':>8} {'mean dy':>8} {'s.e.':>5} {'|mean|':>7} {'angle':>6} "
              f"{'spread':>7}")
        means = {}
        for k, d in rows[mode].items():
            if len(d) == 0:
                print(f"{k:>3} {0:>11}        -        -     -       -      -       -")
                continue
            m = d.mean(axis=0)
            means[k] = m
            spread = float(np.linalg.norm(d - m, axis=1).mean())
            angle = float(np.degrees(np.arctan2(m[1], m[0])))
            se = float(d.std(axis=0).max() / np.sqrt(len(d)))  # the larger standard error of the two components
            print(f"{k:>3} {len(d):>11} {m[0]:>8.2f} {m[1]:>8.2f} {se:>5.2f} {np.linalg.norm(m):>7.2f} {angle:>6.0f} "
                  f"{spread:>7.2f}")
        keys = sorted(means)
        cos = {}
        for i, a in enumerate(keys):
            for b in keys[i + 1:]:
                na, nb = np.linalg.norm(means[a]), np.linalg.norm(means[b])
                cos[f"{a}-{b}"] = float(means[a] @ means[b] / (na * nb)) if na > 0 and nb > 0 else float("nan")
        if cos:
            print("cosine between mean vectors: " + ", ".join(f"{p}: {c:.2f}" for p, c in cos.items()))
        falls, leaps = rows.get(f"{mode}_falls", []), rows.get(f"{mode}_leaps", [])
        by_sub = {k: [n for j, n in falls if j == k] for k in sorted({j for j, _ in falls}, key=str)}
        leaps_by_sub = {k: [n for j, n in leaps if j == k] or [0] for k in by_sub}
        if falls:  # the ant is put back on its feet when it tips over: how often, per 1000-step episode
            for title, counts in (("falls per episode", by_sub),
                                  ("of which leaps (the torso above the healthy range, upright)", leaps_by_sub)):
                print(f"{title}: " + ", ".join(f"{'master' if k is None else f'sub {k}'} {np.mean(v):.2f}"
                                               for k, v in counts.items()))
        summary[mode] = {"mean": {str(k): v.tolist() for k, v in means.items()}, "cosine": cos,
                         "count": {str(k): len(v) for k, v in rows[mode].items()},
                         "falls_per_episode": {str(k): float(np.mean(v)) for k, v in by_sub.items()},
                         "leaps_per_episode": {str(k): float(np.mean(v)) for k, v in leaps_by_sub.items()}}
    _plot(rows, out / "displacements.png")
    return summary


def _plot(rows: dict, path: Path) -> None:
    from mlsh_tools.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.4))
    for ax, mode in zip(axes, ("forced", "master")):
        for k, d in rows[mode].items():
            color = render.SUB_COLORS[k % len(render.SUB_COLORS)] / 255.0
            if len(d) == 0:
                continue
            ax.scatter(d[:, 0], d[:, 1], s=6, color=color, alpha=0.3)
            m = d.mean(axis=0)
            ax.annotate("", xy=(m[0], m[1]), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color=color, lw=2.5))
            ax.plot([], [], color=color, lw=2.5, label=f"sub-policy {k} (n={len(d)})")
        ax.axhline(0, color="0.8", lw=0.8)
        ax.axvline(0, color="0.8", lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("dx over a macro step")
        ax.set_ylabel("dy")
        ax.set_title("each sub-policy forced" if mode == "forced" else "chosen by a trained master")
        ax.legend(fontsize=7, loc="best")
    fig.suptitle("Ant Twowalk: torso displacement per macro step, by sub-policy", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def goal_groups() -> dict[str, float]:
    """Mean direction (degrees) of each edge's goals from the start, from the task set."""
    from mlsh_envs.ant import AntTwowalkTasks

    goals = np.asarray(AntTwowalkTasks().task_set(), dtype=float)
    angles = np.degrees(np.arctan2(goals[:, 1], goals[:, 0]))
    top = goals[:, 1] >= goals[:, 0]
    return {"top edge": float(angles[top].mean()), "right edge": float(angles[~top].mean())}


def compare(runs: list[Path], figure: Path | None, min_metres: float, max_degrees: float) -> None:
    groups = goal_groups()
    print("goal groups: " + ", ".join(f"{k} {v:.0f}°" for k, v in groups.items()))
    print("| run | env steps | sub-policy | length (m per macro step) | angle | falls per episode | cosine | "
          "distance ok | direction ok |")
    print("|---|---|---|---|---|---|---|---|---|")
    panels = []
    for run in runs:
        summary = json.loads((run / "displacements.json").read_text())
        d = summary["forced"]
        means = {int(k): np.asarray(v) for k, v in d["mean"].items()}
        angles = {k: float(np.degrees(np.arctan2(m[1], m[0]))) for k, m in means.items()}
        lengths = {k: float(np.linalg.norm(m)) for k, m in means.items()}
        # each goal group needs its own sub-policy: the best one-to-one assignment of groups to sub-policies
        best = min(itertools.permutations(means, len(groups)), default=None,
                   key=lambda ks: max(abs(angles[k] - g) for k, g in zip(ks, groups.values())))
        direction_ok = best is not None and all(abs(angles[k] - g) <= max_degrees
                                                for k, g in zip(best, groups.values()))
        distance_ok = all(v >= min_metres for v in lengths.values())
        cos = next(iter(d["cosine"].values()), float("nan"))
        for i, k in enumerate(sorted(means)):
            print(f"| {run.name if i == 0 else ''} | {summary.get('env_steps') if i == 0 else ''} | {k} | "
                  f"{lengths[k]:.2f} | {angles[k]:.0f}° | {d['falls_per_episode'].get(str(k), float('nan')):.1f} | "
                  f"{f'{cos:.2f}' if i == 0 else ''} | {('yes' if distance_ok else 'no') if i == 0 else ''} | "
                  f"{('yes' if direction_ok else 'no') if i == 0 else ''} |")
        steps = summary.get("env_steps")
        panels.append((f"{run.name}, {steps / 1e6:g}M steps" if steps else run.name, means))
    shares_table(runs)
    if figure is not None:
        from mlsh_tools.plots import pyplot

        plt = pyplot()
        fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.8), squeeze=False)
        # every panel on one scale, wide enough for the longest arrow (a sprinter's can pass 6 m)
        top = max([6.0] + [float(np.max(m)) + 0.5 for _, means in panels for m in means.values()])
        for ax, (name, means) in zip(axes[0], panels):
            for g, a in groups.items():
                r = np.radians(a)
                ax.plot([0, 5 * np.cos(r)], [0, 5 * np.sin(r)], ls=":", color="0.5", lw=1)
                ax.text(5.1 * np.cos(r), 5.1 * np.sin(r), g, fontsize=7, color="0.4")
            for k, m in sorted(means.items()):
                color = render.SUB_COLORS[k % len(render.SUB_COLORS)] / 255.0
                ax.annotate("", xy=(m[0], m[1]), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color=color, lw=2.5))
                ax.plot([], [], color=color, lw=2.5, label=f"sub-policy {k}: {np.linalg.norm(m):.1f} m")
            ax.add_patch(plt.Circle((0, 0), min_metres, fill=False, ls="--", color="0.7", lw=0.8))
            ax.set_xlim(-1, top)
            ax.set_ylim(-1, top)
            ax.set_aspect("equal")
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("dx per macro step (m)")
            ax.legend(fontsize=7, loc="lower right")
        axes[0][0].set_ylabel("dy (m)")
        fig.suptitle(f"Ant Twowalk: each sub-policy forced, mean torso displacement per macro step "
                     f"(dashed: {min_metres:g} m)", fontsize=9)
        fig.tight_layout(rect=(0, 0, 1, 0.96))
        fig.savefig(figure, dpi=110, bbox_inches="tight")
        plt.close(fig)
        print(f"wrote {figure}")


SHARE = "share/sub"  # metrics.csv's share/subK columns


def shares_table(runs: list[Path], last: int = 20) -> None:
    """Which sub-policy the masters ran on each goal group over the run's last ``last`` iterations
    (``share/subK`` of metrics.csv), and how much each sub-policy learned from (``subK/active_steps``)."""
    print(f"\nthe masters' choices over the last {last} iterations (fraction of env steps per goal group), "
          "and each sub-policy's share of the joint groups' steps it learned from")
    print("| run | sub-policy | on top-edge tasks | on right-edge tasks | learned from |")
    print("|---|---|---|---|---|")
    for run in runs:
        with open(run / "metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        subs = sorted(int(k[len(SHARE):]) for k in (rows[0] if rows else {}) if k.startswith(SHARE))
        if not subs:
            print(f"| {run.name} | (not logged by this run's code) | | | |")
            continue
        end = max(int(r["iteration"]) for r in rows)
        recent = [r for r in rows if int(r["iteration"]) > end - last and r[f"{SHARE}{subs[0]}"] != ""]
        on_top = [goal[1] >= goal[0] for goal in (json.loads(r["task"]) for r in recent)]  # a task: the goal [x, y]
        per_iteration = {r["iteration"]: r for r in recent}.values()  # the φ columns repeat on every group row
        active = np.array([[float(r.get(f"sub{k}/active_steps") or 0) for k in subs] for r in per_iteration])
        learned = active.sum(axis=0) / max(active.sum(), 1.0)
        for i, k in enumerate(subs):
            means = []
            for edge in (True, False):
                values = [float(r[f"{SHARE}{k}"]) for r, top in zip(recent, on_top) if top == edge]
                means.append(f"{np.mean(values):.2f}" if values else "-")
            print(f"| {run.name if i == 0 else ''} | {k} | {means[0]} | {means[1]} | {learned[i]:.2f} |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--compare", nargs="+", type=Path, default=None, metavar="RUN",
                   help="only compare these runs' kept displacements.json against the targets")
    p.add_argument("--figure", type=Path, default=None, help="with --compare: draw the runs side by side")
    p.add_argument("--min-metres", type=float, default=3.0)
    p.add_argument("--max-degrees", type=float, default=25.0)
    p.add_argument("--out", default="runs/ant_twowalk-bench")
    p.add_argument("--total-steps", type=int, default=3_000_000)
    p.add_argument("--minutes", type=float, default=None,
                   help="also stop training where the next iteration would end past this many minutes of this "
                        "call's wall clock (the steps stay capped by --total-steps)")
    p.add_argument("--master", default="ppo-torch")
    p.add_argument("--sub", default="ppo-torch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--groups", type=int, default=None, help="default: 8")
    p.add_argument("--envs-per-group", type=int, default=None)
    p.add_argument("--rollout-steps", type=int, default=None)
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--joint", type=int, default=None)
    p.add_argument("--task-opt", action="append", metavar="KEY=VALUE",
                   help="env option of the task, e.g. observe_xy=true (the torso's xy in the observation); "
                        "on a resumed run, these replace its task options")
    p.add_argument("--env-workers", type=int, default=0,
                   help="worker processes stepping a share of the envs beside this one (1 on a 2-core machine)")
    p.add_argument("--random-choice-prob", type=float, default=None, metavar="P",
                   help="the share of the masters' choices replaced by a random sub-policy (default: the run's, "
                        "0.1 for a new one); a resumed run takes the new value from here on")
    p.add_argument("--master-obs", choices=MASTER_OBS, default=None,
                   help="what a new run's masters observe (default full; a resumed run keeps its own)")
    p.add_argument("--master-reward", choices=MASTER_REWARDS, default=None,
                   help="what the masters learn from (default: the run config's, env; relative: less each "
                        "sub-policy's mean over all groups)")
    p.add_argument("--task-sampling", choices=("balanced", "stratified", "independent"), default=None,
                   help="how tasks are dealt to groups (default: the run config's, balanced)")
    p.add_argument("--master-opt", action="append", metavar="KEY=VALUE",
                   help="master learner option, repeatable, e.g. lr=0.03 (also for a resumed run)")
    p.add_argument("--sub-opt", action="append", metavar="KEY=VALUE",
                   help="sub-policy learner option, repeatable, e.g. policy_init_gain=0.1")
    p.add_argument("--episodes", type=int, default=4, help="episodes per sub-policy (forced) and with the master")
    p.add_argument("--analyse-only", action="store_true")
    args = p.parse_args()
    if args.minutes is not None and not args.minutes > 0:
        p.error(f"--minutes must be a number of minutes > 0, got {args.minutes}")
    if args.compare:
        compare(args.compare, args.figure, args.min_metres, args.max_degrees)
        return
    if args.groups is None:
        args.groups = 8
    out = Path(args.out)
    wall = steps = new = None
    if not args.analyse_only:
        wall, steps, new = train(args)
        print(f"trained {new} env steps in {wall:.0f} s ({new / max(wall, 1e-9):.0f} steps/s), {steps} in all")
    rows = analyse(out, args.episodes, args.seed)
    summary = report(rows, out)
    summary.update(wall_s=wall, env_steps=rows["env_steps"], env_steps_this_call=new)
    (out / "displacements.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
