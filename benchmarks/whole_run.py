"""A whole run as a user times it: ``mlsh`` from start to exit against SB3 PPO ``learn()``. Prints a table.

- mlsh: ``mlsh --task moving_bandits --total-steps S --master L --sub L --eval-tasks 0`` in a fresh
  process (``python -m mlsh_core.cli``, the module behind the ``mlsh`` command), wall clock from
  start to exit: imports, the run's checkpoints and logs, no evaluation.
- SB3: a fresh process that imports Stable-Baselines3, builds 8 envs of the same task in a
  DummyVecEnv and runs ``PPO("MlpPolicy", n_steps=D/8, batch_size=64, n_epochs=10, net_arch [64, 64],
  device="cpu").learn(S)`` with one torch thread: the same rollout size D and update settings as
  the training loop's sub-policies. SB3 compiles nothing, so its time is linear in the steps: it is
  timed on ``--sb3-steps`` and on twice as many, and its time for S steps is that line's value at S
  (startup plus S times the per-step cost), unless ``--sb3-full`` times S itself.

Pin it to one core for stable numbers::

    taskset -c 1 python benchmarks/whole_run.py [--total-steps 1000000] [--learners ppo-torch ppo-jax] [--repeats 3]

With ``--repeats R`` each mlsh run is timed R times and its median reported; the SB3 runs are timed
between the rounds, so that a machine whose speed drifts affects both sides alike.

ppo-jax's compiles are kept in its persistent cache (``MLSH_JAX_CACHE``); ``--cold-jax`` gives its run
an empty cache, as a user's first run has.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SB3_SCRIPT = """
import sys, warnings
import gymnasium as gym, torch
torch.set_num_threads(1)
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv
import mlsh_envs  # noqa: F401  (registers the env ids)
from mlsh_core import registry
tasks = registry.load_task(sys.argv[1])()
envs, steps = 8, int(sys.argv[2])
warnings.simplefilter("ignore")
vec = DummyVecEnv([lambda: gym.make(tasks.env_id) for _ in range(envs)])
PPO("MlpPolicy", vec, n_steps=tasks.defaults.rollout_steps // envs, batch_size=64, n_epochs=10, device="cpu",
    seed=0, verbose=0, policy_kwargs={"net_arch": [64, 64]}).learn(total_timesteps=steps)
"""


def timed(cmd: list[str], env: dict[str, str] | None = None) -> float:
    """Wall seconds of a fresh process from start to exit; its output is dropped unless it fails."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return seconds


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="moving_bandits")
    parser.add_argument("--total-steps", type=int, default=1_000_000)
    parser.add_argument("--learners", nargs="+", default=["ppo-torch", "ppo-jax"])
    parser.add_argument("--sb3-steps", type=int, default=100_000, help="SB3 is timed on this and twice this")
    parser.add_argument("--sb3-full", action="store_true", help="time SB3 on --total-steps itself")
    parser.add_argument("--cold-jax", action="store_true", help="ppo-jax runs with an empty compilation cache")
    parser.add_argument("--repeats", type=int, default=1,
                        help="time each mlsh run this many times (the median is reported), the SB3 runs in between")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    steps = args.total_steps
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # both sides: what the mlsh command sets for itself
    sb3 = [sys.executable, "-c", SB3_SCRIPT, args.task]
    sb3_jobs = [steps] if args.sb3_full else [args.sb3_steps, 2 * args.sb3_steps]
    times: dict[str, list[float]] = {learner: [] for learner in args.learners}
    sb3_times: list[float] = []
    # Rounds of (each mlsh run, then one SB3 run): this VM's speed drifts from minute to minute, so the
    # two sides are interleaved rather than timed one after the other.
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(max(args.repeats, len(sb3_jobs))):
            for learner in args.learners if r < args.repeats else ():
                env = dict(os.environ)
                if args.cold_jax and learner == "ppo-jax":  # an empty cache every time
                    env["MLSH_JAX_CACHE"] = str(Path(tmp) / f"jax-cache-{r}")
                out = Path(tmp) / f"{learner}-{r}"
                seconds = timed([sys.executable, "-m", "mlsh_core.cli", "--task", args.task, "--total-steps",
                                 str(steps), "--master", learner, "--sub", learner, "--eval-tasks", "0", "--seed", "0",
                                 "--out", str(out)], env)
                times[learner].append(seconds)
                print(f"mlsh {learner}: {seconds:.1f} s for {steps:,} steps", flush=True)
            if r < len(sb3_jobs):
                sb3_times.append(timed(sb3 + [str(sb3_jobs[r])]))
                print(f"SB3: {sb3_times[-1]:.1f} s for {sb3_jobs[r]:,} steps", flush=True)
    if args.sb3_full:
        sb3_seconds, how = sb3_times[0], "measured"
    else:
        n, (t1, t2) = args.sb3_steps, sb3_times
        per_step = (t2 - t1) / n
        startup = t1 - per_step * n
        sb3_seconds = startup + per_step * steps
        how = f"{t1:.1f} s for {n:,} steps, {t2:.1f} s for {2 * n:,}; startup {startup:.1f} s"
        if startup < 0 or per_step <= 0:
            print("warning: SB3's two runs disagree (the line through them has a negative startup or slope): the "
                  "machine's speed changed between them; --sb3-full times the whole run instead", flush=True)
    print(f"SB3: {sb3_seconds:.1f} s for {steps:,} steps ({how})", flush=True)
    rows = [(f"mlsh, {learner} at both levels", statistics.median(runs),
             "measured" if len(runs) == 1 else "median of " + ", ".join(f"{t:.1f}" for t in runs))
            for learner, runs in times.items()]

    print(f"\n{args.task}, {steps:,} env steps, wall clock from start to exit (no evaluation):\n")
    print("| run | seconds | SB3 / this | how |")
    print("|---|---|---|---|")
    for name, seconds, note in rows:
        print(f"| {name} | {seconds:.1f} | {sb3_seconds / seconds:.1f}x | {note} |")
    print(f"| SB3 PPO learn(), 8 envs | {sb3_seconds:.1f} | 1.0x | {how} |")


if __name__ == "__main__":
    main()
