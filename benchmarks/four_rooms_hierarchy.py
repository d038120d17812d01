"""Uniform-goal Four Rooms (``four_rooms_uniform``) with a mixed hierarchy: a DQN master over ES
sub-policies, against baselines. Prints a table. (The paper's Four Rooms, ``four_rooms``, is
``python benchmarks/paper.py four_rooms``.)

Meta-trains ``--master dqn --sub es`` (and ``--master ppo-torch --sub ppo-torch``) with the paper's Four
Rooms settings (K=4, N=25, W=20, U=30, D=2000, G=8 groups of 20 envs), then on 20 unseen goals with φ
frozen trains a fresh master for W iterations (mlsh_core.evaluation) and prints its return curve beside
(a) a master that picks sub-policies at random (over the same φ) and (b) a single flat PPO policy
from scratch given the same env steps on each goal. Diagnostic rows: the other master (ppo-torch on the
ES φ, dqn on the PPO φ) on the same frozen φ, and the DQN master on the ES φ at its initialisation
(what meta-training added). ``--es-fitness episode`` also trains the DQN+ES
hierarchy with the alternative ES fitness.

    taskset -c 0 python benchmarks/four_rooms_hierarchy.py --total-steps 5000000 --es-fitness segment episode

Measured (seed 0, 5M steps, about 16 min on one shared core): mean return over the 20 iterations, DQN+ES
2.92 (segment) / 1.86 (episode), random master on that φ 0.71, DQN on untrained ES φ 2.05, ppo-torch
hierarchy 3.78, flat PPO 17.82; oracle 46.41.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from mlsh_learners.baseline_masters import RandomChoice
from mlsh_tools.flat import fine_tune_curves
from mlsh_core.evaluation import evaluate
from mlsh_core.trainer import MetaTrainer, RunConfig

EVAL_TASKS, EVAL_SEED = 20, 12345
FLAT_CONFIG = {"policy_init_gain": 0.01}  # PPO's standard near-uniform start for a flat policy


def train_and_eval(master: str, sub: str, total_steps: int, seed: int, sub_opts: dict,
                   other_master: str | None = None) -> dict:
    """Meta-train (``total_steps`` 0: φ at its initialisation), then evaluate the fresh ``master``, a random
    master and, if given, ``other_master`` on the same frozen φ."""
    start = time.time()
    trainer = MetaTrainer(RunConfig(task="four_rooms_uniform", master=master, sub=sub, total_steps=max(total_steps, 1),
                                    seed=seed, sub_opts=sub_opts))
    if total_steps > 0:
        trainer.train()
    out = {"train_s": time.time() - start, "train_steps": trainer.env_steps}
    start = time.time()
    out["curve"] = evaluate(trainer, EVAL_TASKS, trainer.cfg.warmup, EVAL_SEED).mean
    out["eval_s"] = time.time() - start
    if other_master is not None:  # the other master on the same φ: is the master or φ the bottleneck?
        from mlsh_core import registry

        trainer.master_cls = registry.load_learner(other_master)
        start = time.time()
        out["other_curve"] = evaluate(trainer, EVAL_TASKS, trainer.cfg.warmup, EVAL_SEED).mean
        out["other_s"] = time.time() - start
    trainer.master_cls = RandomChoice  # (a): the same φ under a master that picks at random
    start = time.time()
    out["random_curve"] = evaluate(trainer, EVAL_TASKS, trainer.cfg.warmup, EVAL_SEED).mean
    out["random_s"] = time.time() - start
    out["eval_steps"] = EVAL_TASKS * trainer.cfg.warmup * trainer.cfg.rollout_steps
    trainer.close()
    return out


def flat_from_scratch(iterations: int, seed: int) -> dict:
    """(b): a PPO policy from scratch on each unseen goal, W iterations of D steps (the fresh master's budget)."""
    from mlsh_learners.ppo_torch import PPOTorch
    from mlsh_envs.four_rooms import FourRoomsUniformTasks as FourRoomsTasks

    tasks = FourRoomsTasks()
    d = tasks.defaults
    rng = np.random.default_rng(EVAL_SEED)
    goals = [tasks.sample(rng) for _ in range(EVAL_TASKS)]
    start = time.time()
    curves = fine_tune_curves(tasks, PPOTorch, goals, iterations, envs=d.envs_per_group, rollout_steps=d.rollout_steps,
                              config=FLAT_CONFIG, seeds=[seed * 1000 + i for i in range(len(goals))])
    return {"curve": np.mean(curves, axis=0), "eval_s": time.time() - start}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--total-steps", type=int, default=4_000_000, help="meta-training env steps per hierarchy")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--es-fitness", choices=("segment", "episode"), nargs="+", default=["segment"])
    p.add_argument("--skip-ppo", action="store_true", help="leave out the ppo-torch/ppo-torch hierarchy")
    a = p.parse_args()
    import torch

    torch.set_num_threads(1)
    from mlsh_envs.four_rooms import FourRoomsUniformTasks as FourRoomsTasks

    W, oracle = FourRoomsTasks.defaults.warmup, FourRoomsTasks().oracle_return()
    rows: dict[str, dict] = {}
    for fitness in a.es_fitness:
        r = train_and_eval("dqn", "es", a.total_steps, a.seed, {"fitness": fitness}, other_master="ppo-torch")
        rows[f"dqn+es ({fitness})"] = r
        rows[f"(a) random master, es ({fitness}) φ"] = {"curve": r["random_curve"], "eval_s": r["random_s"]}
        rows[f"ppo master, es ({fitness}) φ"] = {"curve": r["other_curve"], "eval_s": r["other_s"]}
    r = train_and_eval("dqn", "es", 0, a.seed, {})  # what ES added: the same master on φ at its initialisation
    rows["dqn, untrained es φ"] = r
    rows["(a) random master, untrained es φ"] = {"curve": r["random_curve"], "eval_s": r["random_s"]}
    if not a.skip_ppo:
        r = train_and_eval("ppo-torch", "ppo-torch", a.total_steps, a.seed, {}, other_master="dqn")
        rows["(c) ppo-torch+ppo-torch"] = r
        rows["(a) random master, ppo φ"] = {"curve": r["random_curve"], "eval_s": r["random_s"]}
        rows["dqn master, ppo φ"] = {"curve": r["other_curve"], "eval_s": r["other_s"]}
    rows["(b) flat PPO from scratch"] = flat_from_scratch(W, a.seed)

    print(f"Uniform-goal Four Rooms, seed {a.seed}: meta-training {a.total_steps} env steps per hierarchy "
          "(paper settings "
          f"K=4 N=25 W=20 U=30 D=2000 G=8 E=20); eval: {EVAL_TASKS} unseen goals (seed {EVAL_SEED}), φ frozen, "
          f"a fresh master (or flat policy) trained {W} iterations x 2000 steps = {W * 2000} env steps per goal; "
          f"oracle {oracle:.2f}")
    names = list(rows)
    labels = [f"[{i}]" for i in range(len(names))]  # wide names: a legend, short column labels
    for label, n in zip(labels, names):
        print(f"  {label} {n}")
    print(f"{'iter':>4} " + " ".join(f"{lab:>6}" for lab in labels))
    for i in range(W):
        print(f"{i:>4} " + " ".join(f"{rows[n]['curve'][i]:>6.2f}" for n in names))
    print(f"{'mean':>4} " + " ".join(f"{rows[n]['curve'].mean():>6.2f}" for n in names))
    print(f"{'/orc':>4} " + " ".join(f"{rows[n]['curve'].mean() / oracle:>6.3f}" for n in names))
    for n in names:
        r = rows[n]
        extra = (f"train {r['train_steps']} env steps in {r['train_s']:.0f} s; " if "train_s" in r else "")
        print(f"  {n}: {extra}eval {EVAL_TASKS * W * 2000} env steps in {r['eval_s']:.0f} s")


if __name__ == "__main__":
    main()
