"""The ``mlsh`` command: ``train`` (the default: ``mlsh --task X`` is ``mlsh train --task X``), ``list``,
``eval`` and ``render``.

Every command checks all its input before it writes anything. Exit statuses: 0 done; 1 training stopped
by a non-finite reward or loss; 2 bad input (one line naming the flag and what is valid; also a run
folder that holds another run or is in use by another process); 74 the machine refused a write (disk
full, permission denied, read-only); 130 stopped by Ctrl-C. Each of these is one line on stderr saying
which checkpoint is kept. Any other error is a bug in mlsh or a plugin and keeps its traceback. Imports
stay light: torch or jax load only when a learner that needs them is asked for.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import shlex
import shutil
import sys
import textwrap
from pathlib import Path
from typing import Any, Iterator, Sequence

from mlsh_core import __version__
from mlsh_core.evaluation import EVAL_TASKS
from mlsh_core.learner import MASTER_OBS
from mlsh_core.tasks import PRESETS, SAMPLING_MODES
from mlsh_core.trainer import ENGINES, RunConfig
from mlsh_core.views import MASTER_REWARDS, SWITCH_MODES

EXIT_TRAINING = 1
EXIT_USAGE = 2
EXIT_IO = 74  # sysexits.h EX_IOERR
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report it
RUN_DEFAULTS = RunConfig()
# RunConfig fields set by a flag of their own; the learner and task options come through --*-opt KEY=VALUE
OPTION_FIELDS = {"master_opt": "master_opts", "sub_opt": "sub_opts", "task_opt": "task_opts"}
# what --resume may change: how long the run goes on, how often it checkpoints, and the evaluation after it
RESUMABLE = ("total_steps", "checkpoint_every", "eval_tasks", "eval_iterations", "env_workers", "engine", "workers",
             "ray_address", "max_restarts", "worker_timeout")
MAX_SEED = 2**63 - 1
MAX_FPS = 1000.0
MAX_EPISODES = 10_000
MAX_VIDEO_SIZE = 4096  # pixels per side of a rendered frame


class UsageError(Exception):
    """Bad input: reported as one line with exit status 2."""


@contextlib.contextmanager
def usage_errors() -> Iterator[None]:
    """Errors raised while a command checks its input and builds what it needs are usage errors."""
    from mlsh_core.checkpoint import CheckpointError
    from mlsh_core.extras import MissingExtraError
    from mlsh_core.registry import UnknownNameError

    try:
        yield
    except (UnknownNameError, CheckpointError, MissingExtraError, ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from exc


# argparse types: a bad value is refused by the parser with "argument --FLAG: ..." and exit status 2
def integer(low: int, high: int | None = None) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            valid = f"in {low}..{high}" if high is not None else f">= {low}"
            raise argparse.ArgumentTypeError(f"must be an integer {valid}, got {text}")
        return value
    parse.__name__ = "integer"
    return parse


def number(low: float, high: float, open_low: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value) or value < low or value > high or (open_low and value == low):
            raise argparse.ArgumentTypeError(f"must be a number in {'(' if open_low else '['}{low:g}, {high:g}], "
                                             f"got {text}")
        return value
    parse.__name__ = "number"
    return parse


def nonempty(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


POSITIVE = integer(1)
SEED = integer(0, MAX_SEED)
PROBABILITY = number(0.0, 1.0)


def key_values(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` strings as a dict, each value parsed as JSON where it is JSON (else kept a string)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{flag} takes KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _default(name: str) -> str:
    value = getattr(RUN_DEFAULTS, name)
    return "the task's" if value is None else str(value)


# ---------------------------------------------------------------------------------------------- parsers

def add_train_arguments(p: argparse.ArgumentParser) -> None:
    """The train flags. Their defaults are RunConfig's (argparse keeps a flag out of the namespace unless
    it is given, so what the user set is known)."""
    p.set_defaults(func=cmd_train)
    run = p.add_argument_group("the run (defaults: RunConfig; 'the task's': the task's paper settings)")
    run.add_argument("--task", type=nonempty,
                     help="task distribution (see 'mlsh list'), e.g. moving_bandits, four_rooms")
    run.add_argument("--preset", choices=PRESETS,
                     help="default: the task's settings measured to work here; paper: the paper's table (both in "
                          "'mlsh list'); a flag given wins over either (default: default)")
    run.add_argument("--master", type=nonempty, help=f"learner for the master (default {_default('master')})")
    run.add_argument("--sub", type=nonempty, help=f"learner for the sub-policies (default {_default('sub')})")
    for name, letter, what in (("num_subs", "K", "number of sub-policies"),
                               ("macro_duration", "N", "env steps per master decision"),
                               ("warmup", "W", "master-only iterations per task (0: no warmup)"),
                               ("joint", "U", "joint iterations per task"),
                               ("rollout_steps", "D", "env steps per group per iteration"),
                               ("groups", "G", "groups, each on its own task"),
                               ("envs_per_group", "E", "envs in each group's vector env"),
                               ("total_steps", None, "stop after this many env steps in all"),
                               ("seed", None, "seed of the whole run"),
                               ("checkpoint_every", None, "iterations between checkpoints"),
                               ("env_workers", None, "processes stepping a share of the groups' envs beside this "
                                                     "one, e.g. 1 on 2 cores for the 3D tasks; same results (0: all "
                                                     "here)")):
        label = f"{letter}, {what}" if letter else what
        kind = SEED if name == "seed" else integer(0) if name in ("env_workers", "warmup") else POSITIVE
        run.add_argument("--" + name.replace("_", "-"), type=kind, dest=name, metavar=letter or "INT",
                         help=f"{label} (default {_default(name)})")
    run.add_argument("--random-choice-prob", type=PROBABILITY, metavar="P",
                     help="probability that a master choice is replaced by a random sub-policy "
                          f"(default {_default('random_choice_prob')}, as the original)")
    run.add_argument("--switch-mode", choices=SWITCH_MODES,
                     help="sub-policy advantages: cut at a switch (truncate) or run across it as the original "
                          f"did (default {_default('switch_mode')})")
    run.add_argument("--no-stagger", dest="stagger", action="store_false",
                     help="start every group's warmup together (default: staggered)")
    run.add_argument("--task-sampling", choices=SAMPLING_MODES,
                     help="balanced: deal tasks from a shuffled deck so groups starting together differ; "
                          "stratified: keep the groups spread evenly over the task's strata all run long "
                          f"(Twowalk: its two edges); independent: i.i.d. (default {_default('task_sampling')})")
    run.add_argument("--master-obs", choices=MASTER_OBS,
                     help="what a master observes: full: the env's observation; none: a constant, so each "
                          "master picks by task alone (a bandit over the sub-policies; for tasks whose "
                          f"observation does not show the task) (default {_default('master_obs')})")
    run.add_argument("--master-reward", choices=MASTER_REWARDS,
                     help="what the masters learn from in training: env: the task's reward; relative: each macro "
                          "step's reward less its sub-policy's mean over all groups, so a sub-policy that is "
                          "better everywhere is not picked everywhere (local engine only) "
                          f"(default {_default('master_reward')})")
    run.add_argument("--master-opt", action="append", metavar="KEY=VALUE",
                     help="master option, repeatable (see 'mlsh list --options LEARNER')")
    run.add_argument("--sub-opt", action="append", metavar="KEY=VALUE", help="sub-policy option, repeatable")
    run.add_argument("--task-opt", action="append", metavar="KEY=VALUE",
                     help="option of the task's envs, repeatable (e.g. observe_xy=true on the Ant tasks)")
    eng = p.add_argument_group("where the groups run (the same results on either engine)")
    eng.add_argument("--engine", choices=ENGINES,
                     help="local: this process; ray: Ray actors on this machine or a cluster (the 'ray' extra; "
                          f"default {RUN_DEFAULTS.engine})")
    eng.add_argument("--ray-address", type=nonempty, metavar="ADDR",
                     help="Ray cluster to join: auto (the one 'ray start' runs here) or ray://HOST:10001; "
                          "default: start a local Ray instance sized to this machine")
    eng.add_argument("--workers", type=POSITIVE, metavar="W",
                     help="Ray workers (one CPU each) hosting the groups, several groups per worker where G > W "
                          "(default: one per CPU of the cluster, at most G)")
    eng.add_argument("--max-restarts", type=integer(0), metavar="N",
                     help="lost Ray workers replaced in all before the run stops with status 1 "
                          f"(default {RUN_DEFAULTS.max_restarts})")
    eng.add_argument("--worker-timeout", type=number(0.0, math.inf, open_low=True), metavar="S",
                     help="seconds a Ray worker's iteration may take before it counts as lost "
                          f"(default {RUN_DEFAULTS.worker_timeout:g})")
    io = p.add_argument_group("files and evaluation")
    io.add_argument("--config", metavar="FILE.toml",
                    help="settings from a TOML file: any of these flags by name (e.g. warmup = 2, out = \"runs/a\"), "
                         "and tables [master_opts], [sub_opts], [task_opts]; flags given here override it")
    io.add_argument("--out", type=nonempty, help="run folder (default runs/TASK-seedSEED); one that holds a run "
                    "is refused unless --overwrite")
    io.add_argument("--overwrite", action="store_true", help="replace the run in --out (its checkpoint, metrics "
                    "and logs)")
    io.add_argument("--resume", type=nonempty, metavar="DIR",
                    help="continue the run in DIR (writing into DIR); only " + ", ".join(
                        "--" + n.replace("_", "-") for n in RESUMABLE) + " may differ from the run's")
    io.add_argument("--eval-tasks", type=integer(0), metavar="T",
                    help=f"after training, a fresh master on T unseen tasks, φ frozen (default {EVAL_TASKS}; 0: none)")
    io.add_argument("--eval-iterations", type=POSITIVE, metavar="I",
                    help="master iterations per unseen task (default: the paper's W of the task)")


def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    from mlsh_core.evaluation import EVAL_SEED, EVAL_TASKS

    p.set_defaults(func=cmd_eval)
    p.add_argument("--run", required=True, type=nonempty, help="run folder with a checkpoint")
    p.add_argument("--tasks", type=POSITIVE, default=EVAL_TASKS, help="number of unseen tasks (default %(default)s)")
    p.add_argument("--iterations", type=POSITIVE, help="master iterations per task (default: the run's W)")
    p.add_argument("--seed", type=SEED, default=EVAL_SEED, help="seed of the unseen tasks (default %(default)s)")
    p.add_argument("--random-choice-prob", type=PROBABILITY, default=0.0,
                   help="random replacement of master choices during evaluation (default %(default)s)")
    p.add_argument("--task", type=nonempty,
                   help="evaluate on another task distribution with the same spaces (transfer, e.g. "
                   "ant_obstacle for a run on ant_twowalk); default: the run's task")
    p.add_argument("--task-opt", action="append", metavar="KEY=VALUE",
                   help="env option of --task's envs (repeatable; JSON values); given, these replace the run's "
                   "own env options, which another task may not take (e.g. Twowalk's reward=axis)")
    p.add_argument("--out", type=nonempty, help="folder for eval.csv/eval.png (default: the run folder)")


def add_render_arguments(p: argparse.ArgumentParser) -> None:
    from mlsh_tools import render

    p.set_defaults(func=cmd_render)
    p.add_argument("--run", required=True, type=nonempty, help="run folder with a checkpoint")
    p.add_argument("--task", type=nonempty,
                   help="task distribution to play on (default: the run's); another one needs --sub, "
                   "and its spaces must be the run's")
    p.add_argument("--sub", type=integer(0),
                   help="force sub-policy k for the whole episode (default: the master chooses)")
    p.add_argument("--group", type=integer(0), default=0,
                   help="whose master and task to play (default group %(default)s)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the episode (and of the task, for another task)")
    p.add_argument("--max-steps", type=POSITIVE, help="stop the episode after this many steps (default: its length)")
    p.add_argument("--fps", type=number(0.0, MAX_FPS, open_low=True), default=render.FPS,
                   help="frames per second of the video (default %(default)s)")
    p.add_argument("--episodes", type=integer(1, MAX_EPISODES), default=render.PICTURE_EPISODES,
                   help="forced episodes per sub-policy in a picture (default %(default)s)")
    p.add_argument("--size", type=integer(16, MAX_VIDEO_SIZE), metavar="PX",
                   help="video frames PX x PX, for the MuJoCo tasks (default: the env's, 480); smaller frames "
                   "give smaller GIFs")
    p.add_argument("--out", type=nonempty, help=f"FILE{'|'.join(render.VIDEO_SUFFIXES)} (video) or "
                   f"FILE{'|'.join(render.PICTURE_SUFFIXES)} (picture); default RUN/render.gif")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mlsh", description="Meta Learning Shared Hierarchies. 'mlsh --task X ...' "
                                "is 'mlsh train --task X ...'.")
    p.add_argument("--version", action="version", version=f"mlsh {__version__}")
    commands = p.add_subparsers(title="commands", metavar="COMMAND")
    add_train_arguments(commands.add_parser(
        "train", argument_default=argparse.SUPPRESS, help="meta-train a hierarchy (the default command)",
        description="Meta-train K sub-policies shared across tasks, with a fresh master per task."))
    lister = commands.add_parser("list", help="learners and tasks found through entry points",
                                 description="Learners and tasks found through entry points.")
    lister.add_argument("--options", metavar="LEARNER", help="each option of LEARNER, its default and its meaning")
    lister.set_defaults(func=cmd_list)
    add_eval_arguments(commands.add_parser(
        "eval", help="fresh masters on unseen tasks, sub-policies frozen",
        description="Fresh masters on unseen tasks, sub-policies frozen."))
    add_render_arguments(commands.add_parser(
        "render", help="a video of an episode, or pictures of the sub-policies",
        description="A video of an episode of a trained run (the master choosing, or one sub-policy forced), "
                    "or, for a 2D task with a picture file (.png), each sub-policy's movement as arrows."))
    return p


COMMANDS = ("train", "list", "eval", "render")


# ---------------------------------------------------------------------------------------------- train

def _train_actions() -> dict[str, argparse.Action]:
    """The train flags' argparse actions by destination (what a --config file may set, and their types)."""
    parser = argparse.ArgumentParser(argument_default=argparse.SUPPRESS)
    add_train_arguments(parser)
    return {a.dest: a for a in parser._actions if a.dest not in ("help", "config")}


