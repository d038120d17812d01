"""The whole training loop with the envs stepped in worker processes, against one process. Prints a table.

Runs ``--iterations`` meta-iterations of a task's training loop (acting, env steps, views, master and
sub-policy updates, no checkpoints) once per worker count, from the same start: a fresh run, or with
``--from-run DIR`` the state of an existing run's checkpoint (its steady state: every iteration then
has joint groups and a φ update, which a fresh staggered run reaches only after W+U iterations). The
run folder is only read. Reports env steps/s, the speedup over 0 workers, the time split, and Amdahl's
bound: the updates and views stay in the trainer's process, and P workers step the envs in P + 1
processes with the trainer's own, so the loop cannot beat 1 / (s + (1 - s) / (P + 1)), where s is
the share of the 0-worker loop that is not rollout.

    python benchmarks/env_workers.py --task ant_twowalk --iterations 6 --workers 0 1
    python benchmarks/env_workers.py --from-run runs/ant_twowalk-seed0 --iterations 3 --repeats 3
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from speed import timed_loop_parts  # noqa: E402

from mlsh_core import checkpoint  # noqa: E402
from mlsh_core.trainer import CHECKPOINT_NAME, MetaTrainer, RunConfig  # noqa: E402

PARTS = ("rollouts", "master updates", "sub updates", "views")


def measure(args: argparse.Namespace, workers: int) -> dict:
    if args.from_run:
        state = checkpoint.load(Path(args.from_run) / CHECKPOINT_NAME)
        cfg = RunConfig(**{**state["config"], "env_workers": workers, "total_steps": 10**12})
        trainer = MetaTrainer(cfg)  # no out folder: nothing is written
        trainer.load_state(state)
    else:
        cfg = RunConfig(task=args.task, seed=args.seed, env_workers=workers, total_steps=10**12)
        trainer = MetaTrainer(cfg)
    try:
        trainer.step()  # warm-up iteration (first calls, worker imports), not timed
        with timed_loop_parts((cfg.master, cfg.sub)) as (times, _), contextlib.redirect_stderr(io.StringIO()):
            steps0, start = trainer.env_steps, time.perf_counter()
            joint = 0
            for _ in range(args.iterations):
                results, _ = trainer.step()
                joint += sum(r.phase == "joint" for r in results)
            elapsed = time.perf_counter() - start
            steps = trainer.env_steps - steps0
    finally:
        trainer.close()
    split = {k: times.get(k, 0.0) / elapsed for k in PARTS}
    split["other"] = 1.0 - sum(split.values())
    return {"workers": workers, "rate": steps / elapsed, "elapsed": elapsed, "split": split,
            "joint": joint / (args.iterations * len(trainer.groups))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="ant_twowalk")
    p.add_argument("--from-run", default=None, help="start from this run's checkpoint (read only)")
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1])
    p.add_argument("--repeats", type=int, default=1,
                   help="measure the worker counts this many times, interleaved; the median row of each is shown "
                        "(a shared machine's speed drifts by tens of percent from one minute to the next)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    runs: dict[int, list[dict]] = {w: [] for w in args.workers}
    for _ in range(args.repeats):
        for w in args.workers:
            runs[w].append(measure(args, w))
    rows = [sorted(runs[w], key=lambda r: r["rate"])[len(runs[w]) // 2] for w in args.workers]
    base = rows[0]
    s = 1.0 - base["split"]["rollouts"]
    print(f"\n{args.task if not args.from_run else args.from_run}: {args.iterations} meta-iterations per row, "
          f"median of {args.repeats}")
    print("| env workers | env steps/s | all repeats | speedup | joint share | rollouts | master upd | sub upd | views "
          "| other | Amdahl bound |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        bound = 1.0 / (s + (1.0 - s) / (r["workers"] + 1))  # the trainer's process steps a share too
        sp = " | ".join(f"{100 * r['split'][k]:.0f}%" for k in (*PARTS, "other"))
        every = ", ".join(f"{x['rate']:.0f}" for x in runs[r["workers"]])
        print(f"| {r['workers']} | {r['rate']:.0f} | {every} | {r['rate'] / base['rate']:.2f}x | {r['joint']:.2f} | "
              f"{sp} | {bound:.2f}x |")
    print(f"serial share of the {base['workers']}-worker loop (not rollout): {s:.2f}; P workers step the envs in "
          "P + 1 processes with the trainer's, hence Amdahl's bound 1 / (s + (1 - s) / (P + 1))")


if __name__ == "__main__":
    main()
