"""PNG plots of a run (``training.png``, ``eval.png``). matplotlib (the ``plots`` extra) is imported only
when a plot is drawn; without it, ``pyplot()`` raises MissingExtraError naming the extra."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from mlsh_core.extras import require


def pyplot(purpose: str = "drawing a plot") -> Any:
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    matplotlib = require("matplotlib", purpose)
    matplotlib.use("Agg")
    return require("matplotlib.pyplot", purpose)


def plot_training(metrics_csv: Path, out: Path, oracle: float | None = None) -> Path:
    """Mean episode return per iteration, by phase, against env steps."""
    plt = pyplot(f"drawing {Path(out).name}")
    by_phase: dict[str, dict[int, list[float]]] = {}
    steps: dict[int, int] = {}
    with open(metrics_csv, newline="") as f:
        for row in csv.DictReader(f):
            if row["episode_return_mean"] in ("", "nan"):
                continue
            it = int(row["iteration"])
            steps[it] = int(row["env_steps"])
            by_phase.setdefault(row["phase"], {}).setdefault(it, []).append(float(row["episode_return_mean"]))
    fig, ax = plt.subplots(figsize=(7, 4))
    for phase, series in sorted(by_phase.items()):
        its = sorted(series)
        ax.plot([steps[i] for i in its], [sum(series[i]) / len(series[i]) for i in its], label=phase, lw=1)
    if oracle:
        ax.axhline(oracle, color="k", ls="--", lw=0.8, label="oracle")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_eval(result: Any, out: Path) -> Path:
    """The fresh masters' mean return curve on the unseen tasks (an ``EvalResult``), ± one std."""
    plt = pyplot(f"drawing {Path(out).name}")
    its = range(result.returns.shape[1])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(its, result.mean, label="fresh master (φ frozen)")
    ax.fill_between(its, result.mean - result.std, result.mean + result.std, alpha=0.25)
    if result.oracle and not math.isnan(result.oracle):
        ax.axhline(result.oracle, color="k", ls="--", lw=0.8, label="oracle")
    ax.set_xlabel("master iteration on the unseen task")
    ax.set_ylabel("mean episode return")
    ax.set_title(f"{result.task_name}: {len(result.tasks)} unseen tasks")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
