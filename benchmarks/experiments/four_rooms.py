"""Four Rooms as the paper ran it: MLSH against PPO from scratch, Option-Critic against Actor-Critic.

The task (``four_rooms``): start in the east hallway (cell 62), goal drawn from {68, 80, 90, 103},
reward 1 on every step in the goal, 100 steps, N=25, K=4, W=20, U=30. Per seed:

1. MLSH (ppo-torch master and sub-policies, the task's defaults) meta-trains φ on the goal distribution
   for ``--total-steps`` env steps; so does ``--master dqn --sub es`` (the same defaults).
2. Fine-tuning: with four goals in the set, "unseen" means a fresh master per goal with φ frozen: each
   goal once, W=20 iterations of D=2000 steps (40k env steps per goal). The same frozen φ under a
   master that picks at random gives the floor; the exact optimal-master ceiling of φ
   (``mlsh_envs.four_rooms.four_rooms_ceiling``, dynamic programming over (cell, decision time)) the roof.
3. PPO from scratch: a flat ppo-torch policy per goal with the same 20 x 2000 steps.
4. Option-Critic (4 options) and Actor-Critic, tabular (``benchmarks/baselines``): pretrained on the
   goal distribution for the same ``--total-steps`` (a new goal every 2000 steps, dealt from the set),
   then a copy fine-tuned on each goal for the same 20 x 2000 steps.

``--uniform-seeds`` also runs ``four_rooms_uniform`` (start 45, goal uniform over 103 cells; MLSH,
flat PPO, the ceiling of φ) at the default N=25 and at ``--uniform-n`` (a shorter macro step).
Each seed's results are kept in OUT/seedS.json (a rerun loads them; ``--fresh`` recomputes).

    python benchmarks/paper.py four_rooms --seeds 0 1 2 3 4 --uniform-seeds 0 1
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # tiny matrices: threads only cost
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from experiments.common import markdown_table, mean_std, plot_curves, run_seeds  # noqa: E402

FLAT_CONFIG = {"policy_init_gain": 0.01}  # PPO's standard near-uniform start for a flat policy
UNIFORM_GOALS, UNIFORM_GOAL_SEED = 4, 12345
ROOT = Path(__file__).resolve().parents[2]


def _each_goal(base, goals: list[int]):
    """``base``'s distribution, but dealing ``goals`` in order (fine-tuning then sees each goal exactly once)."""
    class EachGoal(type(base)):
        def sample(self, rng):
            self._i = getattr(self, "_i", -1) + 1
            return goals[self._i % len(goals)]

    return EachGoal(**base.env_kwargs)


def _timed(label: str, fn, *args, **kwargs):
    start = time.time()
    out = fn(*args, **kwargs)
    print(f"  {label}: {time.time() - start:.0f} s", file=sys.stderr, flush=True)
    return out


def mlsh_run(task: str, master: str, sub: str, seed: int, total_steps: int | None, goals: list[int],
             random_master: bool = True, **overrides) -> dict:
    """Meta-train, then fine-tune a fresh master per goal (φ frozen), a random master on the same φ, and the
    exact optimal-master ceiling of φ per goal."""
    from mlsh_learners.baseline_masters import RandomChoice
    from mlsh_core.evaluation import evaluate
    from mlsh_core.trainer import MetaTrainer, RunConfig
    from mlsh_envs.four_rooms import four_rooms_ceiling

    trainer = MetaTrainer(RunConfig(task=task, master=master, sub=sub, total_steps=total_steps, seed=seed,
                                    **overrides))
    train_curve: list[float] = []
    start = time.time()
    trainer.train(on_iteration=lambda rows: train_curve.append(
        float(np.nanmean([r["episode_return_mean"] for r in rows]))))
    out = {"train_s": time.time() - start, "train_steps": trainer.env_steps, "train_curve": train_curve}
    cfg = trainer.cfg
    tasks = _each_goal(trainer.tasks, goals)
    out["curve"] = evaluate(trainer, len(goals), cfg.warmup, seed=12345, tasks=tasks).returns.mean(0).tolist()
    if random_master:
        trainer.master_cls = RandomChoice
        tasks = _each_goal(trainer.tasks, goals)
        random_eval = evaluate(trainer, len(goals), cfg.warmup, seed=12345, tasks=tasks)
        out["random_curve"] = random_eval.returns.mean(0).tolist()
    out["ceiling_per_goal"] = four_rooms_ceiling(trainer.subs, goals, start=trainer.tasks.start,
                                                 macro_duration=cfg.macro_duration,
                                                 episode_length=trainer.tasks.defaults.episode_length).tolist()
    out["ceiling"] = float(np.mean(out["ceiling_per_goal"]))
    out["finetune_steps_per_goal"] = cfg.warmup * cfg.rollout_steps
    trainer.close()
    return out


