"""--engine ray against the local engine, and a scaling model from the measured costs. Prints tables.

For each task: the whole training loop (rollouts, master updates, views, the φ update; no checkpoints)
for ``--iterations`` meta-iterations after one warm-up iteration, on the local engine and on Ray with
each of ``--workers``, from the same fresh start (same seed: the same iterations on every engine).
Ray runs in a local instance with as many CPUs as the largest worker count.

The serial fraction s is the share of a 1-worker iteration spent in the driver (the φ update, putting
φ into the object store, taking the results back): the part that more workers do not divide, so W
workers cannot beat 1 / (s + (1 - s) / W) (Amdahl).

The scaling model: one group per worker (W = G), each iteration costs

    T(G) = t_group + t_broadcast + G * t_result + G * D * f * t_update_row

where t_group is one group's iteration alone (rollout and master update, measured in this process),
t_broadcast putting φ into the object store plus a worker loading it, t_result the driver's cost per
group of taking its results back (measured: the wait beyond the slowest worker's compute, per group),
and t_update_row the φ update's cost per joint row (f: the share of rows in the joint phase). Env
steps/s = G * D / T(G). The driver is the bottleneck once G * (t_result + D * f * t_update_row) exceeds
t_group; the table projects the paper's 120 cores and 1000 cores from the measured inputs.

    nice python benchmarks/ray_engine.py                             # ant_twowalk and moving_bandits
    python benchmarks/ray_engine.py --from-run runs/ant_twowalk-seed0   # a run's steady state (joint groups)
    python benchmarks/ray_engine.py --tasks moving_bandits --iterations 5 --quick

Measure on free cores: on a loaded machine the workers wait for time slices and the speedup says more
about the load than about the engine (the table prints the load average).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import pickle
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout too

import numpy as np  # noqa: E402

from mlsh_core import checkpoint  # noqa: E402
from mlsh_core.engines import make_trainer  # noqa: E402
from mlsh_core.group import finish_iterations  # noqa: E402
from mlsh_core.rollout import collect_rollouts  # noqa: E402
from mlsh_core.trainer import CHECKPOINT_NAME, MetaTrainer, RunConfig  # noqa: E402

PAPER_CORES = 120
BIG_CORES = 1000


def settings(task: str, quick: bool, seed: int) -> dict:
    out = dict(task=task, seed=seed, total_steps=10**12)
    if quick:  # small iterations: checks the benchmark runs, not the engine's speed
        out.update(rollout_steps=400 if task.startswith("ant") else 1000)
    return out


def measure(cfg: dict, engine: str, workers: int | None, iterations: int, state: dict | None = None) -> dict:
    start = time.perf_counter()
    trainer = make_trainer(RunConfig(**{**cfg, "engine": engine, "workers": workers}))
    if state is not None:
        trainer.load_state(state)
    startup = time.perf_counter() - start
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            trainer.step()  # warm-up: first calls, imports in the workers
            steps0, t0 = trainer.env_steps, time.perf_counter()
            joint_rows = rows = 0
            for _ in range(iterations):
                results, _ = trainer.step()
                for r in results:
                    rows += r.env_steps
                    joint_rows += r.env_steps if r.phase == "joint" else 0
            elapsed = time.perf_counter() - t0
        out = {"engine": engine, "workers": workers, "rate": (trainer.env_steps - steps0) / elapsed,
               "elapsed": elapsed, "startup": startup, "joint": joint_rows / max(rows, 1),
               "groups": trainer.cfg.groups, "D": trainer.vector_steps * trainer.cfg.envs_per_group}
        if engine == "ray":
            tm = trainer.timings[-iterations:]
            compute = [max(sum(w.values()) for w in t["worker"]) for t in tm]
            out.update(broadcast=np.mean([t["broadcast"] for t in tm]),
                       load=np.mean([max(w["load"] for w in t["worker"]) for t in tm]),
                       update=np.mean([t["update"] for t in tm]),
                       result_wait=np.mean([t["workers"] - c for t, c in zip(tm, compute)]),
                       iteration=elapsed / iterations)
            out["serial"] = (out["broadcast"] + out["update"] + out["result_wait"]) / out["iteration"]
        return out
    finally:
        trainer.close()


def group_alone(cfg: dict, iterations: int, state: dict | None = None) -> dict:
    """One group's iteration alone (what a worker with one group does), the size of what it sends back,
    and the φ update's cost per joint row, all in this process."""
    trainer = MetaTrainer(RunConfig(**cfg))
    if state is not None:
        trainer.load_state(state)
    try:
        g = trainer.groups[0]
        g.run_iteration(trainer.subs)
        times, sizes = [], []
        for _ in range(iterations):
            t = time.perf_counter()
            result = g.run_iteration(trainer.subs)
            times.append(time.perf_counter() - t)
            sizes.append(len(pickle.dumps((result, g.state()))))
        # the φ update on joint views: every group put into its joint phase (its warmup cut to 0)
        for x in trainer.groups:
            x.task_warmup = 0
        upd = []
        for _ in range(iterations):
            jobs = [x.begin_iteration() for x in trainer.groups]
            rollouts = collect_rollouts(jobs, trainer.subs, steps=trainer.vector_steps,
                                        macro_duration=trainer.cfg.macro_duration)
            results = finish_iterations(trainer.groups, rollouts)
            n = sum(len(v) for r in results for v in r.sub_views)
            t = time.perf_counter()
            trainer._update_subs(results)
            if n:
                upd.append((time.perf_counter() - t) / n)
        bcast = len(pickle.dumps([s.acting_state() for s in trainer.subs]))
        return {"t_group": float(np.median(times)), "result_bytes": float(np.mean(sizes)),
                "t_update_row": float(np.median(upd)) if upd else float("nan"), "acting_bytes": bcast}
    finally:
        trainer.close()


