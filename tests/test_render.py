"""Rendering a run (episodes, videos, sub-policy pictures) and transfer evaluation on another task."""
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from conftest import CountEnv, CountTasks, make_learner
from mlsh_tools import render
from mlsh_core.evaluation import evaluate
from mlsh_core.tasks import TaskDefaults
from mlsh_core.trainer import MetaTrainer, RunConfig


@pytest.fixture(autouse=True)
def _names(scripted_names):
    """The scripted learner and the count task, by name."""


class _RenderCount(CountEnv):
    """CountEnv that renders a frame whose first pixel counts the steps, and moves an agent right."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode=None, **kw):
        super().__init__(**kw)
        self.render_mode = render_mode

    def render(self):
        frame = np.zeros((20, 30, 3), np.uint8)
        frame[10, 0, 0] = self.t
        return frame

    @property
    def agent_pixel(self):
        return (10.0, float(self.t))


def test_episode_forced_and_master_driven():
    subs = [make_learner(action=0), make_learner(action=1)]
    env = _RenderCount(episode_length=7)
    forced = render.episode(env, subs, 3, task=2, sub=1, seed=0, position="agent_pixel", max_steps=20)
    assert forced.subs.tolist() == [1] * 7 and forced.rewards.tolist() == [1 + t / 10 + 1 for t in range(7)]
    assert len(forced.frames) == 8 and [int(f[10, 0, 0]) for f in forced.frames] == list(range(8))
    assert all((f[:render._STRIP] == render.SUB_COLORS[1]).all() for f in forced.frames[1:])
    assert np.allclose(np.asarray(forced.positions)[:, 1], np.arange(8))

    master = make_learner(role="master", space=gym.spaces.Discrete(2))
    calls = []
    master.rule = lambda obs, ids: (calls.append(ids.copy()), np.array([len(calls) % 2]))[1]
    played = render.episode(env, subs, 3, task=2, master=master, master_env_id=5, render=False, max_steps=5)
    assert played.subs.tolist() == [1, 1, 1, 0, 0]  # a choice every 3 steps, cut at max_steps
    assert [int(i[0]) for i in calls] == [5, 5] and played.frames == []
    with pytest.raises(ValueError, match="--sub must be a sub-policy index in 0..1"):
        render.episode(env, subs, 3, task=2, sub=2)
    with pytest.raises(ValueError, match="no time limit"):
        render.episode(env, subs, 3, task=2, sub=0)


def test_movement_field_averages_steps_per_patch():
    right = np.array([[1.0, 1.0], [1.0, 3.0], [1.0, 5.0]])  # two steps right, in the top-left patch
    down = np.array([[15.0, 15.0], [17.0, 15.0]])
    rows, cols, dr, dc, counts = render.movement_field([right, down], (20, 20), 2)
    assert counts.tolist() == [[2, 0], [0, 1]]
    assert (dr[0, 0], dc[0, 0]) == (0.0, 2.0) and (dr[1, 1], dc[1, 1]) == (2.0, 0.0)
    assert rows[1, 0] == 15.0 and cols[0, 1] == 15.0


def test_write_video_gif_and_bad_suffix(tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    frames = [np.full((16, 16, 3), i * 20, np.uint8) for i in range(5)]
    path = render.write_video(frames, tmp_path / "a.gif", fps=10)
    assert len(imageio.mimread(path)) == 5 and not list(tmp_path.glob("*.partial*"))
    with pytest.raises(ValueError, match="must end in one of .gif, .mp4"):
        render.write_video(frames, tmp_path / "a.avi")
    with pytest.raises(ValueError, match="no frames"):
        render.write_video([], tmp_path / "b.gif")


def test_displacements_group_macro_steps_by_sub_policy():
    subs = [make_learner(action=0), make_learner(action=1)]
    env = _RenderCount(episode_length=7)
    moved = render.displacements(env, subs, 3, task=0, episodes=2, position="agent_pixel", max_steps=20)
    # forced: each sub 2 episodes of 7 steps -> macro steps of 3, 3, 1 steps; the agent moves +1 column a step
    assert {k: v.shape for k, v in moved.items()} == {0: (6, 2), 1: (6, 2)}
    assert sorted(moved[0][:, 1].tolist()) == [1, 1, 3, 3, 3, 3]
    infos: list = []
    only_0 = make_learner(role="master", space=gym.spaces.Discrete(2), action=0)  # always sub-policy 0: 1 has none
    chosen = render.displacements(env, subs, 3, task=0, master=only_0, episodes=1, position="agent_pixel",
                                  max_steps=20, final_infos=infos)
    assert chosen[0].shape == (3, 2) and chosen[1].shape == (0, 2)
    assert len(infos) == 1 and infos[0][0] is None and isinstance(infos[0][1], dict)


class _OtherCount(CountTasks):
    """Same spaces as CountTasks, other tasks and defaults: a transfer target."""

    name = "count_other"
    defaults = TaskDefaults(episode_length=7, macro_duration=3, num_subs=2, warmup=3, joint=1, rollout_steps=14,
                            envs_per_group=1, total_steps=100)

    def sample(self, rng):
        return 10 + int(rng.integers(3))


class _WideCount(CountTasks):
    name = "count_wide"

    def make_env(self, **kwargs):
        env = CountEnv(**kwargs)
        env.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
        return env


def _trainer():
    return MetaTrainer(RunConfig(task="count", master="scripted", sub="scripted", groups=2, warmup=1, joint=1,
                                 rollout_steps=12, envs_per_group=2, total_steps=48, seed=0))


def test_transfer_eval_uses_the_new_tasks_and_defaults_and_refuses_other_spaces():
    trainer = _trainer()
    result = evaluate(trainer, num_tasks=2, seed=0, tasks=_OtherCount())
    assert result.task_name == "count_other" and all(t >= 10 for t in result.tasks)
    assert result.returns.shape == (2, 3)  # the new task's W
    with pytest.raises(ValueError, match="transfer needs the same observation and action spaces"):
        evaluate(trainer, num_tasks=1, tasks=_WideCount())
    trainer.close()


@pytest.mark.torch
@pytest.mark.slow
def test_render_cli_video_picture_and_errors(tmp_path, capsys):
    pytest.importorskip("torch")  # the run trains ppo-torch
    pytest.importorskip("imageio")
    run = tmp_path / "run"

    def mlsh(*args):
        return subprocess.run([sys.executable, "-m", "mlsh_core.cli", *args], capture_output=True, text=True,
                              timeout=240)

    res = mlsh("--task", "four_rooms", "--groups", "2", "--envs-per-group", "2", "--rollout-steps", "200",
               "--warmup", "1", "--joint", "1", "--total-steps", "800", "--eval-tasks", "0", "--out", str(run))
    assert res.returncode == 0, res.stderr
    res = mlsh("render", "--run", str(run), "--max-steps", "30")
    assert res.returncode == 0, res.stderr
    assert "30 steps" in res.stdout and (run / "render.gif").stat().st_size > 0
    res = mlsh("render", "--run", str(run), "--sub", "2", "--out", str(tmp_path / "s.gif"), "--max-steps", "10")
    assert res.returncode == 0 and "{0: 0, 1: 0, 2: 10, 3: 0}" in res.stdout, res.stderr
    res = mlsh("render", "--run", str(run), "--out", str(tmp_path / "subs.png"), "--episodes", "2",
               "--max-steps", "20")
    assert res.returncode == 0 and (tmp_path / "subs.png").stat().st_size > 0, res.stderr
    from mlsh_core.cli import main  # the refusals in this process: each fresh one would import torch again

    for args, message in [(["--sub", "4"], "--sub must be a sub-policy index in 0..3"),
                          (["--out", str(tmp_path / "x.txt")], "--out must end in one of"),
                          (["--task", "moving_bandits", "--sub", "0"], "transfer needs the same observation"),
                          (["--size", "64"], "--size applies to tasks whose envs take width and height"),
                          (["--size", "8"], "--size")]:
        capsys.readouterr()
        assert main(["render", "--run", str(run), *args]) == 2, args
        assert message in capsys.readouterr().err, args
    assert main(["eval", "--run", str(run), "--task", "moving_bandits"]) == 2
    assert "transfer needs the same" in capsys.readouterr().err


@pytest.mark.torch
@pytest.mark.mujoco
@pytest.mark.slow
def test_render_size_gives_smaller_frames_on_a_mujoco_task(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("mujoco")
    imageio = pytest.importorskip("imageio.v3")
    run = tmp_path / "ant"
    cfg = RunConfig(task="ant_twowalk", groups=1, envs_per_group=1, rollout_steps=40, macro_duration=20,
                    warmup=1, joint=1, total_steps=40, seed=0, task_opts={"max_episode_steps": 40})
    trainer = MetaTrainer(cfg, run)
    trainer.train()
    trainer.close()
    out = tmp_path / "small.gif"
    res = subprocess.run([sys.executable, "-m", "mlsh_core.cli", "render", "--run", str(run), "--sub", "1",
                          "--max-steps", "3", "--size", "48", "--out", str(out)], capture_output=True, text=True,
                         timeout=240)
    assert res.returncode == 0, res.stderr
    frames = imageio.imread(out, index=None)
    assert frames.shape[1:3] == (48, 48) and len(frames) == 4  # the reset's frame and one per step
