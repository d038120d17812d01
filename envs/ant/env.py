"""The Ant tasks of MLSH on gymnasium's MujocoEnv: Twowalk, Maze, Obstacle course, Bandits.

One quadruped (``assets/ant_body.xml``, the classic ant's dimensions) in four worlds. Shared rules:

- Physics as Ant-v5: RK4, 0.01 s timestep, 5 substeps per env step (dt 0.05 s, 20 fps), eight motors
  with gear 150 and controls in [-1, 1]; reset noise U(±0.1) on qpos and 0.1·N(0, 1) on qvel.
- Observation (float64): Ant-v5's without contact forces, 27 values: qpos[2:] (torso height,
  orientation quaternion, 8 joint angles) then qvel (14). With ``observe_xy=True`` the torso's x, y
  come first (29 values: the whole qpos, then qvel). The goal is never observed (as in the original's
  AntBandits): the master infers the task from reward. Maze observes xy by default, since a master that
  does not know where it is cannot follow a maze; the others do not, so that φ learned on Twowalk
  sees the same 27 values on the obstacle course and does not depend on where in the world it is.
- Reward (Twowalk, Bandits, Maze; ``reward="progress"``, the default): per step, the progress toward
  the goal, (d_before - d_after) / dt in m/s, minus ``ctrl_cost_weight`` (0.1) * sum(a^2) of the
  clipped action. d is the task's distance (straight-line; the maze's geodesic), so this is
  potential-based shaping of -distance (Ng, Harada & Russell 1999: the optimal policies are those of
  -distance), close to what the original code paid for its Ant movement task (velocity along the
  goal's axis - 0.1 sum(a^2)). -distance itself changes by hundredths per step and gave PPO almost no
  signal (an 8M-step Twowalk run learned no gait); it stays available as ``reward="distance"``
  (-d / ``distance_scale`` per step). ``max_speed=c`` (m/s, off by default) pays at most the speed c:
  the step's planar velocity is clipped to norm c before its progress is taken, so that sprinting
  earns no more than walking at c while heading off the goal still earns less. The obstacle course is
  sparse (1 per step in the goal region).
- Falls (``on_fall``): with ``"end"``, the default of Twowalk, Bandits and Maze, the episode ends
  (``terminated``) when the ant is unhealthy, Ant-v5's rule: torso height outside [0.2, 1.0] m
  (``healthy_z_range``), or the torso tilted past 90 degrees (which it cannot recover from). The
  upper bound also ends a leap: fast Twowalk sub-policies ended more episodes by rising above 1.0 m
  than by tipping over, and ``healthy_z_range=[0.2, Infinity]`` ends them only on falls. Every
  healthy step then earns ``healthy_reward`` (1, as Ant-v5), without which ending the episode would
  be the cheapest way out of the control cost. With ``"reset"`` (the obstacle course's default) a
  tilted ant is put back on its feet at its xy and the episode goes on; ``"ignore"`` does neither.
  ``info["falls"]`` counts the episode's falls, ``info["leaps"]`` those of them that were leaps. Why
  "end" by default: under "reset" a fall cost nothing, and a Twowalk
  run's sub-policies, forced for whole episodes, tipped over 13-15 times per 1000 steps (3.4M steps
  in): their 3-4 m per macro step came from a gait that never had to stay upright. The master's
  view stays correct either way: an episode that ends inside a macro step closes that macro step.
- ``env.unwrapped.agent_xy`` and ``info["agent_xy"]`` (reset and step) give the torso's xy.
- ``joint_reset_every=J``: every J steps the ant is put back in its initial pose (height,
  orientation, joints, zero velocity) at its current xy (the original's obstacle-course rule, so a
  fallen ant walks on); on by default (200) only for the obstacle course.
- Rendering: ``render_mode="rgb_array"`` from a fixed overview camera of the whole world (or
  ``camera_name="track"``, which follows the ant).

Tasks are plain JSON data, set with ``reset(options={"task": task})`` and kept across later resets.
"""
from __future__ import annotations

import collections
import math
import os
from pathlib import Path
from typing import Any, Sequence

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display (before mujoco loads)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces, utils  # noqa: E402
from gymnasium.envs.mujoco import MujocoEnv  # noqa: E402

