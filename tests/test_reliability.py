"""The run folder, the input checks, the exit statuses and what a fault leaves: the CLI's main() in-process."""
import csv
import errno
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

pytest.importorskip("torch")
pytestmark = pytest.mark.torch

from mlsh_core import checkpoint, rundir  # noqa: E402
from mlsh_core.cli import main  # noqa: E402

TINY = ["--task", "moving_bandits", "--groups", "2", "--envs-per-group", "4", "--rollout-steps", "40",
        "--warmup", "2", "--joint", "1", "--checkpoint-every", "2"]
STEPS = 320  # 4 iterations of 2 groups x 40 steps


def snapshot(folder):
    """Every file under ``folder`` with its size and modification time (to show that nothing was written)."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


def rows(path):
    return list(csv.DictReader(open(path, newline="")))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("trained") / "run"
    assert main([*TINY, "--total-steps", str(STEPS), "--out", str(out)]) == 0
    return out


@pytest.fixture
def run(trained, tmp_path):
    """A private copy of the trained run."""
    return shutil.copytree(trained, tmp_path / "run")


# ---- 1. a run folder that holds a run is not replaced -----------------------------------------------------------

def test_a_new_run_into_a_run_folder_is_refused_and_writes_nothing(run, capsys):
    before = snapshot(run)
    assert main([*TINY, "--total-steps", "80000", "--master-opt", "bogus=1", "--out", str(run)]) == 2
    assert main([*TINY, "--total-steps", "160", "--out", str(run)]) == 2
    assert "holds a run" in capsys.readouterr().err and snapshot(run) == before
    assert main([*TINY, "--total-steps", "160", "--out", str(run), "--overwrite"]) == 0
    assert len(rows(run / "metrics.csv")) == 2 * 2  # the new run's 2 iterations only


# ---- 2. one process per run folder ---------------------------------------------------------------------------

def test_a_second_process_on_a_run_folder_is_refused_with_the_holders_pid(run, capsys):
    before = rows(run / "metrics.csv")
    with rundir.locked(run):  # as another process would hold it (flock conflicts between open files)
        assert main(["--resume", str(run), "--total-steps", str(2 * STEPS)]) == 2
    err = capsys.readouterr().err
    assert f"pid {os.getpid()}" in err and "in use by another mlsh process" in err
    assert rows(run / "metrics.csv") == before
    assert main(["--resume", str(run), "--total-steps", str(STEPS + 160)]) == 0  # the lock is released


# ---- 3. --resume: contradicting flags refused, resumable ones applied -------------------------------------------

@pytest.mark.parametrize("flags, named", [
    (["--groups", "3"], "--groups 3"), (["--task", "four_rooms"], "--task four_rooms"), (["--seed", "5"], "--seed 5"),
    (["--master-opt", "lr=0.5"], "--master-opt lr=0.5"), (["--task-opt", "x=1"], "--task-opt x=1"),
    (["--out", "elsewhere"], "--out elsewhere"), (["--overwrite"], "--overwrite"), (["--no-stagger"], "--no-stagger"),
])
def test_resume_refuses_flags_that_contradict_the_run(run, flags, named, capsys):
    before = snapshot(run)
    assert main(["--resume", str(run), *flags]) == 2
    err = capsys.readouterr().err
    assert named in err and "--total-steps, --checkpoint-every" in err
    assert snapshot(run) == before


def test_resume_applies_the_resumable_flags_and_accepts_the_runs_own_values(run):
    # --groups 2 and --master-opt lr=0.03 (the run's own: the task's default preset) repeat the run: fine
    assert main(["--resume", str(run), "--total-steps", str(STEPS + 160), "--checkpoint-every", "1",
                 "--groups", "2", "--master-opt", "lr=0.03"]) == 0
    state = checkpoint.load(run / "checkpoint.mlsh")
    assert state["config"]["checkpoint_every"] == 1 and state["env_steps"] == STEPS + 160
    assert json.loads((run / "config.json").read_text())["config"]["total_steps"] == STEPS + 160


# ---- 4. learner options: each declared once with its range, checked before anything runs ----------------------

LEARNERS = [("ppo-torch", "master"), ("ppo-torch", "sub"), ("dqn", "master"), ("dqn", "sub"), ("es", "sub")]


@pytest.mark.parametrize("name, role", LEARNERS)
def test_every_option_of_a_builtin_learner_declares_a_range_its_default_is_in(name, role):
    from mlsh_core import registry

    cls = registry.load_learner(name)
    defaults = cls.default_config(role)
    assert set(cls.spec.option_ranges) == set(defaults)
    cls.check_options(role, defaults)
    for key, valid in cls.spec.option_ranges.items():
        for bad in (float("nan"), float("inf"), "abc", None, [1, "x"]):
            if not valid.accepts(bad):
                with pytest.raises(ValueError, match=f"option {key} of learner"):
                    cls.check_options(role, {key: bad})


def test_ppo_jax_declares_the_same_ranges():
    pytest.importorskip("jax")
    from mlsh_core import registry

    assert registry.load_learner("ppo-jax").spec.option_ranges == registry.load_learner("ppo-torch").spec.option_ranges


# ---- 5. a user's mistake or the machine's fault: one line and a documented status; a bug: its traceback ----------

def _corrupt(run, meta=None, index=None, drop=None, method=None):
    """Rewrite the run's checkpoint with its meta.json/index.json replaced, an array member dropped, or the
    compression method of every member set to an unknown number."""
    path = run / "checkpoint.mlsh"
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    if meta is not None:
        members["meta.json"] = meta.encode()
    if index is not None:
        members["index.json"] = index.encode()
    members.pop(drop, None)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED if method else zipfile.ZIP_STORED) as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    data = bytearray(buf.getvalue())
    if method:  # local headers (PK\3\4, method at +8) and central directory (PK\1\2, method at +10)
        for sig, off in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):
            i = data.find(sig)
            while i >= 0:
                data[i + off:i + off + 2] = method.to_bytes(2, "little")
                i = data.find(sig, i + 4)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [
    dict(meta="[1, 2]"), dict(meta='{"format": "mlsh-checkpoint-1"}'), dict(meta="[" * 100000 + "]" * 100000),
    dict(drop="arrays/0.npy"), dict(index='{"a": 1}'), dict(method=77),
    dict(meta='{"format": "mlsh-checkpoint-1", "state": {"config": {"task": "moving_bandits"}, '
              '"x": {"__array__": 3}}}'),
])
@pytest.mark.parametrize("command", ["resume", "eval", "render"])
def test_corrupt_checkpoint_metadata_is_one_line_and_exit_2(run, damage, command, capsys):
    _corrupt(run, **damage)
    argv = {"resume": ["--resume", str(run)], "eval": ["eval", "--run", str(run)],
            "render": ["render", "--run", str(run), "--sub", "0"]}[command]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checkpoint" in err and "Traceback" not in err


@pytest.mark.parametrize("edit, message", [
    (lambda s: s["config"].update(groups=3), "holds 2 groups but its config says 3"),
    (lambda s: s["config"].update(num_subs=3), "holds 2 subs but its config says 3"),
    (lambda s: s["config"].update(groups="8"), "groups must be a positive integer"),
    (lambda s: s.update(subs=[{**sub, "parameters": {k: np.full_like(v, np.nan) for k, v in sub["parameters"].items()}}
                              for sub in s["subs"]]), "is not finite"),
    (lambda s: s.update(subs=[{**sub, "parameters": {k: "abc" for k in sub["parameters"]}} for sub in s["subs"]]),
     "cannot use"),
])
def test_an_edited_checkpoint_is_refused(run, edit, message, capsys):
    state = checkpoint.load(run / "checkpoint.mlsh")
    assert "parameters" in state["subs"][0]
    edit(state)
    checkpoint.save(run / "checkpoint.mlsh", state)
    assert main(["--resume", str(run), "--total-steps", str(2 * STEPS)]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("error", [OSError(errno.ENOSPC, "No space left on device"),
                                   PermissionError(errno.EACCES, "Permission denied")])
def test_disk_full_and_permission_errors_exit_74_keeping_the_last_checkpoint(run, monkeypatch, error, capsys):
    before = (run / "checkpoint.mlsh").read_bytes()

    def refuse(path, state):
        raise error

    monkeypatch.setattr(checkpoint, "save", refuse)
    assert main(["--resume", str(run), "--total-steps", str(2 * STEPS)]) == 74
    err = capsys.readouterr().err
    assert error.strerror in err and f"the checkpoint of iteration 4 ({STEPS} env steps)" in err
    assert err.splitlines()[-1].startswith("mlsh: error: [Errno") and "Traceback" not in err
    assert (run / "checkpoint.mlsh").read_bytes() == before


def test_ctrl_c_stops_with_a_checkpoint_and_status_130(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "mlsh_core.cli", *TINY, "--checkpoint-every", "1000",
                             "--total-steps", "10000000", "--out", str(out)], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "metrics.csv").exists() or len(rows(out / "metrics.csv")) < 2:
        assert time.time() < deadline and proc.poll() is None
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "stopped by Ctrl-C after iteration" in err
    state = checkpoint.load(out / "checkpoint.mlsh")  # written at the interrupted iteration, not at 1000
    assert state["iteration"] >= 1 and f"iteration {state['iteration']}" in err
    assert main(["--resume", str(out), "--total-steps", str(state["env_steps"] + 80)]) == 0


def test_a_bug_keeps_its_traceback(run, monkeypatch):
    from mlsh_core import trainer

    def broken(self):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(trainer.MetaTrainer, "step", broken)
    with pytest.raises(ZeroDivisionError):
        main(["--resume", str(run), "--total-steps", str(2 * STEPS)])
    monkeypatch.setattr(trainer.MetaTrainer, "step", lambda self: (_ for _ in ()).throw(OSError(errno.EBADF, "bad")))
    with pytest.raises(OSError):  # an OSError that is not the machine's (disk, permission) is a bug too
        main(["--resume", str(run), "--total-steps", str(2 * STEPS)])


# ---- 6. a NaN diagnostic does not stop a run ------------------------------------------------------------------

def poison_metrics(monkeypatch, key: str, value: float) -> None:
    """Every ppo-torch update (masters and sub-policies alike go through update_many) reports key = value."""
    from mlsh_learners.ppo_torch import PPOTorch

    many = PPOTorch.update_many.__func__
    monkeypatch.setattr(PPOTorch, "update_many", classmethod(
        lambda cls, learners, views: [{**m, key: value} if m else m for m in many(cls, learners, views)]))


def test_a_nan_explained_variance_does_not_stop_the_run_but_a_nan_loss_does(tmp_path, monkeypatch, capsys):
    poison_metrics(monkeypatch, "explained_variance", math.nan)
    assert main([*TINY, "--total-steps", "160", "--out", str(tmp_path / "a")]) == 0
    poison_metrics(monkeypatch, "value_loss", math.nan)
    assert main([*TINY, "--total-steps", "160", "--out", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    # 9. the message says what is true: no checkpoint exists yet
    assert "non-finite loss" in err and "no checkpoint was written yet" in err


def test_the_non_finite_message_names_the_checkpoint_kept(run, monkeypatch, capsys):
    poison_metrics(monkeypatch, "policy_loss", math.inf)
    assert main(["--resume", str(run), "--total-steps", str(2 * STEPS)]) == 1
    assert f"the checkpoint of iteration 4 ({STEPS} env steps) in {run} is kept" in capsys.readouterr().err


# ---- 7. what is said instead of done silently -------------------------------------------------------------------

def test_a_rounded_rollout_length_is_said(tmp_path, capsys):
    assert main([*TINY, "--rollout-steps", "42", "--total-steps", "80", "--out", str(tmp_path / "r")]) == 0
    assert "D=42 runs as 44 env steps per group" in capsys.readouterr().err


# ---- 8. leftovers ---------------------------------------------------------------------------------------------

def test_resume_cleans_orphaned_checkpoint_files_and_drops_a_torn_metrics_line(run):
    orphan = run / "checkpoint.mlsh.k2j3.tmp"
    orphan.write_bytes(b"half a checkpoint")
    with open(run / "metrics.csv", "a", newline="") as f:
        f.write("3,,,,")  # a line cut by a kill
    full = rows(run / "metrics.csv")
    assert main(["--resume", str(run), "--total-steps", str(STEPS + 80)]) == 0
    assert not orphan.exists()
    got = rows(run / "metrics.csv")
    assert all(r["group"] != "" for r in got) and len(got) == len(full) - 1 + 2


def test_tensorboard_after_a_resume_has_no_step_of_the_dead_run(run):
    from mlsh_core import logs

    files = list((run / "tensorboard").glob("events.out.tfevents.*"))
    with open(files[0], "ab") as f:  # a dead run logged steps past the checkpoint, then a torn record
        for step in (STEPS + 80, STEPS + 160):
            event = logs._event(0.0, step, scalars={"return/joint": 1.0})
            header = logs.struct.pack("<Q", len(event))
            f.write(header + logs.struct.pack("<I", logs._masked_crc(header)) + event
                    + logs.struct.pack("<I", logs._masked_crc(event)))
        f.write(b"\x10\x00\x00")
    assert main(["--resume", str(run), "--total-steps", str(STEPS + 80)]) == 0
    steps = []
    for path in sorted((run / "tensorboard").glob("events.out.tfevents.*"), key=lambda p: p.stat().st_mtime_ns):
        data = path.read_bytes()
        events = list(logs._records(data))
        assert events and events[-1][0] == len(data)  # whole records only
        steps += [logs._event_step(e) for _, e in events if logs._event_step(e) > 0]
    assert steps == sorted(steps) and steps.count(STEPS + 80) == 1 and STEPS + 160 not in steps


def test_eval_json_is_strict_json(tmp_path):
    from mlsh_core.evaluation import EvalResult, write_eval

    result = EvalResult(task_name="moving_bandits", tasks=[0, 1], returns=np.array([[1.0, math.nan], [2.0, 3.0]]),
                        oracle=None)
    write_eval(result, tmp_path)

    def refuse(name):
        raise ValueError(name)

    data = json.loads((tmp_path / "eval.json").read_text(), parse_constant=refuse)
    assert data["returns"][0][1] is None


# ---- the table of bad inputs: every flag of every subcommand ------------------------------------------------------

HUGE_SEED = str(10**30)
TRAIN_ROWS = [
    *[(flag, v) for flag in ("--num-subs", "--macro-duration", "--warmup", "--joint", "--rollout-steps", "--groups",
                             "--envs-per-group", "--total-steps", "--checkpoint-every", "--eval-iterations")
      for v in ("0", "-1", "x", "") if (flag, v) != ("--warmup", "0")],  # W=0: the no-warmup ablation
    ("--num-subs", "1000000"), ("--groups", "10000000"), ("--envs-per-group", "100000000"),
    ("--rollout-steps", "1000000000000"),
    ("--seed", "-1"), ("--seed", "x"), ("--seed", HUGE_SEED), ("--seed", ""),
    ("--random-choice-prob", "-1"), ("--random-choice-prob", "x"), ("--random-choice-prob", "2"),
    ("--random-choice-prob", "nan"), ("--random-choice-prob", ""),
    ("--eval-tasks", "-1"), ("--eval-tasks", "x"), ("--eval-tasks", ""),
    ("--switch-mode", ""), ("--switch-mode", "x"), ("--task-sampling", ""),
    ("--task", ""), ("--task", "bogus"), ("--master", ""), ("--master", "bogus"), ("--sub", ""), ("--sub", "es2"),
    ("--out", ""), ("--resume", ""),
    ("--master-opt", ""), ("--master-opt", "lr=0"), ("--master-opt", "lr=-1"), ("--master-opt", "lr=x"),
    ("--master-opt", "lr=1e9"), ("--master-opt", "lr=NaN"), ("--master-opt", "lr=Infinity"),
    ("--master-opt", "lr=null"), ("--master-opt", "lr=[1,2]"), ("--master-opt", "epochs=0"),
    ("--master-opt", "epochs=2.5"), ("--master-opt", "bogus=1"), ("--sub-opt", "clip_coef=NaN"),
    ("--sub-opt", "hidden_sizes=[0]"), ("--sub-opt", "hidden_sizes=[100000000]"),
    ("--task-opt", "bogus=1"), ("--task-opt", ""),
    ("--engine", ""), ("--engine", "spark"), ("--ray-address", ""), ("--ray-address", " "),
    *[(flag, v) for flag in ("--workers", "--max-restarts", "--worker-timeout") for v in ("-1", "x", "")],
    ("--workers", "0"), ("--worker-timeout", "0"), ("--worker-timeout", "nan"), ("--worker-timeout", "inf"),
]


def _named(flag, value):
    """What the message must contain: the flag, or for KEY=VALUE options the key."""
    if flag.endswith("-opt") and "=" in value:
        return value.split("=")[0]
    if flag in ("--task", "--master", "--sub") and value:
        return repr(value)
    return flag


@pytest.mark.parametrize("flag, value", TRAIN_ROWS)
def test_bad_train_input_exits_2_naming_the_flag_and_writes_nothing(flag, value, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*TINY, "--out", "run", flag, value]) == 2
    err = capsys.readouterr().err
    assert _named(flag, value) in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


EVAL_ROWS = [
    ("--run", ""), ("--run", "missing"), ("--tasks", "0"), ("--tasks", "-1"), ("--tasks", "x"), ("--tasks", ""),
    ("--iterations", "0"), ("--iterations", "-1"), ("--iterations", "x"), ("--iterations", ""),
    ("--seed", "-1"), ("--seed", "x"), ("--seed", HUGE_SEED), ("--seed", ""),
    ("--random-choice-prob", "2"), ("--random-choice-prob", "-1"), ("--random-choice-prob", "nan"),
    ("--random-choice-prob", "x"), ("--random-choice-prob", ""), ("--task", ""), ("--task", "bogus"), ("--out", ""),
    ("--out", "FILE"), ("--out", "FILE/sub"),
]
RENDER_ROWS = [
    ("--run", ""), ("--run", "missing"), ("--fps", "0"), ("--fps", "-5"), ("--fps", "nan"), ("--fps", "x"),
    ("--fps", "1e9"), ("--fps", ""), ("--seed", "-1"), ("--seed", "x"), ("--seed", HUGE_SEED), ("--seed", ""),
    ("--episodes", "0"), ("--episodes", "-1"), ("--episodes", "1000000000"), ("--episodes", "x"),
    ("--episodes", ""), ("--max-steps", "0"), ("--max-steps", "-1"), ("--max-steps", "x"), ("--max-steps", ""),
    ("--group", "-1"), ("--group", "x"), ("--group", "99"), ("--group", ""), ("--sub", "-1"), ("--sub", "99"),
    ("--sub", "x"), ("--sub", ""), ("--out", ""), ("--out", "x.txt"), ("--out", "FILE/x.gif"), ("--task", ""),
    ("--task", "bogus"),
]


@pytest.mark.parametrize("command, flag, value",
                         [("eval", *r) for r in EVAL_ROWS] + [("render", *r) for r in RENDER_ROWS])
def test_bad_eval_and_render_input_exits_2_naming_the_flag_and_writes_nothing(trained, command, flag, value, tmp_path,
                                                                              monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("a file")
    before, run_before = snapshot(tmp_path), snapshot(trained)
    args = {"--run": str(trained)}
    if command == "render" and flag != "--sub":
        args["--sub"] = "0"
    args[flag] = value
    assert main([command, *[x for kv in args.items() for x in kv]]) == 2
    err = capsys.readouterr().err
    named = {"--run": "missing" if value else "--run", "--task": repr(value) if value else "--task"}.get(flag, flag)
    assert named in err and "Traceback" not in err
    assert snapshot(tmp_path) == before and snapshot(trained) == run_before


# ---- the checkpoint reader on random input ------------------------------------------------------------------------

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=20)


def _zip(members):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _load_or_checkpoint_error(path, data):
    path.write_bytes(data)
    try:
        state = checkpoint.load(path)
    except checkpoint.CheckpointError:
        return
    assert isinstance(state, dict)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=2000))
def test_random_bytes_load_or_raise_the_checkpoint_error(tmp_path, data):
    _load_or_checkpoint_error(tmp_path / "c.mlsh", data)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(meta=JSON, index=JSON, array=st.binary(max_size=200), with_format=st.booleans())
def test_random_json_loads_or_raises_the_checkpoint_error(tmp_path, meta, index, array, with_format):
    if with_format:
        meta = {"format": checkpoint.FORMAT, "state": meta}
    members = {"meta.json": json.dumps(meta), "index.json": json.dumps(index), "arrays/0.npy": array}
    _load_or_checkpoint_error(tmp_path / "c.mlsh", _zip(members))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(0, 10**9), st.integers(1, 255)), min_size=1, max_size=4),
       cut=st.one_of(st.none(), st.integers(0, 10**9)))
def test_a_damaged_checkpoint_loads_intact_or_raises_the_checkpoint_error(tmp_path, flips, cut):
    state = {"a": np.arange(6.0).reshape(2, 3), "b": [1, "x", {"c": np.ones(2, np.int64)}], "d": None}
    checkpoint.save(tmp_path / "ok.mlsh", state)
    data = bytearray((tmp_path / "ok.mlsh").read_bytes())
    for pos, x in flips:
        data[pos % len(data)] ^= x
    if cut is not None:
        data = data[:cut % len(data)]
    path = tmp_path / "bad.mlsh"
    path.write_bytes(bytes(data))
    try:
        got = checkpoint.load(path)
    except checkpoint.CheckpointError:
        return
    assert isinstance(got, dict)
