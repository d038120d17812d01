"""2D Moving Bandits (MLSH paper), faithful to the original openai/mlsh rules.

An agent starts at (200, 200) in a 400x400 walled square (a pymunk world, see ``envs.physics``).
Actions (Discrete(5)): 0 no-op, 1 +20 in x, 2 -20 in x, 3 +20 in y, 4 -20 in y. Two goal points
are drawn uniformly in [0, 400]^2 at every reset; the task is the index (0 or 1) of the correct one,
which is never observed. Reward 1 on every step that ends with squared distance < 2500 (within
50 units) of the correct goal; it never terminates; episodes are truncated after 50 steps.
Observation: float32 [agent x, y, goal1 x, y, goal2 x, y] / 400, in [0, 1].

``PointGoalCore`` holds what Key-Door shares with this family (the walled point world, the points
drawn per episode, the oracle's approach rule). pymunk is imported only when a core is built.
"""
from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces

from mlsh_envs.base import Core, CoreEnv, CoreVectorEnv, blank, check_int_task, fill_disc, fill_rect
from mlsh_core.tasks import TaskDefaults, TaskDistribution

SIZE = 400.0
STEP = 20.0
REACH2 = 2500.0  # squared reward radius: within 50 units
START = np.array([200.0, 200.0])
AGENT_RADIUS = 10.0
MOVES = np.array([[0.0, 0.0], [STEP, 0.0], [-STEP, 0.0], [0.0, STEP], [0.0, -STEP]])

_PX = 0.5  # render scale: pixels per world unit
_MARGIN = 20.0  # world units drawn outside the square (the wall band)