ASSETS = Path(__file__).parent / "assets"
FRAME_SKIP = 5
NUM_QPOS = 15

# Twowalk: goal points on the top edge (y = EDGE) and the right edge (x = EDGE) of the start's quadrant.
EDGE = 10.0
TWOWALK_OFFSETS = (0.0, 2.5, 5.0)
# Bandits: the original's two goals.
BANDIT_GOALS = ((5.0, 0.0), (0.0, 5.0))
# Maze: a ROWS x COLS grid of TILE-metre tiles, tile (r, c) centred at (TILE*c, TILE*r), start tile (0, 0).
TILE, ROWS, COLS = 4.0, 5, 5
START_TILE = (0, 0)
MAX_BLOCKS = 8  # the pool of block geoms in assets/maze.xml
PARKED = (-50.0, -50.0, -10.0)  # where unused blocks wait
# Obstacle course (assets/obstacle.xml): the goal region, the enemy's rules.
GOAL_REGION = ((13.0, 18.0), (13.0, 18.0))  # x range, y range
ENEMY_CHASE_RADIUS = 5.0  # m: the enemy moves only while the ant is this close (the red disc)
ENEMY_SPEED = 0.4  # m/s, slower than a walking ant, so it can be outrun
ENEMY_HIT_DISTANCE = 1.0  # m between enemy centre and torso centre
KNOCKBACK_SPEED = 6.0  # m/s, horizontal, away from the enemy
KNOCKBACK_LIFT = 2.0  # m/s, upward
KNOCKBACK_COOLDOWN = 20  # steps (1 s) between two hits
REWARDS = ("progress", "distance")  # every task with a goal point; Twowalk and Bandits add "axis"
ON_FALL = ("end", "reset", "ignore")
HEALTHY_Z = (0.2, 1.0)  # Ant-v5's healthy torso heights (m)
HEALTHY_REWARD = 1.0  # Ant-v5's, per healthy step when a fall ends the episode
CTRL_COST_WEIGHT = 0.1  # the original code's Ant movement task


