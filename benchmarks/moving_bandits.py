"""Moving Bandits: does MLSH reproduce the paper where the original code did not? Prints a table.

Per seed: meta-train; probe the sub-policies (force each for whole episodes: how often do its macro
steps end nearer goal 1 than goal 2); on 20 unseen tasks with φ frozen, train a fresh master for 9
iterations and score its return against the oracle (mean over the 9 iterations, and the 9th). The
baselines get the same budgets: a single PPO policy from scratch on each unseen task (9 iterations),
and a shared PPO policy trained on the whole distribution with MLSH's training steps, then fine-tuned
9 iterations on each unseen task.

    python benchmarks/moving_bandits.py --seeds 0 1 2 3 4 [--jobs 2]
"""
from __future__ import annotations

import argparse
import copy
import json
import multiprocessing as mp
import time

import numpy as np

from mlsh_learners.baseline_masters import FixedChoice
from mlsh_tools.flat import FlatPolicy
from mlsh_core.evaluation import evaluate
from mlsh_core.learner import LearnerContext
from mlsh_core.rollout import collect_rollout
from mlsh_core.trainer import MetaTrainer, RunConfig
from mlsh_core.views import master_view

EVAL_TASKS, EVAL_ITERS, EVAL_SEED = 20, 9, 12345


def probe(trainer: MetaTrainer, episodes_per_env: int = 2) -> list[float]:
    """For each sub-policy forced for whole episodes: fraction of its macro steps ending nearer goal 1."""
    out = []
    env = trainer.tasks.make_vec(trainer.cfg.envs_per_group)
    ctx = LearnerContext("master", 0, env.num_envs, trainer.cfg.macro_duration, 0, 0, 0)
    for k in range(trainer.cfg.num_subs):
        master = FixedChoice(env.single_observation_space, trainer.master_space, ctx, {"choice": k}, 0)
        r = collect_rollout(env, master, trainer.subs, task=0, steps=50 * episodes_per_env,
                            macro_duration=trainer.cfg.macro_duration, rng=np.random.default_rng(k),
                            env_ids=np.arange(env.num_envs))
        nxt = master_view(r).next_obs
        d1 = np.linalg.norm(nxt[:, 0:2] - nxt[:, 2:4], axis=1)
        d2 = np.linalg.norm(nxt[:, 0:2] - nxt[:, 4:6], axis=1)
        out.append(float((d1 < d2).mean()))
    env.close()
    return out


# A flat policy gets PPO's standard near-uniform start; the gain of 1 that sub-policies get by default
# is there to make K sub-policies distinct, and measured here it lowers a from-scratch policy's return.
FLAT_CONFIG = {"policy_init_gain": 0.01}


