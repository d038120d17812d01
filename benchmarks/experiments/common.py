"""What the paper experiments share: the table, the mean ± std figure, and running seeds in parallel."""
from __future__ import annotations

import multiprocessing as mp
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np


def mean_std(values: Sequence[float]) -> str:
    """"m ± s" over seeds (population std; "m" alone for one seed)."""
    a = np.asarray(values, dtype=float)
    return f"{a.mean():.3g}" if a.size == 1 else f"{a.mean():.3g} ± {a.std():.2g}"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A Markdown table; floats with 3 significant digits, or as whole numbers from 1000 on (never 1e+03)."""
    def cell(v: Any) -> str:
        if not isinstance(v, float):
            return str(v)
        return f"{v:.0f}" if 1e3 <= abs(v) < 1e15 else f"{v:.3g}"

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def plot_curves(curves: Mapping[str, np.ndarray], path: Path, *, xlabel: str, ylabel: str, title: str,
                x: Mapping[str, np.ndarray] | None = None, hlines: Mapping[str, float] | None = None) -> Path | None:
    """One line per method (mean over seeds, the band ± one std); ``curves[name]`` is (seeds, points).
    ``x[name]`` gives the x values (default 1..points); ``hlines`` draws labelled horizontal references
    (an oracle, a ceiling). Returns the PNG's path, or None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install 'mlsh[plots]'): no figure written")
        return None
    fig, ax = plt.subplots(figsize=(8.4, 4.2))
    for name, ys in curves.items():
        ys = np.atleast_2d(np.asarray(ys, dtype=float))
        xs = np.asarray(x[name]) if x and name in x else np.arange(1, ys.shape[1] + 1)
        m, s = ys.mean(axis=0), ys.std(axis=0)
        (line,) = ax.plot(xs, m, label=f"{name} (n={ys.shape[0]})", lw=1.8)
        ax.fill_between(xs, m - s, m + s, color=line.get_color(), alpha=0.2, lw=0)
    for name, y in (hlines or {}).items():
        ax.axhline(y, ls="--", lw=1, color="0.4")
        ax.annotate(name, (ax.get_xlim()[0], y), xytext=(4, 3), textcoords="offset points", fontsize=8, color="0.3")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)  # off the curves and labels
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run_seeds(fn: Callable[[int], Any], seeds: Sequence[int], jobs: int) -> list[Any]:
    """``fn(seed)`` for each seed, ``jobs`` processes at a time (spawned: no state shared), in seed order."""
    if jobs <= 1 or len(seeds) <= 1:
        return [fn(s) for s in seeds]
    with mp.get_context("spawn").Pool(min(jobs, len(seeds))) as pool:
        return pool.map(fn, seeds)