class AntEnv(MujocoEnv, utils.EzPickle):
    """The shared Ant machinery; a subclass names its world and adds its task, rules and reward."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    xml_file: str
    default_observe_xy = False
    default_joint_reset_every = 0
    default_on_fall = "end"
    rewards = REWARDS  # the ``reward`` kinds this task accepts

    def __init__(self, render_mode: str | None = None, width: int = 480, height: int = 480,
                 camera_name: str = "overview", observe_xy: bool | None = None,
                 joint_reset_every: int | None = None, reset_noise_scale: float = 0.1,
                 reward: str = "progress", ctrl_cost_weight: float = CTRL_COST_WEIGHT,
                 on_fall: str | None = None, healthy_reward: float | None = None,
                 healthy_z_range: Sequence[float] = HEALTHY_Z, max_speed: float | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if reward not in self.rewards:
            raise ValueError(f"reward must be one of {self.rewards}, got {reward!r}")
        weight_ok = isinstance(ctrl_cost_weight, (int, float)) and math.isfinite(ctrl_cost_weight)
        if not (weight_ok and ctrl_cost_weight >= 0):
            raise ValueError(f"ctrl_cost_weight must be a finite number >= 0, got {ctrl_cost_weight!r}")
        on_fall = self.default_on_fall if on_fall is None else on_fall
        if on_fall not in ON_FALL:
            raise ValueError(f"on_fall must be one of {ON_FALL}, got {on_fall!r}")
        if healthy_reward is None:
            healthy_reward = HEALTHY_REWARD if on_fall == "end" else 0.0
        if isinstance(healthy_reward, bool) or not isinstance(healthy_reward, (int, float)) \
                or not math.isfinite(healthy_reward):
            raise ValueError(f"healthy_reward must be a finite number, got {healthy_reward!r}")
        z_ok = isinstance(healthy_z_range, (list, tuple)) and len(healthy_z_range) == 2 and all(
            isinstance(z, (int, float)) and not isinstance(z, bool) and not math.isnan(z) for z in healthy_z_range)
        if not (z_ok and math.isfinite(healthy_z_range[0]) and healthy_z_range[0] < healthy_z_range[1]):
            raise ValueError("healthy_z_range must be [low, high] torso heights in m with a finite low < high "
                             f"(high may be Infinity: no upper bound), got {healthy_z_range!r}")
        if max_speed is not None and (isinstance(max_speed, bool) or not isinstance(max_speed, (int, float))
                                      or not (math.isfinite(max_speed) and max_speed > 0)):
            raise ValueError(f"max_speed must be None (no cap) or a finite number > 0 (m/s), got {max_speed!r}")
        utils.EzPickle.__init__(self, render_mode=render_mode, width=width, height=height, camera_name=camera_name,
                                observe_xy=observe_xy, joint_reset_every=joint_reset_every,
                                reset_noise_scale=reset_noise_scale, reward=reward,
                                ctrl_cost_weight=ctrl_cost_weight, on_fall=on_fall, healthy_reward=healthy_reward,
                                healthy_z_range=healthy_z_range, max_speed=max_speed)
        self.reward_kind = reward
        self.ctrl_cost_weight = float(ctrl_cost_weight)
        self.on_fall, self.healthy_reward = on_fall, float(healthy_reward)
        self.healthy_z_range = (float(healthy_z_range[0]), float(healthy_z_range[1]))
        self.max_speed = None if max_speed is None else float(max_speed)
        self.observe_xy = self.default_observe_xy if observe_xy is None else bool(observe_xy)
        self.joint_reset_every = self.default_joint_reset_every if joint_reset_every is None else int(joint_reset_every)
        if self.joint_reset_every < 0:
            raise ValueError(f"joint_reset_every must be >= 0 (0: never), got {joint_reset_every}")
        self.reset_noise_scale = float(reset_noise_scale)
        size = NUM_QPOS + 14 - (0 if self.observe_xy else 2)
        MujocoEnv.__init__(self, str(ASSETS / self.xml_file), FRAME_SKIP,
                           observation_space=spaces.Box(-np.inf, np.inf, (size,), np.float64),
                           render_mode=render_mode, width=width, height=height, camera_name=camera_name)
        self._steps = 0
        self._setup()
        self._task = self.validate_task(self.default_task())
        self._apply_task()

    # -- what a task family fills in ---------------------------------------------------------------
    def _setup(self) -> None:
        """Look up the ids of the world's markers and blocks (once)."""

    def default_task(self) -> Any:
        raise NotImplementedError

    def validate_task(self, task: Any) -> Any:
        """The task in canonical (JSON) form, or ValueError saying what a valid task is."""
        raise NotImplementedError

    def _apply_task(self) -> None:
        """Change the model for the current task (markers, blocks); spaces never change."""

    def _on_reset(self) -> None:
        """Per-episode state of the rules."""

    def _after_physics(self) -> None:
        """Rules applied after each env step's physics (the enemy)."""

    def distance(self) -> float:
        """The torso's distance to the goal (metres) that the reward is computed from."""
        raise NotImplementedError

    def potential(self) -> float:
        """What the reward is the progress on (metres): the distance to the goal, unless a task adds
        a term (Twowalk's ``cross_weight``)."""
        return self.distance()

    def _reward(self, action: np.ndarray) -> float:
        """Progress on the potential minus the control cost, or -potential / ``distance_scale``.

        With ``max_speed`` the step's planar velocity is clipped to that norm before it pays: the
        progress is scaled by min(1, max_speed / speed). Going faster than the cap then earns nothing
        more, while going the wrong way still earns less (a cap on the progress itself would pay a
        fast walker 45 degrees off as much as one heading straight). Twowalk's ``cross_weight`` term is
        scaled with it, so on a capped step it is no longer an exact difference of potentials."""
        d = self.potential()
        if self.reward_kind == "distance":
            return -d / self.distance_scale
        progress = (self._last_distance - d) / self.dt
        self._last_distance = d
        if self.max_speed is not None:
            xy = self.data.qpos[0:2]
            speed = math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1]) / self.dt
            self._last_xy = xy.copy()
            if speed > self.max_speed:
                progress *= self.max_speed / speed
        a = np.clip(action, -1.0, 1.0)
        return progress - self.ctrl_cost_weight * float(a @ a)

    def _extra_info(self) -> dict[str, Any]:
        return {}

    # -- gymnasium ---------------------------------------------------------------------------------
    @property
    def task(self) -> Any:
        return self._task

    @property
    def agent_xy(self) -> np.ndarray:
        """The torso's (x, y) position in metres (a copy)."""
        return self.data.qpos[0:2].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if options and "task" in options:
            self._task = self.validate_task(options["task"])
            self._apply_task()
        return super().reset(seed=seed, options=options)

    def reset_model(self) -> np.ndarray:
        noise = self.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, size=self.model.nq)
        qvel = self.init_qvel + noise * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        self._steps = 0
        self.falls = self.leaps = 0
        self._on_reset()
        self.mark_reward_origin()
        return self._get_obs()

    def mark_reward_origin(self) -> None:
        """Measure the next step's progress (and speed) from where the torso is now."""
        self._last_distance = self.potential()
        self._last_xy = self.data.qpos[0:2].copy()

    def _get_reset_info(self) -> dict[str, Any]:
        return {"agent_xy": self.agent_xy, **self._extra_info()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.model.nu,):
            raise ValueError(f"expected an action of shape ({self.model.nu},), got shape {a.shape}")
        self.data.ctrl[:] = a  # MuJoCo clamps to ctrlrange
        # Ant-v5 also runs mj_rnePostConstraint for its contact-force observation; ours has none.
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        self._steps += 1
        self._after_physics()
        terminated = False
        if self.joint_reset_every and self._steps % self.joint_reset_every == 0:
            self.reset_joints()
        elif self.on_fall == "end":
            terminated = not self.healthy()
            self.falls += int(terminated)
            self.leaps += int(terminated and self.leapt())
        elif self.on_fall == "reset" and self.fallen():
            self.reset_joints()
            self.falls += 1
        obs = self._get_obs()
        reward = self._reward(a) + (0.0 if terminated else self.healthy_reward)
        info = {"agent_xy": self.agent_xy, "falls": self.falls, "leaps": self.leaps, **self._extra_info()}
        return obs, reward, terminated, False, info

    def fallen(self) -> bool:
        """The torso tilted past 90 degrees (its up axis points below the horizon)."""
        _, qx, qy, _ = self.data.qpos[3:7]
        return 1.0 - 2.0 * (qx * qx + qy * qy) < 0.0

    def leapt(self) -> bool:
        """The torso above ``healthy_z_range`` while upright: a leap, which Ant-v5's rule counts as a fall."""
        return bool(self.data.qpos[2] > self.healthy_z_range[1]) and not self.fallen()

    def healthy(self) -> bool:
        """Ant-v5's healthy rule (a finite state, torso height in ``healthy_z_range``, Ant-v5's (0.2, 1.0) m
        unless given) and not tilted past 90 degrees."""
        state_ok = bool(np.isfinite(self.data.qpos).all() and np.isfinite(self.data.qvel).all())
        low, high = self.healthy_z_range
        return state_ok and low <= self.data.qpos[2] <= high and not self.fallen()

    def reset_joints(self) -> None:
        """Put the ant back in its initial pose, at rest, keeping its xy position."""
        qpos = self.init_qpos.copy()
        qpos[0:2] = self.data.qpos[0:2]
        self.set_state(qpos, np.zeros(self.model.nv))

    def _get_obs(self) -> np.ndarray:
        qpos = self.data.qpos if self.observe_xy else self.data.qpos[2:]
        return np.concatenate((qpos, self.data.qvel))