def flat_baselines(trainer: MetaTrainer, train_steps: int, seed: int) -> dict[str, float]:
    """Single policy from scratch per unseen task, and a shared policy fine-tuned per unseen task."""
    from mlsh_learners.ppo_torch import PPOTorch

    cfg, tasks = trainer.cfg, trainer.tasks
    oracle = tasks.oracle_return()
    shared = FlatPolicy(tasks, PPOTorch, envs=cfg.envs_per_group, rollout_steps=cfg.rollout_steps,
                        config=FLAT_CONFIG, seed=seed, groups=cfg.groups)
    shared.train_shared(max(1, train_steps // (cfg.rollout_steps * cfg.groups)))
    rng = np.random.default_rng(EVAL_SEED)
    eval_tasks = [tasks.sample(rng) for _ in range(EVAL_TASKS)]
    scratch, tuned = [], []
    for i, task in enumerate(eval_tasks):
        single = FlatPolicy(tasks, PPOTorch, envs=cfg.envs_per_group, rollout_steps=cfg.rollout_steps,
                            config=FLAT_CONFIG, seed=seed * 1000 + i)
        scratch.append([single.iteration([task])[0] for _ in range(EVAL_ITERS)])
        single.close()
        fine = copy.copy(shared)
        fine.policy = PPOTorch(shared.policy.observation_space, shared.policy.action_space, shared.policy.context,
                               FLAT_CONFIG, 0)
        fine.policy.load_state(shared.policy.state())
        tuned.append([fine.iteration([task])[0] for _ in range(EVAL_ITERS)])
    shared.close()
    s, t = np.asarray(scratch), np.asarray(tuned)
    return {"single_mean": s.mean() / oracle, "single_last": s[:, -1].mean() / oracle,
            "shared_mean": t.mean() / oracle, "shared_last": t[:, -1].mean() / oracle}


def run_seed(job: tuple[int, dict, bool]) -> dict:
    seed, opts, baselines = job
    import torch

    torch.set_num_threads(1)
    start = time.time()
    trainer = MetaTrainer(RunConfig(seed=seed, **opts))
    trainer.train()
    train_time = time.time() - start
    row = {"seed": seed, "env_steps": trainer.env_steps, "train_s": train_time, "probe": probe(trainer)}
    res = evaluate(trainer, EVAL_TASKS, EVAL_ITERS, EVAL_SEED)
    summary = res.summary()
    row.update(mlsh_mean=summary["lifetime_fraction"], mlsh_last=summary["final_fraction"],
               mlsh_min_task=summary["lifetime_fraction_min"], eval_s=time.time() - start - train_time)
    if baselines:
        row.update(flat_baselines(trainer, trainer.env_steps, seed))
    row["total_s"] = time.time() - start
    trainer.close()
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--jobs", type=int, default=2, help="seeds run in parallel processes (one core each)")
    p.add_argument("--total-steps", type=int, default=2_000_000)
    p.add_argument("--warmup", type=int, default=9)
    p.add_argument("--groups", type=int, default=8)
    p.add_argument("--master", default="ppo-torch", help="learner of the masters (e.g. ppo-jax)")
    p.add_argument("--sub", default="ppo-torch", help="learner of the sub-policies (e.g. ppo-jax)")
    p.add_argument("--master-opt", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--sub-opt", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--no-stagger", action="store_true")
    p.add_argument("--random-choice-prob", type=float, default=RunConfig.random_choice_prob)
    p.add_argument("--skip-baselines", action="store_true")
    p.add_argument("--json", help="also write the rows here")
    a = p.parse_args()
    from mlsh_core.cli import key_values

    opts = dict(task="moving_bandits", master=a.master, sub=a.sub, total_steps=a.total_steps, warmup=a.warmup,
                groups=a.groups, stagger=not a.no_stagger, random_choice_prob=a.random_choice_prob,
                master_opts=key_values(a.master_opt, "--master-opt"), sub_opts=key_values(a.sub_opt, "--sub-opt"))
    with mp.get_context("spawn").Pool(a.jobs) as pool:
        rows = pool.map(run_seed, [(s, opts, not a.skip_baselines) for s in a.seeds])
        pool.close()  # let the workers exit on their own (terminate() at the end of `with` broke their pipes)
        pool.join()
    print(f"Moving Bandits, MLSH: {json.dumps({k: v for k, v in opts.items() if k != 'task'})}")
    print(f"eval: {EVAL_TASKS} unseen tasks, fresh master {EVAL_ITERS} iterations, φ frozen; "
          "returns as a fraction of the oracle")
    head = (f"{'seed':>4} {'steps':>9} {'train s':>8} {'probe sub0/sub1':>16} {'MLSH mean':>9} {'MLSH 9th':>8} "
            f"{'worst task':>10} {'single mean':>11} {'shared mean':>11} {'shared 9th':>10} {'total s':>8}")
    print(head)
    for r in rows:
        pr = "/".join(f"{x:.2f}" for x in r["probe"])
        print(f"{r['seed']:>4} {r['env_steps']:>9} {r['train_s']:>8.1f} {pr:>16} {r['mlsh_mean']:>9.3f} "
              f"{r['mlsh_last']:>8.3f} {r['mlsh_min_task']:>10.3f} {r.get('single_mean', float('nan')):>11.3f} "
              f"{r.get('shared_mean', float('nan')):>11.3f} {r.get('shared_last', float('nan')):>10.3f} "
              f"{r['total_s']:>8.1f}")
    hits = sum(r["mlsh_mean"] >= 0.85 for r in rows)
    print(f"MLSH mean over {EVAL_ITERS} iterations >= 0.85 of the oracle on {hits} of {len(rows)} seeds")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
