"""PNG plots of a run; matplotlib is imported only here, and a missing matplotlib skips the plot."""
from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        return plt
    except ImportError:
        warnings.warn("matplotlib is not installed; no plot written (pip install matplotlib)", stacklevel=3)
        return None


def plot_training(metrics_csv: Path, out: Path, oracle: float | None = None) -> Path | None:
    """Mean episode return per iteration, by phase, against env steps."""
    plt = _pyplot()
    if plt is None:
        return None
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


def plot_eval(result, out: Path) -> Path | None:
    plt = _pyplot()
    if plt is None:
        return None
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
