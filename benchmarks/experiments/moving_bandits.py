"""Moving Bandits, the paper's figure: MLSH against the shared policy, a single policy, RL², and the
ablations without warmup (W=0) and with the master on the sub-policies' timescale (N=1).

    python benchmarks/paper.py moving_bandits [--seeds 0 1 2 3 4] [--total-steps 2000000] [--out runs/paper]

Per seed, every method gets the same budget of meta-training env steps (MLSH's) and is then scored on
the same unseen tasks (seed 12345) over the same fine-tuning lifetime: 9 iterations of D=2000 env
steps per task, the return of each iteration as a fraction of the oracle (walking straight to the
correct goal). MLSH and its ablations: a fresh master per task with φ frozen. Single: a PPO policy
from scratch per task. Shared: one PPO policy trained on the whole distribution, fine-tuned per task.
RL²: a GRU policy meta-trained with PPO on trials of 2 episodes of one task; on an unseen task its
weights stay frozen (it adapts within each trial through its hidden state) and each iteration is one
trial in each of 20 envs. Results are kept per seed and method under
``--out`` (a rerun skips what is there); the table is printed and written to ``--out``,
``docs/results.md`` (between its markers) and the figure to ``docs/``.
"""
from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments.common import markdown_table, mean_std, plot_curves

EVAL_TASKS, EVAL_ITERS, EVAL_SEED = 20, 9, 12345
REPO = Path(__file__).resolve().parents[2]

# MLSH's settings on Moving Bandits (the task's defaults): the paper's table except W and the master's PPO
MLSH = {"warmup": 2, "master_opts": {"clip_coef": 1.0, "lr": 0.03}}
# A flat policy gets PPO's standard near-uniform start; the gain of 1 that sub-policies get by default
# is there to make K sub-policies distinct, and measured here it lowers a from-scratch policy's return.
FLAT_CONFIG = {"policy_init_gain": 0.01}


# ------------------------------------------------------------------------------------------ probe
POINT_NAMES = ("goal 1", "goal 2", "key")


def probe(trainer: Any, episodes_per_env: int = 2) -> list[dict[str, float]]:
    """Each sub-policy forced for whole episodes: the fraction of its macro steps that end nearest each
    shown point (goal 1, goal 2, and on Key-Door the key)."""
    from mlsh_learners.baseline_masters import FixedChoice
    from mlsh_core.learner import LearnerContext
    from mlsh_core.rollout import collect_rollout
    from mlsh_core.views import master_view

    cfg = trainer.cfg
    env = trainer.tasks.make_vec(cfg.envs_per_group)
    ctx = LearnerContext("master", 0, env.num_envs, cfg.macro_duration, 0, 0, 0)
    episode = trainer.tasks.defaults.episode_length
    points = (int(np.prod(env.single_observation_space.shape)) - 2) // 2  # [agent, points..., (flag)]
    out = []
    for k in range(cfg.num_subs):
        master = FixedChoice(env.single_observation_space, trainer.master_space, ctx, {"choice": k}, 0)
        r = collect_rollout(env, master, trainer.subs, task=0, steps=episode * episodes_per_env,
                            macro_duration=cfg.macro_duration, rng=np.random.default_rng(k),
                            env_ids=np.arange(env.num_envs))
        nxt = master_view(r).next_obs
        d = np.stack([np.linalg.norm(nxt[:, 0:2] - nxt[:, 2 + 2 * p:4 + 2 * p], axis=1) for p in range(points)], 1)
        near = np.bincount(d.argmin(axis=1), minlength=points) / len(d)
        out.append({POINT_NAMES[p]: float(near[p]) for p in range(points)})
    env.close()
    return out


def probe_text(result: list[dict[str, float]]) -> str:
    """Per sub-policy, the point it ends nearest most often and how often: "g1 .98 / g2 .99"."""
    short = {"goal 1": "g1", "goal 2": "g2", "key": "key"}
    return " / ".join(f"{short[max(p, key=p.get)]} {max(p.values()):.2f}" for p in result)


# ---------------------------------------------------------------------------------------- methods
def eval_tasks(tasks: Any, n: int) -> list:
    rng = np.random.default_rng(EVAL_SEED)
    return [tasks.sample(rng) for _ in range(n)]


