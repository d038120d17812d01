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
    expected = {"iteration", "group", "task", "phase", "env_steps", "episode_return_mean", "master/policy_loss"}
    assert expected <= set(rows[0])
    assert "sub0/policy_loss" in rows[-1]
    for it in {int(r["iteration"]) for r in rows}:  # each joint group's step went to one sub-policy
        group_rows = [r for r in rows if int(r["iteration"]) == it]
        joint = sum(r["phase"] == "joint" for r in group_rows)
        steps = [float(group_rows[0][f"sub{k}/active_steps"] or 0) for k in range(2)]
        assert sum(steps) == 200 * joint
        for r in group_rows:  # and the group's shares of its 200 steps
            assert sum(float(r[f"share/sub{k}"]) for k in range(2)) == pytest.approx(1.0)
        joint_steps_of_sub0 = sum(float(r["share/sub0"]) * 200 for r in group_rows if r["phase"] == "joint")
        assert joint_steps_of_sub0 == pytest.approx(steps[0])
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
    (["--task", "moving_bandits", "--macro-duration", "0"], "argument --macro-duration: must be an integer >= 1"),
    (["--task", "moving_bandits", "--num-subs", "-1"], "argument --num-subs: must be an integer >= 1"),
    (["--task", "moving_bandits", "--warmup", "-1"], "argument --warmup: must be an integer >= 0"),
    (["--task", "moving_bandits", "--eval-tasks", "-1"], "argument --eval-tasks: must be an integer >= 0"),
    (["--task", "moving_bandits", "--rollout-steps", "0"], "argument --rollout-steps: must be an integer >= 1"),
    (["--task", "moving_bandits", "--master-opt", "nonsense=1"], "unknown option"),
    (["--task", "moving_bandits", "--master-opt", "novalue"], "KEY=VALUE"),
    (["--task", "moving_bandits", "--sub", "es", "--switch-mode", "across"], "needs the sub-policy learner to return"),
    (["--task", "moving_bandits", "--sub", "dqn", "--switch-mode", "across"], "'dqn' does not use them"),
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


# ---------------------------------------------------------------------------------------------- in-process checks

def test_version_and_subcommand_help(capsys):
    from mlsh_core import __version__
    from mlsh_core.cli import main

    assert main(["--version"]) == 0 and capsys.readouterr().out.strip() == f"mlsh {__version__}"
    assert main(["train", "--help"]) == 0
    assert "--macro-duration N" in capsys.readouterr().out


def test_defaults_and_choices_come_from_run_config():
    from mlsh_core.cli import build_parser, run_config
    from mlsh_core.trainer import RunConfig

    args = build_parser().parse_args(["train", "--task", "four_rooms"])
    assert run_config(args) == RunConfig(task="four_rooms")
    args = build_parser().parse_args(["train", "--task", "key_door", "--no-stagger", "--sub-opt", "lr=0.1",
                                      "--groups", "3", "--switch-mode", "across", "--master-obs", "none"])
    assert run_config(args) == RunConfig(task="key_door", stagger=False, sub_opts={"lr": 0.1}, groups=3,
                                         switch_mode="across", master_obs="none")
    with pytest.raises(SystemExit):  # a choice outside views.SWITCH_MODES is argparse's usage error
        build_parser().parse_args(["train", "--switch-mode", "sideways"])


def test_an_error_during_training_keeps_its_traceback(monkeypatch, tmp_path):
    """Only bad input is a usage error: a ValueError raised inside training is not turned into exit 2."""
    from mlsh_core import cli
    from mlsh_core.trainer import MetaTrainer

    def broken_step(self):
        raise ValueError("a bug inside the loop")

    monkeypatch.setattr(MetaTrainer, "step", broken_step)
    with pytest.raises(ValueError, match="a bug inside the loop"):
        cli.main(["--task", "moving_bandits", *TINY, "--total-steps", "400", "--out", str(tmp_path / "run")])


def test_resume_of_a_folder_without_a_checkpoint_is_refused(tmp_path, capsys):
    from mlsh_core.cli import main

    assert main(["--resume", str(tmp_path), "--seed", "3"]) == 2
    assert "no checkpoint at" in capsys.readouterr().err