def read_config_file(path: str) -> dict[str, Any]:
    """A TOML file's settings as train-flag destinations; each value is checked as its flag would be."""
    import tomllib

    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"--config: no file {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"--config {path} is not valid TOML: {exc}") from None
    actions = _train_actions()
    tables = set(OPTION_FIELDS.values())
    valid = sorted({*actions, *tables} - set(OPTION_FIELDS))
    out: dict[str, Any] = {}
    for raw_key, value in data.items():
        key = raw_key.replace("-", "_")
        if key in tables:
            if not isinstance(value, dict):
                raise UsageError(f"--config {path}: {raw_key} must be a table ([{key}]), got {value!r}")
            out[key] = value
            continue
        action = actions.get(key)
        if action is None or key in OPTION_FIELDS:
            raise UsageError(f"--config {path}: unknown setting {raw_key!r}; valid: {', '.join(valid)}")
        out[key] = _check_setting(path, raw_key, value, action)
    return out


def _check_setting(path: str, key: str, value: Any, action: argparse.Action) -> Any:
    if isinstance(action, argparse._StoreFalseAction):  # --no-stagger: the file says stagger = true/false
        kind, ok = "true or false", isinstance(value, bool)
    elif getattr(action.type, "__name__", None) in ("int", "integer"):
        kind, ok = "an integer", isinstance(value, int) and not isinstance(value, bool)
    elif getattr(action.type, "__name__", None) in ("float", "number"):
        kind, ok = "a number", isinstance(value, (int, float)) and not isinstance(value, bool)
    else:
        kind, ok = "a string", isinstance(value, str)
    if ok and action.choices is not None and value not in action.choices:
        kind, ok = f"one of {', '.join(action.choices)}", False
    if not ok:
        raise UsageError(f"--config {path}: {key} must be {kind}, got {value!r}")
    if callable(action.type) and not isinstance(value, bool):  # the flag's own range check, on the file's value
        try:
            return action.type(str(value))
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"--config {path}: {key} {exc}") from None
    return value


