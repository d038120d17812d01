"""Finding learners and tasks by name: built-ins plus the ``mlsh.learners`` / ``mlsh.tasks`` entry points.

Names resolve lazily (nothing heavy is imported until a name is asked for). Built-ins work from a
source checkout; installed distributions add theirs through entry points. A plugin that fails to
load gives a warning, never a crash of ``mlsh list``.
"""
from __future__ import annotations

import functools
import importlib
import warnings
from importlib.metadata import entry_points
from typing import Any

from mlsh_core.extras import extra_for, install_hint

BUILTIN = {
    "mlsh.learners": {
        "ppo-torch": "mlsh_learners.ppo_torch:PPOTorch",
        "dqn": "mlsh_learners.dqn:DQN",
        "es": "mlsh_learners.es:ES",
        "ppo-jax": "mlsh_learners.ppo_jax:PPOJax",
        "fixed-choice": "mlsh_learners.baseline_masters:FixedChoice",
        "random-choice": "mlsh_learners.baseline_masters:RandomChoice",
    },
    "mlsh.tasks": {
        "moving_bandits": "mlsh_envs.moving_bandits:MovingBanditsTasks",
        "key_door": "mlsh_envs.key_door:KeyDoorTasks",
        "four_rooms": "mlsh_envs.four_rooms:FourRoomsTasks",
        "four_rooms_uniform": "mlsh_envs.four_rooms:FourRoomsUniformTasks",
        "ant_twowalk": "mlsh_envs.ant:AntTwowalkTasks",
        "ant_maze": "mlsh_envs.ant:AntMazeTasks",
        "ant_obstacle": "mlsh_envs.ant:AntObstacleTasks",
        "ant_bandits": "mlsh_envs.ant:AntBanditsTasks",
        "humanoid_walk_crawl": "mlsh_envs.humanoid:HumanoidWalkCrawlTasks",
        "humanoid_combination": "mlsh_envs.humanoid:HumanoidCombinationTasks",
    },
}

BUILTIN_ORIGIN = "mlsh (built-in)"


class UnknownNameError(LookupError):
    pass


@functools.lru_cache(maxsize=None)
def available(group: str) -> dict[str, str]:
    """Name -> "module:object" for a group: built-ins, then entry points (first distribution wins)."""
    found = dict(BUILTIN.get(group, {}))
    origin = {name: BUILTIN_ORIGIN for name in found}
    for ep in entry_points(group=group):
        dist = getattr(ep.dist, "name", "an unknown distribution")
        if ep.name in found:
            if found[ep.name] != ep.value:
                warnings.warn(f"{group} name {ep.name!r} from {dist} is already registered by {origin[ep.name]}; "
                              f"ignoring {ep.value}", stacklevel=2)
            continue
        found[ep.name], origin[ep.name] = ep.value, dist
    _ORIGINS[group] = origin
    return found


_ORIGINS: dict[str, dict[str, str]] = {}  # group -> name -> the distribution that registered it (by available)


def origin(group: str, name: str) -> str:
    """The distribution that provides ``name`` ("mlsh (built-in)" for the built-ins), for messages."""
    available(group)
    return _ORIGINS.get(group, {}).get(name, "an unknown distribution")


def load(group: str, name: str) -> Any:
    """Import and return the object registered under ``name``; UnknownNameError lists the valid names."""
    names = available(group)
    kind = group.split(".")[-1][:-1]
    if name not in names:
        raise UnknownNameError(f"unknown {kind} {name!r}; valid: {', '.join(sorted(names))}")
    module, _, attr = names[name].partition(":")
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        extra = extra_for(exc)
        hint = f"install its extra: {install_hint(extra)}" if extra else "is its package installed?"
        raise UnknownNameError(f"{kind} {name!r} ({names[name]}) cannot be imported: {exc}; {hint}") from exc
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def load_learner(name: str) -> type:
    return load("mlsh.learners", name)


def load_task(name: str) -> type:
    return load("mlsh.tasks", name)


def describe(group: str) -> list[tuple[str, str, str]]:
    """(name, target, status) rows for ``mlsh list``: "ok", "not installed (pip install 'mlsh[X]')" for a
    built-in whose extra is missing, or "failed: ..." with a warning for a plugin that fails to import."""
    rows = []
    for name, target in sorted(available(group).items()):
        try:
            load(group, name)
            status = "ok"
        except UnknownNameError as exc:
            extra = extra_for(exc)
            if extra is None or origin(group, name) != BUILTIN_ORIGIN:
                warnings.warn(f"{group} {name!r} ({target}, from {origin(group, name)}) failed to load: {exc}",
                              stacklevel=2)
                status = f"failed: {exc}"
            else:
                status = f"not installed ({install_hint(extra)})"
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the listing
            warnings.warn(f"{group} {name!r} ({target}, from {origin(group, name)}) failed to load: {exc}",
                          stacklevel=2)
            status = f"failed: {exc}"
        rows.append((name, target, status))
    return rows
