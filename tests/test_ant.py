"""The Ant tasks (MuJoCo): gymnasium's env checker, determinism, the rules of each task, rendering,
task distributions with identical spaces, and a tiny MLSH run with ppo-torch on Twowalk."""
import math
import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import mlsh_envs.ant as ant  # noqa: E402
from mlsh_envs.ant import env as ant_env  # noqa: E402
from mlsh_core import registry  # noqa: E402
from mlsh_core.tasks import check_same_spaces  # noqa: E402

pytestmark = pytest.mark.mujoco

IDS = list(ant._ENVS)
DISTRIBUTIONS = [ant.AntTwowalkTasks, ant.AntMazeTasks, ant.AntObstacleTasks, ant.AntBanditsTasks]


def place(env, x, y, z=0.75):
    """Put the ant at (x, y) in its initial pose, at rest."""
    u = env.unwrapped
    qpos = u.init_qpos.copy()
    qpos[0:3] = (x, y, z)
    u.set_state(qpos, np.zeros(u.model.nv))


@pytest.mark.parametrize("env_id", IDS)
def test_env_checker_passes(env_id):
    env = gym.make(env_id).unwrapped
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_trajectory(env_id):
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        trace = [obs]
        for _ in range(60):
            obs, r, *_ = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
            trace.append(np.append(obs, r))
        runs.append(np.concatenate(trace))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])
    other = gym.make(env_id)
    assert not np.array_equal(other.reset(seed=4)[0], other.reset(seed=3)[0])


@pytest.mark.parametrize("dist", DISTRIBUTIONS)
def test_every_task_has_the_same_spaces_and_the_registry_finds_it(dist):
    check_same_spaces(dist(), np.random.default_rng(0), samples=6)
    assert registry.load_task(dist.name) is dist
    assert dist.defaults.macro_duration == 200 and dist.defaults.warmup == 20 and dist.defaults.joint == 40


def test_observation_is_ant_v5_without_contact_forces():
    env = gym.make("mlsh/AntTwowalk-v0")
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    assert obs.shape == (27,)
    np.testing.assert_array_equal(obs, np.concatenate([u.data.qpos[2:], u.data.qvel]))
    np.testing.assert_array_equal(info["agent_xy"], u.data.qpos[:2])
    maze = gym.make("mlsh/AntMaze-v0")
    assert maze.reset(seed=0)[0].shape == (29,)  # the maze also observes xy
    assert gym.make("mlsh/AntTwowalk-v0", observe_xy=True).observation_space.shape == (29,)


def test_twowalk_reward_is_progress_toward_the_goal_minus_the_control_cost():
    env = gym.make("mlsh/AntTwowalk-v0")
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for goal in ant.AntTwowalkTasks().task_set():
        env.reset(seed=0, options={"task": goal})
        before = math.hypot(*(u.agent_xy - np.asarray(goal)))
        action = rng.uniform(-1.5, 1.5, 8)  # partly outside [-1, 1]: the cost is of the clipped action
        _, r, _, _, info = env.step(action)
        after = math.hypot(*(info["agent_xy"] - np.asarray(goal)))
        clipped = np.clip(action, -1, 1)
        assert r == pytest.approx((before - after) / u.dt - 0.1 * float(clipped @ clipped) + 1.0)  # healthy
        np.testing.assert_array_equal(info["agent_xy"], u.agent_xy)
    env.reset()  # a reset without a task keeps the task
    assert u.task == goal
    with pytest.raises(ValueError, match="goal point"):
        env.reset(options={"task": [1.0]})


def test_progress_toward_the_goal_pays_and_away_costs():
    env = gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=0.0)
    env.reset(seed=0, options={"task": [0.0, 10.0]})
    place(env, 0.0, 0.0)
    env.step(np.zeros(8))
    u = env.unwrapped
    place(env, 0.0, 0.5)  # 0.5 m toward the goal between two steps
    u._last_distance = math.hypot(0.0, 10.0)
    _, r, *_ = env.step(np.zeros(8))
    assert r > 5.0  # about 0.5 m / 0.05 s
    place(env, 0.0, -0.5)
    _, r, *_ = env.step(np.zeros(8))
    assert r < -10.0