def with_config_file(args: argparse.Namespace) -> argparse.Namespace:
    """The train arguments with a --config file's settings under them (a flag given overrides the file;
    --master-opt KEY=VALUE entries override the file's [master_opts] key by key)."""
    given = vars(args)
    if "config" not in given:
        return args
    merged = {**read_config_file(given["config"]), **given}
    return argparse.Namespace(**merged)


def run_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig of a new run: RunConfig's defaults, overridden by the flags given."""
    given = vars(args)
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    values = {name: value for name, value in given.items() if name in fields}
    for flag, name in OPTION_FIELDS.items():
        if flag in given:
            values[name] = {**values.get(name, {}), **key_values(given[flag], "--" + flag.replace("_", "-"))}
    if "task" not in values:
        raise UsageError("--task is required (see 'mlsh list' for the tasks), or --resume DIR")
    return RunConfig(**values)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_resume_flags(args: argparse.Namespace, run: str) -> dict[str, Any]:
    """The settings a resumed run takes from the flags (only RESUMABLE ones); a flag that contradicts the run
    is refused, naming it (a flag that repeats the run's own value is fine)."""
    from mlsh_core.checkpoint import load
    from mlsh_core.trainer import CHECKPOINT_NAME

    given = vars(args)
    with usage_errors():
        saved = load(Path(run) / CHECKPOINT_NAME).get("config")
    if not isinstance(saved, dict):
        raise UsageError(f"checkpoint in {run} has no config; resume from an intact mlsh checkpoint")
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    overrides, contradict = {}, []
    for name, value in given.items():
        if name in RESUMABLE:
            if name in fields:
                overrides[name] = value
        elif name in OPTION_FIELDS:
            stored = saved.get(OPTION_FIELDS[name])
            stored = stored if isinstance(stored, dict) else {}
            if name != "task_opt":  # a learner option set to its default repeats the run
                from mlsh_core import registry

                role = name.split("_")[0]
                with usage_errors():
                    stored = {**registry.load_learner(saved.get(role, "")).default_config(role), **stored}
            for key, v in key_values(value, _flag(name)).items():
                if key not in stored or stored[key] != v:
                    contradict.append(f"{_flag(name)} {key}={json.dumps(v)} (the run has "
                                      f"{json.dumps(stored[key]) if key in stored else 'no such option'})")
        elif name == "stagger":
            if saved.get(name) != value:
                contradict.append("--no-stagger (the run staggers its groups)")
        elif name in fields:
            if saved.get(name) != value:
                contradict.append(f"{_flag(name)} {value} (the run has {saved.get(name)})")
        elif name == "out" and Path(value).resolve() != Path(run).resolve():
            contradict.append(f"--out {value} (a resumed run writes into its own folder {run})")
        elif name == "config":
            contradict.append(f"--config {value} (a resumed run keeps its own settings)")
        elif name == "overwrite" and value:
            contradict.append("--overwrite (it starts a new run)")
    if contradict:
        raise UsageError(f"--resume {run} continues the run with its own settings; these flags contradict it: "
                         + "; ".join(contradict) + ". Only " + ", ".join(_flag(n) for n in RESUMABLE)
                         + " may change on resume")
    return overrides


