"""One group: a task, its vector env, its master. The unit of work a later layer can run elsewhere.

A group's iteration is ``begin_iteration`` (what its rollout needs), the rollout (run by the trainer
for all its groups in lockstep, or alone by ``run_iteration``), then ``finish_iterations`` (of all
groups at once): update θ from the master view and hand back the sub-policy views (used by the
shared φ only in the joint phase). Everything a group needs between iterations is in ``state()``,
so it can be checkpointed, resumed, or shipped to a worker.

A group also owns one acting stream per sub-policy (``sub_rngs``): the shared sub-policies draw
this group's actions from it (see ``mlsh_core.rollout``), so its iteration is the same whichever
groups it is batched with, in this process or in another.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from mlsh_core import schedule
from mlsh_core.learner import Learner, update_all
from mlsh_core.rollout import Rollout, RolloutJob, collect_rollouts
from mlsh_core.tasks import Task, TaskDistribution
from mlsh_core.views import MASTER_REWARDS, View, master_view, relative_master_rewards, sub_policy_views

MasterFactory = Callable[[int, int], Learner]  # (group index, seed) -> a fresh master


@dataclass
class GroupResult:
    group: int
    task: Task
    task_count: int  # how many tasks this group has started (1 for the first)
    phase: str
    iteration_in_task: int
    env_steps: int
    episode_return_mean: float
    episodes: int
    master_metrics: dict[str, float]
    sub_views: list[View] = field(default_factory=list)  # empty in warmup
    sub_shares: list[float] = field(default_factory=list)  # the fraction of its env steps each sub-policy ran


class Group:
    def __init__(self, index: int, tasks: TaskDistribution, make_master: MasterFactory, *, envs: int,
                 steps_per_iteration: int, macro_duration: int, warmup: int, joint: int, first_warmup: int,
                 random_choice_prob: float, switch_mode: str, gamma: float, lam: float, seed: int,
                 new_tasks: bool = True, next_task: Callable[[], Task] | None = None,
                 sub_env_return: bool = False, make_vec: Callable[[int], Any] | None = None) -> None:
        self.index, self.tasks, self.make_master = index, tasks, make_master
        self.macro_duration = macro_duration
        self.steps = -(-steps_per_iteration // envs)  # vector steps per iteration, ceil(D / E)
        self.warmup, self.joint = warmup, joint
        self.random_choice_prob, self.switch_mode, self.gamma, self.lam = random_choice_prob, switch_mode, gamma, lam
        self.new_tasks = new_tasks
        self.sub_env_return = sub_env_return  # the sub-policies' learner reads extras["env_return"]
        self.next_task = next_task  # the run's shared sampler; None: draw from this group's RNG
        self.rng = np.random.default_rng(seed)
        self.stream_seed = seed  # the acting streams: children of SeedSequence(seed), apart from self.rng
        self.sub_rngs: list[np.random.Generator] = []  # filled for the K sub-policies at the first rollout
        self.env = (make_vec or tasks.make_vec)(envs)  # make_vec: e.g. the env in a worker process
        self.env_ids = np.arange(envs, dtype=np.int64) + index * envs
        self.task_count = 0
        self.task: Task = None
        self.iteration_in_task = 0
        self.task_warmup = first_warmup  # W plus this group's stagger offset for its first task
        self.master: Learner | None = None

    def start_task(self, task: Task | None = None) -> None:
        """Sample a task (or take the one given) and build a fresh master: new weights and optimizer state."""
        if self.task_count > 0:
            self.task_warmup = self.warmup
        if task is None:
            task = self.next_task() if self.next_task is not None else self.tasks.sample(self.rng)
        self.task = task
        self.master = self.make_master(self.index, int(self.rng.integers(2**31)))
        self.task_count += 1
        self.iteration_in_task = 0

    @property
    def phase(self) -> str:
        return schedule.phase(self.iteration_in_task, self.task_warmup)

    def begin_iteration(self) -> RolloutJob:
        """What this iteration's rollout needs (a new task's master is made here when none exists yet)."""
        if self.master is None:
            self.start_task()
        joint = self.phase == schedule.JOINT
        return RolloutJob(self.env, self.master, self.task, self.rng, self.env_ids, self.random_choice_prob,
                          train_master=True, train_subs=joint,
                          bootstrap_sub_values=joint and self.switch_mode == "across", sub_rngs=self.sub_rngs,
                          stream_seed=self.stream_seed)

    def finish_iteration(self, rollout: Rollout) -> GroupResult:
        """Update θ from the master view, cut the sub-policy views (joint phase), move the schedule on
        (``finish_iterations`` of this group alone)."""
        return finish_iterations([self], [rollout])[0]

    def _finish(self, rollout: Rollout, master_metrics: dict[str, float]) -> GroupResult:
        """The rest of ``finish_iteration`` once θ is updated."""
        phase = self.phase
        views = (sub_policy_views(rollout, self.switch_mode, self.gamma, self.lam, env_return=self.sub_env_return)
                 if phase == schedule.JOINT else [])
        rets = rollout.episode_returns
        result = GroupResult(group=self.index, task=self.task, task_count=self.task_count, phase=phase,
                             iteration_in_task=self.iteration_in_task, env_steps=rollout.steps,
                             episode_return_mean=float(np.mean(rets)) if rets else float("nan"), episodes=len(rets),
                             master_metrics=master_metrics, sub_views=views,
                             sub_shares=(np.bincount(rollout.sub_choice.ravel(), minlength=rollout.num_subs)
                                         / max(rollout.steps, 1)).tolist())
        self.iteration_in_task += 1
        if self.new_tasks and schedule.task_finished(self.iteration_in_task, self.task_warmup, self.joint):
            self.start_task()
        return result

    def tasks_needed(self) -> tuple[bool, bool]:
        """Whether this group's next iteration draws a task from ``next_task`` at its start (no master yet)
        and at its end (its task is done): what a driver that holds the run's sampler deals it beforehand."""
        fields = {"master": self.master, "iteration_in_task": self.iteration_in_task,
                  "task_warmup": self.task_warmup, "task_count": self.task_count}
        return tasks_needed(fields, self.warmup, self.joint, self.new_tasks)

    def run_iteration(self, subs: Sequence[Learner]) -> GroupResult:
        """One iteration of this group alone (the trainer runs its groups in lockstep instead)."""
        job = self.begin_iteration()
        rollout = collect_rollouts([job], subs, steps=self.steps, macro_duration=self.macro_duration)[0]
        return self.finish_iteration(rollout)

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "task": self.task, "task_count": self.task_count,
                "iteration_in_task": self.iteration_in_task, "task_warmup": self.task_warmup,
                "sub_rngs": [g.bit_generator.state for g in self.sub_rngs],
                "master": None if self.master is None else self.master.state()}

    def load_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.task, self.task_count = state["task"], state["task_count"]
        self.iteration_in_task, self.task_warmup = state["iteration_in_task"], state["task_warmup"]
        # a checkpoint from before per-group acting streams has none: they start from this group's seed
        self.sub_rngs[:] = []
        for s in state.get("sub_rngs", []):
            gen = np.random.default_rng(0)
            gen.bit_generator.state = s
            self.sub_rngs.append(gen)
        if state["master"] is None:
            self.master = None
        else:
            self.master = self.make_master(self.index, 0)  # every field is overwritten next
            self.master.load_state(state["master"])

    def close(self) -> None:
        self.env.close()