def test_cross_weight_pays_progress_back_toward_the_start_goal_line():
    goal = [10.0, 2.5]
    env = gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=0.0, cross_weight=1.0)
    plain = gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=0.0)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for e in (env, plain):
        e.reset(seed=0, options={"task": goal})
    for _ in range(5):
        a = rng.uniform(-1, 1, 8)
        before, cross_before = u.potential(), u.cross_distance()
        _, r, *_ = env.step(a)
        _, r_plain, *_ = plain.step(a)  # the same physics: the reward does not act on it
        x, y = u.agent_xy
        cross = abs(x * 2.5 - y * 10.0) / math.hypot(10.0, 2.5)
        assert u.cross_distance() == pytest.approx(cross)
        assert u.potential() == pytest.approx(u.distance() + cross)
        assert r == pytest.approx((before - u.potential()) / u.dt + 1.0)  # plus the healthy bonus
        assert r - r_plain == pytest.approx((cross_before - cross) / u.dt)
    # Walking 45 degrees off the goal's direction earns nothing with w=1, 0.71 of the speed without.
    for e in (env, plain):
        e.reset(seed=0, options={"task": [10.0, 0.0]})
        place(e, 0.0, 0.0)
        e.unwrapped.mark_reward_origin()
        place(e, 0.5, 0.5)
    _, r, *_ = env.step(np.zeros(8))
    _, r_plain, *_ = plain.step(np.zeros(8))
    assert abs(r - 1.0) < 0.5 < r_plain - 1.0  # 1.0: the healthy bonus
    with pytest.raises(ValueError, match="cross_weight"):
        gym.make("mlsh/AntTwowalk-v0", cross_weight=-1.0)


def test_twowalk_distance_reward_is_minus_the_distance():
    env = gym.make("mlsh/AntTwowalk-v0", reward="distance")
    for goal in ant.AntTwowalkTasks().task_set():
        env.reset(seed=0, options={"task": goal})
        _, r, _, _, info = env.step(np.zeros(8, np.float32))
        d = math.hypot(*(info["agent_xy"] - np.asarray(goal)))
        assert r == pytest.approx(-d / 10.0 + 1.0)  # plus the healthy bonus
    with pytest.raises(ValueError, match="reward must be one of"):
        gym.make("mlsh/AntTwowalk-v0", reward="speed")
    with pytest.raises(ValueError, match="ctrl_cost_weight"):
        gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=-1.0)


def _upside_down(u) -> np.ndarray:
    qpos = u.init_qpos.copy()
    qpos[0:3] = (1.0, 2.0, 0.4)
    qpos[3:7] = (0.0, 1.0, 0.0, 0.0)  # upside down
    return qpos


def test_a_fall_ends_the_episode_by_default_and_healthy_steps_earn_the_bonus():
    env = gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=0.0)
    env.reset(seed=0)
    u = env.unwrapped
    assert u.on_fall == "end" and u.healthy_reward == 1.0
    _, r, terminated, _, _ = env.step(np.zeros(8))
    assert not terminated and r == pytest.approx(1.0, abs=0.5)  # the bonus plus a little motion
    u.set_state(_upside_down(u), np.zeros(u.model.nv))
    u.mark_reward_origin()
    _, r, terminated, truncated, info = env.step(np.zeros(8))
    assert terminated and not truncated and info["falls"] == 1 and r == pytest.approx(0.0, abs=0.5)
    qpos = u.init_qpos.copy()
    qpos[2] = 1.5  # too high: Ant-v5's height rule
    u.set_state(qpos, np.zeros(u.model.nv))
    assert not u.healthy()
    with pytest.raises(ValueError, match="on_fall must be one of"):
        gym.make("mlsh/AntTwowalk-v0", on_fall="stop")
    with pytest.raises(ValueError, match="healthy_reward must be a finite number"):
        gym.make("mlsh/AntTwowalk-v0", healthy_reward=float("nan"))


def test_a_fallen_ant_is_put_back_on_its_feet_at_its_xy_with_on_fall_reset():
    env = gym.make("mlsh/AntTwowalk-v0", on_fall="reset")
    env.reset(seed=0)
    u = env.unwrapped
    assert u.healthy_reward == 0.0  # no bonus when nothing ends the episode
    qpos = _upside_down(u)
    u.set_state(qpos, np.zeros(u.model.nv))
    assert u.fallen()
    _, _, terminated, truncated, info = env.step(np.zeros(8))
    assert not (terminated or truncated) and info["falls"] == 1 and not u.fallen()
    np.testing.assert_allclose(info["agent_xy"], (1.0, 2.0), atol=0.05)
    off = gym.make("mlsh/AntTwowalk-v0", on_fall="ignore")
    off.reset(seed=0)
    off.unwrapped.set_state(qpos, np.zeros(u.model.nv))
    _, _, terminated, _, info = off.step(np.zeros(8))
    assert info["falls"] == 0 and off.unwrapped.fallen() and not terminated
    assert gym.make("mlsh/AntObstacle-v0").unwrapped.on_fall == "reset"