def build_trainer(args: argparse.Namespace):
    """The trainer and its run folder, from a checkpoint (--resume) or the flags, with every input checked
    and nothing written; raises UsageError."""
    from mlsh_core.engines import make_trainer
    from mlsh_core.rundir import check_new_run_folder
    from mlsh_core.trainer import MetaTrainer

    with usage_errors():
        if "resume" in args:
            overrides = _check_resume_flags(args, args.resume)
            trainer = MetaTrainer.from_checkpoint(args.resume, **overrides)
            print(f"resuming {args.resume} at iteration {trainer.iteration}, {trainer.env_steps} env steps",
                  file=sys.stderr)
            trainer.command = shlex.join(["mlsh", *args.argv])
            return trainer, Path(args.resume)
        cfg = run_config(args)
        out = Path(getattr(args, "out", None) or f"runs/{cfg.task}-seed{cfg.seed}")
        check_new_run_folder(out, getattr(args, "overwrite", False))
        trainer = make_trainer(cfg, out)
    trainer.command = shlex.join(["mlsh", *args.argv])
    return trainer, out


def cmd_train(args: argparse.Namespace) -> int:
    from mlsh_core.rundir import RunFolderError
    from mlsh_core.trainer import Interrupted, TrainingError

    args = with_config_file(args)
    eval_argv = _eval_after_training(args)
    trainer, out = build_trainer(args)
    c = trainer.cfg
    per_group = trainer.vector_steps * c.envs_per_group
    if per_group != c.rollout_steps:
        print(f"note: D={c.rollout_steps} runs as {per_group} env steps per group and iteration (a whole "
              f"{trainer.vector_steps} steps of each of the E={c.envs_per_group} envs)", file=sys.stderr)
    print(f"mlsh: {c.task} master={c.master} sub={c.sub} K={c.num_subs} N={c.macro_duration} W={c.warmup} "
          f"U={c.joint} D={c.rollout_steps} G={c.groups} E={c.envs_per_group} steps={c.total_steps} preset={c.preset}"
          + "".join(f" {role}-opts={json.dumps(o)}"
                    for role, o in (("master", c.master_opts), ("sub", c.sub_opts)) if o)
          + f" -> {out}", file=sys.stderr)
    print(f"mlsh: {trainer.describe_engine()}", file=sys.stderr)
    try:
        trainer.train(overwrite=getattr(args, "overwrite", False))
    except RunFolderError as exc:  # another process holds the folder, or a run appeared in it meanwhile
        raise UsageError(str(exc)) from exc
    except TrainingError as exc:
        print(f"mlsh: error: {exc}", file=sys.stderr)
        return EXIT_TRAINING
    except Interrupted as exc:
        print(f"mlsh: {exc}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        trainer.close()
    from mlsh_tools.plots import plot_training

    png = _optional_plot(plot_training, out / "metrics.csv", out / "training.png", trainer.tasks.oracle_return())
    print(f"done: {trainer.env_steps} env steps, {trainer.iteration} iterations; wrote {out / 'metrics.csv'}, "
          f"{out / 'checkpoint.mlsh'}" + (f", {png}" if png else ""))
    if eval_argv is None:
        return 0
    return main(["eval", "--run", str(out), *eval_argv])


def _optional_plot(draw: Any, *args: Any) -> Path | None:
    """A plot is a convenience: without matplotlib say so and go on (the CSV files hold the numbers)."""
    from mlsh_core.extras import MissingExtraError

    try:
        return draw(*args)
    except MissingExtraError as exc:
        print(f"mlsh: note: {exc}", file=sys.stderr)
        return None


def _eval_after_training(args: argparse.Namespace) -> list[str] | None:
    """The eval arguments --eval-tasks/--eval-iterations ask for (checked now, before training)."""
    tasks, iterations = getattr(args, "eval_tasks", EVAL_TASKS), getattr(args, "eval_iterations", None)
    if iterations is not None and iterations < 1:
        raise UsageError(f"--eval-iterations must be >= 1, got {iterations}")
    if not tasks:
        if tasks is not None and tasks < 0:
            raise UsageError(f"--eval-tasks must be >= 0, got {tasks}")
        return None
    return ["--tasks", str(tasks), *([] if iterations is None else ["--iterations", str(iterations)])]


# ---------------------------------------------------------------------------------------------- eval

def cmd_eval(args: argparse.Namespace) -> int:
    from mlsh_core.evaluation import evaluate, format_eval, write_eval
    from mlsh_core.rundir import check_output_folder
    from mlsh_core.trainer import MetaTrainer, build_tasks

    out = Path(args.out or args.run)
    with usage_errors():
        check_output_folder(out, "--out" if args.out else "--run")
        trainer = MetaTrainer.from_checkpoint(args.run, engine="local")  # only φ is needed
    transfer = args.task is not None and args.task != trainer.cfg.task
    if args.task_opt and not transfer:
        trainer.close()
        raise UsageError("--task-opt sets the env options of another task (with --task); the run's own task "
                         "keeps the options it was trained with")
    try:
        with usage_errors():
            task_opts = key_values(args.task_opt, "--task-opt") if args.task_opt else trainer.cfg.task_opts
            tasks = build_tasks(dataclasses.replace(trainer.cfg, task=args.task, task_opts=task_opts)) \
                if transfer else None
            if transfer:
                from mlsh_core.evaluation import check_transfer

                check_transfer(trainer, tasks)
        result = evaluate(trainer, args.tasks, args.iterations, args.seed, args.random_choice_prob, tasks)
    finally:
        trainer.close()
    prefix = f"eval-{args.task}" if transfer else "eval"
    files = write_eval(result, out, prefix=prefix)
    from mlsh_tools.plots import plot_eval

    png = _optional_plot(plot_eval, result, out / f"{prefix}.png")
    files += [png] if png else []
    print(format_eval(result))
    print("wrote " + ", ".join(str(f) for f in files))
    summary = result.summary()
    if "lifetime_fraction" in summary:
        print(f"result: a fresh master's return over its {result.returns.shape[1]} iterations on "
              f"{len(result.tasks)} unseen tasks is {summary['lifetime_fraction']:.3f} of the oracle "
              f"({summary['final_fraction']:.3f} in the last iteration)")
    return 0


# ---------------------------------------------------------------------------------------------- render

def _render_target(args: argparse.Namespace) -> tuple[Path, bool]:
    """The output file and whether it is a picture (else a video)."""
    from mlsh_tools import render

    out = Path(args.out or Path(args.run) / ("render.gif" if args.sub is None else f"render-sub{args.sub}.gif"))
    picture = out.suffix.lower() in render.PICTURE_SUFFIXES
    if not picture and out.suffix.lower() not in render.VIDEO_SUFFIXES:
        raise UsageError(f"--out must end in one of {', '.join(render.VIDEO_SUFFIXES + render.PICTURE_SUFFIXES)}, "
                         f"got {out.name!r}")
    from mlsh_core.rundir import check_output_folder

    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give a file name ending in one of "
                         f"{', '.join(render.VIDEO_SUFFIXES + render.PICTURE_SUFFIXES)}")
    with usage_errors():
        check_output_folder(out.parent, "--out")
    return out, picture


