"""Where a run's groups run: ``local`` (this process: ``mlsh_core.trainer.MetaTrainer``) or ``ray``
(Ray actors on this machine or a cluster: ``mlsh_core.engines.ray_engine.RayTrainer``).

Both run the same meta-loop and give the same metrics for the same seed and layout: each group's
iteration depends only on its own state (its RNG, its master, its acting streams) and on φ, and φ
is updated in the driver from the joint groups' views in group order. Checkpoints are the same too,
so a run started on one engine resumes on the other.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mlsh_core.trainer import MetaTrainer, RunConfig


def trainer_class(engine: str) -> "type[MetaTrainer]":
    """The trainer class of an engine (the Ray one imports ray only when it is built)."""
    if engine == "local":
        from mlsh_core.trainer import MetaTrainer

        return MetaTrainer
    if engine == "ray":
        from mlsh_core.engines.ray_engine import RayTrainer

        return RayTrainer
    from mlsh_core.trainer import ENGINES

    raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")


def make_trainer(cfg: "RunConfig", out: str | Path | None = None) -> "MetaTrainer":
    """The trainer of ``cfg`` on its engine (``cfg.engine``)."""
    return trainer_class(cfg.engine)(cfg, out)
