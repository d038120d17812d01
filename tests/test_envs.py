"""Tests of the 2D task environments (envs/): API conformance, determinism, rules, physics, oracles."""
from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mlsh_envs
from mlsh_envs import four_rooms, key_door, moving_bandits
from mlsh_core.tasks import TaskDistribution, check_same_spaces

FR, FRU = "mlsh/FourRooms-v0", "mlsh/FourRoomsUniform-v0"
IDS = ["mlsh/MovingBandits-v0", "mlsh/KeyDoor-v0", FR, FRU]
NAMES = {"mlsh/MovingBandits-v0": "moving_bandits", "mlsh/KeyDoor-v0": "key_door", FR: "four_rooms",
         FRU: "four_rooms_uniform"}
LENGTH = {"mlsh/MovingBandits-v0": 50, "mlsh/KeyDoor-v0": 100, FR: 100, FRU: 100}
TASK = {"mlsh/MovingBandits-v0": 1, "mlsh/KeyDoor-v0": 1, FR: 68, FRU: 62}
SAME_STEP = gym.vector.AutoresetMode.SAME_STEP


def random_actions(env_id: str, steps: int, num_envs: int, seed: int = 0) -> np.ndarray:
    n = 4 if env_id in (FR, FRU) else 5
    return np.random.default_rng(seed).integers(n, size=(steps, num_envs))


def vector_trajectory(env: gym.vector.VectorEnv, actions: np.ndarray, seed, task) -> list:
    obs, _ = env.reset(seed=seed, options={"task": task})
    out = [obs]
    for a in actions:
        obs, rew, term, trunc, info = env.step(a)
        final = np.stack([f if m else np.zeros_like(obs[0]) for f, m in
                          zip(info.get("final_obs", [None] * len(a)), info.get("_final_obs", np.zeros(len(a), bool)))])
        out += [obs, rew, term, trunc, final, sorted(info)]
    return out


