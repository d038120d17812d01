"""The MLSH humanoid course: walk forward upright, or crawl backward under a ceiling (gymnasium MujocoEnv).

One model (``assets/humanoid_course.xml``: floor, a mocap ceiling, a humanoid with the classic
17-actuator body and Humanoid-v5's physics options) serves every task; a task only moves the
ceiling, so the model compiles once per env and the spaces never change.

Tasks (plain strings):

- ``"walk"``: reward = 5 (alive, while healthy) + 1.25 * forward velocity - 0.1 * |action|^2; healthy
  while the torso height z is in (1.0, 2.0), as Humanoid-v5 (the ceiling is parked out of reach).
- ``"crawl"``: the ceiling's bottom face is at ``CEILING_HEIGHT`` = 0.8 m (a standing body is about
  1.7 m tall, so under it the body must crouch, kneel or crawl), its front edge ``CRAWL_GAP`` = 1 m
  behind the start; reward = 5 (alive) + 1.25 * backward velocity - 0.1 * |action|^2; healthy while
  z is in (0.25, 2.0): a low body (sitting, kneeling, on hands and knees or elbows: about 0.3-0.6)
  is fine, but a torso resting on the floor (lying flat: 0.07-0.13) is a fall. The ceiling reaches
  3 m up, so nothing can climb onto it; it is 20 m wide (drawn 6 m wide) and 30 m long.
- ``"combination"`` (the transfer task): walk rules until the torso passes x > ``switch_x``
  (default 5 m), then crawl rules for the rest of the episode, with the ceiling lowered behind the
  body, its front edge ``SWITCH_GAP`` = 0.6 m behind the torso. The step that crosses the line is
  still scored and terminated by the walk rules (its motion was walking); the next one by crawl rules.

Why these rewards: a velocity (progress) term with a control cost, as Humanoid-v5 and the original
code's humanoid tasks pay, gives PPO a signal at every step; the alive bonus with termination on a
fall is Humanoid-v5's (a humanoid that falls cannot get up, so an episode that goes on would only
add steps without signal). The master's view stays correct: an episode that ends inside a macro step
closes that macro step there, with the sum of its rewards so far.

Velocities are of the centre of mass over one env step (dt = 0.015 s), as in Humanoid-v5. Every
episode starts from the same standing pose (Humanoid-v5's, with its uniform ±0.01 noise on qpos and
qvel), so the first observation does not depend on the task. No contact cost (Humanoid-v5's weight
is 5e-7 and needs an extra ``mj_rnePostConstraint`` per step).

Observation (46 float32): qpos without the torso's x and y (22: torso z, torso quaternion, 17 joint
angles), qvel (23), and one obstacle sensor: ``max(0, 1 - d / SENSOR_RANGE)`` where d is the
distance along -x from the torso to the ceiling's front edge (clipped at 0: 1 means under it), 0 when
there is no ceiling within ``SENSOR_RANGE`` = 0.8 m behind. The task itself is not observed: the
master infers it from reward. The sensor is what the combination needs (its master must see that
the ceiling came down to know when to switch to crawling); its range is shorter than the crawl gap,
so on Walk/Crawl both tasks look the same at reset and the ceiling shows only as the body nears it.
The combination lowers the ceiling inside the sensor range (0.6 m), so the switch is visible at once.

Episodes end (``terminated``) when the body is unhealthy under the current phase's rule; the
TimeLimit of 1000 steps comes from the registration. ``info`` on reset and step has ``agent_xy``
(torso xy), ``phase`` ("walk"/"crawl"), ``x_velocity`` (step only) and the reward terms (step only).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display (before mujoco loads)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces, utils  # noqa: E402
from gymnasium.envs.mujoco import MujocoEnv  # noqa: E402

from mlsh_envs.humanoid import DEFAULT_SWITCH_X

ASSET = Path(__file__).parent / "assets" / "humanoid_course.xml"

FRAME_SKIP = 5  # dt = 5 * 0.003 s, as Humanoid-v5
ALIVE_BONUS = 5.0
VELOCITY_WEIGHT = 1.25
CTRL_COST_WEIGHT = 0.1
RESET_NOISE = 1e-2
WALK_HEALTHY_Z = (1.0, 2.0)
CRAWL_HEALTHY_Z = (0.25, 2.0)
CEILING_HEIGHT = 0.8  # bottom face of the ceiling (m)
CEILING_HALF = np.array([15.0, 10.0, 1.1])  # the collision block's half-sizes, as in the xml
CRAWL_GAP = 1.0  # crawl: the ceiling's front edge starts this far behind the torso
SWITCH_GAP = 0.6  # combination: where the ceiling comes down, behind the torso at the switch
SENSOR_RANGE = 0.8  # the obstacle sensor sees the ceiling's front edge this far behind the torso
PARKED = np.array([0.0, 0.0, 50.0])  # the ceiling's position while no task uses it (the xml's)

WALK_CRAWL_TASKS = ("walk", "crawl")
COMBINATION_TASKS = ("combination",)
OBS_SIZE = 22 + 23 + 1


class HumanoidCourseEnv(MujocoEnv, utils.EzPickle):
    """Shared rules of the humanoid tasks; subclasses fix which tasks are valid (``tasks``)."""

    tasks: tuple[str, ...] = WALK_CRAWL_TASKS + COMBINATION_TASKS
    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": int(np.round(1.0 / (0.003 * FRAME_SKIP)))}

    def __init__(self, render_mode: str | None = None, width: int = 480, height: int = 480,
                 switch_x: float = DEFAULT_SWITCH_X, camera_name: str | None = "track") -> None:
        utils.EzPickle.__init__(self, render_mode, width, height, switch_x, camera_name)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if not np.isfinite(switch_x) or switch_x <= 0:
            raise ValueError(f"switch_x must be a positive distance in metres, got {switch_x!r}")
        self.switch_x = float(switch_x)
        self.task = self.tasks[0]  # until a reset gives one
        self._set_phase("walk")
        self._edge_x: float | None = None  # the ceiling's front edge, None while parked
        self._edge_y = 0.0
        obs_space = spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)
        # "track": the xml's side camera that follows the centre of mass (so crawling stays in view)
        MujocoEnv.__init__(self, str(ASSET), FRAME_SKIP, observation_space=obs_space, render_mode=render_mode,
                           width=width, height=height, camera_name=camera_name)
        self._mass = self.model.body_mass / self.model.body_mass.sum()  # the ceiling has none
        self._mocap = int(self.model.body_mocapid[self.model.body("ceiling").id])
        self._obs = np.zeros(OBS_SIZE, dtype=np.float32)

    # ---------------------------------------------------------------------------------- the task
    def validate_task(self, task: Any) -> str:
        if not isinstance(task, str) or task not in self.tasks:
            raise ValueError(f"task must be one of {', '.join(repr(t) for t in self.tasks)}, got {task!r}")
        return task

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self._healthy = WALK_HEALTHY_Z if phase == "walk" else CRAWL_HEALTHY_Z
        self._sign = 1.0 if phase == "walk" else -1.0

    def _place_ceiling(self, edge_x: float | None, y: float = 0.0) -> None:
        """Put the ceiling's front edge at ``edge_x`` (it extends 30 m towards -x), or park it (None)."""
        self._edge_x = edge_x
        self._edge_y = y
        if edge_x is None:
            self.data.mocap_pos[self._mocap] = PARKED
        else:
            self.data.mocap_pos[self._mocap] = (edge_x - CEILING_HALF[0], y, CEILING_HEIGHT + CEILING_HALF[2])

    @property
    def agent_xy(self) -> np.ndarray:
        """The torso's xy position (a copy)."""
        return self.data.qpos[:2].copy()

    @property
    def ceiling_edge_x(self) -> float | None:
        """The x of the ceiling's front edge, None while it is parked (walk phase)."""
        return self._edge_x

    # ------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if options and "task" in options:
            self.task = self.validate_task(options["task"])
        return super().reset(seed=seed)

    def reset_model(self) -> np.ndarray:
        rng = self.np_random
        qpos = self.init_qpos + rng.uniform(-RESET_NOISE, RESET_NOISE, self.model.nq)
        qvel = self.init_qvel + rng.uniform(-RESET_NOISE, RESET_NOISE, self.model.nv)
        self._set_phase("crawl" if self.task == "crawl" else "walk")
        self._place_ceiling(float(qpos[0]) - CRAWL_GAP if self.task == "crawl" else None)
        self.set_state(qpos, qvel)  # mj_forward, with the ceiling in place
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, Any]:
        return {"agent_xy": self.data.qpos[:2].copy(), "phase": self.phase}

    def _get_obs(self) -> np.ndarray:
        qpos, obs = self.data.qpos, self._obs
        obs[:22] = qpos[2:]
        obs[22:45] = self.data.qvel
        obs[45] = self.obstacle_sensor()
        return obs.copy()

    def obstacle_sensor(self) -> float:
        """1 - d / SENSOR_RANGE for the ceiling's front edge d metres behind the torso (1 under it),
        0 with no ceiling within range (or the torso off its sides)."""
        if self._edge_x is None:
            return 0.0
        x, y = self.data.qpos[0], self.data.qpos[1]
        if abs(y - self._edge_y) > CEILING_HALF[1] or x < self._edge_x - 2 * CEILING_HALF[0]:
            return 0.0
        return float(min(1.0, max(0.0, 1.0 - (x - self._edge_x) / SENSOR_RANGE)))

    def _com_x(self) -> float:
        return float(self._mass @ self.data.xipos[:, 0])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        x_before = self._com_x()
        self.do_simulation(action, self.frame_skip)
        x_velocity = (self._com_x() - x_before) / self.dt
        ctrl = self.data.ctrl
        z = self.data.qpos[2]
        low, high = self._healthy
        healthy = low < z < high
        progress = VELOCITY_WEIGHT * self._sign * x_velocity
        ctrl_cost = CTRL_COST_WEIGHT * float(ctrl @ ctrl)
        alive = ALIVE_BONUS if healthy else 0.0
        reward = alive + progress - ctrl_cost
        if self.task == "combination" and self.phase == "walk" and self.data.qpos[0] > self.switch_x:
            self._set_phase("crawl")
            self._place_ceiling(float(self.data.qpos[0]) - SWITCH_GAP, float(self.data.qpos[1]))
            mujoco.mj_kinematics(self.model, self.data)  # so that a render right now shows it
        info = {"agent_xy": self.data.qpos[:2].copy(), "phase": self.phase, "x_velocity": x_velocity,
                "reward_alive": alive, "reward_progress": progress, "reward_ctrl": -ctrl_cost}
        return self._get_obs(), reward, not healthy, False, info


class HumanoidWalkCrawlEnv(HumanoidCourseEnv):
    """Walk/Crawl: the task is ``"walk"`` or ``"crawl"``."""

    tasks = WALK_CRAWL_TASKS


class HumanoidCombinationEnv(HumanoidCourseEnv):
    """The Walk/Crawl combination (transfer): walk to ``switch_x``, then crawl back under the ceiling."""

    tasks = COMBINATION_TASKS