def run_mlsh(task: str, seed: int, total_steps: int, n_eval: int, settings: dict[str, Any]) -> dict[str, Any]:
    """Meta-train MLSH, probe its sub-policies, then a fresh master per unseen task with φ frozen."""
    from mlsh_core.evaluation import evaluate
    from mlsh_core.trainer import MetaTrainer, RunConfig

    start = time.time()
    trainer = MetaTrainer(RunConfig(task=task, seed=seed, total_steps=total_steps, **settings))
    try:
        trainer.train()
        train_s = time.time() - start
        res = evaluate(trainer, n_eval, EVAL_ITERS, EVAL_SEED)
        oracle = trainer.tasks.oracle_return()
        return {"curve": (res.returns.mean(axis=0) / oracle).tolist(), "train_steps": trainer.env_steps,
                "train_s": train_s, "eval_s": time.time() - start - train_s, "probe": probe(trainer),
                "settings": trainer.cfg.to_json()}
    finally:
        trainer.close()


def _mlsh_steps(task: str, settings: dict[str, Any]) -> tuple[int, int]:
    """MLSH's D and G for the baselines' batch sizes."""
    from mlsh_core.trainer import RunConfig, build_tasks

    cfg = RunConfig(task=task, **settings)
    cfg = cfg.resolved(build_tasks(cfg))
    return cfg.rollout_steps, cfg.groups