def assert_same(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ----------------------------------------------------------------------------- API


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_unwrapped_and_made(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(env_id)
        check_env(env.unwrapped)
        check_env(env)
    assert env.spec.max_episode_steps == LENGTH[env_id]
    assert env.metadata["render_modes"] == ["rgb_array"]


def test_registration_is_idempotent_and_tasks_exported():
    import importlib

    from mlsh_core import registry

    importlib.reload(mlsh_envs)  # registering twice must not warn or fail
    assert set(mlsh_envs.TASKS) == set(registry.BUILTIN["mlsh.tasks"])  # the 3D tasks too
    for name, cls in mlsh_envs.TASKS.items():
        assert issubclass(cls, TaskDistribution) and cls.name == name and cls.env_id in gym.registry
    assert set(IDS) <= {cls.env_id for cls in mlsh_envs.TASKS.values()}
    d = mlsh_envs.TASKS["moving_bandits"].defaults
    assert (d.episode_length, d.macro_duration, d.num_subs, d.warmup, d.joint, d.rollout_steps, d.envs_per_group) == \
        (50, 10, 2, 9, 1, 2000, 40)
    d = mlsh_envs.TASKS["key_door"].defaults
    assert (d.episode_length, d.macro_duration, d.num_subs, d.warmup, d.joint, d.rollout_steps, d.envs_per_group) == \
        (100, 10, 3, 9, 1, 2000, 20)
    d = mlsh_envs.TASKS["four_rooms"].defaults
    assert (d.episode_length, d.macro_duration, d.num_subs, d.warmup, d.joint, d.rollout_steps, d.envs_per_group) == \
        (100, 25, 4, 20, 30, 2000, 20)


def test_importing_envs_imports_neither_torch_jax_nor_pymunk():
    code = "import sys, mlsh_envs; print(sorted(m for m in ('torch', 'jax', 'pymunk') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


@pytest.mark.parametrize("env_id", IDS)
def test_vector_entry_point_is_native_same_step(env_id):
    dist = mlsh_envs.TASKS[NAMES[env_id]]()
    vec = dist.make_vec(3)
    assert type(vec).__module__.startswith("mlsh_envs.") and isinstance(vec, gym.vector.VectorEnv)
    assert vec.metadata["autoreset_mode"] is SAME_STEP
    assert vec.max_episode_steps == LENGTH[env_id]
    assert vec.single_observation_space == dist.make_env().observation_space
    obs, info = vec.reset(seed=0)
    assert obs.shape == (3,) + vec.single_observation_space.shape and obs.dtype == np.float32
    assert obs in vec.observation_space and info == {}
    obs, rew, term, trunc, info = vec.step(vec.action_space.sample())
    assert rew.dtype == np.float64 and term.dtype == bool and trunc.dtype == bool and not term.any()


@pytest.mark.parametrize("env_id", IDS)
def test_same_spaces_across_tasks(env_id):
    check_same_spaces(mlsh_envs.TASKS[NAMES[env_id]](), np.random.default_rng(0))


# ----------------------------------------------------------------------------- determinism and equality


@pytest.mark.parametrize("env_id", IDS)
def test_single_env_is_deterministic_under_a_seed(env_id):
    actions = random_actions(env_id, 130, 1)[:, 0]

    def run():
        env = gym.make(env_id)
        obs, _ = env.reset(seed=7, options={"task": TASK[env_id]})
        out = [obs]
        for a in actions:
            obs, rew, term, trunc, _ = env.step(a)
            out += [obs, rew, term, trunc]
            if term or trunc:
                out.append(env.reset()[0])
        return out

    assert_same(run(), run())


@pytest.mark.parametrize("env_id", IDS)
def test_vector_env_is_deterministic_under_a_seed(env_id):
    actions = random_actions(env_id, 130, 6)
    runs = [vector_trajectory(gym.make_vec(env_id, num_envs=6), actions, 3, TASK[env_id]) for _ in range(2)]
    assert_same(*runs)
    other = vector_trajectory(gym.make_vec(env_id, num_envs=6), actions, 4, TASK[env_id])
    assert any(not np.array_equal(x, y) for x, y in zip(runs[0], other))


@pytest.mark.parametrize("env_id", IDS)
def test_native_vector_env_equals_gymnasium_sync_vector_env(env_id):
    """Same obs, rewards, flags and final_obs as SyncVectorEnv(SAME_STEP) over the single env,
    across autoresets: sub-env i of the native env replays the single env seeded seed + i."""
    E, steps = 5, 2 * LENGTH[env_id] + 17
    actions = random_actions(env_id, steps, E, seed=1)
    native = gym.make_vec(env_id, num_envs=E)
    sync = gym.make_vec(env_id, num_envs=E, vectorization_mode="sync", vector_kwargs={"autoreset_mode": SAME_STEP})
    assert_same(vector_trajectory(native, actions, 11, TASK[env_id]),
                vector_trajectory(sync, actions, 11, TASK[env_id]))


@pytest.mark.parametrize("env_id", IDS)
def test_seed_list_and_reset_mask(env_id):
    vec = gym.make_vec(env_id, num_envs=3)
    a, _ = vec.reset(seed=[5, 6, 7])
    b, _ = gym.make_vec(env_id, num_envs=3).reset(seed=5)
    np.testing.assert_array_equal(a, b)
    vec.step(vec.action_space.sample())
    obs, _ = vec.reset(options={"reset_mask": np.array([False, True, False])})
    assert vec.unwrapped._elapsed.tolist() == [1, 0, 1]
    with pytest.raises(ValueError):
        vec.reset(seed=[1, 2])


# ----------------------------------------------------------------------------- autoreset


@pytest.mark.parametrize("env_id", IDS)
def test_same_step_autoreset_puts_the_final_obs_in_info(env_id):
    L, E = LENGTH[env_id], 4
    vec = gym.make_vec(env_id, num_envs=E)
    first, _ = vec.reset(seed=0, options={"task": TASK[env_id]})
    a = np.ones(E, dtype=np.int64)
    for _ in range(L - 1):
        before, _, term, trunc, info = vec.step(a)
        assert not trunc.any() and not term.any() and "final_obs" not in info
    obs, _, term, trunc, info = vec.step(a)
    assert trunc.all() and not term.any()
    assert info["_final_obs"].all() and info["final_obs"].dtype == object and len(info["final_obs"]) == E
    assert info["_final_info"].all()
    final = np.stack(info["final_obs"])
    assert final.dtype == np.float32 and final in vec.observation_space
    if env_id in (FR, FRU):
        np.testing.assert_array_equal(obs, first)  # the reset obs: one-hot of the start
        moved = np.abs(four_rooms.CELLS[final.argmax(1)] - four_rooms.CELLS[before.argmax(1)]).sum(1)
        assert (moved <= 1).all()  # the final obs follows the last observation, not the reset
    else:
        np.testing.assert_array_equal(obs[:, :2], 0.5)  # reset obs: back at the start ...
        assert (obs[:, 2:6] != first[:, 2:6]).all()  # ... with new goals
        np.testing.assert_array_equal(final[:, 2:6], first[:, 2:6])  # final obs: the old episode's goals
        np.testing.assert_array_equal(final[:, :2], [[1.0, 0.5]] * E)  # 50+ moves of +x end at the wall
    obs2, _, _, trunc2, info2 = vec.step(a)
    assert not trunc2.any() and "final_obs" not in info2


def test_final_obs_is_the_successor_of_the_last_step():
    vec = gym.make_vec("mlsh/MovingBandits-v0", num_envs=2)
    vec.reset(seed=0)
    for _ in range(49):
        vec.step(np.array([1, 4]))  # +x for env 0, -y for env 1: both end against a wall
    _, _, _, trunc, info = vec.step(np.array([1, 4]))
    assert trunc.all()
    np.testing.assert_array_equal(info["final_obs"][0][:2], [1.0, 0.5])
    np.testing.assert_array_equal(info["final_obs"][1][:2], [0.5, 0.0])


# ----------------------------------------------------------------------------- rules


def _near(obs: np.ndarray, k: int) -> np.ndarray:
    d = (obs[:, :2] - obs[:, 2 + 2 * k:4 + 2 * k]) * 400
    return (d ** 2).sum(1) < 2500


@pytest.mark.parametrize("task", [0, 1])
def test_bandits_reward_only_near_the_correct_goal(task):
    """Walk to the wrong goal, then to the correct one: reward tracks the correct goal only."""
    E = 40
    vec = gym.make_vec("mlsh/MovingBandits-v0", num_envs=E)
    obs, _ = vec.reset(seed=2, options={"task": task})
    seen_wrong_only = seen_correct = 0
    for t in range(49):
        a = moving_bandits.oracle_action(obs, 1 - task if t < 25 else task)
        obs, rew, _, _, _ = vec.step(a)
        np.testing.assert_array_equal(rew, _near(obs, task).astype(float))
        seen_wrong_only += int((_near(obs, 1 - task) & ~_near(obs, task)).sum())
        seen_correct += int(rew.sum())
    assert seen_wrong_only > 100 and seen_correct > 100


def test_key_door_reward_only_after_the_key():
    E = 40
    vec = gym.make_vec("mlsh/KeyDoor-v0", num_envs=E)
    obs, _ = vec.reset(seed=3, options={"task": 0})
    assert obs.shape == (E, 9) and (obs[:, 8] == 0).all()
    near_goal_without_key = 0
    had_key = np.zeros(E, bool)
    for t in range(99):
        # first walk to the goal ignoring the key, then fetch the key, then back to the goal
        a = moving_bandits.oracle_action(obs[:, :6], 0) if t < 30 else key_door.oracle_action(obs, 0)
        obs, rew, _, _, _ = vec.step(a)
        key = (((obs[:, :2] - obs[:, 6:8]) * 400) ** 2).sum(1) < 2500
        had_key |= key
        np.testing.assert_array_equal(obs[:, 8] == 1, had_key)  # flag set on reaching the key, kept after
        np.testing.assert_array_equal(rew, (had_key & _near(obs, 0)).astype(float))
        near_goal_without_key += int((_near(obs, 0) & ~had_key).sum())
    assert near_goal_without_key > 100 and had_key.all()


def test_four_rooms_layout():
    assert four_rooms.WALLS.shape == (13, 13) and four_rooms.NUM_CELLS == 104
    assert four_rooms.WALLS[0].all() and four_rooms.WALLS[-1].all()
    assert four_rooms.WALLS[:, 0].all() and four_rooms.WALLS[:, -1].all()
    assert tuple(four_rooms.CELLS[62]) == (7, 9)  # Option-Critic's east doorway goal
    assert tuple(four_rooms.CELLS[four_rooms.START]) == four_rooms.START_CELL == (5, 5)
    assert four_rooms.PAPER_START == 62  # the paper's start: the east hallway
    # the paper's goals: cells of the bottom-right room (rows 8..11, cols 7..11)
    assert all(8 <= four_rooms.CELLS[g][0] <= 11 and 7 <= four_rooms.CELLS[g][1] <= 11 for g in four_rooms.PAPER_GOALS)
    np.testing.assert_allclose(four_rooms.TRANSITIONS.sum(-1), 1.0)


def test_four_rooms_reward_per_step_in_goal_and_moves_are_to_neighbours():
    E = 20
    vec = gym.make_vec(FR, num_envs=E)
    goal = int(four_rooms.CELL_INDEX[(8, 9)])  # next to the start (7, 9)
    obs, _ = vec.reset(seed=0, options={"task": goal})
    cell = obs.argmax(1)
    total = 0.0
    for a in random_actions(FR, 99, E):
        obs, rew, term, trunc, _ = vec.step(a)
        assert not term.any() and ((obs == 0) | (obs == 1)).all() and (obs.sum(1) == 1).all()
        new = obs.argmax(1)
        np.testing.assert_array_equal(rew, (new == goal).astype(float))
        step = np.abs(four_rooms.CELLS[new] - four_rooms.CELLS[cell]).sum(1)
        assert (step <= 1).all()  # one cell at most: walls are never crossed
        assert not four_rooms.WALLS[tuple(four_rooms.CELLS[new].T)].any()
        cell, total = new, total + rew.sum()
    assert total > 0


def _outcomes(cell: tuple[int, int], action: int, n: int = 30_000) -> dict[tuple[int, int], float]:
    core = four_rooms.FourRoomsCore(n)
    core.rngs = [np.random.default_rng(i) for i in range(n)]
    core.reset_envs(np.arange(n))
    core.pos[:] = four_rooms.CELL_INDEX[cell]
    core.step(np.full(n, action))
    cells, counts = np.unique(core.pos, return_counts=True)
    return {tuple(int(v) for v in four_rooms.CELLS[c]): k / n for c, k in zip(cells, counts)}


def test_four_rooms_starts_differ_between_the_variants():
    for env_id, start in ((FR, 62), (FRU, 45)):
        obs, _ = gym.make(env_id).reset(seed=0, options={"task": 68})
        assert obs.argmax() == start and obs.sum() == 1
        vec = gym.make_vec(env_id, num_envs=3)
        obs, _ = vec.reset(seed=0, options={"task": 68})
        assert (obs.argmax(1) == start).all()
    paper = mlsh_envs.TASKS["four_rooms"]()
    expected = np.mean([four_rooms.oracle_return(g, start=62, goals=(g,)) for g in (68, 80, 90, 103)])
    assert paper.oracle_return() == pytest.approx(expected) and 30 < expected < 70


def test_four_rooms_slip_probability_is_one_third():
    # interior cell, 4 free neighbours, action right: 2/3 + 1/3 * 1/4 intended, 1/12 each other
    p = _outcomes((2, 2), 3)
    assert set(p) == {(1, 2), (3, 2), (2, 1), (2, 3)}
    assert abs(p[(2, 3)] - 0.75) < 0.015
    for c in [(1, 2), (3, 2), (2, 1)]:
        assert abs(p[c] - 1 / 12) < 0.01
    # corner (1, 1), action up into the wall: stays with 2/3, slips down or right with 1/6 each
    p = _outcomes((1, 1), 0)
    assert set(p) == {(1, 1), (2, 1), (1, 2)}
    assert abs(p[(1, 1)] - 2 / 3) < 0.015 and abs(p[(2, 1)] - 1 / 6) < 0.012


# ----------------------------------------------------------------------------- pymunk physics


def test_pymunk_walls_block_and_nothing_tunnels():
    from mlsh_envs.physics import PointWorld

    world = PointWorld(4)
    pos = np.array([[0.0, 200.0], [400.0, 200.0], [200.0, 0.0], [10.0, 400.0]])  # at walls; last off-lattice
    push = np.array([[-20.0, 0.0], [20.0, 0.0], [0.0, -20.0], [-20.0, 20.0]])  # into the wall (corner for 3)
    for _ in range(20):
        raw = world.move_raw(pos, push)
        assert (raw > -0.11).all() and (raw < 400.11).all()  # pymunk itself stops them (within the slop)
        pos = world.move(pos, push)
        assert ((pos >= 0) & (pos <= 400)).all()
    np.testing.assert_array_equal(pos, [[0, 200], [400, 200], [200, 0], [0, 400]])
    # a free move away from the wall is exactly 20 units
    np.testing.assert_array_equal(world.move(pos, -push), pos - push)


def test_free_moves_are_exactly_twenty_units_and_stay_on_the_lattice():
    vec = gym.make_vec("mlsh/MovingBandits-v0", num_envs=40)
    vec.reset(seed=0)
    core = vec.unwrapped._core
    for a in range(5):
        core.pos[:] = 200.0
        vec.step(np.full(40, a))
        np.testing.assert_array_equal(core.pos, np.broadcast_to(200.0 + moving_bandits.MOVES[a], (40, 2)))
    for a in random_actions("mlsh/MovingBandits-v0", 300, 40):
        vec.step(a)
        np.testing.assert_array_equal(core.pos % 20, 0)  # walls included: every position is a lattice point


def test_pushing_into_a_wall_through_the_env_stays_at_the_wall():
    env = gym.make("mlsh/MovingBandits-v0")
    env.reset(seed=0)
    for _ in range(15):
        obs, *_ = env.step(2)  # -x
    assert obs[0] == 0.0 and obs[1] == 0.5
    obs, *_ = env.step(1)
    assert obs[0] == np.float32(20 / 400)


def test_agents_in_one_space_do_not_collide_with_each_other():
    from mlsh_envs.physics import PointWorld

    world = PointWorld(2)
    pos = np.array([[200.0, 200.0], [220.0, 200.0]])
    np.testing.assert_array_equal(world.move(pos, np.array([[20.0, 0.0], [-20.0, 0.0]])), [[220, 200], [200, 200]])


# ----------------------------------------------------------------------------- oracles


def test_approach_rule_enters_the_reach_disc_in_the_fewest_moves():
    rng = np.random.default_rng(5)
    n = 3000
    goal = rng.uniform(0, 400, (n, 2))
    start = rng.integers(0, 21, (n, 2)) * 20.0
    lattice = np.stack(np.meshgrid(np.arange(0, 401, 20.0), np.arange(0, 401, 20.0)), -1).reshape(-1, 2)
    inside = ((goal[:, None] - lattice[None]) ** 2).sum(-1) < 2500
    best = np.where(inside, np.abs(start[:, None] - lattice[None]).sum(-1) / 20, np.inf).min(1)
    pos, moves = start.copy(), np.zeros(n)
    for _ in range(45):
        a = moving_bandits.approach_action(pos, goal)
        moves += a != 0
        pos = np.clip(pos + moving_bandits.MOVES[a], 0, 400)
    np.testing.assert_array_equal(moves, best)


def test_oracle_returns_are_cached_and_plausible():
    assert 43.5 < moving_bandits.oracle_return() < 44.2
    assert moving_bandits.oracle_return() == mlsh_envs.TASKS["moving_bandits"]().oracle_return()
    assert 80 < mlsh_envs.TASKS["key_door"]().oracle_return() < 90
    r = mlsh_envs.TASKS["four_rooms_uniform"]().oracle_return()
    per_goal = [four_rooms.oracle_return(g) for g in four_rooms.GOALS]
    assert r == pytest.approx(np.mean(per_goal)) and 30 < r < 70
    # a goal next to the start: one step to get there (2/3 + 1/12 chance), then stay as well as possible
    assert four_rooms.oracle_return(four_rooms.CELL_INDEX[(5, 4)]) > 60


def _run_policy(env_id: str, policy, tasks, num_envs: int, episodes_per_task: int) -> tuple[float, int]:
    """Mean episode return of ``policy(obs, task, t)`` in the native vector env, and the episode count."""
    returns = []
    for task in tasks:
        vec = gym.make_vec(env_id, num_envs=num_envs)
        obs, _ = vec.reset(seed=100 + int(task), options={"task": int(task)})
        ep = np.zeros(num_envs)
        for _ in range(episodes_per_task):
            for t in range(LENGTH[env_id]):
                obs, rew, _, trunc, _ = vec.step(policy(obs, int(task), t))
                ep += rew
            assert trunc.all()
            returns += ep.tolist()
            ep[:] = 0
    return float(np.mean(returns)), len(returns)


def test_bandits_oracle_in_the_real_env_matches_oracle_return():
    mean, n = _run_policy("mlsh/MovingBandits-v0", lambda o, k, t: moving_bandits.oracle_action(o, k), [0, 1], 40, 5)
    assert n == 400 and mean == pytest.approx(moving_bandits.oracle_return(), rel=0.02)


def test_key_door_oracle_in_the_real_env_matches_oracle_return():
    mean, n = _run_policy("mlsh/KeyDoor-v0", lambda o, k, t: key_door.oracle_action(o, k), [0, 1], 20, 8)
    assert n == 320 and mean == pytest.approx(key_door.oracle_return(), rel=0.02)


def test_four_rooms_optimal_policy_in_the_real_env_matches_the_dp():
    tasks = np.random.default_rng(0).choice(four_rooms.GOALS, 15, replace=False)
    mean, n = _run_policy(FRU, lambda o, k, t: four_rooms.oracle_action(o, k, t), tasks, 20, 1)
    expected = np.mean([four_rooms.oracle_return(int(g)) for g in tasks])
    assert n == 300 and mean == pytest.approx(expected, rel=0.02)


def test_oracle_action_accepts_single_observations():
    env = gym.make("mlsh/MovingBandits-v0")
    obs, _ = env.reset(seed=0, options={"task": 1})
    assert isinstance(moving_bandits.oracle_action(obs, 1), int)
    env = gym.make("mlsh/KeyDoor-v0")
    obs, _ = env.reset(seed=0)
    assert isinstance(key_door.oracle_action(obs, 0), int)
    env = gym.make("mlsh/FourRooms-v0")
    obs, _ = env.reset(seed=0)
    assert isinstance(four_rooms.oracle_action(obs, 62, 0), int)


# ----------------------------------------------------------------------------- tasks


@pytest.mark.parametrize("env_id,bad,valid", [
    ("mlsh/MovingBandits-v0", 2, "0 or 1"), ("mlsh/MovingBandits-v0", -1, "0 or 1"),
    ("mlsh/MovingBandits-v0", "1", "0 or 1"), ("mlsh/KeyDoor-v0", 3, "0 or 1"),
    (FR, 104, "0..103"), (FR, four_rooms.PAPER_START, "other than the start cell 62"), (FR, 1.5, "0..103"),
    (FRU, four_rooms.START, "other than the start cell 45"),
])
def test_bad_task_raises_a_value_error_naming_the_range(env_id, bad, valid):
    with pytest.raises(ValueError, match=valid):
        gym.make(env_id).reset(options={"task": bad})
    with pytest.raises(ValueError, match=valid):
        gym.make_vec(env_id, num_envs=2).reset(options={"task": bad})


@pytest.mark.parametrize("env_id", IDS)
def test_reset_without_task_keeps_the_current_task(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    assert env.unwrapped.task == 0
    env.reset(options={"task": TASK[env_id]})
    env.reset()
    assert env.unwrapped.task == TASK[env_id]
    vec = gym.make_vec(env_id, num_envs=2)
    vec.reset(options={"task": TASK[env_id]})
    vec.reset(seed=1)
    assert vec.unwrapped.task == TASK[env_id]


@pytest.mark.parametrize("name", ["moving_bandits", "key_door", "four_rooms", "four_rooms_uniform"])
def test_task_samplers_cover_the_valid_tasks(name):
    dist = mlsh_envs.TASKS[name]()
    tasks = {dist.sample(np.random.default_rng(i)) for i in range(400)}
    if name == "four_rooms":
        assert tasks == set(four_rooms.PAPER_GOALS) == {68, 80, 90, 103}
    elif name == "four_rooms_uniform":
        assert four_rooms.START not in tasks and tasks <= set(four_rooms.GOALS) and len(tasks) > 90
    else:
        assert tasks == {0, 1}
    assert isinstance(dist.describe(next(iter(tasks))), str)


# ----------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("env_id", IDS)
def test_render_rgb_array(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0, options={"task": TASK[env_id]})
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.shape[0] >= 100
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 4  # walls, floor, agent, goal(s)
    vec = gym.make_vec(env_id, num_envs=2, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and all(f.shape == img.shape and f.dtype == np.uint8 for f in frames)
    assert gym.make(env_id).unwrapped.render() is None
    with pytest.raises(ValueError):
        gym.make_vec(env_id, num_envs=2, render_mode="human")


def test_importing_the_envs_registers_every_id_without_mujoco_or_pymunk():
    code = ("import sys, gymnasium as gym, mlsh_envs\n"
            "missing = [c.env_id for c in mlsh_envs.TASKS.values() if c.env_id not in gym.registry]\n"
            "print(missing, [m for m in ('mujoco', 'pymunk', 'torch', 'jax') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[] []"