def approach_action(agent: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Walk straight into the reach disc of ``target`` (both (n, 2), world units): no-op once
    inside, else a move along the axis with the larger gap.

    Outside the disc the larger gap exceeds 35 > 10, so every move shortens the distance (no
    overshoot). From a lattice point this enters the disc in the fewest possible moves (the test
    suite checks it against an exhaustive search over the lattice).
    """
    d = target - agent
    inside = d[:, 0] ** 2 + d[:, 1] ** 2 < REACH2
    use_x = np.abs(d[:, 0]) >= np.abs(d[:, 1])
    a = np.where(use_x, np.where(d[:, 0] > 0, 1, 2), np.where(d[:, 1] > 0, 3, 4))
    return np.where(inside, 0, a).astype(np.int64)


class PointGoalCore(Core):
    """E agents in one walled square, with ``num_points`` points drawn uniformly per episode.

    Subclasses define the reward (``rewards``) and any flag columns after the points. The state is
    kept in numpy (``pos``); pymunk only resolves each move against the walls.
    """

    num_points: int = 2
    num_flags: int = 0

    def __init__(self, num_envs: int, substeps: int = 1) -> None:
        super().__init__(num_envs)
        from mlsh_envs.physics import PointWorld  # pymunk only when an env is actually built

        E, P = self.num_envs, self.num_points
        self.world = PointWorld(E, size=SIZE, agent_radius=AGENT_RADIUS, substeps=substeps, max_move=STEP)
        dim = 2 + 2 * P + self.num_flags
        self.observation_space = spaces.Box(0.0, 1.0, (dim,), np.float32)
        self.action_space = spaces.Discrete(len(MOVES))
        self.pos = np.tile(START, (E, 1))
        self.points = np.tile(START, (E, P, 1))  # placeholder until the first reset
        self._obs = np.zeros((E, dim), dtype=np.float32)
        self._obs[:, 2:2 + 2 * P] = self.points.reshape(E, -1) / SIZE

    def validate_task(self, task: Any) -> int:
        return check_int_task(task, range(2), "0 or 1 (the index of the correct goal)")

    def reset_envs(self, idx: np.ndarray) -> None:
        P = self.num_points
        for i in idx:
            self.points[i] = self.rngs[i].uniform(0.0, SIZE, size=(P, 2))
        self.pos[idx] = START
        self._obs[idx, 2:2 + 2 * P] = self.points[idx].reshape(len(idx), -1) / SIZE

    def step(self, actions: np.ndarray) -> np.ndarray:
        self.pos = self.world.move(self.pos, MOVES[actions])
        return self.rewards()

    def near(self, k: int) -> np.ndarray:
        """(E,) bool: the agent is within reach of point ``k``."""
        d = self.pos - self.points[:, k]
        return d[:, 0] ** 2 + d[:, 1] ** 2 < REACH2

    def rewards(self) -> np.ndarray:
        """Reward 1 within reach of the correct goal (point ``task``)."""
        return self.near(self.task).astype(np.float64)

    def observe(self) -> np.ndarray:
        self._obs[:, :2] = self.pos / SIZE
        return self._obs.copy()

    # ------------------------------------------------------------------ rendering
    def _to_px(self, xy: np.ndarray) -> tuple[float, float]:
        """World (x, y) to image (row, col); y points up."""
        return (SIZE + _MARGIN - xy[1]) * _PX, (xy[0] + _MARGIN) * _PX

    def agent_pixel(self, i: int) -> tuple[float, float]:
        return self._to_px(self.pos[i])

    def render_frame(self, i: int) -> np.ndarray:
        side = int(round((SIZE + 2 * _MARGIN) * _PX))
        img = blank(side, side, (90, 90, 90))  # walls
        inner = (_MARGIN - AGENT_RADIUS) * _PX  # the space the agent's body can occupy
        fill_rect(img, inner, inner, side - inner, side - inner, (255, 255, 255))
        self.draw_points(img, i)
        row, col = self._to_px(self.pos[i])
        fill_disc(img, row, col, AGENT_RADIUS * _PX + 1, self.agent_color(i))
        return img

    def draw_points(self, img: np.ndarray, i: int) -> None:
        """The goals as reward-radius rings: the correct one green, the other red."""
        for k in range(2):
            row, col = self._to_px(self.points[i, k])
            color = (40, 170, 60) if k == self.task else (200, 60, 60)
            fill_disc(img, row, col, np.sqrt(REACH2) * _PX, color, ring=2.0)
            fill_disc(img, row, col, 3.0, color)

    def agent_color(self, i: int) -> tuple[int, int, int]:
        return (30, 30, 200)


class MovingBanditsCore(PointGoalCore):
    """Two goals, reward near the correct one (``PointGoalCore``'s defaults)."""

    num_points = 2


class MovingBanditsEnv(CoreEnv):
    """Moving Bandits as a single gymnasium env (the batched core with one sub-env)."""

    core_cls = MovingBanditsCore


class MovingBanditsVectorEnv(CoreVectorEnv):
    """Moving Bandits, natively vectorised: all sub-envs in one pymunk Space, same-step autoreset."""

    core_cls = MovingBanditsCore
    default_episode_steps = 50


def oracle_action(obs: np.ndarray, task: int | np.ndarray) -> np.ndarray | int:
    """The action of a policy that knows the task and walks straight to the correct goal.

    ``obs``: one observation (6,) or a batch (n, 6); ``task``: 0/1, scalar or per row.
    """
    o = np.asarray(obs, dtype=np.float64) * SIZE
    single = o.ndim == 1
    o = np.atleast_2d(o)
    task = np.broadcast_to(np.asarray(task, dtype=np.int64), (o.shape[0],))
    goals = o[:, 2:6].reshape(-1, 2, 2)
    a = approach_action(o[:, :2], goals[np.arange(o.shape[0]), task])
    return int(a[0]) if single else a


@functools.lru_cache(maxsize=None)
def oracle_return(episode_length: int = 50, episodes: int = 100_000, seed: int = 0) -> float:
    """Expected episode return of ``oracle_action``: a deterministic Monte Carlo over ``episodes``
    random goal draws (fixed ``seed``), in plain numpy.

    Moves here are clipped to the square; the pymunk walls give the same positions (the oracle
    never pushes into a wall, and from a lattice point a move to the wall ends exactly on it).
    """
    rng = np.random.default_rng(seed)
    goals = rng.uniform(0.0, SIZE, size=(episodes, 2, 2))
    target = goals[np.arange(episodes), rng.integers(2, size=episodes)]
    pos = np.tile(START, (episodes, 1))
    total = 0.0
    for _ in range(episode_length):
        pos = np.clip(pos + MOVES[approach_action(pos, target)], 0.0, SIZE)
        d = pos - target
        total += float(np.count_nonzero(d[:, 0] ** 2 + d[:, 1] ** 2 < REACH2))
    return total / episodes


# the default preset's PPO options (the comment in MovingBanditsTasks says why), for both PPO learners
_TUNED_MASTER = {"clip_coef": 1.0, "lr": 0.03, "minibatch_size": 100}
_TUNED_SUB = {"num_minibatches": 5, "lr": 9e-4}


class MovingBanditsTasks(TaskDistribution):
    """Task = index of the correct goal (0 or 1), uniformly."""

    name = "moving_bandits"
    env_id = "mlsh/MovingBandits-v0"
    # The paper's W=9 with a clip-0.2 master collapsed here (both sub-policies on one goal, 0.38 of the
    # oracle): its layout of 10 groups x 12 workers is not ours. W=2 with a master that commits fast
    # (clip 1.0, lr 0.03) reached 0.91-0.92 on 5 of 5 seeds (docs/results.md). The default budget is
    # 600k steps, where a fresh master reaches 0.87-0.89 of the oracle (5 seeds) in under 30 s, with
    # sub-policies that take 5 larger minibatches at lr 9e-4 (at 800k steps they learned a little more than
    # the learners' default 15 at 3e-4, in 0.8x the update time), and masters that take minibatches of 100
    # rows, not 64 (2 per update instead of 3; the same results at 700k steps). The paper's 2M steps:
    # `--total-steps 2000000` (0.921 with these settings), or `--preset paper` for the paper's settings too.
    defaults = TaskDefaults(episode_length=50, macro_duration=10, num_subs=2, warmup=9, joint=1,
                            rollout_steps=2000, envs_per_group=40, tuned={"warmup": 2, "total_steps": 600_000},
                            tuned_opts={("master", "ppo-torch"): _TUNED_MASTER, ("master", "ppo-jax"): _TUNED_MASTER,
                                        ("sub", "ppo-torch"): _TUNED_SUB, ("sub", "ppo-jax"): _TUNED_SUB})

    def task_set(self) -> list[int]:
        return [0, 1]

    def oracle_return(self) -> float:
        return oracle_return(self.defaults.episode_length)

    def describe(self, task: Any) -> str:
        return f"goal {task} is correct"