def project(model: dict, cores: int, D: int, joint: float) -> tuple[float, float, str]:
    G = cores
    driver = G * (model["t_result"] + D * joint * model["t_update_row"])
    T = model["t_group"] + model["t_broadcast"] + driver
    return G * D / T, driver / T, "driver" if driver > model["t_group"] else "workers"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["ant_twowalk", "moving_bandits"])
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="short iterations: check that it runs")
    p.add_argument("--from-run", default=None, help="start every row from this run's checkpoint (read only): its "
                   "steady state, where groups are in the joint phase and φ is updated every iteration")
    args = p.parse_args()
    import ray

    os.environ.setdefault("RAY_worker_niceness", "0")  # the workers at our priority, as the engine sets it
    ray.init(num_cpus=max(args.workers), include_dashboard=False, logging_level="WARNING")
    load = os.getloadavg()
    try:
        for task in args.tasks if not args.from_run else [None]:
            state = None
            if args.from_run:
                state = checkpoint.load(Path(args.from_run) / CHECKPOINT_NAME)
                cfg = {**state["config"], "total_steps": 10**12}
                task = cfg["task"]
            else:
                cfg = settings(task, args.quick, args.seed)
            rows = [measure(cfg, "local", None, args.iterations, state)]
            rows += [measure(cfg, "ray", w, args.iterations, state) for w in args.workers]
            alone = group_alone(cfg, max(3, args.iterations // 2), state)
            base = rows[0]
            one = next((r for r in rows if r["engine"] == "ray" and r["workers"] == 1), None)
            print(f"\n{task}: G={base['groups']} groups, D={base['D']}, {args.iterations} iterations per row after "
                  f"a warm-up, joint share {base['joint']:.2f}; load average {load[0]:.1f} on {os.cpu_count()} CPUs")
            print("| engine | workers | env steps/s | vs local | vs 1 worker | serial fraction | Amdahl bound "
                  "| startup s |")
            print("|---|---|---|---|---|---|---|---|")
            for r in rows:
                vs1 = f"{r['rate'] / one['rate']:.2f}x" if one and r["engine"] == "ray" else "-"
                serial = r.get("serial")
                bound = (f"{1 / (serial + (1 - serial) / r['workers']):.2f}x"
                         if serial is not None else "-")
                print(f"| {r['engine']} | {r['workers'] or '-'} | {r['rate']:.0f} | {r['rate'] / base['rate']:.2f}x "
                      f"| {vs1} | {'-' if serial is None else f'{serial:.3f}'} | {bound} | {r['startup']:.1f} |")
            two = next((r for r in rows if r["engine"] == "ray" and r["workers"] == max(args.workers)), None)
            ref = two or one
            model = {"t_group": alone["t_group"], "t_broadcast": ref["broadcast"] + ref["load"],
                     "t_result": ref["result_wait"] / base["groups"], "t_update_row": alone["t_update_row"]}
            joint = base["joint"] if base["joint"] > 0 else 0.5
            kb = alone["acting_bytes"] / 1e3
            print(f"\nscaling model inputs ({task}): t_group {1e3 * model['t_group']:.1f} ms (one group's "
                  f"iteration alone), t_broadcast {1e3 * model['t_broadcast']:.2f} ms ({kb:.0f} kB of acting state), "
                  f"t_result {1e3 * model['t_result']:.2f} ms per group "
                  f"({alone['result_bytes'] / 1e3:.0f} kB), t_update_row {1e6 * model['t_update_row']:.2f} µs, "
                  f"joint share f {joint:.2f}")
            print("| cores (= groups = workers) | env steps/s | driver share | bound by |")
            print("|---|---|---|---|")
            for cores in (1, 8, PAPER_CORES, BIG_CORES):
                rate, share, bound = project(model, cores, base["D"], joint)
                print(f"| {cores} | {rate:,.0f} | {share:.2f} | {bound} |")
            per_group = model["t_result"] + base["D"] * joint * model["t_update_row"]
            print(f"driver-bound beyond G = t_group / (t_result + D f t_update_row) = "
                  f"{model['t_group'] / per_group:.0f} groups")
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