def test_list_columns_are_aligned_and_options_are_described(capsys):
    from mlsh_core.cli import main

    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = lines[lines.index("learners:") + 1]
    column = header.index("provided by")
    rows = lines[lines.index("learners:") + 2:lines.index("tasks:")]
    assert rows and all(r[column - 2:column] == "  " and r[column] != " " for r in rows)
    assert main(["list", "--options", "ppo-torch"]) == 0
    out = capsys.readouterr().out
    lr = next(line for line in out.splitlines() if line.split()[:1] == ["lr"])
    assert lr.split()[1:3] == ["0.01", "0.0003"] and "learning rate" in lr
    assert main(["list", "--options", "nope"]) == 2


def test_a_builtin_without_its_extra_is_listed_as_not_installed():
    code = ("import sys; sys.modules['jax'] = None\n"
            "from mlsh_core.cli import main; main(['list'])")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    line = next(line for line in res.stdout.splitlines() if line.strip().startswith("ppo-jax"))
    assert "not installed (pip install 'mlsh[jax]')" in line
    assert "ppo-jax" not in res.stderr  # a missing extra is not a warning


@pytest.mark.parametrize("args, message", [
    (["--master-opt", "clip_coef=x"], "option clip_coef of learner 'ppo-torch' (master) must be a finite number"),
    (["--sub-opt", "normalize_obs=3"], "must be true or false"),
    (["--eval-iterations", "0"], "argument --eval-iterations: must be an integer >= 1"),
])
def test_bad_option_values_are_refused_before_training(args, message, capsys, tmp_path):
    from mlsh_core.cli import main

    assert main(["--task", "moving_bandits", *TINY, "--out", str(tmp_path / "run"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_config_file_holds_flags_and_options_and_flags_override_it(tmp_path):
    from mlsh_core.cli import build_parser, run_config, with_config_file

    path = tmp_path / "run.toml"
    path.write_text('task = "four_rooms"\nwarmup = 3\nenvs-per-group = 2\nstagger = false\nout = "runs/x"\n'
                    '[master_opts]\nlr = 0.03\nclip_coef = 1.0\n[task_opts]\nslip = 0.1\n')
    args = with_config_file(build_parser().parse_args(["train", "--config", str(path), "--warmup", "5",
                                                       "--master-opt", "lr=0.1"]))
    cfg = run_config(args)
    assert (cfg.task, cfg.warmup, cfg.envs_per_group, cfg.stagger, args.out) == ("four_rooms", 5, 2, False, "runs/x")
    assert cfg.master_opts == {"lr": 0.1, "clip_coef": 1.0} and cfg.task_opts == {"slip": 0.1}


@pytest.mark.parametrize("text, message", [
    ('warmup = "two"', "warmup must be an integer, got 'two'"),
    ("nope = 1", "unknown setting 'nope'; valid: checkpoint_every"),
    ('switch_mode = "sideways"', "switch_mode must be one of truncate, across"),
    ("master_opts = 3", "master_opts must be a table"),
    ("warmup = ", "is not valid TOML"),
])
def test_bad_config_files_exit_2_naming_the_setting(tmp_path, capsys, text, message):
    from mlsh_core.cli import main

    path = tmp_path / "run.toml"
    path.write_text(text + "\n")
    assert main(["--config", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_the_ant_twowalk_example_config_holds_the_measured_recipe():
    """examples/ant_twowalk.toml is the configuration docs/results.md measured with benchmarks/ant_twowalk.py."""
    from pathlib import Path

    from mlsh_core.cli import build_parser, run_config, with_config_file
    from mlsh_core.trainer import build_tasks

    path = Path(__file__).resolve().parents[1] / "examples" / "ant_twowalk.toml"
    cfg = run_config(with_config_file(build_parser().parse_args(["train", "--config", str(path), "--seed", "3"])))
    want = dict(task="ant_twowalk", seed=3, total_steps=7_200_000, groups=4, envs_per_group=4, rollout_steps=4000,
                master_obs="none", master_reward="relative", task_sampling="stratified")
    assert {k: getattr(cfg, k) for k in want} == want
    assert cfg.sub_opts == {"policy_init_gain": 0.1}
    assert cfg.task_opts == {"reward": "axis", "max_speed": 0.6, "cross_weight": 1.0}
    resolved = cfg.resolved(build_tasks(cfg))
    assert (resolved.num_subs, resolved.macro_duration, resolved.warmup, resolved.joint) == (2, 200, 20, 40)