def budget_sweep(seed: int, budgets: list[int]) -> list[dict]:
    """MLSH (ppo-torch at both levels) meta-trained in stages to each of ``budgets`` env steps (one run),
    with the fine-tuning curve and the ceiling of φ at each stage: how much the budget bounds the result."""
    from mlsh_core.evaluation import evaluate
    from mlsh_core.trainer import MetaTrainer, RunConfig
    from mlsh_envs.four_rooms import PAPER_GOALS, four_rooms_ceiling

    goals = list(PAPER_GOALS)
    trainer = MetaTrainer(RunConfig(task="four_rooms", seed=seed, total_steps=min(budgets)))
    out = []
    for budget in sorted(budgets):
        trainer.cfg.total_steps = budget
        start = time.time()
        trainer.train()
        curve = evaluate(trainer, len(goals), trainer.cfg.warmup, seed=12345,
                         tasks=_each_goal(trainer.tasks, goals)).returns.mean(0)
        ceiling = four_rooms_ceiling(trainer.subs, goals)
        out.append({"steps": trainer.env_steps, "curve": curve.tolist(), "ceiling_per_goal": ceiling.tolist(),
                    "train_s": time.time() - start})
        print(f"  seed {seed}, {trainer.env_steps:,} steps: fine-tuning mean {curve.mean():.2f}, ceiling "
              f"{ceiling.mean():.2f} (per goal {np.round(ceiling, 1).tolist()})", file=sys.stderr, flush=True)
    trainer.close()
    return out


def flat_ppo(task: str, seed: int, goals: list[int], iterations: int) -> list[float]:
    """A flat ppo-torch policy from scratch on each goal, ``iterations`` x D steps; the mean curve."""
    from mlsh_core import registry
    from mlsh_tools.flat import fine_tune_curves
    from mlsh_learners.ppo_torch import PPOTorch

    tasks = registry.load_task(task)()
    d = tasks.defaults
    curves = fine_tune_curves(tasks, PPOTorch, goals, iterations, envs=d.envs_per_group, rollout_steps=d.rollout_steps,
                              config=FLAT_CONFIG, seeds=[seed * 1000 + i for i in range(len(goals))])
    return np.mean(curves, axis=0).tolist()


