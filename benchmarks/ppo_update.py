"""One PPO update and the act function, ppo-torch against ppo-jax, at the paper's sizes. Prints a table.

Update: D=2000 rows, 10 epochs, minibatches of 64 (31 per epoch), 2x64 tanh networks; a Moving
Bandits-like sub-policy (6 observations, Discrete(5)) and an Ant-like one (27 observations, Box(8)).
The time is the whole ``update(view)`` call (pre-pass, GAE, all minibatch steps), median over repeats
after a warm-up; jax's first call (trace + compile + run) is reported apart. Act: ``act`` latency at
batch 1, E=8, 128, 256 and 2048, and for jax the two paths it chooses between (numpy forward, jitted call), which
is how ``_NUMPY_MAX_ROWS`` was chosen.

    taskset -c 1 python benchmarks/ppo_update.py [--repeats 7]
"""
from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from mlsh_core.learner import LearnerContext
from mlsh_core.views import View

CASES = {"6 obs, Discrete(5)": (6, gym.spaces.Discrete(5)),
         "27 obs, Box(8)": (27, gym.spaces.Box(-1, 1, (8,), np.float32))}
CONFIG = {"minibatch_size": 64, "epochs": 10, "hidden_sizes": (64, 64)}
ROWS = 2000


def make(cls, obs_dim: int, space: gym.Space, seed: int = 0):
    ctx = LearnerContext(role="sub", index=0, num_envs=8, macro_duration=10, warmup=9, joint=1, rollout_steps=ROWS)
    return cls(gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32), space, ctx, dict(CONFIG), seed)


def make_view(learner, obs_dim: int, n: int = ROWS) -> View:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    actions, _ = learner.act(obs, np.zeros(n, np.int64), True)
    ends = np.zeros(n, bool)
    ends[49::50] = ends[-1] = True
    return View(obs=obs, actions=actions, rewards=rng.random(n).astype(np.float32), next_obs=np.roll(obs, -1, 0),
                terminated=np.zeros(n, bool), ends=ends, durations=np.ones(n, np.int64), env_ids=np.zeros(n, np.int64))


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def act_latency(fn, repeats: int = 200) -> float:
    fn()  # warm-up (and the compile for a new jax shape)
    return median_time(fn, repeats) * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=7, help="timed updates per backend and case (after one warm-up)")
    a = p.parse_args()
    import torch

    from mlsh_learners.ppo_jax import PPOJax, _act_forward, _pad
    from mlsh_learners.ppo_torch import PPOTorch

    from mlsh_backends.jax import bucket
    torch.set_num_threads(1)
    print(f"one update of {ROWS} rows, {CONFIG['epochs']} epochs, minibatch {CONFIG['minibatch_size']}, "
          f"hidden {CONFIG['hidden_sizes']}; median of {a.repeats} after a warm-up (seconds)")
    print(f"{'case':<20} {'torch':>8} {'jax':>8} {'speedup':>8} {'jax 1st call':>12}")
    learners = {}
    for name, (obs_dim, space) in CASES.items():
        t, j = make(PPOTorch, obs_dim, space), make(PPOJax, obs_dim, space)
        j.load_parameters(t.parameters())
        view = make_view(t, obs_dim)
        start = time.perf_counter()
        j.update(view)
        first = time.perf_counter() - start
        t.update(view)
        jax_s, torch_s = median_time(lambda: j.update(view), a.repeats), median_time(lambda: t.update(view), a.repeats)
        print(f"{name:<20} {torch_s:>8.3f} {jax_s:>8.3f} {torch_s / jax_s:>7.2f}x {first:>12.2f}")
        learners[name] = (t, j, obs_dim)

    print("\nact latency (µs, median): the learner's act, and jax's two forward paths without sampling")
    print(f"{'case':<20} {'batch':>6} {'torch act':>10} {'jax act':>9} {'jax numpy fwd':>14} {'jax jit fwd':>12}")
    for name, (t, j, obs_dim) in learners.items():
        for n in (1, 8, 128, 256, 2048):
            obs = np.random.default_rng(1).normal(size=(n, obs_dim)).astype(np.float32)
            ids = np.arange(n)
            x = j.normalize(obs)
            padded = _pad(x, bucket(n))

            def jit_forward():
                head, value = _act_forward(j._params, padded, j._hp)
                return np.asarray(head), np.asarray(value)

            def numpy_forward():
                from mlsh_backends.jax import numpy_mlp_forward
                layers = j._np_stacked if n <= 16 else None
                if layers is not None:
                    return numpy_mlp_forward(layers, x)
                return numpy_mlp_forward(j._np_policy, x), numpy_mlp_forward(j._np_value, x)

            print(f"{name:<20} {n:>6} {act_latency(lambda: t.act(obs, ids, True)):>10.1f} "
                  f"{act_latency(lambda: j.act(obs, ids, True)):>9.1f} {act_latency(numpy_forward):>14.1f} "
                  f"{act_latency(jit_forward):>12.1f}")


if __name__ == "__main__":
    main()
