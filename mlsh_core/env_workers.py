"""Env worker processes: the groups' vector envs stepped in parallel, one process per core.

The rollout is bound by the simulator on the 3D tasks (a MuJoCo Ant step costs far more than acting),
so the envs are what to spread over cores. ``EnvWorkers(P)`` starts P processes and the trainer's own
process is one more slot: group g's vector env lives in slot ``g % (P + 1)``, slot P being the
trainer's process, so on C free cores ``P = C - 1`` keeps every core stepping while none sits idle
waiting for the others. ``make_vec(tasks, n, group)`` returns a ``RemoteVectorEnv`` proxy for a group
of a worker, or ``None`` for a group that stays in the trainer's process.

Every step of a worker's groups is one message each way: the rollout posts each group's actions
(``step_async``); once all of a worker's groups are posted they go in one message, so the workers step
while the trainer steps its own groups, and ``step_wait`` collects. On a VM a process that sleeps on
its pipe and is woken thousands of times a second ran MuJoCo 2x slower (measured), which kept the
first design (the trainer only acting, a message per group per step) slower than no workers; hence
few messages, and polling the pipe briefly before sleeping on it (``_spin``). Acting, views and
updates stay in the trainer's process: a group's trajectory is exactly the one its local env would
give (same seeds, same order of calls), so a run's metrics do not depend on the number of workers.

Standard library and numpy only; the workers import the task's module (and so MuJoCo) themselves.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np

from mlsh_core.tasks import TaskDistribution


class EnvWorkerError(RuntimeError):
    """A worker process failed (its env raised, or the process died)."""


SPIN_SECONDS = 0.005  # how long a process polls its pipe before it sleeps on it, when it has a core of its own


def _spin(conn: Connection, seconds: float) -> None:
    """Poll ``conn`` for up to ``seconds`` before a blocking read: a vCPU that sleeps and is woken
    thousands of times a second (each step's reply) runs 2x slower on a VM, measured; polling keeps
    it awake through the trainer's acting, which takes milliseconds, and still sleeps through updates.
    Only with a core per process: otherwise a polling process takes the core that the one it waits
    for needs."""
    deadline = time.perf_counter() + seconds
    while seconds > 0 and not conn.poll() and time.perf_counter() < deadline:
        pass


def spin_seconds(num_workers: int) -> float:
    """``SPIN_SECONDS`` when the workers and the trainer have a core each (of those this process may
    use), else 0."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return SPIN_SECONDS if num_workers + 1 <= cores else 0.0


def _serve(conn: Connection, spin: float = 0.0) -> None:
    """A worker's loop: (command, group, payload) in, (ok, result) out, in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the trainer's to handle; it closes us
    envs: dict[int, gym.vector.VectorEnv] = {}
    while True:
        try:
            _spin(conn, spin)
            cmd, group, payload = conn.recv()
        except (EOFError, OSError):
            break
        try:
            if cmd == "step":  # payload: {group: actions} of every group of this worker that steps now
                result: Any = {g: envs[g].step(a) for g, a in payload.items()}
            elif cmd == "reset":
                result = envs[group].reset(**payload)
            elif cmd == "make":
                tasks, num_envs = payload
                env = envs[group] = tasks.make_vec(num_envs)
                result = (env.num_envs, env.single_observation_space, env.single_action_space, dict(env.metadata))
            elif cmd == "close":
                env = envs.pop(group, None)
                if env is not None:
                    env.close()
                result = None
            elif cmd == "exit":
                conn.send((True, None))
                break
            else:
                raise ValueError(f"unknown command {cmd!r}")
            conn.send((True, result))
        except Exception as exc:  # the env's error goes back to the trainer, with its traceback
            conn.send((False, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    for env in envs.values():
        env.close()


class EnvWorkers:
    """``num_workers`` processes hosting vector envs, beside the trainer's own process: group g lives in
    slot ``g % (num_workers + 1)``, where slot ``num_workers`` is the trainer's process."""

    def __init__(self, num_workers: int, start_method: str = "spawn") -> None:
        if not isinstance(num_workers, int) or num_workers < 1:
            raise ValueError(f"env workers must be a positive integer, got {num_workers!r}")
        ctx = mp.get_context(start_method)  # spawn: no copy of the trainer's torch/jax state in the workers
        spin = spin_seconds(num_workers)
        self._conns: list[Connection] = []
        self._channels: list[_Channel] = []
        self._procs = []
        for i in range(num_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child, spin), name=f"mlsh-env-worker-{i}", daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._channels.append(_Channel(parent, spin))
            self._procs.append(proc)

    @property
    def num_workers(self) -> int:
        return len(self._conns)

    def slot(self, group: int) -> int:
        """The worker that steps ``group``'s envs; ``num_workers`` means the trainer's own process."""
        return group % (len(self._conns) + 1)

    def make_vec(self, tasks: TaskDistribution, num_envs: int, group: int) -> "RemoteVectorEnv | None":
        """Build ``tasks.make_vec(num_envs)`` in group ``group``'s worker (``tasks`` must pickle) and
        return its proxy; ``None`` for a group that the trainer's process steps itself."""
        slot = self.slot(group)
        if slot == len(self._conns):
            return None
        env = RemoteVectorEnv(self._channels[slot], group)
        env._send("make", (tasks, num_envs))
        n, obs_space, act_space, metadata = env._recv()
        env._setup(n, obs_space, act_space, metadata)
        return env

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("exit", -1, None))
                conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
        self._conns, self._procs = [], []


