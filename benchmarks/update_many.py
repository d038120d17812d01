"""Learners updated one by one (``update``) against all in one call (``update_many``). Prints a table.

The shapes of the training loop on Moving Bandits: 8 masters (Discrete(2), minibatch 64, 10 epochs) on
views of ~200-260 rows, and 2 sub-policies (15 minibatches, 10 epochs) on views of ~2000-4000 rows
(the trainer stacks only the sub-policies; masters stay one by one). Every case is measured in
CPU seconds of this process (``time.process_time``, the median over repeats after a warm-up, so jax's
compiles are left out), which a shared machine disturbs less than wall time; loop and batch run
one after the other in the same process. For ppo-jax the batched update is ``update_vmapped`` (its
``update_many`` on an accelerator; on the CPU it takes the loop, because of what this measures).

    taskset -c 1 python benchmarks/update_many.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

from mlsh_core import registry
from mlsh_core.learner import Learner, LearnerContext
from mlsh_core.views import View

OBS = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)


def make(name: str, role: str, space: gym.Space, seed: int) -> Learner:
    ctx = LearnerContext(role=role, index=0, num_envs=320, macro_duration=10, warmup=9, joint=1, rollout_steps=2000)
    return registry.load_learner(name)(OBS, space, ctx, {}, seed)


def make_view(learner: Learner, n: int, seed: int) -> View:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 6)).astype(np.float32)
    actions, _ = learner.act(obs, np.zeros(n, np.int64), True)
    ends = np.zeros(n, bool)
    ends[9::10] = ends[-1] = True
    return View(obs=obs, actions=actions, rewards=rng.random(n).astype(np.float32), next_obs=np.roll(obs, -1, 0),
                terminated=ends & (rng.random(n) < 0.3), ends=ends, durations=np.ones(n, np.int64),
                env_ids=np.zeros(n, np.int64))


def cpu(fn, repeats: int) -> float:
    fn()  # warm-up (jax compiles here)
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--learners", nargs="+", default=["ppo-torch", "ppo-jax"])
    args = parser.parse_args()
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass
    print("| learner | case | loop CPU s | one call CPU s | speedup |\n|---|---|---|---|---|")
    for name in args.learners:
        cls = registry.load_learner(name)
        for label, role, space, sizes in (("8 masters, update", "master", gym.spaces.Discrete(2),
                                           (200, 210, 220, 230, 240, 250, 260, 200)),
                                          ("2 sub-policies, update", "sub", gym.spaces.Discrete(5), (3000, 2200))):
            learners = [make(name, role, space, s) for s in range(len(sizes))]
            views = [make_view(lr, n, i) for i, (lr, n) in enumerate(zip(learners, sizes))]
            loop = cpu(lambda: [lr.update(v) for lr, v in zip(learners, views)], args.repeats)
            # ppo-jax's update_many is the loop on the CPU (measured here): time its vmapped path itself
            together = getattr(cls, "update_vmapped", cls.update_many)
            many = cpu(lambda: together(learners, views), args.repeats)
            print(f"| {name} | {label} | {loop:.3f} | {many:.3f} | {loop / many:.1f}x |", flush=True)


if __name__ == "__main__":
    main()