def finish_iterations(groups: Sequence[Group], rollouts: Sequence[Rollout], master_reward: str = "env"
                      ) -> list[GroupResult]:
    """``finish_iteration`` of several groups, their masters updated in one ``update_all`` call.
    ``master_reward="relative"``: the masters learn from ``relative_master_rewards`` over these groups.

    A learner class's ``update_many`` may stack the masters, but each master's result must not depend
    on which others share the call: the Ray engine's workers each update their own groups' masters,
    and a run's numbers must not depend on how groups are spread over them (``Learner.update_many``).
    """
    if master_reward not in MASTER_REWARDS:
        raise ValueError(f"master_reward must be one of {', '.join(MASTER_REWARDS)}, got {master_reward!r}")
    for g, r in zip(groups, rollouts):
        if not np.all(np.isfinite(r.rewards)):
            raise FloatingPointError(f"group {g.index}: the environment returned a non-finite reward "
                                     f"on task {g.task!r}")
    views = [master_view(r) for r in rollouts]
    if master_reward == "relative":
        views = relative_master_rewards(views, rollouts[0].num_subs)
    metrics = update_all([g.master for g in groups], views)
    return [g._finish(r, m) for g, r, m in zip(groups, rollouts, metrics)]


def tasks_needed(state: dict[str, Any], warmup: int, joint: int, new_tasks: bool = True) -> tuple[bool, bool]:
    """``Group.tasks_needed`` from a group's ``state()`` alone (begin, end): the local loop draws tasks for
    its groups in this order, all begins first, then all ends, in group order."""
    at_begin = state["master"] is None
    it, task_warmup = state["iteration_in_task"], state["task_warmup"]
    if at_begin:
        it, task_warmup = 0, warmup if state["task_count"] > 0 else task_warmup
    return at_begin, bool(new_tasks and schedule.task_finished(it + 1, task_warmup, joint))
