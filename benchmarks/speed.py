"""How fast is mlsh here? Raw env, hierarchical rollout, the whole training loop, and SB3 PPO. Prints a table.

For each task (paper settings, ``envs_per_group`` E envs per group), in one process, one after another:

- raw: the G=8 groups' vector envs (E envs each) stepped in turn with pre-sampled random actions, a
  reset every rollout (what the loop's envs do without any policy);
- rollout: ``collect_rollouts`` over the same G groups in lockstep, as the training loop runs them, with
  a ppo-torch master per group and K shared ppo-torch sub-policies, no updates;
- loop: ``MetaTrainer(RunConfig(task=...)).train()`` from scratch with the paper's defaults (G=8
  groups), no output directory, stopped once the time is used and (not with --quick) W+U
  meta-iterations are done; its time is split into rollouts, master updates, sub-policy updates,
  views and the rest by timing those calls from here (the core is not changed). The first W
  iterations are warmup in every group (no sub-policy updates), so a short run is faster than a
  long one: the joint share printed says how much of it fed sub-policy updates;
- SB3: Stable-Baselines3 PPO ``learn()`` on the same env with the same batch settings (E single envs in
  a DummyVecEnv, n_steps = D / E, batch 64, 10 epochs, MlpPolicy [64, 64], CPU).

torch runs on one thread for both (fair on a shared machine; the networks are tiny). Pin the process
to one core for stable numbers::

    taskset -c 1 python benchmarks/speed.py            # each measurement ~10 s (about 2 minutes)
    python benchmarks/speed.py --quick                 # smoke check, well under a minute
    taskset -c 0 python benchmarks/speed.py --tasks ant_twowalk --rollout-only   # 3D: rollout vs raw MuJoCo
    taskset -c 1 python benchmarks/speed.py --warm     # each loop timed again once compiled (ppo-jax)
    taskset -c 1 python benchmarks/speed.py --rollout-only --acting-bound   # rollout/raw with acting free
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import os
import sys
import time
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Iterator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout too

import mlsh_core  # noqa: E402,F401  (before numpy: one OpenBLAS thread, as the mlsh command runs; SB3 too)
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import mlsh_core.group as group_module  # noqa: E402
import mlsh_core.trainer as trainer_module  # noqa: E402
from mlsh_core import registry  # noqa: E402
from mlsh_core.learner import LearnerContext  # noqa: E402
from mlsh_core.rollout import RolloutJob, collect_rollouts  # noqa: E402
from mlsh_core.tasks import preset_settings  # noqa: E402
from mlsh_core.trainer import MetaTrainer, RunConfig  # noqa: E402

TASKS = ("moving_bandits", "four_rooms")
LEARNER = "ppo-torch"
RANDOM_CHOICE_PROB = RunConfig.random_choice_prob  # what the training loop uses
GROUPS = RunConfig.groups


@dataclasses.dataclass
class Rate:
    steps: int
    seconds: float

    @property
    def per_second(self) -> float:
        return self.steps / self.seconds


def repeat_for(fn: Callable[[], int], seconds: float, min_calls: int = 2) -> Rate:
    """Call ``fn`` (returns the env steps it ran) until ``seconds`` have passed and ``min_calls`` were made."""
    fn()  # warm-up, not timed
    steps, calls, start = 0, 0, time.perf_counter()
    while True:
        steps += fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and calls >= min_calls:
            return Rate(steps, elapsed)


# ---------------------------------------------------------------------------------------------- raw and rollout

def raw_rate(tasks, seconds: float) -> Rate:
    d = tasks.defaults
    E, T = d.envs_per_group, -(-d.rollout_steps // d.envs_per_group)
    envs = [tasks.make_vec(E) for _ in range(GROUPS)]
    envs[0].action_space.seed(0)
    actions = [envs[0].action_space.sample() for _ in range(T)]
    rng = np.random.default_rng(0)

    def one() -> int:
        for env in envs:
            env.reset(seed=int(rng.integers(2**31)), options={"task": tasks.sample(rng)})
        for a in actions:
            for env in envs:
                env.step(a)
        return GROUPS * E * T

    try:
        return repeat_for(one, seconds)
    finally:
        for env in envs:
            env.close()


def free_acting(cls: type) -> type:
    """``cls`` with an ``act`` that costs nothing: a master spreads its rows over the K sub-policies by env id
    (so the rollout makes as many act calls as with real masters), a sub-policy plays a fixed valid action.
    A rollout with these learners times the env and the rollout's own bookkeeping: the bound of rollout/raw
    with any acting, however fast. (In a physics task a fixed action can step faster than the raw rate's
    random ones: on Ant Twowalk this ratio came out above 1.)"""

    class FreeActing(cls):
        def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict]:
            space = self.action_space
            if self.context.role == "master":
                return env_ids % space.n, {}
            if isinstance(space, gym.spaces.Box):
                return np.zeros((len(obs),) + space.shape, space.dtype), {}
            return np.full(len(obs), space.start, space.dtype), {}

    return FreeActing


def rollout_rate(tasks, seconds: float, free: bool = False) -> Rate:
    """The hierarchical rollout's rate with ppo-torch masters and sub-policies (``free``: with acting that
    costs nothing, see ``free_acting``)."""
    d = tasks.defaults
    E, T, K, N = d.envs_per_group, -(-d.rollout_steps // d.envs_per_group), d.num_subs, d.macro_duration
    envs = [tasks.make_vec(E) for _ in range(GROUPS)]
    cls = registry.load_learner(LEARNER)
    if free:
        cls = free_acting(cls)
    # the trainer's contexts (--switch-mode truncate: the core reads no acting values)
    ctx = LearnerContext(role="master", index=0, num_envs=E, macro_duration=N, warmup=d.warmup, joint=d.joint,
                         rollout_steps=d.rollout_steps, act_values=False)
    space = envs[0].single_observation_space
    masters = [cls(space, gym.spaces.Discrete(K), ctx, {}, g) for g in range(GROUPS)]
    sub_ctx = dataclasses.replace(ctx, role="sub", num_envs=GROUPS * E)
    subs = [cls(space, envs[0].single_action_space, dataclasses.replace(sub_ctx, index=k), {}, 100 + k)
            for k in range(K)]
    rng = np.random.default_rng(0)

    def one() -> int:
        jobs = [RolloutJob(env, m, tasks.sample(rng), rng, np.arange(E) + g * E, RANDOM_CHOICE_PROB,
                           train_subs=True) for g, (env, m) in enumerate(zip(envs, masters))]
        return sum(r.steps for r in collect_rollouts(jobs, subs, steps=T, macro_duration=N))

    try:
        return repeat_for(one, seconds)
    finally:
        for env in envs:
            env.close()


@contextlib.contextmanager
def timed_loop_parts(learners: tuple[str, ...]) -> Iterator[tuple[dict[str, float], dict[str, int]]]:
    """Accumulate wall time of the loop's parts by wrapping the calls the core makes (restored after).

    An update is timed at the outermost of ``update_many`` (all due learners of one role in one call)
    and ``update`` (a default ``update_many`` calls it per learner); ``calls`` counts learners updated.
    """
    times: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)
    classes = {registry.load_learner(name) for name in learners}
    saved = {"rollout": trainer_module.collect_rollouts, "master_view": group_module.master_view,
             "sub_policy_views": group_module.sub_policy_views}
    saved_cls = {cls: {k: cls.__dict__.get(k) for k in ("update", "update_many")} for cls in classes}
    depth = [0]

    def timed(key: str, fn: Callable, count: Callable[..., int] = lambda *a, **k: 1) -> Callable:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if depth[0]:
                return fn(*args, **kwargs)
            depth[0] += 1
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= 1
                times[key] += time.perf_counter() - start
                calls[key] += count(*args, **kwargs)
        return wrapper

    def role_key(learner) -> str:
        return "master updates" if learner.context.role == "master" else "sub updates"

    trainer_module.collect_rollouts = timed("rollouts", saved["rollout"])
    group_module.master_view = timed("views", saved["master_view"])
    group_module.sub_policy_views = timed("views", saved["sub_policy_views"])
    for cls in classes:
        update, update_many = cls.update, cls.update_many.__func__

        def timed_update(self, view, _update=update):
            return timed(role_key(self), _update)(self, view)

        def timed_update_many(klass, learners, views, _many=update_many):
            if not learners:
                return _many(klass, learners, views)
            return timed(role_key(learners[0]), _many, lambda k, ls, vs: len(ls))(klass, learners, views)

        cls.update, cls.update_many = timed_update, classmethod(timed_update_many)
    try:
        yield times, calls
    finally:
        trainer_module.collect_rollouts = saved["rollout"]
        group_module.master_view = saved["master_view"]
        group_module.sub_policy_views = saved["sub_policy_views"]
        for cls, attrs in saved_cls.items():
            for k, v in attrs.items():
                if v is None:
                    delattr(cls, k)
                else:
                    setattr(cls, k, v)


class _Enough(Exception):
    """Raised from ``on_iteration`` to end ``train()`` once the time budget is used."""


@dataclasses.dataclass
class LoopResult:
    rate: Rate
    iterations: int
    joint_share: float  # fraction of group-iterations in the joint phase (those feed the sub updates)
    split: dict[str, float]  # fraction of the loop's wall time per part
    ms_per_update: dict[str, float]


def loop_rate(task: str, seconds: float, min_iterations: int, learner: str = LEARNER,
              iterations: int | None = None) -> LoopResult:
    """``MetaTrainer(RunConfig(task=task, master=learner, sub=learner)).train()`` from scratch, stopped after
    ``seconds`` (and at least ``min_iterations`` meta-iterations), or after exactly ``iterations``, through
    its ``on_iteration`` hook. The seed is fixed, so a second loop of at most the first one's iterations
    meets only the array shapes the first one met (what ``--warm`` uses)."""
    trainer = MetaTrainer(RunConfig(task=task, total_steps=10**12, master=learner, sub=learner))
    phases: list[str] = []
    start = time.perf_counter()

    def on_iteration(rows: list[dict[str, Any]]) -> None:
        phases.extend(r["phase"] for r in rows)
        if iterations is not None:
            if trainer.iteration >= iterations:
                raise _Enough
        elif time.perf_counter() - start >= seconds and trainer.iteration >= min_iterations:
            raise _Enough

    with timed_loop_parts((learner,)) as (times, calls), contextlib.redirect_stderr(io.StringIO()):  # no progress lines
        start = time.perf_counter()
        try:
            trainer.train(on_iteration)
        except _Enough:
            pass
        elapsed = time.perf_counter() - start
    trainer.close()
    parts = {k: times.get(k, 0.0) for k in ("rollouts", "master updates", "sub updates", "views")}
    parts["other"] = elapsed - sum(parts.values())
    per_call = {k: 1e3 * times[k] / calls[k] for k in ("master updates", "sub updates") if calls.get(k)}  # per learner
    return LoopResult(Rate(trainer.env_steps, elapsed), trainer.iteration, phases.count("joint") / len(phases),
                      {k: v / elapsed for k, v in parts.items()}, per_call)


# ---------------------------------------------------------------------------------------------- Stable-Baselines3

def sb3_rate(tasks, seconds: float) -> Rate | str:
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv
    except ImportError:
        return "not installed (pip install 'mlsh[bench]' or stable-baselines3)"
    import mlsh_envs  # noqa: F401  (registers the env ids)

    d = tasks.defaults
    E = d.envs_per_group
    n_steps = d.rollout_steps // E

    per_rollout = n_steps * E
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the truncated last minibatch (2000 is not a multiple of 64)
        vec = DummyVecEnv([lambda: gym.make(tasks.env_id) for _ in range(E)])
        ppo = PPO("MlpPolicy", vec, n_steps=n_steps, batch_size=64, n_epochs=10, device="cpu", seed=0, verbose=0,
                  policy_kwargs={"net_arch": [64, 64]})

        def more() -> int:  # two more rollouts and their updates, continuing the same run
            before = ppo.num_timesteps
            ppo.learn(total_timesteps=2 * per_rollout, reset_num_timesteps=False)
            return ppo.num_timesteps - before

        return repeat_for(more, seconds)


# ---------------------------------------------------------------------------------------------- the table

def fmt_rate(r: Rate | str) -> str:
    return r if isinstance(r, str) else f"{r.per_second:>10,.0f}/s ({r.steps:,} steps, {r.seconds:.1f} s)"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small budgets: a smoke check, under a minute")
    parser.add_argument("--seconds", type=float, default=None, help="target seconds per measurement (default 10, "
                                                                     "--quick 1.5)")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--learners", nargs="+", default=["ppo-torch", "ppo-jax"],
                        help="the learner(s) of the training loop, at both levels, one loop each")
    parser.add_argument("--no-sb3", action="store_true", help="skip the Stable-Baselines3 baseline")
    parser.add_argument("--rollout-only", action="store_true",
                        help="only raw env and hierarchical rollout (e.g. --tasks ant_twowalk: the 3D tasks' check)")
    parser.add_argument("--acting-bound", action="store_true",
                        help="also time the rollout with acting that costs nothing (a fixed action): the most "
                             "rollout/raw that any acting could reach, and what acting costs per step now")
    parser.add_argument("--warm", action="store_true",
                        help="time each training loop a second time, over the first pass's iterations: the rate "
                             "once every shape is compiled (ppo-jax's steady state; the first pass's is printed too)")
    args = parser.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (1.5 if args.quick else 10.0)
    torch.set_num_threads(1)

    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"mlsh speed benchmark: {'quick' if args.quick else 'full'} mode, ~{seconds:g} s per measurement; "
          f"torch {torch.__version__} with 1 intra-op thread for ours and SB3 (torch.set_num_threads(1)); "
          f"process may use {affinity} of {os.cpu_count()} cores")
    rows = []
    begin = time.perf_counter()
    for name in args.tasks:
        tasks = registry.load_task(name)()
        d = tasks.defaults
        loop = preset_settings(d, "default")  # what the training loop runs (the task's default preset)
        print(f"\n== {name}: E={d.envs_per_group} envs per group, D={d.rollout_steps}, N={d.macro_duration}, "
              f"K={d.num_subs}, W={loop['warmup']}, U={loop['joint']}, G={RunConfig.groups} groups", flush=True)
        raw = raw_rate(tasks, seconds)
        print(f"  raw vector env (random actions)       {fmt_rate(raw)}", flush=True)
        roll = rollout_rate(tasks, seconds)
        target = 0.8 if name.startswith(("ant_", "humanoid_")) else 0.5  # the physics dominates a 3D step
        print(f"  hierarchical rollout (no updates)     {fmt_rate(roll)}   "
              f"rollout/raw {roll.per_second / raw.per_second:.2f} (target >= {target})", flush=True)
        if args.acting_bound:
            free = rollout_rate(tasks, seconds, free=True)
            rows_per_step = GROUPS * d.envs_per_group
            acting_ms = 1e3 * rows_per_step * (1 / roll.per_second - 1 / free.per_second)
            print(f"  rollout, acting free (the bound)      {fmt_rate(free)}   "
                  f"rollout/raw {free.per_second / raw.per_second:.2f}; acting {acting_ms:.3f} ms per step of the "
                  f"{rows_per_step} envs, the env {1e3 * rows_per_step / raw.per_second:.3f} ms", flush=True)
        if args.rollout_only:
            continue
        loops = {}
        for learner in args.learners:
            loop = loop_rate(name, seconds, 2 if args.quick else d.warmup + d.joint, learner)
            if args.warm:
                print(f"  training loop, {learner:<9} first pass  {fmt_rate(loop.rate)}   {loop.iterations} "
                      "meta-iterations, compiles included", flush=True)
                loop = loop_rate(name, seconds, 0, learner, iterations=loop.iterations)
            loops[learner] = loop
            label = "(warm) " if args.warm else "(train)"
            print(f"  training loop, {learner:<9} {label}   {fmt_rate(loop.rate)}   {loop.iterations} "
                  f"meta-iterations, {100 * loop.joint_share:.0f}% of group-iterations in the joint phase", flush=True)
            print("    time split: " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in loop.split.items())
                  + "; per learner update: "
                  + ", ".join(f"{k.split()[0]} {v:.1f} ms" for k, v in loop.ms_per_update.items()), flush=True)
        sb3 = "skipped (--no-sb3)" if args.no_sb3 else sb3_rate(tasks, seconds)
        print(f"  SB3 PPO learn (same batch settings)   {fmt_rate(sb3)}", flush=True)
        if isinstance(sb3, Rate):
            for learner, loop in loops.items():
                print(f"    loop/SB3 with {learner}: {loop.rate.per_second / sb3.per_second:.1f}x", flush=True)
        for learner, loop in loops.items():
            rows.append((name, learner, raw, roll, loop, sb3))

    if args.rollout_only:
        print(f"\ntotal {time.perf_counter() - begin:.0f} s")
        return
    print("\n| task | learner | raw env steps/s | rollout steps/s | rollout/raw | loop steps/s | SB3 PPO steps/s "
          "| loop/SB3 | loop time: rollouts / master upd / sub upd / views / other |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, learner, raw, roll, loop, sb3 in rows:
        sb3_s = f"{sb3.per_second:,.0f}" if isinstance(sb3, Rate) else "n/a"
        ratio = f"{loop.rate.per_second / sb3.per_second:.1f}x" if isinstance(sb3, Rate) else "n/a"
        shares = " / ".join(f"{100 * loop.split[k]:.0f}%" for k in ("rollouts", "master updates", "sub updates",
                                                                      "views", "other"))
        print(f"| {name} | {learner}{' (warm)' if args.warm else ''} | {raw.per_second:,.0f} | {roll.per_second:,.0f} "
              f"| {roll.per_second / raw.per_second:.2f} | {loop.rate.per_second:,.0f} | {sb3_s} | {ratio} "
              f"| {shares} |")
    print(f"\ntotal {time.perf_counter() - begin:.0f} s; torch threads at the end: {torch.get_num_threads()}")
    for name, _, *_, sb3 in rows[::max(1, len(args.learners))]:
        if isinstance(sb3, str):
            print(f"SB3 for {name}: {sb3}")


if __name__ == "__main__":
    main()