def _render_scene(args: argparse.Namespace, trainer, picture: bool):
    """The task distribution, task and group to play, checked against the run."""
    import numpy as np

    from mlsh_core.trainer import build_tasks

    cfg = trainer.cfg
    if not 0 <= args.group < cfg.groups:
        raise UsageError(f"--group must be in 0..{cfg.groups - 1}, got {args.group}")
    if args.sub is not None and not 0 <= args.sub < cfg.num_subs:
        raise UsageError(f"--sub must be a sub-policy index in 0..{cfg.num_subs - 1}, got {args.sub}")
    group = trainer.groups[args.group]
    tasks, task = trainer.tasks, group.task
    if args.task is not None and args.task != cfg.task:
        from mlsh_core.evaluation import check_transfer

        with usage_errors():
            tasks = build_tasks(dataclasses.replace(cfg, task=args.task))  # the run's env options too
            check_transfer(trainer, tasks)
        if args.sub is None and not picture:
            raise UsageError(f"the run has no master for {args.task!r}: force a sub-policy with --sub k, or "
                             f"train masters there with 'mlsh eval --run {args.run} --task {args.task}'")
        task = tasks.sample(np.random.default_rng(args.seed))
    if not picture and args.sub is None and group.master is None:
        raise UsageError(f"group {args.group} of the run has no master yet; force a sub-policy with --sub k")
    return tasks, task, group