def test_bandits_pays_for_the_correct_goal_only():
    env = gym.make("mlsh/AntBandits-v0", reward="distance", healthy_reward=0.0)
    for task, goal in enumerate(ant_env.BANDIT_GOALS):
        env.reset(seed=0, options={"task": task})
        place(env, *goal)
        _, r, *_ = env.step(np.zeros(8, np.float32))
        assert -0.1 < r <= 0.0  # at the correct goal
        place(env, *ant_env.BANDIT_GOALS[1 - task])
        _, r, *_ = env.step(np.zeros(8, np.float32))
        assert r == pytest.approx(-math.hypot(5, 5) / 5, abs=0.1)
    with pytest.raises(ValueError, match="index of the correct goal"):
        env.reset(options={"task": 2})


def test_obstacle_course_pays_only_in_the_goal_region():
    env = gym.make("mlsh/AntObstacle-v0")
    env.reset(seed=0)
    for xy, expected in [((0, 0), 0.0), ((12.0, 12.0), 0.0), ((15.5, 12.5), 0.0), ((12.5, 15.5), 0.0),
                         ((15.5, 15.5), 1.0), ((13.6, 17.2), 1.0), ((16.0, 7.0), 0.0)]:
        place(env, *xy)
        _, r, _, _, info = env.step(np.zeros(8, np.float32))
        assert env.unwrapped.in_goal_region(info["agent_xy"]) == (expected == 1.0)
        assert r == expected, xy


def test_enemy_chases_when_near_and_knocks_back():
    env = gym.make("mlsh/AntObstacle-v0")
    env.reset(seed=0)
    u = env.unwrapped
    home = u.enemy_xy
    place(env, 0.0, 0.0)  # 11.7 m away: out of the 5 m chase radius
    for _ in range(20):
        _, _, _, _, info = env.step(np.zeros(8, np.float32))
    np.testing.assert_array_equal(info["enemy_xy"], home)
    place(env, home[0] + 3.0, home[1])  # 3 m to the east: inside the radius
    before = u.enemy_xy
    _, _, _, _, info = env.step(np.zeros(8, np.float32))
    moved = info["enemy_xy"] - before
    assert moved[0] == pytest.approx(ant_env.ENEMY_SPEED * u.dt, rel=0.05) and abs(moved[1]) < 0.01
    for _ in range(150):  # it closes in and hits: the ant is thrown away from it
        _, _, _, _, info = env.step(np.zeros(8, np.float32))
        if info["hits"]:
            break
    assert info["hits"] == 1
    away = info["agent_xy"] - info["enemy_xy"]
    velocity = u.data.qvel[0:2]
    assert velocity @ away / np.linalg.norm(away) > 0.8 * ant_env.KNOCKBACK_SPEED


def test_joints_reset_every_200_steps_keeping_xy():
    env = gym.make("mlsh/AntObstacle-v0")
    env.reset(seed=0)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for t in range(1, 201):
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
        if t == 199:
            xy = info["agent_xy"].copy()
            assert not np.allclose(u.data.qpos[7:], u.init_qpos[7:], atol=1e-3)
    expected = u.init_qpos.copy()
    expected[0:2] = u.data.qpos[0:2]
    np.testing.assert_allclose(u.data.qpos, expected)
    np.testing.assert_array_equal(u.data.qvel, 0.0)
    assert np.linalg.norm(info["agent_xy"] - xy) < 0.3  # one step of motion, no jump to the origin
    assert gym.make("mlsh/AntTwowalk-v0").unwrapped.joint_reset_every == 0


def test_a_maze_block_stops_the_ant():
    task = {"goal": [4, 4], "blocks": [[0, 1]]}  # the block east of the start tile
    env = gym.make("mlsh/AntMaze-v0")
    env.reset(seed=0, options={"task": task})
    u = env.unwrapped
    face = ant_env.TILE / 2  # the block's west face: x = 2
    place(env, 0.0, 0.0, z=0.5)
    u.data.qvel[0] = 8.0  # thrown east at 8 m/s
    for _ in range(40):
        _, _, _, _, info = env.step(np.zeros(8, np.float32))
        assert info["agent_xy"][0] < face - 0.2  # the torso (radius 0.25) never enters the block
    # without the block the same throw carries it past x = 2
    env.reset(seed=0, options={"task": {"goal": [4, 4], "blocks": [[2, 2]]}})
    place(env, 0.0, 0.0, z=0.5)
    u.data.qvel[0] = 8.0
    xs = [env.step(np.zeros(8, np.float32))[4]["agent_xy"][0] for _ in range(40)]
    assert max(xs) > face + 0.5


