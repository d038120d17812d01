"""The mlsh command end to end in a subprocess with tiny budgets, and each bad input's error."""
import csv
import subprocess
import sys

import pytest

pytest.importorskip("torch")
pytestmark = [pytest.mark.torch, pytest.mark.slow]

TINY = ["--groups", "2", "--envs-per-group", "4", "--rollout-steps", "200", "--warmup", "2", "--joint", "1",
        "--checkpoint-every", "1", "--eval-tasks", "0"]


def mlsh(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mlsh_core.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=240)


def _rows(path):
    return list(csv.DictReader(open(path)))


def test_train_writes_metrics_checkpoint_plot_and_tensorboard(tmp_path):
    out = tmp_path / "run"
    res = mlsh("--task", "moving_bandits", *TINY, "--total-steps", "2400", "--out", str(out), "--eval-tasks", "2",
               "--eval-iterations", "3")
    assert res.returncode == 0, res.stderr
    assert len(_rows(out / "eval.csv")) == 3 and "unseen moving_bandits tasks" in res.stdout
    rows = _rows(out / "metrics.csv")
    assert len(rows) == 6 * 2  # 2400 steps / (2 groups x 200) = 6 iterations, one row per group
    assert {"iteration", "group", "task", "phase", "env_steps", "episode_return_mean", "master/policy_loss"} <= set(rows[0])
    assert any(k.startswith("sub0/") for k in rows[-1])
    assert (out / "checkpoint.mlsh").is_file() and (out / "training.png").is_file()
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))


def test_resume_equals_uninterrupted(tmp_path):
    args = ["--task", "moving_bandits", *TINY, "--seed", "7"]
    assert mlsh(*args, "--total-steps", "2400", "--out", str(tmp_path / "full")).returncode == 0
    assert mlsh(*args, "--total-steps", "1200", "--out", str(tmp_path / "part")).returncode == 0
    res = mlsh("--resume", str(tmp_path / "part"), "--total-steps", "2400", "--eval-tasks", "0")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "full" / "metrics.csv").read_text() == (tmp_path / "part" / "metrics.csv").read_text()


def test_eval_writes_curve_csv_and_png(tmp_path):
    out = tmp_path / "run"
    assert mlsh("--task", "four_rooms", *TINY, "--total-steps", "800", "--out", str(out)).returncode == 0
    res = mlsh("eval", "--run", str(out), "--tasks", "2", "--iterations", "2")
    assert res.returncode == 0, res.stderr
    assert "unseen four_rooms tasks" in res.stdout
    assert len(_rows(out / "eval.csv")) == 2 and (out / "eval.png").is_file()


def test_list_shows_learners_and_tasks():
    res = mlsh("list")
    assert res.returncode == 0, res.stderr
    for name in ("ppo-torch", "moving_bandits", "key_door", "four_rooms"):
        assert name in res.stdout


@pytest.mark.parametrize("args, message", [
    (["--task", "nope"], "unknown task 'nope'; valid:"),
    (["--task", "moving_bandits", "--master", "nope"], "unknown learner 'nope'; valid:"),
    (["--task", "moving_bandits", "--master", "es"], "learner 'es' cannot be the master"),
    (["--task", "moving_bandits", "--macro-duration", "0"], "macro_duration must be a positive integer"),
    (["--task", "moving_bandits", "--num-subs", "-1"], "num_subs must be a positive integer"),
    (["--task", "moving_bandits", "--warmup", "-1"], "warmup must be a non-negative integer"),
    (["--task", "moving_bandits", "--eval-tasks", "-1"], "--eval-tasks must be >= 0"),
    (["--task", "moving_bandits", "--rollout-steps", "0"], "rollout_steps must be a positive integer"),
    (["--task", "moving_bandits", "--master-opt", "nonsense=1"], "unknown option"),
    (["--task", "moving_bandits", "--master-opt", "novalue"], "KEY=VALUE"),
])
def test_bad_input_exits_2_naming_the_problem(args, message):
    res = mlsh(*args, "--total-steps", "1")
    assert res.returncode == 2
    assert message in res.stderr


def test_bad_checkpoints_exit_2(tmp_path):
    res = mlsh("--resume", str(tmp_path))
    assert res.returncode == 2 and "no checkpoint" in res.stderr
    (tmp_path / "checkpoint.mlsh").write_bytes(b"garbage")
    res = mlsh("eval", "--run", str(tmp_path))
    assert res.returncode == 2 and "corrupt" in res.stderr