def cmd_render(args: argparse.Namespace) -> int:
    from mlsh_tools import render
    from mlsh_core.trainer import MetaTrainer

    out, picture = _render_target(args)
    with usage_errors():
        trainer = MetaTrainer.from_checkpoint(args.run, engine="local")
    try:
        tasks, task, group = _render_scene(args, trainer, picture)
        if picture:
            with usage_errors():  # a task without a 2D picture, or no matplotlib
                path = render.movement_picture(tasks, trainer.subs, out, episodes=args.episodes, seed=args.seed,
                                               max_steps=args.max_steps, task=task)
            print(f"wrote {path}")
            return 0
        size = {} if args.size is None else {"width": args.size, "height": args.size}
        try:
            env = tasks.make_env(render_mode="rgb_array", **size)
        except TypeError as exc:
            if not size:
                raise
            raise UsageError(f"--size applies to tasks whose envs take width and height (the MuJoCo tasks); "
                             f"{tasks.name!r} does not ({exc})") from exc
        try:
            ep = render.episode(env, trainer.subs, trainer.cfg.macro_duration, task, master=group.master,
                                master_env_id=int(group.env_ids[0]), sub=args.sub, seed=args.seed,
                                max_steps=args.max_steps)
        finally:
            env.close()
    finally:
        trainer.close()
    with usage_errors():  # no imageio, or no ffmpeg for an .mp4
        path = render.write_video(ep.frames, out, args.fps)
    used = ", ".join(f"{k}: {int((ep.subs == k).sum())}" for k in range(trainer.cfg.num_subs))
    print(f"{tasks.name} task {tasks.describe(task)}: {len(ep.subs)} steps, return {ep.ret:.2f}; steps per "
          f"sub-policy {{{used}}}; wrote {path}")
    return 0