def test_maze_reward_follows_the_maze_not_the_straight_line():
    # a wall of blocks across row 1 except its east end: the way to the goal (2, 0) goes east first
    task = {"goal": [2, 0], "blocks": [[1, 0], [1, 1], [1, 2], [1, 3]]}
    env = gym.make("mlsh/AntMaze-v0")
    env.reset(seed=0, options={"task": task})
    u = env.unwrapped
    T = ant_env.TILE
    d_start = u.geodesic_distance((0.0, 0.0))
    assert d_start == pytest.approx(T * 10)  # 4 tiles east, 2 north, 4 west (centre to centre)
    assert u.geodesic_distance((T, 0.0)) < d_start  # east is closer, though farther in a straight line
    assert u.geodesic_distance((0.0, T * 2)) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="cannot be reached"):
        env.reset(options={"task": {"goal": [2, 0], "blocks": [[1, 0], [1, 1], [1, 2], [1, 3], [1, 4]]}})
    with pytest.raises(ValueError, match="maze"):
        env.reset(options={"task": {"goal": [9, 9], "blocks": []}})
    sampled = [ant.AntMazeTasks().sample(np.random.default_rng(s)) for s in range(20)]
    assert all(ant_env.check_maze_task(t) == t for t in sampled)
    assert len({str(t) for t in sampled}) > 15


def test_render_gives_a_frame_of_the_asked_size():
    for env_id in ("mlsh/AntObstacle-v0", "mlsh/AntMaze-v0"):
        env = gym.make(env_id, render_mode="rgb_array", width=96, height=64)
        env.reset(seed=0)
        env.step(np.zeros(8, np.float32))
        frame = env.render()
        assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 5
        env.close()


@pytest.mark.torch
@pytest.mark.parametrize("task", ["ant_twowalk", "ant_maze", "ant_obstacle", "ant_bandits"])
def test_tiny_mlsh_run_with_ppo_torch(task):
    pytest.importorskip("torch")
    from mlsh_core.trainer import MetaTrainer, RunConfig

    cfg = RunConfig(task=task, master="ppo-torch", sub="ppo-torch", groups=2, envs_per_group=1,
                    rollout_steps=60, macro_duration=20, warmup=1, joint=1, total_steps=240, seed=0,
                    task_opts={"max_episode_steps": 60})
    trainer = MetaTrainer(cfg)
    rows = []
    trainer.train(on_iteration=rows.extend)
    trainer.close()
    assert trainer.env_steps == 240
    assert any(r["phase"] == "joint" for r in rows)
    assert any(k.startswith("sub") and k.endswith("/policy_loss") for r in rows for k in r)
    assert all(math.isfinite(r["episode_return_mean"]) for r in rows)
    if task != "ant_obstacle":  # a healthy bonus of 1 per step, less the control cost (about 0.5), little
        # progress on average (one short episode that falls while moving away can end below 0)
        assert 0 < np.mean([r["episode_return_mean"] for r in rows]) < 60


@pytest.mark.torch
def test_eval_on_another_task_takes_its_own_env_options(tmp_path, capsys):
    """φ trained with Twowalk's axis reward: the obstacle course does not take that option, and
    ``mlsh eval --task ant_obstacle --task-opt ...`` gives the course its own."""
    pytest.importorskip("torch")
    from mlsh_core.cli import main
    from mlsh_core.trainer import MetaTrainer, RunConfig

    run = tmp_path / "twowalk"
    cfg = RunConfig(task="ant_twowalk", groups=1, envs_per_group=1, rollout_steps=40, macro_duration=20,
                    warmup=1, joint=1, total_steps=40, seed=0,
                    task_opts={"reward": "axis", "max_speed": 0.6, "cross_weight": 1.0, "max_episode_steps": 40})
    trainer = MetaTrainer(cfg, run)
    trainer.train()
    trainer.close()
    base = ["eval", "--run", str(run), "--tasks", "1", "--iterations", "1", "--out", str(tmp_path / "e")]
    assert main([*base, "--task", "ant_obstacle"]) == 2
    assert "does not take the option(s)" in capsys.readouterr().err
    assert main([*base, "--task-opt", "max_speed=1.0"]) == 2
    assert "--task-opt sets the env options of another task" in capsys.readouterr().err
    assert main([*base, "--task", "ant_obstacle", "--task-opt", "max_episode_steps=40"]) == 0
    assert (tmp_path / "e" / "eval-ant_obstacle.csv").exists()


