"""The Python API: ``Run`` (build, train, evaluate, save, load a meta-training run) and ``Hierarchy`` (a
trained φ, loaded without any env, adapted to a new task by a fresh master, acting step by step).

Both are thin layers over ``MetaTrainer`` and ``Group``: a run trained here and one trained by the
``mlsh`` command are the same, checkpoint for checkpoint.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

from mlsh_core import checkpoint, registry
from mlsh_core.evaluation import EVAL_SEED, EVAL_TASKS, EvalResult, check_transfer, evaluate
from mlsh_core.group import Group
from mlsh_core.learner import Learner, LearnerContext
from mlsh_core.tasks import Task
from mlsh_core.trainer import CHECKPOINT_NAME, MetaTrainer, RunConfig, build_tasks, write_run_record

Callback = Callable[[list[dict[str, Any]]], Any]  # rows of one iteration -> True to stop training


class Run:
    """One meta-training run: ``Run(RunConfig(...))`` or ``Run(task="moving_bandits", warmup=2, ...)``.

    With ``out`` the run logs into that folder as the ``mlsh`` command does (``metrics.csv``,
    checkpoints, TensorBoard files); without it, it trains in memory until ``save(folder)``.
    """

    def __init__(self, config: RunConfig | None = None, *, out: str | Path | None = None, **settings: Any) -> None:
        if config is not None and settings:
            raise TypeError("give a RunConfig or keyword settings, not both")
        from mlsh_core.engines import make_trainer

        self.trainer = make_trainer(config if config is not None else RunConfig(**settings), out)

    @classmethod
    def load(cls, run_dir: str | Path, **overrides: Any) -> "Run":
        """The run saved in ``run_dir``, ready to train on (``total_steps=...`` may be overridden)."""
        run = cls.__new__(cls)
        run.trainer = MetaTrainer.from_checkpoint(run_dir, **overrides)
        return run

    @property
    def config(self) -> RunConfig:
        """The resolved settings (the task's defaults filled in)."""
        return self.trainer.cfg

    @property
    def env_steps(self) -> int:
        return self.trainer.env_steps

    @property
    def iteration(self) -> int:
        return self.trainer.iteration

    def train(self, total_steps: int | None = None, callback: Callback | None = None) -> bool:
        """Train until ``total_steps`` env steps in all (default: the config's).

        ``callback(rows)`` gets each iteration's metrics, one dict per group (``episode_return_mean``,
        ``phase``, ``master/...`` and ``subN/...`` losses); returning True stops training there.
        Returns whether the callback stopped it.
        """
        if total_steps is not None:
            if total_steps < 1:
                raise ValueError(f"total_steps must be a positive integer, got {total_steps}")
            self.trainer.cfg = dataclasses.replace(self.trainer.cfg, total_steps=int(total_steps))
        return self.trainer.train(callback)

    def evaluate(self, tasks: int = EVAL_TASKS, iterations: int | None = None, *, seed: int = EVAL_SEED,
                 random_choice_prob: float = 0.0, task: str | None = None) -> EvalResult:
        """A fresh master on each of ``tasks`` unseen tasks for ``iterations`` (default W), φ frozen.

        ``task`` names another task distribution with the same spaces (a transfer test).
        """
        other = None
        if task is not None and task != self.config.task:
            other = build_tasks(dataclasses.replace(self.config, task=task))
            check_transfer(self.trainer, other)
        return evaluate(self.trainer, tasks, iterations, seed, random_choice_prob, other)

    def save(self, run_dir: str | Path | None = None) -> Path:
        """Write ``checkpoint.mlsh`` and ``config.json`` into ``run_dir`` (default: the run's folder)."""
        folder = Path(run_dir) if run_dir is not None else self.trainer.out
        if folder is None:
            raise ValueError("this run has no folder: give one, run.save('runs/my-run')")
        folder.mkdir(parents=True, exist_ok=True)
        checkpoint.save(folder / CHECKPOINT_NAME, self.trainer.state())
        write_run_record(folder, self.trainer)
        return folder

    def hierarchy(self) -> "Hierarchy":
        """The run's sub-policies as a Hierarchy (shared, not copied: training the run moves them too)."""
        return Hierarchy(self.trainer.subs, self.config, self.trainer.obs_space, self.trainer.act_space)

    def close(self) -> None:
        self.trainer.close()

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Hierarchy:
    """Trained sub-policies φ and, once ``adapt`` has trained one, a master for a task.

    ``act(obs)`` runs the hierarchy one env step at a time as training did: the master picks a
    sub-policy at the first step of an episode and every N steps after (``macro_duration``), and that
    sub-policy picks the action. Call ``reset()`` at the start of every episode.
    """

    def __init__(self, subs: Sequence[Learner], config: RunConfig, observation_space: gym.Space,
                 action_space: gym.Space) -> None:
        self.subs, self.config = list(subs), config
        self.observation_space, self.action_space = observation_space, action_space
        self.master: Learner | None = None
        self.task: Task = None
        self.active: int | None = None  # the sub-policy acting now
        self._t = 0  # env steps since the episode started

    @classmethod
    def load(cls, run_dir: str | Path) -> "Hierarchy":
        """φ from a run folder's checkpoint, without building any env or the run's groups."""
        state = checkpoint.load(Path(run_dir) / CHECKPOINT_NAME)
        try:
            cfg = RunConfig(**state["config"])
        except TypeError as exc:
            raise checkpoint.CheckpointError(f"checkpoint in {run_dir} has an incompatible config: {exc}") from exc
        spaces = state.get("spaces")
        if spaces is not None:
            obs_space = checkpoint.space_from_state(spaces["observation"])
            act_space = checkpoint.space_from_state(spaces["action"])
        else:  # a checkpoint that does not record its spaces: one env tells them
            env = build_tasks(cfg).make_env()
            obs_space, act_space = env.observation_space, env.action_space
            env.close()
        sub_cls = registry.load_learner(cfg.sub)
        context = LearnerContext(role="sub", index=0, num_envs=cfg.groups * cfg.envs_per_group,
                                 macro_duration=cfg.macro_duration, warmup=cfg.warmup, joint=cfg.joint,
                                 rollout_steps=cfg.rollout_steps)
        subs = []
        for k, sub_state in enumerate(state["subs"]):
            sub = sub_cls(obs_space, act_space, dataclasses.replace(context, index=k), cfg.sub_opts, 0)
            sub.load_state(sub_state)
            subs.append(sub)
        return cls(subs, cfg, obs_space, act_space)

    @property
    def num_subs(self) -> int:
        return len(self.subs)

    @property
    def macro_duration(self) -> int:
        return int(self.config.macro_duration)

    def _master(self, group: int, seed: int) -> Learner:
        cfg = self.config
        context = LearnerContext(role="master", index=group, num_envs=cfg.envs_per_group,
                                 macro_duration=cfg.macro_duration, warmup=cfg.warmup, joint=cfg.joint,
                                 rollout_steps=cfg.rollout_steps)
        return registry.load_learner(cfg.master)(self.observation_space, gym.spaces.Discrete(self.num_subs),
                                                 context, cfg.master_opts, seed)

    def adapt(self, task: Task, iterations: int | None = None, *, seed: int = 0, random_choice_prob: float = 0.0,
              callback: Callable[[int, float], Any] | None = None) -> list[float]:
        """Train a fresh master on ``task`` (plain data of the run's task distribution) for ``iterations``
        (default W) with φ frozen, as ``evaluate`` does; returns its mean episode return per iteration.

        ``callback(iteration, mean_return)`` after each iteration; returning True stops there.
        """
        cfg = self.config
        iterations = cfg.warmup if iterations is None else int(iterations)
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        group = Group(0, build_tasks(cfg), self._master, envs=cfg.envs_per_group, steps_per_iteration=cfg.rollout_steps,
                      macro_duration=cfg.macro_duration, warmup=iterations, joint=1, first_warmup=iterations,
                      random_choice_prob=random_choice_prob, switch_mode=cfg.switch_mode, gamma=cfg.gamma,
                      lam=cfg.lam, seed=seed, new_tasks=False)
        curve = []
        try:
            group.start_task(task)
            for it in range(iterations):
                curve.append(group.run_iteration(self.subs).episode_return_mean)
                if callback is not None and callback(it, curve[-1]):
                    break
        finally:
            group.close()
        self.master, self.task = group.master, task
        self.reset()
        return curve

    def reset(self) -> None:
        """A new episode: the master chooses at the next ``act``."""
        self._t = 0
        self.active = None

    @property
    def steps_to_next_choice(self) -> int:
        """Env steps until the master chooses again (0: at the next ``act``)."""
        return 0 if self.active is None else (-self._t) % self.macro_duration

    def act(self, obs: np.ndarray, sub: int | None = None) -> np.ndarray:
        """The action for one observation; ``sub=k`` forces sub-policy k instead of asking the master."""
        obs = np.asarray(obs, dtype=np.float32)[None]
        ids = np.zeros(1, dtype=np.int64)
        if sub is not None:
            if not 0 <= sub < self.num_subs:
                raise ValueError(f"sub must be a sub-policy index in 0..{self.num_subs - 1}, got {sub}")
            self.active = int(sub)
        elif self.steps_to_next_choice == 0:
            if self.master is None:
                raise ValueError("no master yet: adapt(task) trains one, or force a sub-policy with act(obs, sub=k)")
            self.active = int(np.asarray(self.master.act(obs, ids, False)[0]).reshape(-1)[0])
        action, _ = self.subs[self.active].act(obs, ids, False)
        self._t += 1
        return np.asarray(action)[0]