class _Channel:
    """A worker's pipe, shared by its groups' proxies: their steps go as one message each way.

    ``post`` queues a group's actions and sends the queue once every group of the worker that is
    stepping has posted (or at once, when ``collect`` asks for a group whose actions are queued); the
    reply holds every sent group's result until that group collects it."""

    def __init__(self, conn: Connection, spin: float = 0.0) -> None:
        self.conn, self.spin = conn, spin
        self.groups: set[int] = set()  # the groups whose envs live in this worker
        self.queued: dict[int, np.ndarray] = {}
        self.sent: set[int] = set()
        self.results: dict[int, Any] = {}

    def post(self, group: int, actions: np.ndarray) -> None:
        if group in self.queued or group in self.sent or group in self.results:
            raise EnvWorkerError(f"group {group} stepped again before step_wait collected its last step")
        self.queued[group] = actions
        if len(self.queued) + len(self.sent) + len(self.results) == len(self.groups):
            self.flush()

    def drain(self) -> None:
        """Send what is queued and keep its reply: another command may then go down the pipe."""
        self.flush()
        if self.sent:
            self.results.update(_reply(self.conn, min(self.sent)))
            self.sent.clear()

    def flush(self) -> None:
        if self.queued:
            self.conn.send(("step", -1, self.queued))
            self.sent.update(self.queued)
            self.queued = {}

    def collect(self, group: int) -> Any:
        if group in self.queued:
            self.flush()
        if group not in self.results:
            if group not in self.sent:
                raise EnvWorkerError(f"step_wait for group {group} without a step_async before it")
            self.results.update(_reply(self.conn, group, self.spin))
            self.sent.difference_update(self.results)
        return self.results.pop(group)


def _reply(conn: Connection, group: int, spin: float = 0.0) -> Any:
    try:
        _spin(conn, spin)
        ok, result = conn.recv()
    except (EOFError, OSError) as exc:
        raise EnvWorkerError(f"the env worker of group {group} died") from exc
    if not ok:
        raise EnvWorkerError(f"group {group}'s env failed in its worker: {result}")
    return result


class RemoteVectorEnv(gym.vector.VectorEnv):
    """A vector env in a worker process; ``step`` is ``step_async`` then ``step_wait``."""

    def __init__(self, channel: _Channel, group: int) -> None:
        self._channel, self._group = channel, group
        self._waiting = False
        channel.groups.add(group)

    def _setup(self, num_envs: int, obs_space: gym.Space, act_space: gym.Space, metadata: dict) -> None:
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = obs_space, act_space
        self.observation_space = gym.vector.utils.batch_space(obs_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(act_space, num_envs)
        self.metadata = metadata

    def _send(self, cmd: str, payload: Any) -> None:
        try:
            self._channel.drain()  # replies come in order: steps in flight first
            self._channel.conn.send((cmd, self._group, payload))
        except (BrokenPipeError, OSError) as exc:
            raise EnvWorkerError(f"the env worker of group {self._group} is gone ({exc})") from exc

    def _recv(self) -> Any:
        return _reply(self._channel.conn, self._group)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        self._send("reset", {"seed": seed, "options": options})
        return self._recv()

    def step_async(self, actions: np.ndarray) -> None:
        """Queue this step; it goes to the worker with its other groups' (see ``_Channel``)."""
        try:
            self._channel.post(self._group, np.asarray(actions))
        except (BrokenPipeError, OSError) as exc:
            raise EnvWorkerError(f"the env worker of group {self._group} is gone ({exc})") from exc
        self._waiting = True

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        self._waiting = False
        try:
            return self._channel.collect(self._group)
        except (BrokenPipeError, OSError) as exc:
            raise EnvWorkerError(f"the env worker of group {self._group} is gone ({exc})") from exc

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        self.step_async(actions)
        return self.step_wait()

    def close(self, **kwargs: Any) -> None:
        if self._channel.conn.closed:
            return
        try:
            if self._waiting:
                self.step_wait()
            self._send("close", None)
            self._recv()
        except EnvWorkerError:
            pass
        self._channel.groups.discard(self._group)