def _check_point(task: Any, what: str) -> list[float]:
    try:
        point = [float(v) for v in task]
    except (TypeError, ValueError):
        point = []
    if len(point) != 2 or not all(math.isfinite(v) for v in point):
        raise ValueError(f"task must be {what}, got {task!r}")
    return point


class AntTwowalkEnv(AntEnv):
    """Walk to a goal point on the top edge or the right edge.

    Task: the goal [x, y] in metres (any finite point; the distribution uses the six points of
    ``TWOWALK_OFFSETS`` along y = 10 and x = 10). Reward: progress toward the goal in m/s minus the
    control cost (the module's docstring), or with ``reward="distance"`` -distance / ``distance_scale``
    (10 m, the edge distance: about -1 per step at the start, 0 at the goal).

    ``reward="axis"`` pays the velocity along the goal's direction from the start (the unit vector
    toward the goal) instead of the progress toward the point, minus the same control cost: the
    released code's Ant movement reward, whose goal was an axis, not a point. Progress toward a point
    10-11 m away is worth nothing once the ant is there: five macro steps of about 2.1 m reach it
    within an episode, and a faster walker overshoots and pays the way back. Along an axis every
    metre pays, however fast. With ``cross_weight`` it is the released code's reward, its cross-axis
    penalty written as shaping.

    ``cross_weight=w`` adds w times the torso's distance from the line through the start (the origin)
    and the goal to the potential, so that the reward also pays w·(progress back toward that line).
    Heading toward a goal at an angle α then earns (cos α - w·sin α) of the speed instead of cos α:
    with w=1 a course 45° off earns nothing, where progress alone still pays 0.71. It is the released
    code's penalty on the position across the goal's axis, written as shaping (a difference of
    potentials), so that it cannot make ending the episode worth more than walking on. 0 (the default)
    is the plain progress reward: with w=1 two runs from scratch were no more split at 2M steps, since
    the masters, not the reward, kept the sub-policies from specialising (docs/results.md). With
    ``reward="axis"`` and ``max_speed=0.6``, w=1 split the pair's directions on 3 of 3 seeds at 3.6M
    steps, and one of them met both Twowalk targets at 5.4M (docs/results.md).
    """

    xml_file = "twowalk.xml"
    rewards = REWARDS + ("axis",)

    def __init__(self, distance_scale: float = EDGE, cross_weight: float = 0.0, **kwargs: Any) -> None:
        if not distance_scale > 0:
            raise ValueError(f"distance_scale must be > 0, got {distance_scale}")
        if isinstance(cross_weight, bool) or not isinstance(cross_weight, (int, float)) \
                or not (math.isfinite(cross_weight) and cross_weight >= 0):
            raise ValueError(f"cross_weight must be a finite number >= 0, got {cross_weight!r}")
        self.distance_scale = float(distance_scale)
        self.cross_weight = float(cross_weight)
        super().__init__(**kwargs)
        self._ezpickle_kwargs["distance_scale"] = distance_scale
        self._ezpickle_kwargs["cross_weight"] = cross_weight

    def _setup(self) -> None:
        self._goal_site = self.model.site("goal").id

    def default_task(self) -> Any:
        return [0.0, EDGE]

    def validate_task(self, task: Any) -> list[float]:
        return _check_point(task, "a goal point [x, y] of two finite numbers (metres)")

    @property
    def goal_xy(self) -> np.ndarray:
        return np.asarray(self._task, dtype=np.float64)

    def _apply_task(self) -> None:
        self.model.site_pos[self._goal_site, :2] = self._task

    def distance(self) -> float:
        x, y = self.data.qpos[0:2]
        gx, gy = self.goal_xy
        return math.hypot(x - gx, y - gy)

    def cross_distance(self) -> float:
        """The torso's distance (metres) from the line through the origin and the goal (0 for a goal
        at the origin)."""
        x, y = self.data.qpos[0:2]
        gx, gy = self.goal_xy
        norm = math.hypot(gx, gy)
        return abs(x * gy - y * gx) / norm if norm > 0 else 0.0

    def potential(self) -> float:
        d = self.distance() if self.reward_kind != "axis" else -self.along_axis()
        return d + self.cross_weight * self.cross_distance() if self.cross_weight else d

    def along_axis(self) -> float:
        """How far (metres) the torso has gone along the unit vector from the origin toward the goal
        (0 for a goal at the origin)."""
        x, y = self.data.qpos[0:2]
        gx, gy = self.goal_xy
        norm = math.hypot(gx, gy)
        return (x * gx + y * gy) / norm if norm > 0 else 0.0