def run_flat(task: str, seed: int, total_steps: int, n_eval: int, settings: dict[str, Any], shared: bool) -> dict[str, Any]:
    """Single (from scratch per task) or shared (trained on the distribution, fine-tuned per task) PPO."""
    from mlsh_learners.ppo_torch import PPOTorch

    from mlsh_core import registry
    from mlsh_tools.flat import FlatPolicy

    tasks = registry.load_task(task)()
    D, G = _mlsh_steps(task, settings)
    E = tasks.defaults.envs_per_group
    start = time.time()
    curves, train_steps = [], 0
    if shared:
        base = FlatPolicy(tasks, PPOTorch, envs=E, rollout_steps=D, config=FLAT_CONFIG, seed=seed, groups=G)
        iterations = max(1, total_steps // (D * G))
        base.train_shared(iterations)
        train_steps = iterations * D * G
    train_s = time.time() - start
    for i, t in enumerate(eval_tasks(tasks, n_eval)):
        if shared:
            policy = copy.copy(base)
            policy.policy = PPOTorch(base.policy.observation_space, base.policy.action_space, base.policy.context,
                                     FLAT_CONFIG, 0)
            policy.policy.load_state(base.policy.state())
        else:
            policy = FlatPolicy(tasks, PPOTorch, envs=E, rollout_steps=D, config=FLAT_CONFIG, seed=seed * 1000 + i)
        curves.append([policy.iteration([t])[0] for _ in range(EVAL_ITERS)])
        if not shared:
            policy.close()
    if shared:
        base.close()
    oracle = tasks.oracle_return()
    return {"curve": (np.asarray(curves).mean(axis=0) / oracle).tolist(), "train_steps": train_steps,
            "train_s": train_s, "eval_s": time.time() - start - train_s}


def run_rl2(task: str, seed: int, total_steps: int, n_eval: int, settings: dict[str, Any]) -> dict[str, Any]:
    """RL² meta-trained on trials for the same env steps, then fine-tuned per unseen task."""
    from baselines.rl2 import RL2, RL2Config

    from mlsh_core import registry

    tasks = registry.load_task(task)()
    cfg = RL2Config()
    D, G = _mlsh_steps(task, settings)
    cfg.tasks_per_iteration = G
    cfg.envs = max(1, D // (cfg.episodes_per_trial * tasks.defaults.episode_length))  # D env steps per task
    start = time.time()
    agent = RL2(tasks, cfg, seed=seed)
    try:
        agent.train(total_steps)
        train_steps, train_s = agent.env_steps, time.time() - start
        curves = [agent.finetune(t, EVAL_ITERS) for t in eval_tasks(tasks, n_eval)]
    finally:
        agent.close()
    return {"curve": (np.asarray(curves).mean(axis=0) / tasks.oracle_return()).tolist(), "train_steps": train_steps,
            "train_s": train_s, "eval_s": time.time() - start - train_s,
            "settings": {k: v for k, v in vars(cfg).items()}}


def n1(settings: dict[str, Any]) -> dict[str, Any]:
    """The master on the sub-policies' timescale. Its batch is then N times larger (2000 rows per group
    instead of 200): minibatches of 640 make 3 x 10 gradient steps per iteration (MLSH's master made as
    many with 64-row minibatches, 2 x 10 with today's 100); 64-row minibatches would make the run ~10x longer."""
    return {**settings, "macro_duration": 1, "master_opts": {**settings.get("master_opts", {}), "minibatch_size": 640}}


Method = Callable[[str, int, int, int, dict[str, Any]], dict[str, Any]]


def methods(settings: dict[str, Any]) -> dict[str, tuple[str, Method]]:
    """Name -> (label, runner). The ablations change one MLSH setting each."""
    return {
        "mlsh": ("MLSH", lambda t, s, n, e, _: run_mlsh(t, s, n, e, settings)),
        "shared": ("shared policy", lambda t, s, n, e, _: run_flat(t, s, n, e, settings, shared=True)),
        "single": ("single policy", lambda t, s, n, e, _: run_flat(t, s, n, e, settings, shared=False)),
        "rl2": ("RL²", lambda t, s, n, e, _: run_rl2(t, s, n, e, settings)),
        "no_warmup": ("MLSH, no warmup (W=0)", lambda t, s, n, e, _: run_mlsh(t, s, n, e, {**settings, "warmup": 0})),
        "n1": ("MLSH, N=1", lambda t, s, n, e, _: run_mlsh(t, s, n, e, n1(settings))),
    }


# -------------------------------------------------------------------------------------- the runner
def run_experiment(task: str, title: str, settings: dict[str, Any], names: list[str], argv: list[str] | None,
                   default_steps: int, settings_text: str, default_methods: list[str] | None = None,
                   doc: str | None = None) -> int:
    p = argparse.ArgumentParser(prog=f"paper.py {task}", description=doc or __doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--methods", nargs="+", default=default_methods or names, choices=names)
    p.add_argument("--total-steps", type=int, default=default_steps, help="meta-training env steps of every method")
    p.add_argument("--eval-tasks", type=int, default=EVAL_TASKS)
    p.add_argument("--out", default="runs/paper", help="per-seed results are kept in OUT/TASK/ (reruns skip them)")
    p.add_argument("--docs", default=str(REPO / "docs"), help="where the figure goes, and results.md is updated")
    p.add_argument("--no-docs", action="store_true", help="write nothing into --docs")
    p.add_argument("--report-only", action="store_true", help="run nothing: the table and figure of the results "
                   "kept in --out, each method over the seeds it has")
    a = p.parse_args(argv)
    a.task = task
    import torch

    torch.set_num_threads(1)
    table = methods(settings)
    out = Path(a.out) / task
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[int, dict]] = {m: {} for m in a.methods}
    for seed in a.seeds:
        for m in a.methods:
            path = out / f"{m}-seed{seed}-{a.total_steps}-{a.eval_tasks}.json"
            if path.exists():
                results[m][seed] = json.loads(path.read_text())
                continue
            if a.report_only:
                continue
            t0 = time.time()
            row = table[m][1](task, seed, a.total_steps, a.eval_tasks, settings)
            row["wall_s"] = time.time() - t0
            path.write_text(json.dumps(row, indent=1))
            results[m][seed] = row
            print(f"seed {seed} {m}: mean {np.mean(row['curve']):.3f} 9th {row['curve'][-1]:.3f} "
                  f"({row['wall_s']:.0f} s)", flush=True)
    a.methods = [m for m in a.methods if results[m]]
    if not a.methods:
        print(f"no results in {out} for seeds {a.seeds}")
        return 1
    md = report(title, results, table, a, settings_text)
    print(md)
    (out / "results.md").write_text(md + "\n")
    if not a.no_docs:
        docs = Path(a.docs)
        curves = {table[m][0]: np.array([r["curve"] for r in results[m].values()]) for m in a.methods}
        png = plot_curves(curves, docs / f"{task}.png", xlabel="fine-tuning iteration on an unseen task (2000 env steps each)",
                          ylabel="return / oracle", title=f"{title}: mean ± std over seeds (n in the legend), "
                          f"{a.eval_tasks} unseen tasks each", hlines={"oracle": 1.0})
        update_results_md(docs / "results.md", task, md)
        print(f"wrote {png}, {docs / 'results.md'}")
    return 0


def report(title: str, results: dict[str, dict[int, dict]], table: dict, a: argparse.Namespace, settings_text: str) -> str:
    seeds = a.seeds
    rows = []
    for m in a.methods:
        rs = [results[m][s] for s in sorted(results[m])]
        means = [float(np.mean(r["curve"])) for r in rs]
        rows.append([table[m][0], " ".join(map(str, sorted(results[m]))), mean_std(means),
                     mean_std([r["curve"][-1] for r in rs]), " ".join(f"{x:.2f}" for x in means),
                     f"{np.mean([r['train_s'] for r in rs]):.0f}", f"{np.mean([r['wall_s'] for r in rs]):.0f}"])
    head = ["method", "seeds", f"mean over {EVAL_ITERS} iterations / oracle", f"{EVAL_ITERS}th / oracle", "per seed",
            "train s", "total s"]
    lines = [f"`python benchmarks/paper.py {a.task} --seeds {' '.join(map(str, seeds))} --total-steps "
             f"{a.total_steps}`", "", settings_text.strip(), "",
             markdown_table(head, rows)]
    def mean_of(m: str, on: list[int]) -> float:
        return float(np.mean([np.mean(results[m][s]["curve"]) for s in on]))

    if "mlsh" in a.methods:  # each ratio over the seeds both methods have
        ratios = []
        for m in a.methods:
            common = sorted(set(results["mlsh"]) & set(results[m]))
            if m != "mlsh" and common and mean_of(m, common) > 0:
                ratios.append(f"{table[m][0]} {mean_of('mlsh', common) / mean_of(m, common):.2f}x "
                              f"(seed{'s' if len(common) > 1 else ''} {' '.join(map(str, common))})")
        lines += ["", "MLSH's mean over the fine-tuning iterations against each: " + ", ".join(ratios) + "."]
    probes = [(m, s, results[m][s]["probe"]) for m in a.methods for s in sorted(results[m]) if "probe" in results[m][s]]
    if probes:
        lines += ["", "Probe (each sub-policy forced for whole episodes: the point its macro steps end nearest "
                  "most often, and how often): " + "; ".join(
                      f"{table[m][0]} seed {s}: {probe_text(p)}" for m, s, p in probes) + "."]
    return "\n".join(lines)


def update_results_md(path: Path, task: str, md: str) -> None:
    """Replace the text between ``<!-- TASK results -->`` and ``<!-- end TASK results -->`` (if present)."""
    if not path.exists():
        return
    text = path.read_text()
    begin, end = f"<!-- {task} results -->", f"<!-- end {task} results -->"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        path.write_text(head + begin + "\n" + md + "\n" + end + rest.split(end, 1)[1])


SETTINGS_TEXT = """
Settings: K=2, N=10, U=1, D=2000 per group-iteration, G=8 groups (staggered, balanced task sampling),
40 envs per group, 10% random master choices in training; MLSH's W=2, master PPO clip 1.0, lr 0.03,
minibatches of 100 rows, sub-policies 5 minibatches at lr 9e-4 (the task's defaults; the paper's W=9,
clip 0.2, lr 0.01, minibatches of 64 and 15 minibatches at lr 3e-4 are `--preset paper`). No warmup: W=0;
N=1: macro duration 1 (the master picks every step, master minibatches of 640 rows, so that its 2000-row
batch gets 3 x 10 gradient steps per iteration, as MLSH's did with 64-row minibatches); all else as MLSH. Shared and single: PPO 2x64, lr
3e-4, policy-head gain 0.01, batches of D per task. RL²: GRU 64 after a 64-unit tanh layer, inputs
observation + one-hot previous action + previous reward + previous done, trials of 2 episodes (hidden
state reset between trials), 20 trials in parallel per task and 8 tasks per iteration (16,000 env
steps, as MLSH), PPO lr 1e-3, 4 epochs x 2 minibatches of whole trials, clip 0.2, entropy 0.01,
γ 0.99, λ 0.95, value targets from rewards x 0.1; evaluated with its weights frozen (it adapts
within each trial), each iteration 2000 env steps of fresh trials. Every method: the same meta-training env steps; evaluation on 20 unseen tasks (seed
12345), 9 iterations of 2000 env steps each.
"""


def main(argv: list[str] | None = None) -> int:
    return run_experiment("moving_bandits", "Moving Bandits", MLSH, list(methods(MLSH)), argv, 2_000_000,
                          SETTINGS_TEXT)
