"""The humanoid tasks (MuJoCo): env checker, determinism, the rules of walking, crawling and the
combination (the ceiling limits height), rendering, shared spaces, and a tiny MLSH run with ppo-torch."""
import json
import math
import os
import subprocess
import sys
import warnings

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import mlsh_envs.humanoid as humanoid  # noqa: E402
from mlsh_envs.humanoid import env as hum  # noqa: E402
from mlsh_core import registry  # noqa: E402
from mlsh_core.tasks import check_same_spaces  # noqa: E402

pytestmark = pytest.mark.mujoco

WALK_CRAWL, COMBINATION = "mlsh/HumanoidWalkCrawl-v0", "mlsh/HumanoidCombination-v0"
ZERO = np.zeros(17, np.float32)
LYING = np.array([math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])  # torso rotated onto its back


def make(env_id=WALK_CRAWL, task=None, seed=0, **kw):
    env = gym.make(env_id, **kw)
    env.reset(seed=seed, options=None if task is None else {"task": task})
    return env


def place(env, x=0.0, z=None, quat=None, qvel=None):
    """Move the body to torso x (and height/orientation), keeping its joint angles; set velocities."""
    u = env.unwrapped
    qpos = u.init_qpos.copy()
    qpos[0] = x
    if z is not None:
        qpos[2] = z
    if quat is not None:
        qpos[3:7] = quat
    u.set_state(qpos, np.zeros(u.model.nv) if qvel is None else np.asarray(qvel, dtype=float))


def body_geoms(u):
    return [g for g in range(u.model.ngeom) if u.model.geom_bodyid[g] >= u.model.body("torso").id]


def touches_ceiling(u):
    ceiling = u.model.geom("ceiling").id
    return any(ceiling in (c.geom1, c.geom2) for c in u.data.contact[:u.data.ncon])


# ----------------------------------------------------------------------------------------- API

@pytest.mark.parametrize("env_id", [WALK_CRAWL, COMBINATION])
def test_env_checker_and_registration(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker warns about infinite Box bounds
        check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == 1000
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (46,), np.float32)
    assert env.action_space == gym.spaces.Box(-0.4, 0.4, (17,), np.float32)


def test_importing_the_task_module_does_not_import_mujoco():
    code = "import sys, mlsh_envs.humanoid; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


def test_distributions_defaults_registry_and_same_spaces():
    for cls in (humanoid.HumanoidWalkCrawlTasks, humanoid.HumanoidCombinationTasks):
        assert registry.load_task(cls.name) is cls
        d = cls.defaults
        assert (d.episode_length, d.macro_duration, d.num_subs, d.warmup, d.joint) == (1000, 200, 2, 20, 40)
        check_same_spaces(cls(), np.random.default_rng(0))
    assert humanoid.HumanoidWalkCrawlTasks().task_set() == ["walk", "crawl"]
    a, b = humanoid.HumanoidWalkCrawlTasks().make_env(), humanoid.HumanoidCombinationTasks().make_env()
    assert a.observation_space == b.observation_space and a.action_space == b.action_space  # φ transfers


def test_bad_tasks_and_options_are_refused_with_the_valid_ones():
    env = gym.make(WALK_CRAWL)
    with pytest.raises(ValueError, match="task must be one of 'walk', 'crawl', got 'run'"):
        env.reset(options={"task": "run"})
    with pytest.raises(ValueError, match="one of 'combination', got 'walk'"):
        gym.make(COMBINATION).reset(options={"task": "walk"})
    with pytest.raises(ValueError, match="switch_x must be a positive"):
        gym.make(COMBINATION, switch_x=-1.0)
    assert humanoid.HumanoidCombinationTasks(switch_x=2.5).make_env().unwrapped.switch_x == 2.5