class AntBanditsEnv(AntTwowalkEnv):
    """The original code's AntBandits: two goals, (5, 0) and (0, 5); the task is the index of the
    correct one (never observed). The original paid -distance / 3000 per step; we pay progress toward
    the correct goal minus the control cost, or with ``reward="distance"`` -distance / 5
    (``distance_scale``, -1 per step at the start), or with ``reward="axis"`` the velocity along the
    correct goal's axis (+x or +y: the released code's Ant movement reward). Both goals are drawn;
    the correct one red, the other grey."""

    def __init__(self, distance_scale: float = 5.0, **kwargs: Any) -> None:
        super().__init__(distance_scale=distance_scale, **kwargs)

    def _setup(self) -> None:
        super()._setup()
        self._other_site = self.model.site("goal_other").id

    def default_task(self) -> int:
        return 0

    def validate_task(self, task: Any) -> int:
        if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or int(task) not in (0, 1):
            raise ValueError(f"task must be the index of the correct goal, 0 for {BANDIT_GOALS[0]} or 1 for "
                             f"{BANDIT_GOALS[1]}, got {task!r}")
        return int(task)

    @property
    def goal_xy(self) -> np.ndarray:
        return np.asarray(BANDIT_GOALS[self._task], dtype=np.float64)

    def _apply_task(self) -> None:
        self.model.site_pos[self._goal_site, :2] = BANDIT_GOALS[self._task]
        self.model.site_pos[self._other_site, :2] = BANDIT_GOALS[1 - self._task]
        self.model.site_rgba[self._other_site, 3] = 1.0


