"""Shared machinery: a batched ``Core`` holds the state of E sub-envs; two thin gymnasium front ends wrap it.

Why: the rules of each task family are written once, batched over E sub-envs in numpy. The single
``gym.Env`` is the core with E = 1 and the vector env is the same core with E sub-envs, so the two
are identical by construction. Each sub-env owns a numpy Generator (seeded like gymnasium's
SyncVectorEnv: ``seed + i``) and draws all of its randomness from it at its own resets, so a sub-env's
trajectory does not depend on E, on its neighbours, or on which front end runs it.
"""
from __future__ import annotations

import abc
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

RENDER_MODES = ["rgb_array"]


class Core(abc.ABC):
    """Batched state and rules of E sub-envs of one task family (all on the same task).

    Subclasses set ``observation_space``/``action_space`` (of one sub-env) and ``default_task``,
    and implement ``validate_task``, ``reset_envs``, ``step``, ``observe`` and ``render_frame``.
    """

    observation_space: spaces.Box
    action_space: spaces.Discrete
    default_task: Any = 0

    def __init__(self, num_envs: int) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self.task = self.default_task

    def set_task(self, task: Any) -> None:
        """Put every sub-env on ``task`` (takes effect from the next reset of each sub-env)."""
        self.task = self.validate_task(task)

    @abc.abstractmethod
    def validate_task(self, task: Any) -> Any:
        """Return the task in canonical form, or raise ValueError naming the valid range."""

    @abc.abstractmethod
    def reset_envs(self, idx: np.ndarray) -> None:
        """Start a new episode in sub-envs ``idx``, drawing randomness from ``self.rngs[i]``."""

    @abc.abstractmethod
    def step(self, actions: np.ndarray) -> np.ndarray:
        """Apply one (validated, integer) action per sub-env; return the (E,) float64 rewards."""

    @abc.abstractmethod
    def observe(self) -> np.ndarray:
        """A fresh (E, *obs_shape) float32 array of the current observations."""

    @abc.abstractmethod
    def render_frame(self, i: int) -> np.ndarray:
        """An HxWx3 uint8 image of sub-env ``i``."""

    def agent_pixel(self, i: int) -> tuple[float, float]:
        """Where sub-env ``i``'s agent is drawn in ``render_frame`` (row, col): the sub-policy pictures use it."""
        raise NotImplementedError(f"{type(self).__name__} does not say where its agent is drawn")

    def check_actions(self, actions: Any) -> np.ndarray:
        """Actions as an (E,) integer array; ValueError for a wrong shape or an out-of-range action."""
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            a = a.reshape(-1) if a.size == self.num_envs else a
            if a.shape != (self.num_envs,):
                raise ValueError(f"expected {self.num_envs} actions, got an array of shape {np.shape(actions)}")
        if a.dtype.kind not in "iu":
            if not np.all(np.mod(a, 1) == 0):
                raise ValueError(f"actions must be integers in 0..{self.action_space.n - 1}, got {a}")
            a = a.astype(np.int64)
        if a.min() < 0 or a.max() >= self.action_space.n:
            raise ValueError(f"actions must be in 0..{self.action_space.n - 1}, got {a}")
        return a


def check_int_task(task: Any, valid: range | Sequence[int], what: str) -> int:
    """``task`` as a Python int if it is an integer in ``valid``; else ValueError that names the range."""
    if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or int(task) not in valid:
        raise ValueError(f"task must be {what}, got {task!r}")
    return int(task)


def _pop_task(core: Core, options: dict[str, Any] | None) -> None:
    if options and "task" in options:
        core.set_task(options["task"])


def _check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
    return render_mode