@pytest.mark.parametrize("env_id,task", [(WALK_CRAWL, "walk"), (WALK_CRAWL, "crawl"), (COMBINATION, "combination")])
def test_same_seed_same_trajectory(env_id, task):
    actions = np.random.default_rng(1).uniform(-0.4, 0.4, (60, 17)).astype(np.float32)

    def run(seed):
        env = make(env_id, task, seed)
        out = []
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            out.append(np.r_[obs, r, term, trunc])
            if term:
                out.append(env.reset()[0])
        return np.concatenate(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_the_task_is_not_observed_at_reset_and_info_has_the_torso_xy():
    walk, _ = gym.make(WALK_CRAWL).reset(seed=5, options={"task": "walk"})
    crawl_env = gym.make(WALK_CRAWL)
    crawl, crawl_info = crawl_env.reset(seed=5, options={"task": "crawl"})
    np.testing.assert_array_equal(walk, crawl)
    assert crawl[-1] == 0.0  # the ceiling is beyond the sensor's range
    np.testing.assert_array_equal(crawl_info["agent_xy"], crawl_env.unwrapped.agent_xy)
    _, _, _, _, info = crawl_env.step(ZERO)
    np.testing.assert_array_equal(info["agent_xy"], crawl_env.unwrapped.data.qpos[:2])
    assert crawl_env.unwrapped.agent_xy.shape == (2,)


# --------------------------------------------------------------------------------------- rules

@pytest.mark.parametrize("task,sign", [("walk", 1.0), ("crawl", -1.0)])
def test_reward_rises_with_velocity_in_the_task_direction(task, sign):
    env = make(task=task)
    rewards, velocities = [], []
    for v in (-1.0, 0.0, 1.0):
        place(env, x=0.0 if task == "walk" else 2.0, qvel=np.r_[v, np.zeros(22)])
        _, r, term, _, info = env.step(ZERO)
        assert not term
        assert r == pytest.approx(info["reward_alive"] + info["reward_progress"] + info["reward_ctrl"])
        assert info["reward_alive"] == hum.ALIVE_BONUS
        assert info["reward_progress"] == pytest.approx(sign * hum.VELOCITY_WEIGHT * info["x_velocity"])
        rewards.append(r)
        velocities.append(info["x_velocity"])
    assert velocities[0] < -0.5 and velocities[2] > 0.5
    assert (sign * np.diff(rewards) > 0.5).all()


def test_control_cost_is_the_squared_action():
    env = make(task="walk")
    place(env)
    a = np.full(17, 0.3, np.float32)
    _, _, _, _, info = env.step(a)
    assert info["reward_ctrl"] == pytest.approx(-hum.CTRL_COST_WEIGHT * 17 * 0.3 ** 2, rel=1e-6)


@pytest.mark.parametrize("z,walk_ends,crawl_ends", [(1.4, False, False), (0.6, True, False), (0.2, True, True)])
def test_healthy_height_rules_of_walking_and_crawling(z, walk_ends, crawl_ends):
    for task, ends in (("walk", walk_ends), ("crawl", crawl_ends)):
        env = make(task=task)
        place(env, x=3.0, z=z, quat=None if z > 1.0 else LYING)  # in front of the crawl ceiling
        _, _, term, _, info = env.step(ZERO)
        assert term == ends, (task, z)
        assert info["reward_alive"] == (0.0 if ends else hum.ALIVE_BONUS)


def test_the_crawl_ceiling_limits_height():
    """The same low body thrown upwards at 5 m/s: in the open it rises far above the ceiling's height;
    under the ceiling it hits it and stays below (soft contacts let a surface in by a few cm)."""
    tops = {}
    for task in ("walk", "crawl"):
        env = make(task=task)
        u = env.unwrapped
        place(env, x=-3.0, z=0.3, quat=LYING, qvel=np.r_[0, 0, 5.0, np.zeros(20)])
        highest, touched = 0.0, False
        for _ in range(40):
            env.step(ZERO)
            # the top of each sphere/capsule's centre sphere: centre height + radius
            highest = max(highest, max(u.data.geom_xpos[g, 2] + u.model.geom_size[g, 0] for g in body_geoms(u)))
            touched |= touches_ceiling(u)
        tops[task] = (highest, touched)
    assert tops["walk"][0] > hum.CEILING_HEIGHT + 0.8 and not tops["walk"][1]
    assert tops["crawl"][0] < hum.CEILING_HEIGHT + 0.05 and tops["crawl"][1]


def test_an_upright_body_cannot_back_under_the_ceiling():
    env = make(task="crawl")
    u = env.unwrapped
    edge = u.ceiling_edge_x
    assert edge == pytest.approx(u.data.qpos[0] - hum.CRAWL_GAP)
    # at reset the whole body is in front of the ceiling and does not touch it
    assert all(u.data.geom_xpos[g, 0] - u.model.geom_rbound[g] > edge for g in body_geoms(u))
    assert not touches_ceiling(u)
    place(env, x=edge + 0.3, qvel=np.r_[-2.0, np.zeros(22)])  # standing, thrown backwards at the face
    touched = False
    for _ in range(30):
        env.step(ZERO)
        head = u.data.geom_xpos[u.model.geom("head").id]
        assert head[2] < hum.CEILING_HEIGHT or head[0] > edge - 0.05
        touched |= touches_ceiling(u)
    assert touched


def test_the_obstacle_sensor_sees_the_ceiling_only_when_near():
    env = make(task="crawl")
    u = env.unwrapped
    edge = u.ceiling_edge_x
    for d, expected in ((2.0, 0.0), (hum.SENSOR_RANGE, 0.0), (0.4, 0.5), (-1.0, 1.0)):
        place(env, x=edge + d, z=0.5 if d < 0 else None, quat=LYING if d < 0 else None)
        assert u._get_obs()[-1] == pytest.approx(expected)
    walk = make(task="walk")
    place(walk, x=-2.0)
    assert walk.unwrapped._get_obs()[-1] == 0.0 and walk.unwrapped.ceiling_edge_x is None


def test_the_combination_switches_to_crawling_past_switch_x():
    env = make(COMBINATION, switch_x=2.0)
    u = env.unwrapped
    place(env, x=1.5, qvel=np.r_[1.0, np.zeros(22)])
    _, _, _, _, info = env.step(ZERO)
    assert info["phase"] == "walk" and u.ceiling_edge_x is None
    place(env, x=2.05, qvel=np.r_[1.0, np.zeros(22)])
    obs, _, term, _, info = env.step(ZERO)
    # the crossing step is still scored as walking; from now on the crawl rules hold
    assert info["phase"] == "crawl" and not term and info["reward_progress"] > 0
    x = u.data.qpos[0]
    assert u.ceiling_edge_x == pytest.approx(x - hum.SWITCH_GAP)
    assert obs[-1] == pytest.approx(1 - hum.SWITCH_GAP / hum.SENSOR_RANGE)  # visible at once
    assert u.data.xpos[u.model.body("ceiling").id, 2] == pytest.approx(hum.CEILING_HEIGHT + hum.CEILING_HALF[2])
    _, _, _, _, info = env.step(ZERO)
    assert info["phase"] == "crawl" and info["reward_progress"] == pytest.approx(
        -hum.VELOCITY_WEIGHT * info["x_velocity"])
    # a reset starts walking again with the ceiling parked; Walk/Crawl never switches
    _, info = env.reset()
    assert info["phase"] == "walk" and u.ceiling_edge_x is None
    walk = make(task="walk")
    place(walk, x=hum.DEFAULT_SWITCH_X + 1.0)
    assert walk.step(ZERO)[4]["phase"] == "walk"


# ------------------------------------------------------------------------------------ rendering

def test_renders_rgb_frames_that_show_the_ceiling():
    env = make(task="crawl", render_mode="rgb_array", width=96, height=64)
    first = env.render()
    assert first.shape == (64, 96, 3) and first.dtype == np.uint8 and first.std() > 5
    place(env, x=env.unwrapped.ceiling_edge_x - 1.0, z=0.3, quat=LYING)  # under the ceiling
    env.step(ZERO)
    under = env.render()
    assert under.shape == (64, 96, 3) and not np.array_equal(first, under)
    env.close()


# -------------------------------------------------------------------------------- training smoke

@pytest.mark.torch
def test_tiny_mlsh_run_with_ppo_torch():
    pytest.importorskip("torch")
    from mlsh_core.trainer import MetaTrainer, RunConfig

    cfg = RunConfig(task="humanoid_walk_crawl", master="ppo-torch", sub="ppo-torch", groups=2, envs_per_group=1,
                    rollout_steps=100, macro_duration=20, warmup=1, joint=1, total_steps=400, seed=0,
                    task_opts={"max_episode_steps": 100})
    trainer = MetaTrainer(cfg)
    rows = []
    trainer.train(on_iteration=rows.extend)
    trainer.close()
    assert trainer.env_steps == 400
    assert any(r["phase"] == "joint" for r in rows)
    assert {json.loads(r["task"]) for r in rows} <= {"walk", "crawl"}
    assert all(math.isfinite(r["episode_return_mean"]) for r in rows)
