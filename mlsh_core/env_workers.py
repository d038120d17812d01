"""Env worker processes: the groups' vector envs stepped in parallel, one process per core.

The rollout is bound by the simulator on the 3D tasks (a MuJoCo Ant step costs far more than acting),
so the envs are what to spread over cores. ``EnvWorkers(W)`` starts W processes; ``make_vec(tasks, n,
group)`` builds group ``group``'s vector env inside worker ``group % W`` and returns a
``RemoteVectorEnv`` proxy. The rollout sends every group's actions first (``step_async``) and then
collects the results (``step_wait``), so the workers step their groups at the same time while the
trainer's process waits. Acting, views and updates stay in the trainer's process: a group's
trajectory is exactly the one its local env would give (same seeds, same order of calls), so a run's
metrics do not depend on the number of workers.

Standard library and numpy only; the workers import the task's module (and so MuJoCo) themselves.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import traceback
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np

from mlsh_core.tasks import TaskDistribution


class EnvWorkerError(RuntimeError):
    """A worker process failed (its env raised, or the process died)."""


def _serve(conn: Connection) -> None:
    """A worker's loop: (command, group, payload) in, (ok, result) out, in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the trainer's to handle; it closes us
    envs: dict[int, gym.vector.VectorEnv] = {}
    while True:
        try:
            cmd, group, payload = conn.recv()
        except (EOFError, OSError):
            break
        try:
            if cmd == "step":
                result: Any = envs[group].step(payload)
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
    """``num_workers`` processes hosting vector envs; a group's env lives in worker ``group % num_workers``."""

    def __init__(self, num_workers: int, start_method: str = "spawn") -> None:
        if not isinstance(num_workers, int) or num_workers < 1:
            raise ValueError(f"env workers must be a positive integer, got {num_workers!r}")
        ctx = mp.get_context(start_method)  # spawn: no copy of the trainer's torch/jax state in the workers
        self._conns: list[Connection] = []
        self._procs = []
        for i in range(num_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child,), name=f"mlsh-env-worker-{i}", daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    @property
    def num_workers(self) -> int:
        return len(self._conns)

    def make_vec(self, tasks: TaskDistribution, num_envs: int, group: int) -> "RemoteVectorEnv":
        """Build ``tasks.make_vec(num_envs)`` in a worker (``tasks`` must pickle) and return its proxy."""
        conn = self._conns[group % len(self._conns)]
        env = RemoteVectorEnv(conn, group)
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


class RemoteVectorEnv(gym.vector.VectorEnv):
    """A vector env in a worker process; ``step`` is ``step_async`` then ``step_wait``."""

    def __init__(self, conn: Connection, group: int) -> None:
        self._conn, self._group = conn, group
        self._waiting = False

    def _setup(self, num_envs: int, obs_space: gym.Space, act_space: gym.Space, metadata: dict) -> None:
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = obs_space, act_space
        self.observation_space = gym.vector.utils.batch_space(obs_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(act_space, num_envs)
        self.metadata = metadata

    def _send(self, cmd: str, payload: Any) -> None:
        try:
            self._conn.send((cmd, self._group, payload))
        except (BrokenPipeError, OSError) as exc:
            raise EnvWorkerError(f"the env worker of group {self._group} is gone ({exc})") from exc

    def _recv(self) -> Any:
        try:
            ok, result = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise EnvWorkerError(f"the env worker of group {self._group} died") from exc
        if not ok:
            raise EnvWorkerError(f"group {self._group}'s env failed in its worker: {result}")
        return result

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        self._send("reset", {"seed": seed, "options": options})
        return self._recv()

    def step_async(self, actions: np.ndarray) -> None:
        self._send("step", np.asarray(actions))
        self._waiting = True

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        self._waiting = False
        return self._recv()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        self.step_async(actions)
        return self.step_wait()

    def close(self, **kwargs: Any) -> None:
        if self._conn.closed:
            return
        try:
            if self._waiting:
                self.step_wait()
            self._send("close", None)
            self._recv()
        except EnvWorkerError:
            pass