def test_axis_reward_pays_the_velocity_along_the_goal_direction_past_the_goal_too():
    goal = [2.5, 10.0]
    env = gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=0.0, reward="axis")
    env.reset(seed=0, options={"task": goal})
    u = env.unwrapped
    ux, uy = np.asarray(goal) / math.hypot(*goal)
    for start, end in (((0.0, 0.0), (0.3, 0.4)), ((5.0, 20.0), (5.3, 20.4))):  # before and past the goal
        place(env, *start)
        u.mark_reward_origin()
        place(env, *end)
        _, r, terminated, *_ = env.step(np.zeros(8))
        x, y = u.agent_xy
        assert not terminated
        assert u.along_axis() == pytest.approx(x * ux + y * uy)
        along_start = start[0] * ux + start[1] * uy
        assert r - 1.0 == pytest.approx((u.along_axis() - along_start) / u.dt)  # 1.0: the healthy bonus
        assert r - 1.0 > 5.0  # about 0.5 m / 0.05 s, also 10 m past the goal
    bandits = gym.make("mlsh/AntBandits-v0", reward="axis")
    bandits.reset(seed=0, options={"task": 0})
    assert bandits.unwrapped.along_axis() == pytest.approx(bandits.unwrapped.agent_xy[0])  # the +x axis
    with pytest.raises(ValueError, match="reward must be one of"):
        gym.make("mlsh/AntMaze-v0", reward="axis")


def test_max_speed_clips_the_velocity_that_pays_keeping_its_direction():
    goal = [0.0, 10.0]
    rewards = {}
    for cap in (None, 2.0):
        env = gym.make("mlsh/AntTwowalk-v0", ctrl_cost_weight=0.0, reward="axis",
                       **({} if cap is None else {"max_speed": cap}))
        env.reset(seed=0, options={"task": goal})
        u = env.unwrapped
        for name, start, end in (("fast", (0, 0), (0, 0.5)), ("diagonal", (0, 0), (0.5, 0.5)),
                                 ("slow", (0, 0), (0, 0.05)), ("back", (0, 0), (0, -0.5))):
            place(env, *start)
            u.mark_reward_origin()
            place(env, *end)
            _, r, *_ = env.step(np.zeros(8))
            step_xy = u.agent_xy - np.asarray(start, dtype=float)
            speed = math.hypot(*step_xy) / u.dt
            rewards[cap, name] = (r - 1.0, step_xy[1] / u.dt, speed)  # 1.0: the healthy bonus
    for name in ("fast", "diagonal", "slow", "back"):
        plain, along, speed = rewards[None, name]
        assert plain == pytest.approx(along)
        assert rewards[2.0, name][0] == pytest.approx(along * min(1.0, 2.0 / speed))
    assert rewards[2.0, "fast"][0] == pytest.approx(2.0, rel=0.05)  # about 10 m/s, paid as 2
    assert rewards[2.0, "diagonal"][0] == pytest.approx(2.0 / math.sqrt(2), rel=0.05)  # 45 deg off pays less
    assert rewards[2.0, "slow"][0] == pytest.approx(rewards[None, "slow"][0])  # under the cap: unchanged
    assert rewards[2.0, "back"][0] == pytest.approx(-2.0, rel=0.05)
    for bad in (0, -1.0, math.inf, "fast", True):
        with pytest.raises(ValueError, match="max_speed must be"):
            gym.make("mlsh/AntTwowalk-v0", max_speed=bad)


def test_healthy_z_range_sets_when_a_high_torso_ends_the_episode():
    ends = {}
    for z_range in (None, [0.2, math.inf]):
        env = gym.make("mlsh/AntTwowalk-v0", **({} if z_range is None else {"healthy_z_range": z_range}))
        env.reset(seed=0, options={"task": [2.5, 10.0]})
        place(env, 0.0, 0.0, z=1.5)  # a leap: above Ant-v5's 1.0 m, upright
        _, _, ends[z_range is None], _, info = env.step(np.zeros(8))
        assert (info["falls"], info["leaps"]) == ((1, 1) if z_range is None else (0, 0))
    assert ends == {True: True, False: False}
    env.reset(seed=0, options={"task": [2.5, 10.0]})
    u = env.unwrapped
    qpos = u.init_qpos.copy()
    qpos[3:7] = (0.0, 1.0, 0.0, 0.0)  # upside down, on the ground: a fall, not a leap
    u.set_state(qpos, np.zeros(u.model.nv))
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert terminated and (info["falls"], info["leaps"]) == (1, 0)
    for bad in ([1.0, 0.2], [0.2], "high", [math.nan, 1.0], [-math.inf, 1.0]):
        with pytest.raises(ValueError, match="healthy_z_range must be"):
            gym.make("mlsh/AntTwowalk-v0", healthy_z_range=bad)