# ---------------------------------------------------------------------------------------------- list

def format_table(rows: Sequence[Sequence[str]], indent: int = 2) -> list[str]:
    """Rows as aligned columns; a row with fewer cells (a status instead of details) fills the rest."""
    width = max(len(r) for r in rows)
    sizes = [max((len(r[i]) for r in rows if len(r) > i + 1), default=0) for i in range(width)]
    return [" " * indent + "  ".join(cell.ljust(sizes[i]) if i < len(r) - 1 else cell
                                     for i, cell in enumerate(r)).rstrip() for r in rows]


def _learner_rows(rows: list[tuple[str, str, str]]) -> list[list[str]]:
    from mlsh_core import registry

    out = [["name", "provided by", "roles", "action spaces", "description"]]
    for name, target, status in rows:
        if status != "ok":
            out.append([name, target, status])
            continue
        spec = registry.load_learner(name).spec
        out.append([name, target, ",".join(spec.roles), ",".join(s.__name__ for s in spec.action_spaces),
                    spec.description])
    return out


def _task_rows(rows: list[tuple[str, str, str]]) -> list[list[str]]:
    from mlsh_core import registry

    from mlsh_core.tasks import describe_presets

    out = [["name", "provided by", "episode", "settings (default preset; where --preset paper differs)"]]
    for name, target, status in rows:
        if status != "ok":
            out.append([name, target, status])
            continue
        d = registry.load_task(name).defaults
        out.append([name, target, str(d.episode_length), describe_presets(d)])
    return out


