"""The meta-loop's schedule as pure functions: which phase a group is in, and how groups are staggered."""
from __future__ import annotations

WARMUP, JOINT = "warmup", "joint"


def stagger_offsets(groups: int, warmup: int, joint: int, stagger: bool = True) -> list[int]:
    """Extra warmup iterations of each group's first task, spreading the joint phases over the cycle.

    With offsets spread evenly over one cycle of W+U iterations, a new group enters its joint phase as
    another leaves it ("a new group enters warmup as soon as another group leaves", paper section 4),
    so φ is updated every iteration once G*U >= W+U. Only the first task is lengthened; every later
    task has exactly W warmup and U joint iterations.
    """
    if not stagger:
        return [0] * groups
    cycle = warmup + joint
    return [(g * cycle) // groups for g in range(groups)]


def phase(iteration_in_task: int, warmup: int) -> str:
    """Phase of the ``iteration_in_task``-th iteration (0-based) of a task whose warmup lasts ``warmup``."""
    return WARMUP if iteration_in_task < warmup else JOINT


def task_finished(iteration_in_task: int, warmup: int, joint: int) -> bool:
    """True once a task has had its ``warmup`` + ``joint`` iterations."""
    return iteration_in_task >= warmup + joint