def tabular(agent_cls, seed: int, goals: list[int], pretrain_steps: int, iterations: int, steps: int) -> dict:
    """Pretrain on the goal distribution (a new goal every ``steps`` env steps, dealt from ``goals``), then
    fine-tune a copy on each goal for ``iterations`` x ``steps``; the mean fine-tuning curve."""
    import gymnasium as gym

    import mlsh_envs  # noqa: F401 - registers the env ids
    from baselines.tabular import run

    env = gym.make_vec("mlsh/FourRooms-v0", num_envs=20)
    agent = agent_cls(104, 4, seed=seed)
    rng = np.random.default_rng(seed)
    deck: list[int] = []
    pre = []
    start = time.time()
    for i in range(-(-pretrain_steps // steps)):
        if not deck:
            deck = rng.permutation(goals).tolist()
        pre.append(float(np.mean(run(agent, env, steps, task=int(deck.pop()), seed=seed * 100_000 + i))))
    out = {"train_s": time.time() - start, "train_curve": pre}
    curves = []
    for j, goal in enumerate(goals):
        tuned = copy.deepcopy(agent)
        curves.append([float(np.mean(run(tuned, env, steps, task=int(goal),
                                         seed=seed * 100_000 + 50_000 + 100 * j + i)))
                       for i in range(iterations)])
    out["curve"] = np.mean(curves, axis=0).tolist()
    env.close()
    return out


def run_seed(seed: int, args: argparse.Namespace) -> dict:
    from baselines.actor_critic import ActorCritic
    from baselines.option_critic import OptionCritic
    from mlsh_envs.four_rooms import PAPER_GOALS, FourRoomsTasks

    goals = list(PAPER_GOALS)
    d = FourRoomsTasks.defaults
    total = args.total_steps or d.total_steps
    print(f"seed {seed}", file=sys.stderr, flush=True)
    r = {"seed": seed, "goals": goals, "total_steps": total}
    r["mlsh"] = _timed("mlsh ppo/ppo", mlsh_run, "four_rooms", "ppo-torch", "ppo-torch", seed, total, goals,
                       random_master=False)
    r["dqn_es"] = _timed("mlsh dqn/es", mlsh_run, "four_rooms", "dqn", "es", seed, total, goals)
    r["ppo"] = _timed("ppo from scratch", flat_ppo, "four_rooms", seed, goals, d.warmup)
    r["oc"] = _timed("option-critic", tabular, OptionCritic, seed, goals, total, d.warmup, d.rollout_steps)
    r["ac"] = _timed("actor-critic", tabular, ActorCritic, seed, goals, total, d.warmup, d.rollout_steps)
    return r


def run_uniform_seed(seed: int, args: argparse.Namespace) -> dict:
    from mlsh_envs.four_rooms import FourRoomsUniformTasks

    tasks = FourRoomsUniformTasks()
    rng = np.random.default_rng(UNIFORM_GOAL_SEED)
    goals = [int(tasks.sample(rng)) for _ in range(UNIFORM_GOALS)]
    total = args.total_steps or tasks.defaults.total_steps
    print(f"uniform seed {seed}", file=sys.stderr, flush=True)
    r = {"seed": seed, "goals": goals, "total_steps": total}
    r["mlsh"] = _timed("uniform mlsh N=25", mlsh_run, "four_rooms_uniform", "ppo-torch", "ppo-torch", seed, total,
                       goals, random_master=False)
    r["mlsh_n"] = _timed(f"uniform mlsh N={args.uniform_n}", mlsh_run, "four_rooms_uniform", "ppo-torch",
                         "ppo-torch", seed, total, goals, random_master=False, macro_duration=args.uniform_n)
    r["ppo"] = _timed("uniform ppo from scratch", flat_ppo, "four_rooms_uniform", seed, goals,
                      tasks.defaults.warmup)
    return r


def _seed_job(seed: int, out: Path, args: argparse.Namespace) -> dict:
    return _cached(out / f"seed{seed}.json", run_seed, seed, args)


def _cached(path: Path, fn, seed: int, args: argparse.Namespace) -> dict:
    if path.exists() and not args.fresh:
        return json.loads(path.read_text())
    out = fn(seed, args)
    path.write_text(json.dumps(out))
    return out


def _lifetime(results: list[dict], key: str, curve: str = "curve") -> np.ndarray:
    return np.array([np.mean(r[key][curve]) if isinstance(r[key], dict) else np.mean(r[key]) for r in results])


def report(results: list[dict], uniform: list[dict], args: argparse.Namespace) -> str:
    from mlsh_envs.four_rooms import FourRoomsTasks, FourRoomsUniformTasks

    oracle = FourRoomsTasks().oracle_return()
    total = results[0]["total_steps"]
    lines = [f"Four Rooms (the paper's task): {len(results)} seeds ({', '.join(str(r['seed']) for r in results)}); "
             f"meta-/pre-training {total:,} env steps; fine-tuning on each of the goals {results[0]['goals']}: "
             f"20 iterations x 2000 env steps; return = mean episode return (100 steps) over the 20 fine-tuning "
             f"iterations, mean ± std over seeds; optimal policy {oracle:.1f}.", ""]
    curve = {k: np.array([r[k]["curve"] if isinstance(r[k], dict) else r[k] for r in results])
             for k in ("mlsh", "dqn_es", "ppo", "oc", "ac")}
    rand = {k: np.array([r[k]["random_curve"] for r in results]) for k in ("mlsh", "dqn_es")
            if "random_curve" in results[0][k]}
    ceil = {k: np.array([r[k]["ceiling"] for r in results]) for k in ("mlsh", "dqn_es")}
    rows = []
    names = {"mlsh": "MLSH (ppo-torch master and sub-policies)", "dqn_es": "MLSH (--master dqn --sub es)",
             "ppo": "PPO from scratch", "oc": "Option-Critic (4 options), pretrained", "ac": "Actor-Critic, pretrained"}
    for k in ("mlsh", "dqn_es"):
        life = curve[k].mean(1)
        rows.append([names[k], mean_std(life), mean_std(curve[k][:, -1]), mean_std(ceil[k]), mean_std(life / ceil[k])])
        if k in rand:
            life = rand[k].mean(1)
            rows.append([f"random master on the φ of {names[k]}", mean_std(life), mean_std(rand[k][:, -1]),
                         mean_std(ceil[k]), mean_std(life / ceil[k])])
    for k in ("ppo", "oc", "ac"):
        rows.append([names[k], mean_std(curve[k].mean(1)), mean_std(curve[k][:, -1]), "", ""])
    lines.append(markdown_table(["method", "return (fine-tuning mean)", "return (last iteration)",
                                 "ceiling of φ", "return / ceiling"], rows))
    m, p = curve["mlsh"].mean(1), curve["ppo"].mean(1)
    de, rd = curve["dqn_es"].mean(1), rand["dqn_es"].mean(1)
    lines += ["", "Targets (per seed, then the mean):",
              f"- MLSH / PPO from scratch: {np.round(m / p, 2).tolist()}, "
              f"mean {m.mean() / p.mean():.2f} (target >= 1.5)",
              f"- MLSH / its ceiling: {np.round(m / ceil['mlsh'], 2).tolist()}, mean {(m / ceil['mlsh']).mean():.2f} "
              f"(target >= 0.8)",
              f"- dqn/es / random master on its φ: {np.round(de / rd, 2).tolist()}, mean {de.mean() / rd.mean():.2f} "
              f"(target >= 2); dqn/es / PPO from scratch: mean {de.mean() / p.mean():.2f} (target > 1)",
              f"- Option-Critic / Actor-Critic: mean {curve['oc'].mean(1).mean() / curve['ac'].mean(1).mean():.2f}",
              f"- meta-training return, last 10 iterations (MLSH ppo/ppo): "
              f"{mean_std([np.mean(r['mlsh']['train_curve'][-10:]) for r in results])}; the 10 before: "
              f"{mean_std([np.mean(r['mlsh']['train_curve'][-20:-10]) for r in results])}",
              f"- per-goal ceilings of MLSH's φ (goal order {results[0]['goals']}), mean over seeds: "
              f"{np.round(np.mean([r['mlsh']['ceiling_per_goal'] for r in results], 0), 1).tolist()}",
              f"- wall time per seed: MLSH ppo/ppo {np.mean([r['mlsh']['train_s'] for r in results]):.0f} s, "
              f"dqn/es {np.mean([r['dqn_es']['train_s'] for r in results]):.0f} s of meta-training"]
    figure = Path(args.figure)
    steps = np.arange(1, curve["ppo"].shape[1] + 1) * 2000
    plot_curves({"MLSH": curve["mlsh"], "PPO from scratch": curve["ppo"], "Option-Critic": curve["oc"],
                 "Actor-Critic": curve["ac"], "MLSH (dqn master, es subs)": curve["dqn_es"]}, figure,
                xlabel="fine-tuning env steps on a goal", ylabel="episode return",
                title=f"Four Rooms, fine-tuning on each goal ({len(results)} seeds, "
                      f"{total / 1e6:g}M steps pretraining)",
                x={k: steps for k in ("MLSH", "PPO from scratch", "Option-Critic", "Actor-Critic",
                                      "MLSH (dqn master, es subs)")},
                hlines={f"ceiling of MLSH's φ ({ceil['mlsh'].mean():.1f})": float(ceil["mlsh"].mean()),
                        f"optimal policy ({oracle:.1f})": oracle})
    lines += ["", f"figure: {figure}"]
    if uniform:
        u_oracle = FourRoomsUniformTasks().oracle_return()
        n = args.uniform_n
        lines += ["", f"Four Rooms, uniform goals (four_rooms_uniform): {len(uniform)} seeds; "
                      f"{uniform[0]['total_steps']:,} "
                  f"env steps of meta-training; fine-tuning on {UNIFORM_GOALS} goals drawn with seed "
                  f"{UNIFORM_GOAL_SEED} ({uniform[0]['goals']}), 20 x 2000 steps each; optimal policy over all "
                  f"goals {u_oracle:.1f}.", ""]
        rows = []
        for key, label in (("mlsh", "MLSH, N=25"), ("mlsh_n", f"MLSH, N={n}")):
            c = np.array([r[key]["curve"] for r in uniform])
            ce = np.array([r[key]["ceiling"] for r in uniform])
            rows.append([label, mean_std(c.mean(1)), mean_std(c[:, -1]), mean_std(ce), mean_std(c.mean(1) / ce)])
        c = np.array([r["ppo"] for r in uniform])
        rows.append(["PPO from scratch", mean_std(c.mean(1)), mean_std(c[:, -1]), "", ""])
        lines.append(markdown_table(["method", "return (fine-tuning mean)", "return (last iteration)",
                                     "ceiling of φ", "return / ceiling"], rows))
        lines += ["", "Ceiling of 4 ideal directional sub-policies (always up, down, left, right), mean over all "
                  "103 goals: " + ", ".join(f"N={n} {c:.1f}" for n, c in primitives_ceiling((1, 5, 10, 25)))]
    return "\n".join(lines)


def primitives_ceiling(ns) -> list[tuple[int, float]]:
    """What a master over 4 fixed directional primitives can reach on uniform goals, per macro duration N."""
    from mlsh_envs import four_rooms as fr

    prims = np.stack([np.tile(np.eye(4)[a], (fr.NUM_CELLS, 1)) for a in range(4)])
    reward = np.eye(fr.NUM_CELLS)[list(fr.GOALS)]
    return [(n, float(fr.optimal_master_return(prims, reward, fr.TRANSITIONS, fr.START, n, 100).mean())) for n in ns]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="paper.py four_rooms", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--uniform-seeds", type=int, nargs="*", default=[], help="seeds of the uniform-goal runs")
    p.add_argument("--uniform-n", type=int, default=5, help="the shorter macro step tried on uniform goals")
    p.add_argument("--total-steps", type=int, help="meta-/pre-training env steps (default: the task's)")
    p.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    p.add_argument("--out", default="runs/paper/four_rooms", help="folder for per-seed JSON and the table")
    p.add_argument("--figure", default=str(ROOT / "docs" / "four_rooms.png"))
    p.add_argument("--fresh", action="store_true", help="recompute seeds that have results in --out")
    p.add_argument("--budget-sweep", type=int, nargs="+", metavar="STEPS",
                   help="instead: MLSH alone on --seeds, meta-trained in stages to these budgets, evaluated at each")
    args = p.parse_args(argv)
    if any(s < 0 for s in args.seeds + args.uniform_seeds) or args.uniform_n < 1:
        p.error("seeds must be >= 0 and --uniform-n >= 1")
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.budget_sweep:
        sweep = {s: budget_sweep(s, args.budget_sweep) for s in args.seeds}
        (out / "budget-sweep.json").write_text(json.dumps(sweep))
        rows = [[f"{st['steps']:,}", s, f"{np.mean(st['curve']):.2f}", f"{np.mean(st['ceiling_per_goal']):.2f}",
                 f"{np.mean(st['curve']) / np.mean(st['ceiling_per_goal']):.2f}",
                 str(np.round(st["ceiling_per_goal"], 1).tolist())] for s, stages in sweep.items() for st in stages]
        print(markdown_table(["meta-training steps", "seed", "fine-tuning mean", "ceiling of φ", "/ ceiling",
                              "ceiling per goal"], rows))
        return 0
    results = run_seeds(functools.partial(_seed_job, out=out, args=args), args.seeds, args.jobs)
    uniform = [_cached(out / f"uniform-seed{s}.json", run_uniform_seed, s, args) for s in args.uniform_seeds]
    text = report(results, uniform, args)
    (out / "four_rooms.md").write_text(text + "\n")
    print(text)
    return 0
