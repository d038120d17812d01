"""``--engine ray``: the groups live in Ray actors, on this machine or a cluster; the driver holds φ.

Each worker (a Ray actor, one CPU) hosts groups ``w, w + W, w + 2W, ...``: their vector envs, their
masters, their acting streams, and copies of the K sub-policies that only act. An iteration:

1. the driver deals the tasks the groups will draw (the run's one task sampler stays here, so the
   tasks are the local engine's: it draws all starts first, then all ends, in group order);
2. it puts the sub-policies' ``acting_state()`` into the object store once, and every worker reads
   it from there (not one copy per worker);
3. each worker loads it, runs its groups' rollout in lockstep, updates their masters and sends back
   the results (metrics, the joint groups' sub-policy views) and each group's ``state()``;
4. the driver runs the one φ update from the joint views in group order, as the local engine does.

A group's iteration depends only on its state and φ (its sub-policy actions come from its own acting
streams, see ``mlsh_core.rollout``), so the run's metrics are the local engine's for any number of
workers, and a checkpoint holds the same state: a run resumes on either engine.

Fault tolerance, as RLlib restarts its env runners: the driver keeps every group's state from the end
of its last iteration. A worker whose process dies (killed, or its node lost: Ray reports the actor
dead) or that does not answer within ``worker_timeout`` seconds is replaced by a fresh actor, which
loads its groups' states and repeats the lost iteration; the other workers' results of that
iteration are kept. The repeated iteration gives exactly what the lost one would have, so the run's
metrics are those of a run without the failure. After ``max_restarts`` replacements in all the run
stops (status 1) with a checkpoint of its last complete iteration.

``import ray`` happens here only, when a ``RayTrainer`` is built (the ``ray`` extra).
"""
from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time
from typing import Any

from mlsh_core.extras import require
from mlsh_core.group import Group, GroupResult, finish_iterations, tasks_needed
from mlsh_core.rollout import collect_rollouts
from mlsh_core.trainer import MetaTrainer, RunConfig, TrainingError

POLL_S = 0.5  # how often the driver checks its workers' deadlines while it waits
LOST_ERRORS = ("RayActorError", "ActorDiedError", "ActorUnavailableError", "WorkerCrashedError", "NodeDiedError",
               "ObjectLostError", "OwnerDiedError")


class WorkerLost(TrainingError):
    """A Ray worker was lost after all restarts allowed were used; the message says what is kept."""


class _WorkerRun(MetaTrainer):
    """A worker's part of the run: its groups, built exactly as the local engine builds them, and the
    sub-policies (they only act here: their acting state comes from the driver every iteration)."""

    def __init__(self, cfg: RunConfig, indices: list[int]) -> None:
        self._indices = list(indices)
        self.dealt: dict[int, list[Any]] = {g: [] for g in self._indices}
        super().__init__(dataclasses.replace(cfg, engine="local", env_workers=0), None)

    def _build_groups(self) -> list[Group]:
        return [self.make_group(g, functools.partial(self._deal, g)) for g in self._indices]

    def _deal(self, g: int) -> Any:
        if not self.dealt[g]:
            raise RuntimeError(f"group {g} draws a task the driver did not deal it")
        return self.dealt[g].pop(0)


class GroupWorker:
    """The body of a Ray actor hosting some groups (``ray.remote`` is applied by the driver)."""

    def __init__(self, config: dict[str, Any], indices: list[int]) -> None:
        self.run = _WorkerRun(RunConfig(**config), indices)

    def pid(self) -> int:
        return os.getpid()

    def states(self) -> dict[int, dict[str, Any]]:
        return {g.index: g.state() for g in self.run.groups}

    def load(self, states: dict[int, dict[str, Any]]) -> None:
        by_index = {g.index: g for g in self.run.groups}
        for g, state in states.items():
            by_index[g].load_state(state)

    def iterate(self, acting: list[dict[str, Any]], dealt: dict[int, list[Any]]
                ) -> tuple[list[tuple[GroupResult, dict[str, Any]]], dict[str, float]]:
        """One iteration of this worker's groups under φ's ``acting`` states: (result, state after) per group,
        and where the time went."""
        t0 = time.perf_counter()
        for sub, state in zip(self.run.subs, acting):
            sub.load_acting_state(state)
        for g, tasks in dealt.items():
            self.run.dealt[g] = list(tasks)
        t1 = time.perf_counter()
        groups = self.run.groups
        jobs = [g.begin_iteration() for g in groups]
        rollouts = collect_rollouts(jobs, self.run.subs, steps=self.run.vector_steps,
                                    macro_duration=self.run.cfg.macro_duration)
        t2 = time.perf_counter()
        results = finish_iterations(groups, rollouts)
        t3 = time.perf_counter()
        out = [(r, g.state()) for r, g in zip(results, groups)]
        return out, {"load": t1 - t0, "rollout": t2 - t1, "masters": t3 - t2, "state": time.perf_counter() - t3}

    def close(self) -> None:
        self.run.close()


