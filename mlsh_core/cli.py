"""The ``mlsh`` command: train (the default), ``list``, ``eval``, ``render``.

Imports stay light: torch or jax load only when a learner that needs them is asked for.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

EXIT_USAGE = 2
EXIT_TRAINING = 1


def _key_values(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} takes KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def train_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mlsh", description="Meta Learning Shared Hierarchies. Trains by default; "
        "other commands: 'mlsh list' (learners and tasks), 'mlsh eval --run DIR' (fresh masters on unseen tasks), "
        "'mlsh render --run DIR' (a video, or pictures of the sub-policies).")
    p.add_argument("--task", help="task distribution (see 'mlsh list'), e.g. moving_bandits, four_rooms")
    p.add_argument("--preset", choices=("default", "paper"), default="default",
                   help="default: the task's settings measured to work here; paper: the paper's table "
                   "(both in 'mlsh list'); a flag given wins over either")
    p.add_argument("--master", default="ppo-torch", help="learner for the master (default ppo-torch)")
    p.add_argument("--sub", default="ppo-torch", help="learner for the sub-policies (default ppo-torch)")
    p.add_argument("--num-subs", type=int, help="K, number of sub-policies (default: the task's)")
    p.add_argument("--macro-duration", type=int, help="N, env steps per master decision (default: the task's)")
    p.add_argument("--warmup", type=int, help="W, master-only iterations per task (default: the task's)")
    p.add_argument("--joint", type=int, help="U, joint iterations per task (default: the task's)")
    p.add_argument("--rollout-steps", type=int, help="D, env steps per group per iteration (default: the task's)")
    p.add_argument("--groups", type=int, default=8, help="G, groups each on its own task (default 8)")
    p.add_argument("--envs-per-group", type=int, help="E, envs in each group's vector env (default: the task's)")
    p.add_argument("--total-steps", type=int, help="stop after this many env steps in all (default: the task's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--random-choice-prob", type=float, default=0.1,
                   help="probability a master choice is replaced by a random sub-policy (default 0.1, as the original)")
    p.add_argument("--switch-mode", choices=("truncate", "across"), default="truncate",
                   help="sub-policy advantages: cut at a switch (truncate) or run across it as the original did")
    p.add_argument("--no-stagger", action="store_true", help="start every group's warmup together")
    p.add_argument("--task-sampling", choices=("balanced", "independent"), default="balanced",
                   help="balanced: deal tasks from a shuffled deck so groups starting together differ (default)")
    p.add_argument("--master-opt", action="append", metavar="KEY=VALUE", help="master hyperparameter, repeatable")
    p.add_argument("--sub-opt", action="append", metavar="KEY=VALUE", help="sub-policy hyperparameter, repeatable")
    p.add_argument("--task-opt", action="append", metavar="KEY=VALUE",
                   help="option of the task's envs, repeatable (e.g. observe_xy=true on the Ant tasks)")
    p.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints (default 10)")
    p.add_argument("--out", help="run folder (default runs/TASK-seedSEED)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR (writing into DIR) until --total-steps")
    p.add_argument("--eval-tasks", type=int, default=20,
                   help="after training, a fresh master on this many unseen tasks, φ frozen (default 20; 0: none)")
    p.add_argument("--eval-iterations", type=int, help="master iterations per unseen task (default: the paper's W)")
    return p


def cmd_train(argv: Sequence[str]) -> int:
    from mlsh_core.trainer import MetaTrainer, RunConfig, TrainingError

    args = train_parser().parse_args(argv)
    if args.eval_tasks < 0:
        raise ValueError(f"--eval-tasks must be >= 0 (0: no evaluation), got {args.eval_tasks}")
    if args.resume:
        overrides = {} if args.total_steps is None else {"total_steps": args.total_steps}
        trainer = MetaTrainer.from_checkpoint(args.resume, **overrides)
        out = Path(args.resume)
        print(f"resuming {out} at iteration {trainer.iteration}, {trainer.env_steps} env steps", file=sys.stderr)
    else:
        if not args.task:
            raise ValueError("--task is required (see 'mlsh list' for the tasks), or --resume DIR")
        cfg = RunConfig(task=args.task, preset=args.preset, master=args.master, sub=args.sub, num_subs=args.num_subs,
                        macro_duration=args.macro_duration, warmup=args.warmup, joint=args.joint,
                        rollout_steps=args.rollout_steps, groups=args.groups, envs_per_group=args.envs_per_group,
                        total_steps=args.total_steps, seed=args.seed, random_choice_prob=args.random_choice_prob,
                        switch_mode=args.switch_mode, stagger=not args.no_stagger, task_sampling=args.task_sampling,
                        checkpoint_every=args.checkpoint_every,
                        master_opts=_key_values(args.master_opt, "--master-opt"),
                        sub_opts=_key_values(args.sub_opt, "--sub-opt"),
                        task_opts=_key_values(args.task_opt, "--task-opt"))
        out = Path(args.out or f"runs/{args.task}-seed{args.seed}")
        trainer = MetaTrainer(cfg, out)
    c = trainer.cfg
    print(f"mlsh: {c.task} master={c.master} sub={c.sub} K={c.num_subs} N={c.macro_duration} W={c.warmup} "
          f"U={c.joint} D={c.rollout_steps} G={c.groups} E={c.envs_per_group} steps={c.total_steps} preset={c.preset}"
          + "".join(f" {role}-opts={json.dumps(o)}" for role, o in (("master", c.master_opts), ("sub", c.sub_opts)) if o)
          + f" -> {out}", file=sys.stderr)
    try:
        trainer.train()
    except TrainingError as exc:
        print(f"mlsh: error: {exc}", file=sys.stderr)
        return EXIT_TRAINING
    finally:
        trainer.close()
    from mlsh_core.plots import plot_training

    png = plot_training(out / "metrics.csv", out / "training.png", trainer.tasks.oracle_return())
    print(f"done: {trainer.env_steps} env steps, {trainer.iteration} iterations; wrote {out / 'metrics.csv'}, "
          f"{out / 'checkpoint.mlsh'}" + (f", {png}" if png else ""))
    if args.eval_tasks:
        extra = [] if args.eval_iterations is None else ["--iterations", str(args.eval_iterations)]
        return cmd_eval(["--run", str(out), "--tasks", str(args.eval_tasks), *extra])
    return 0


def cmd_eval(argv: Sequence[str]) -> int:
    import dataclasses

    from mlsh_core.evaluation import evaluate, format_eval, write_eval
    from mlsh_core.trainer import MetaTrainer, build_tasks

    p = argparse.ArgumentParser(prog="mlsh eval", description="Fresh masters on unseen tasks, sub-policies frozen.")
    p.add_argument("--run", required=True, help="run folder with a checkpoint")
    p.add_argument("--tasks", type=int, default=20, help="number of unseen tasks (default 20)")
    p.add_argument("--iterations", type=int, help="master iterations per task (default: the paper's W of the task)")
    p.add_argument("--seed", type=int, default=12345, help="seed of the unseen tasks (default 12345)")
    p.add_argument("--random-choice-prob", type=float, default=0.0,
                   help="random replacement of master choices during evaluation (default 0)")
    p.add_argument("--task", help="evaluate on another task distribution with the same spaces (transfer, e.g. "
                   "ant_obstacle for a run on ant_twowalk); default: the run's task")
    p.add_argument("--out", help="folder for eval.csv/eval.png (default: the run folder)")
    args = p.parse_args(argv)
    trainer = MetaTrainer.from_checkpoint(args.run)
    transfer = args.task is not None and args.task != trainer.cfg.task
    try:
        tasks = build_tasks(dataclasses.replace(trainer.cfg, task=args.task)) if transfer else None  # same env options
        result = evaluate(trainer, args.tasks, args.iterations, args.seed, args.random_choice_prob, tasks)
    finally:
        trainer.close()
    files = write_eval(result, Path(args.out or args.run), prefix=f"eval-{args.task}" if transfer else "eval")
    print(format_eval(result))
    print("wrote " + ", ".join(str(f) for f in files))
    summary = result.summary()
    if "lifetime_fraction" in summary:
        print(f"result: a fresh master's return over its {result.returns.shape[1]} iterations on "
              f"{len(result.tasks)} unseen tasks is {summary['lifetime_fraction']:.3f} of the oracle "
              f"({summary['final_fraction']:.3f} in the last iteration)")
    return 0


def cmd_render(argv: Sequence[str]) -> int:
    import dataclasses

    import numpy as np

    from mlsh_core import render
    from mlsh_core.trainer import MetaTrainer, build_tasks

    p = argparse.ArgumentParser(prog="mlsh render", description="A video of an episode of a trained run (the "
                                "master choosing, or one sub-policy forced), or, for a 2D task with a picture "
                                "file (.png), each sub-policy's movement drawn as arrows on the world.")
    p.add_argument("--run", required=True, help="run folder with a checkpoint")
    p.add_argument("--task", help="task distribution to play on (default: the run's); another one needs --sub, "
                   "and its spaces must be the run's")
    p.add_argument("--sub", type=int, help="force sub-policy k for the whole episode (default: the master chooses)")
    p.add_argument("--group", type=int, default=0, help="whose master and task to play (default group 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode (and of the task, for another task)")
    p.add_argument("--max-steps", type=int, help="stop the episode after this many steps (default: its length)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second of the video (default 20)")
    p.add_argument("--episodes", type=int, default=8, help="forced episodes per sub-policy in a picture (default 8)")
    p.add_argument("--out", help="FILE.gif or FILE.mp4 (video), or FILE.png (picture); default RUN/render.gif")
    args = p.parse_args(argv)
    out = Path(args.out or Path(args.run) / ("render.gif" if args.sub is None else f"render-sub{args.sub}.gif"))
    picture = out.suffix.lower() in render.PICTURE_SUFFIXES
    if not picture and out.suffix.lower() not in render.VIDEO_SUFFIXES:
        raise ValueError(f"--out must end in one of {', '.join(render.VIDEO_SUFFIXES + render.PICTURE_SUFFIXES)}, "
                         f"got {out.name!r}")
    if args.max_steps is not None and args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    trainer = MetaTrainer.from_checkpoint(args.run)
    try:
        cfg = trainer.cfg
        if not 0 <= args.group < cfg.groups:
            raise ValueError(f"--group must be in 0..{cfg.groups - 1}, got {args.group}")
        if args.sub is not None and not 0 <= args.sub < cfg.num_subs:
            raise ValueError(f"--sub must be a sub-policy index in 0..{cfg.num_subs - 1}, got {args.sub}")
        group = trainer.groups[args.group]
        tasks, task = trainer.tasks, group.task
        if args.task is not None and args.task != cfg.task:
            from mlsh_core.evaluation import check_transfer

            tasks = build_tasks(dataclasses.replace(cfg, task=args.task))  # the run's env options too
            check_transfer(trainer, tasks)
            if args.sub is None and not picture:
                raise ValueError(f"the run has no master for {args.task!r}: force a sub-policy with --sub k, or "
                                 f"train masters there with 'mlsh eval --run {args.run} --task {args.task}'")
            task = tasks.sample(np.random.default_rng(args.seed))
        if picture:
            path = render.movement_picture(tasks, trainer.subs, out, episodes=args.episodes, seed=args.seed,
                                           max_steps=args.max_steps, task=task)
            print(f"wrote {path}")
            return 0
        if args.sub is None and group.master is None:
            raise ValueError(f"group {args.group} of the run has no master yet; force a sub-policy with --sub k")
        env = tasks.make_env(render_mode="rgb_array")
        try:
            ep = render.episode(env, trainer.subs, cfg.macro_duration, task, master=group.master,
                                master_env_id=int(group.env_ids[0]), sub=args.sub, seed=args.seed,
                                max_steps=args.max_steps)
        finally:
            env.close()
    finally:
        trainer.close()
    path = render.write_video(ep.frames, out, args.fps)
    used = ", ".join(f"{k}: {int((ep.subs == k).sum())}" for k in range(cfg.num_subs))
    print(f"{tasks.name} task {tasks.describe(task)}: {len(ep.subs)} steps, return {ep.ret:.2f}; steps per "
          f"sub-policy {{{used}}}; wrote {path}")
    return 0


def cmd_list(argv: Sequence[str]) -> int:
    import warnings

    from mlsh_core import registry
    from mlsh_core.tasks import describe_presets

    argparse.ArgumentParser(prog="mlsh list", description="Learners and tasks found through entry points.").parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        learners, tasks = registry.describe("mlsh.learners"), registry.describe("mlsh.tasks")
    print("learners:")
    for name, target, status in learners:
        spec = getattr(registry.load_learner(name), "spec", None) if status == "ok" else None
        roles = f"roles={','.join(spec.roles)} actions={','.join(s.__name__ for s in spec.action_spaces)}" if spec else status
        print(f"  {name:<12} {target:<36} {roles}")
    print("tasks:")
    for name, target, status in tasks:
        extra = status
        if status == "ok":
            d = registry.load_task(name).defaults
            extra = f"episode={d.episode_length} {describe_presets(d)}"
        print(f"  {name:<16} {target:<40} {extra}")
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return 0


COMMANDS = {"list": cmd_list, "eval": cmd_eval, "render": cmd_render}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from mlsh_core.checkpoint import CheckpointError
    from mlsh_core.registry import UnknownNameError

    command = COMMANDS.get(argv[0]) if argv else None
    try:
        return command(argv[1:]) if command else cmd_train(argv)
    except (UnknownNameError, CheckpointError, ValueError, FileNotFoundError) as exc:
        print(f"mlsh: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