# -- maze ----------------------------------------------------------------------------------------------
def tile_center(r: int, c: int) -> tuple[float, float]:
    return TILE * c, TILE * r


def _bfs(blocked: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Tile-steps from ``source`` over free 4-neighbours; -1 where unreachable."""
    dist = np.full(blocked.shape, -1, dtype=np.int64)
    dist[source] = 0
    queue = collections.deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (r + dr, c + dc)
            if 0 <= n[0] < ROWS and 0 <= n[1] < COLS and not blocked[n] and dist[n] < 0:
                dist[n] = dist[r, c] + 1
                queue.append(n)
    return dist


def check_maze_task(task: Any) -> dict[str, list]:
    """A maze task in canonical form: {"goal": [r, c], "blocks": sorted [[r, c], ...]}; ValueError
    unless every tile is on the grid, the start and goal are free and the goal is reachable."""
    what = (f'a maze {{"goal": [row, col], "blocks": [[row, col], ...]}} on the {ROWS}x{COLS} grid, start '
            f"tile {list(START_TILE)} and goal free, the goal reachable from the start")

    def tile(v: Any) -> tuple[int, int]:
        if (not isinstance(v, (list, tuple)) or len(v) != 2
                or not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in v)
                or not (0 <= v[0] < ROWS and 0 <= v[1] < COLS)):
            raise ValueError(f"task must be {what}; bad tile {v!r}")
        return int(v[0]), int(v[1])

    if not isinstance(task, dict) or set(task) != {"goal", "blocks"} or not isinstance(task["blocks"], (list, tuple)):
        raise ValueError(f"task must be {what}, got {task!r}")
    goal = tile(task["goal"])
    blocks = sorted({tile(b) for b in task["blocks"]})
    if len(blocks) > MAX_BLOCKS:
        raise ValueError(f"task must be {what}, with at most {MAX_BLOCKS} blocks; got {len(blocks)}")
    if START_TILE in blocks or goal in blocks or goal == START_TILE:
        raise ValueError(f"task must be {what}: the start and the goal must be free and different, got {task!r}")
    blocked = np.zeros((ROWS, COLS), dtype=bool)
    for b in blocks:
        blocked[b] = True
    if _bfs(blocked, START_TILE)[goal] < 0:
        raise ValueError(f"task must be {what}: the goal {list(goal)} cannot be reached in {task!r}")
    return {"goal": list(goal), "blocks": [list(b) for b in blocks]}


def sample_maze(rng: np.random.Generator, min_blocks: int = 4, max_blocks: int = 8,
                min_goal_distance: int = 4) -> dict[str, list]:
    """A random maze: a goal tile at least ``min_goal_distance`` tiles (Manhattan) from the start,
    4-8 random blocks elsewhere (at most MAX_BLOCKS), redrawn until the goal is reachable."""
    tiles = [(r, c) for r in range(ROWS) for c in range(COLS) if (r, c) != START_TILE]
    goals = [t for t in tiles if t[0] + t[1] >= min_goal_distance]
    while True:
        goal = goals[int(rng.integers(len(goals)))]
        others = [t for t in tiles if t != goal]
        n = int(rng.integers(min_blocks, max_blocks + 1))
        blocks = [others[i] for i in rng.choice(len(others), size=n, replace=False)]
        try:
            return check_maze_task({"goal": list(goal), "blocks": [list(b) for b in blocks]})
        except ValueError:
            continue


class AntMazeEnv(AntEnv):
    """Reach the goal tile of a block maze; the maze (blocks and goal) is the task.

    Reward: progress along the geodesic distance to the goal minus the control cost (the module's
    docstring), or with ``reward="distance"`` -(geodesic distance) / ``distance_scale`` (10 m). The geodesic
    distance of a point p in tile t is ``offset[t] + |p - via[t]|``: in the goal tile, via is its
    centre and offset 0; elsewhere via is the midpoint of the edge into the neighbour one tile-step
    closer to the goal (by BFS over free tiles), and offset that neighbour's tile-steps times TILE
    plus TILE / 2. It is continuous along straight corridors and drops at turns, so walking the
    maze's shortest way always pays, while the straight line through a block does not. Observes xy.
    """

    xml_file = "maze.xml"
    default_observe_xy = True

    def __init__(self, distance_scale: float = 10.0, **kwargs: Any) -> None:
        if not distance_scale > 0:
            raise ValueError(f"distance_scale must be > 0, got {distance_scale}")
        self.distance_scale = float(distance_scale)
        super().__init__(**kwargs)
        self._ezpickle_kwargs["distance_scale"] = distance_scale

    def _setup(self) -> None:
        self._block_geoms = [self.model.geom(f"block_{i}").id for i in range(MAX_BLOCKS)]
        self._block_bodies = [self.model.body(f"block_{i}").id for i in range(MAX_BLOCKS)]
        self._goal_site = self.model.site("goal").id
        self._block_rgba = np.array([0.75, 0.2, 0.2, 1.0])

    def default_task(self) -> dict[str, list]:
        return {"goal": [ROWS - 1, COLS - 1], "blocks": [[1, 0], [1, 1], [1, 2], [3, 2], [3, 3], [3, 4]]}

    def validate_task(self, task: Any) -> dict[str, list]:
        return check_maze_task(task)

    def _apply_task(self) -> None:
        blocked = np.zeros((ROWS, COLS), dtype=bool)
        for r, c in self._task["blocks"]:
            blocked[r, c] = True
        for i, (gid, bid) in enumerate(zip(self._block_geoms, self._block_bodies)):
            on = i < len(self._task["blocks"])
            pos = (*tile_center(*self._task["blocks"][i]), 0.5) if on else PARKED
            self.model.body_pos[bid] = pos  # mj_resetData puts the mocap bodies here
            self.data.mocap_pos[self.model.body_mocapid[bid]] = pos
            self.model.geom_conaffinity[gid] = 1 if on else 0
            self.model.body_conaffinity[bid] = 1 if on else 0  # the compiler's per-body filter, too
            self.model.geom_rgba[gid] = self._block_rgba if on else (0.0, 0.0, 0.0, 0.0)
        goal = tuple(self._task["goal"])
        self.model.site_pos[self._goal_site, :2] = tile_center(*goal)
        steps = _bfs(blocked, goal)
        self._blocked = blocked
        self._tile = START_TILE
        self._offset = np.full((ROWS, COLS), TILE * ROWS * COLS)  # unreachable tiles: worse than any path
        self._via = np.zeros((ROWS, COLS, 2))
        self._via[goal] = tile_center(*goal)
        self._offset[goal] = 0.0
        for r in range(ROWS):
            for c in range(COLS):
                k = steps[r, c]
                if k <= 0:
                    continue
                for dr, dc in ((1, 0), (0, 1), (-1, 0), (0, -1)):  # fixed order: deterministic ties
                    n = (r + dr, c + dc)
                    if 0 <= n[0] < ROWS and 0 <= n[1] < COLS and steps[n] == k - 1:
                        x, y = tile_center(r, c)
                        self._via[r, c] = (x + dc * TILE / 2, y + dr * TILE / 2)
                        self._offset[r, c] = TILE * (k - 1) + TILE / 2
                        break

    def _on_reset(self) -> None:
        self._tile = START_TILE

    def tile_of(self, xy: Sequence[float]) -> tuple[int, int]:
        c = min(max(int(math.floor(xy[0] / TILE + 0.5)), 0), COLS - 1)
        r = min(max(int(math.floor(xy[1] / TILE + 0.5)), 0), ROWS - 1)
        return r, c

    def geodesic_distance(self, xy: Sequence[float]) -> float:
        tile = self.tile_of(xy)
        if self._blocked[tile]:  # only a leg or the margin can be there: count from the last free tile
            tile = self._tile
        self._tile = tile
        vx, vy = self._via[tile]
        return float(self._offset[tile] + math.hypot(xy[0] - vx, xy[1] - vy))

    def distance(self) -> float:
        return self.geodesic_distance(self.data.qpos[0:2])

    def _extra_info(self) -> dict[str, Any]:
        return {"at_goal": self.tile_of(self.data.qpos[0:2]) == tuple(self._task["goal"])}


# -- obstacle course -----------------------------------------------------------------------------------
class AntObstacleEnv(AntEnv):
    """From the bottom left to the top-right goal region, past two walls and a chasing enemy.

    Reward 1 on every step that ends with the torso in ``GOAL_REGION``, else 0 (sparse; no
    termination, 2000-step episodes). The enemy (a mocap sphere that never collides) moves at
    ``ENEMY_SPEED`` straight toward the ant while the ant is within ``ENEMY_CHASE_RADIUS`` of it
    (through walls: it is a ghost); when it gets within ``ENEMY_HIT_DISTANCE`` it knocks the ant back:
    the torso's velocity becomes ``KNOCKBACK_SPEED`` away from it plus ``KNOCKBACK_LIFT`` up, then it
    cannot hit again for ``KNOCKBACK_COOLDOWN`` steps. It starts each episode at its home (4, 11).
    Joints reset every 200 steps (keeping xy). One course: the task is 0.
    """

    xml_file = "obstacle.xml"
    default_joint_reset_every = 200
    default_on_fall = "reset"  # the paper's course keeps the ant on its feet; its reward is sparse (no bonus)

    def _setup(self) -> None:
        body = self.model.body("enemy")
        self._enemy_mocap = int(self.model.body_mocapid[body.id])
        self._enemy_home = self.model.body_pos[body.id].copy()
        self._hit_step = -KNOCKBACK_COOLDOWN
        self.hits = 0

    def default_task(self) -> int:
        return 0

    def validate_task(self, task: Any) -> int:
        if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or int(task) != 0:
            raise ValueError(f"task must be 0 (there is one obstacle course), got {task!r}")
        return 0

    @property
    def enemy_xy(self) -> np.ndarray:
        return self.data.mocap_pos[self._enemy_mocap, :2].copy()

    def _on_reset(self) -> None:
        self.data.mocap_pos[self._enemy_mocap] = self._enemy_home
        self._hit_step = -KNOCKBACK_COOLDOWN
        self.hits = 0

    def _after_physics(self) -> None:
        enemy = self.data.mocap_pos[self._enemy_mocap]
        dx, dy = self.data.qpos[0] - enemy[0], self.data.qpos[1] - enemy[1]
        dist = math.hypot(dx, dy)
        if dist >= ENEMY_CHASE_RADIUS or dist == 0.0:
            return
        move = min(ENEMY_SPEED * self.dt, dist)
        enemy[0] += move * dx / dist
        enemy[1] += move * dy / dist
        dist -= move
        if dist < ENEMY_HIT_DISTANCE and self._steps - self._hit_step >= KNOCKBACK_COOLDOWN:
            ux, uy = (dx / math.hypot(dx, dy), dy / math.hypot(dx, dy))
            self.data.qvel[0:3] = (KNOCKBACK_SPEED * ux, KNOCKBACK_SPEED * uy, KNOCKBACK_LIFT)
            self._hit_step = self._steps
            self.hits += 1

    def in_goal_region(self, xy: Sequence[float]) -> bool:
        (x0, x1), (y0, y1) = GOAL_REGION
        return x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1

    def distance(self) -> float:
        return 0.0  # the course's reward is sparse: no distance is paid

    def _reward(self, action: np.ndarray) -> float:
        return 1.0 if self.in_goal_region(self.data.qpos[0:2]) else 0.0

    def _extra_info(self) -> dict[str, Any]:
        return {"enemy_xy": self.enemy_xy, "hits": self.hits}