class RayTrainer(MetaTrainer):
    """The meta-loop with its groups in Ray actors (see the module's docstring); the same interface and
    checkpoints as ``MetaTrainer``. ``MissingExtraError`` where ray is not installed."""

    def __init__(self, cfg: RunConfig, out: Any = None) -> None:
        self._ray = require("ray", "--engine ray")
        self._started_ray = False
        self.actors: list[Any] = []
        super().__init__(cfg, out)  # checks everything and builds φ; no groups here (_build_groups)
        c = self.cfg
        if c.env_workers:
            print("mlsh: note: --env-workers is for the local engine; with --engine ray each worker steps its "
                  "groups' envs itself", file=sys.stderr)
        self.restarts = 0
        self.timings: list[dict[str, Any]] = []  # per iteration: where the time went (benchmarks read it)
        try:
            self._connect()
            cpus = int(self._ray.cluster_resources().get("CPU", 1))
            self.num_workers = min(c.workers or max(1, cpus), c.groups)
            if self.num_workers > cpus:
                raise ValueError(f"--workers {self.num_workers} needs {self.num_workers} CPUs (one per worker), but "
                                 f"the Ray cluster has {cpus}; use --workers {cpus} or fewer, or add nodes")
            self.layout = [list(range(w, c.groups, self.num_workers)) for w in range(self.num_workers)]
            self._actor_cls = self._ray.remote(num_cpus=1, max_restarts=0)(GroupWorker)
            self.actors = [self._spawn(w) for w in range(self.num_workers)]
            states: dict[int, Any] = {}
            for part in self._get([a.states.remote() for a in self.actors], "starting the workers"):
                states.update(part)
            self.group_states = [states[g] for g in range(c.groups)]
        except BaseException:
            self.close()
            raise

    def _build_groups(self) -> list[Group]:
        return []  # they live in the workers; the driver keeps their states (self.group_states)

    # -- Ray ---------------------------------------------------------------------------------------
    def _connect(self) -> None:
        ray = self._ray
        if ray.is_initialized():  # e.g. a script or a test that started Ray itself
            return
        import logging

        # Ray runs its workers at niceness 15 by default; on a machine with other work they would then wait
        # behind it while the driver waits for them. Ours run at the driver's priority, as the local engine's
        # process does (a cluster started with 'ray start' keeps its own setting).
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(address=self.cfg.ray_address, include_dashboard=False, logging_level=logging.WARNING)
        self._started_ray = True

    def _spawn(self, w: int) -> Any:
        return self._actor_cls.options(name=None).remote(self.cfg.to_json(), self.layout[w])

    def _get(self, refs: list[Any], what: str) -> list[Any]:
        try:
            return self._ray.get(refs, timeout=self.cfg.worker_timeout)
        except self._ray.exceptions.GetTimeoutError:
            raise TrainingError(f"the Ray workers did not answer within {self.cfg.worker_timeout:g} s "
                                f"(--worker-timeout) while {what}; {self.kept()}") from None

    def _lost(self, exc: BaseException) -> bool:
        errors = tuple(e for e in (getattr(self._ray.exceptions, n, None) for n in LOST_ERRORS) if e is not None)
        return isinstance(exc, errors) and not isinstance(exc, self._ray.exceptions.RayTaskError)

    def describe_engine(self) -> str:
        res = self._ray.cluster_resources()
        nodes = sum(1 for n in self._ray.nodes() if n.get("Alive"))
        per = "/".join(str(len(groups)) for groups in self.layout)
        return (f"engine ray: {self.num_workers} workers (groups per worker {per}); cluster {nodes} node(s), "
                f"{res.get('CPU', 0):g} CPUs, {res.get('memory', 0) / 2**30:.1f} GiB memory")

    def worker_pids(self) -> list[int]:
        """The process id of each worker (a test kills one to check the recovery)."""
        return self._get([a.pid.remote() for a in self.actors], "asking for their process ids")

    # -- one iteration ----------------------------------------------------------------------------
    def step(self) -> tuple[list[GroupResult], list[dict[str, float]]]:
        c = self.cfg
        sampler_before = self.task_sampler.state()
        dealt: dict[int, list[Any]] = {g: [] for g in range(c.groups)}
        needs = [tasks_needed(s, c.warmup, c.joint) for s in self.group_states]
        for at in (0, 1):  # all starts, then all ends, in group order: the local engine's order of draws
            for g, need in enumerate(needs):
                if need[at]:
                    dealt[g].append(self.task_sampler())
        t0 = time.perf_counter()
        acting = self._ray.put([sub.acting_state() for sub in self.subs])
        t1 = time.perf_counter()
        done, worker_times = self._run_workers(acting, dealt, sampler_before)
        t2 = time.perf_counter()
        results = [done[g][0] for g in range(c.groups)]
        self.group_states = [done[g][1] for g in range(c.groups)]
        sub_metrics = self._update_subs(results)
        self.timings.append({"broadcast": t1 - t0, "workers": t2 - t1, "update": time.perf_counter() - t2,
                             "worker": worker_times})
        del self.timings[:-100]
        return results, sub_metrics

    def _run_workers(self, acting: Any, dealt: dict[int, list[Any]], sampler_before: dict[str, Any]
                     ) -> tuple[dict[int, tuple[GroupResult, dict[str, Any]]], list[dict[str, float]]]:
        ray, c = self._ray, self.cfg

        def call(w: int) -> tuple[Any, float]:
            return self.actors[w].iterate.remote(acting, {g: dealt[g] for g in self.layout[w]}), time.monotonic()

        pending = {w: call(w) for w in range(self.num_workers)}
        done: dict[int, tuple[GroupResult, dict[str, Any]]] = {}
        times: list[dict[str, float]] = [{} for _ in range(self.num_workers)]
        while pending:
            by_ref = {ref: w for w, (ref, _) in pending.items()}
            ready, _ = ray.wait(list(by_ref), num_returns=len(by_ref), timeout=POLL_S)
            for ref in ready:
                w = by_ref[ref]
                try:
                    out, times[w] = ray.get(ref)
                except Exception as exc:
                    if not self._lost(exc):
                        raise  # the groups' own error (a non-finite reward, a bug): not a lost worker
                    self._replace(w, type(exc).__name__, sampler_before)
                    pending[w] = call(w)
                    continue
                for result, state in out:
                    done[result.group] = (result, state)
                del pending[w]
            now = time.monotonic()
            for w, (_, since) in list(pending.items()):
                if now - since > c.worker_timeout:
                    self._replace(w, f"no answer within {c.worker_timeout:g} s (--worker-timeout)", sampler_before)
                    pending[w] = call(w)
        return done, times

    def _replace(self, w: int, why: str, sampler_before: dict[str, Any]) -> None:
        """A fresh actor for worker ``w`` with its groups' states from the end of the last iteration."""
        c = self.cfg
        self.restarts += 1
        groups = ",".join(map(str, self.layout[w]))
        if self.restarts > c.max_restarts:
            self.task_sampler.load_state(sampler_before)  # the state of the last complete iteration
            if self.out is not None:
                self.save()
            raise WorkerLost(f"Ray worker {w} (groups {groups}) was lost in iteration {self.iteration} ({why}) and "
                             f"the {c.max_restarts} restart(s) allowed (--max-restarts) are used up; {self.kept()}")
        print(f"[mlsh] Ray worker {w} (groups {groups}) lost in iteration {self.iteration} ({why}); restart "
              f"{self.restarts} of {c.max_restarts}: a fresh worker repeats this iteration of its groups",
              file=sys.stderr, flush=True)
        try:
            self._ray.kill(self.actors[w], no_restart=True)
        except Exception:  # already gone
            pass
        self.actors[w] = self._spawn(w)
        self.actors[w].load.remote({g: self.group_states[g] for g in self.layout[w]})  # runs before its next call

    # -- state ------------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        state = super().state()
        state["groups"] = list(self.group_states)
        return state

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self.group_states = list(state["groups"])
        self._get([a.load.remote({g: self.group_states[g] for g in self.layout[w]})
                   for w, a in enumerate(self.actors)], "loading the checkpoint's groups")

    def close(self) -> None:
        ray = self._ray
        for actor in self.actors:
            try:
                ray.kill(actor, no_restart=True)
            except Exception:  # already gone
                pass
        self.actors = []
        if self._started_ray and ray.is_initialized():
            ray.shutdown()
            self._started_ray = False
        super().close()

