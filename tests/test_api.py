"""The Python API: Run (build, train with a callback that stops, evaluate, save, load) and Hierarchy (φ
loaded without an env, a fresh master adapted to a task, acting with the master's clock)."""
import json

import numpy as np
import pytest

import mlsh_core as mlsh
from mlsh_core.trainer import MetaTrainer


@pytest.fixture(autouse=True)
def _names(scripted_names):
    """The scripted learner and the count task, by name."""


SETTINGS = dict(task="count", master="scripted", sub="scripted", groups=2, warmup=1, joint=1, rollout_steps=28,
                envs_per_group=2, total_steps=224, seed=0)


def test_run_from_kwargs_or_config_trains_stops_saves_and_loads(tmp_path):
    with pytest.raises(TypeError, match="not both"):
        mlsh.Run(mlsh.RunConfig(), task="count")
    seen = []
    with mlsh.Run(**SETTINGS) as run:  # in memory: no folder
        assert run.config.macro_duration == 3  # the task's default filled in
        stopped = run.train(callback=lambda rows: seen.append(rows) or len(seen) == 2)
        assert stopped and run.iteration == 2 and run.env_steps == 2 * 2 * 28
        assert len(seen[0]) == 2 and {"episode_return_mean", "phase", "group"} <= set(seen[0][0])
        folder = run.save(tmp_path / "run")
    record = json.loads((folder / "config.json").read_text())
    assert record["config"]["task"] == "count" and record["learner_options"]["sub"] == {"action": 0, "value": 0.0}
    assert {"mlsh", "numpy", "torch", "jax"} <= set(record["versions"]) and record["command"]

    with mlsh.Run.load(folder) as resumed:
        assert resumed.iteration == 2
        assert not resumed.train()  # on to the config's 224 steps
        assert resumed.env_steps == 224
        result = resumed.evaluate(tasks=2, iterations=2, seed=1)
    assert isinstance(result, mlsh.EvalResult) and result.returns.shape == (2, 2)
    with pytest.raises(ValueError, match="has no folder"):
        mlsh.Run(mlsh.RunConfig(**SETTINGS)).save()


def test_run_with_a_folder_logs_like_the_command(tmp_path):
    run = mlsh.Run(mlsh.RunConfig(**SETTINGS), out=tmp_path / "run")
    run.train(total_steps=112)
    run.close()
    assert len((tmp_path / "run" / "metrics.csv").read_text().splitlines()) == 1 + 2 * 2
    assert MetaTrainer.from_checkpoint(tmp_path / "run").env_steps == 112


def test_hierarchy_loads_phi_without_an_env_adapts_and_acts_on_the_masters_clock(tmp_path, monkeypatch):
    run = mlsh.Run(mlsh.RunConfig(**SETTINGS), out=tmp_path / "run")
    run.train(total_steps=112)
    run.close()
    from conftest import CountTasks

    def no_env(self, **kwargs):
        raise AssertionError("Hierarchy.load built an env")

    monkeypatch.setattr(CountTasks, "make_env", no_env)
    monkeypatch.setattr(CountTasks, "make_vec", no_env)
    h = mlsh.Hierarchy.load(tmp_path / "run")
    assert h.num_subs == 2 and h.macro_duration == 3 and h.observation_space.shape == (2,)
    with pytest.raises(ValueError, match="no master yet"):
        h.act(np.zeros(2, np.float32))
    monkeypatch.undo()

    h = mlsh.Hierarchy.load(tmp_path / "run")
    curve = h.adapt(task=3, iterations=2, seed=0)
    assert len(curve) == 2 and all(np.isfinite(curve)) and h.task == 3
    calls = []
    h.master.rule = lambda obs, ids: (calls.append(1), np.array([len(calls) % 2]))[1]
    h.subs[0].config["action"], h.subs[1].config["action"] = 2, 1
    actions, clock = [], []
    for _ in range(7):
        clock.append(h.steps_to_next_choice)
        actions.append(int(h.act(np.zeros(2, np.float32))))
    assert clock == [0, 2, 1, 0, 2, 1, 0] and len(calls) == 3  # a choice at steps 0, 3 and 6
    assert actions == [1, 1, 1, 2, 2, 2, 1]
    h.reset()
    assert h.steps_to_next_choice == 0 and int(h.act(np.zeros(2, np.float32), sub=0)) == 2