def _format_value(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def format_options(name: str) -> list[str]:
    """Each option of a learner: its default per role, and its meaning (``LearnerSpec.option_help``)."""
    from mlsh_core import registry

    cls = registry.load_learner(name)
    roles = cls.spec.roles
    defaults = {role: cls.default_config(role) for role in roles}
    names = list(dict.fromkeys(k for role in roles for k in defaults[role]))
    if not names:
        return [f"{name} has no options"]
    header = ["option", *(f"{role} default" for role in roles)]
    cells = [[k, *(_format_value(defaults[r][k]) if k in defaults[r] else "-" for r in roles)] for k in names]
    table = format_table([header, *cells], indent=2)
    lead = max(len(line) for line in table) + 2
    width = max(shutil.get_terminal_size((100, 24)).columns, lead + 30)
    lines = [f"{name} options (--master-opt KEY=VALUE, --sub-opt KEY=VALUE; values are JSON):"]
    help_ = cls.spec.option_help
    for line, k in zip(table, ["", *names]):
        meaning = "meaning" if not k else help_.get(k, "(not described by the learner)")
        if k in cls.spec.option_ranges:
            meaning += f" (valid: {cls.spec.option_ranges[k].describe()})"
        wrapped = textwrap.wrap(meaning, width - lead) or [""]
        lines.append(line.ljust(lead) + wrapped[0])
        lines.extend(" " * lead + more for more in wrapped[1:])
    return lines


def cmd_list(args: argparse.Namespace) -> int:
    import warnings

    from mlsh_core import registry

    if args.options:
        with usage_errors():
            lines = format_options(args.options)
        print("\n".join(lines))
        return 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        learners, tasks = registry.describe("mlsh.learners"), registry.describe("mlsh.tasks")
    print("learners:")
    print("\n".join(format_table(_learner_rows(learners))))
    print("tasks:")
    print("\n".join(format_table(_task_rows(tasks))))
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------- main

def main(argv: Sequence[str] | None = None) -> int:
    """Run the command in ``argv`` (default: the process's arguments) and return its exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in COMMANDS and argv[0] not in ("-h", "--help", "--version")):
        argv = ["train", *argv]  # training is the default command
    from mlsh_core.rundir import FAULT_ERRNOS

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: usage errors (status 2, its message printed), --help, --version
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    args.argv = argv
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"mlsh: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mlsh: stopped by Ctrl-C", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader of stdout went away ('mlsh list | head'): nothing left to say
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a full disk, a permission or a read-only file system: the machine, not mlsh
        if exc.errno not in FAULT_ERRNOS:
            raise
        where = f" ({exc.filename})" if exc.filename and str(exc.filename) not in str(exc) else ""
        print(f"mlsh: error: {exc}{where}", file=sys.stderr)
        return EXIT_IO


if __name__ == "__main__":
    sys.exit(main())