class CoreEnv(gym.Env):
    """A single gymnasium env: the family's core with one sub-env.

    It never truncates on its own: ``gym.make`` adds the TimeLimit from the registered
    ``max_episode_steps`` (the vector env counts steps itself). ``reset(options={"task": t})``
    puts it on task ``t``; a reset without a task keeps the current one.
    """

    core_cls: type[Core]
    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **core_kwargs: Any) -> None:
        self.render_mode = _check_render_mode(render_mode)
        self._core = self.core_cls(1, **core_kwargs)
        self.observation_space = self._core.observation_space
        self.action_space = self._core.action_space

    @property
    def task(self) -> Any:
        """The current task."""
        return self._core.task

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        _pop_task(self._core, options)
        self._core.rngs[0] = self.np_random
        self._core.reset_envs(np.zeros(1, dtype=np.intp))
        return self._core.observe()[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        reward = self._core.step(self._core.check_actions(np.asarray(action).reshape(1)))
        return self._core.observe()[0], float(reward[0]), False, False, {}

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self._core.render_frame(0)
        return None

    @property
    def agent_pixel(self) -> tuple[float, float]:
        """The agent's (row, col) in the frames ``render()`` returns."""
        return self._core.agent_pixel(0)


class CoreVectorEnv(VectorEnv):
    """A natively vectorised env: the family's core with ``num_envs`` sub-envs.

    Same-step autoreset, as gymnasium's SyncVectorEnv with ``AutoresetMode.SAME_STEP``: when a
    sub-env's episode ends, the returned observation is already the reset one and the true final
    observation is in ``info["final_obs"]`` (object array, mask ``info["_final_obs"]``). Episodes
    are truncated after ``max_episode_steps`` steps (the families never terminate).
    ``reset(seed=s)`` seeds sub-env i with ``s + i`` (a list gives one seed per sub-env), so
    sub-env i replays the single env reset with seed ``s + i``.
    """

    core_cls: type[Core]
    default_episode_steps: int
    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10,
                                "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 render_mode: str | None = None, **core_kwargs: Any) -> None:
        self.render_mode = _check_render_mode(render_mode)
        self._core = self.core_cls(num_envs, **core_kwargs)
        self.num_envs = self._core.num_envs
        self.max_episode_steps = self.default_episode_steps if max_episode_steps is None else int(max_episode_steps)
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.single_observation_space = self._core.observation_space
        self.single_action_space = self._core.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._no_term = np.zeros(self.num_envs, dtype=bool)

    @property
    def task(self) -> Any:
        """The current task (shared by all sub-envs)."""
        return self._core.task

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        E = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * E
        elif isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
            seeds = [int(seed) + i for i in range(E)]
        else:
            seeds = list(seed)
            if len(seeds) != E:
                raise ValueError(f"a list of seeds must have num_envs={E} entries, got {len(seeds)}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(E, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (E,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({E},) with a True entry")
        _pop_task(self._core, options)
        idx = np.flatnonzero(mask)
        rngs = self._core.rngs
        for i in idx:
            if seeds[i] is not None or rngs[i] is None:
                rngs[i] = seeding.np_random(seeds[i])[0]
        self._core.reset_envs(idx)
        self._elapsed[idx] = 0
        return self._core.observe(), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        core = self._core
        rewards = core.step(core.check_actions(actions))
        self._elapsed += 1
        truncated = self._elapsed >= self.max_episode_steps
        obs = core.observe()
        info: dict[str, Any] = {}
        if truncated.any():
            idx = np.flatnonzero(truncated)
            final = np.full(self.num_envs, None, dtype=object)
            for i in idx:
                final[i] = obs[i].copy()
            core.reset_envs(idx)
            self._elapsed[idx] = 0
            obs = core.observe()
            info = {"final_obs": final, "_final_obs": truncated.copy(),
                    "final_info": {}, "_final_info": truncated.copy()}
        return obs, rewards, self._no_term.copy(), truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode == "rgb_array":
            return tuple(self._core.render_frame(i) for i in range(self.num_envs))
        return None


# ---------------------------------------------------------------- drawing with numpy (no pygame)

def blank(height: int, width: int, color: Sequence[int] = (255, 255, 255)) -> np.ndarray:
    """An HxWx3 uint8 canvas filled with ``color``."""
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = np.asarray(color, dtype=np.uint8)
    return img


def fill_rect(img: np.ndarray, r0: float, c0: float, r1: float, c1: float, color: Sequence[int]) -> None:
    """Fill rows [r0, r1) and columns [c0, c1) (clipped to the image)."""
    h, w = img.shape[:2]
    a, b = max(int(round(r0)), 0), min(int(round(r1)), h)
    c, d = max(int(round(c0)), 0), min(int(round(c1)), w)
    if a < b and c < d:
        img[a:b, c:d] = np.asarray(color, dtype=np.uint8)


def fill_disc(img: np.ndarray, row: float, col: float, radius: float, color: Sequence[int],
              ring: float | None = None) -> None:
    """Fill a disc (or, with ``ring``, an annulus of that width) centred at (row, col)."""
    h, w = img.shape[:2]
    a, b = max(int(row - radius), 0), min(int(row + radius) + 2, h)
    c, d = max(int(col - radius), 0), min(int(col + radius) + 2, w)
    if a >= b or c >= d:
        return
    rr, cc = np.ogrid[a:b, c:d]
    dist2 = (rr + 0.5 - row) ** 2 + (cc + 0.5 - col) ** 2
    mask = dist2 <= radius**2
    if ring is not None:
        mask &= dist2 >= (radius - ring) ** 2
    img[a:b, c:d][mask] = np.asarray(color, dtype=np.uint8)
