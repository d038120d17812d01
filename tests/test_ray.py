"""--engine ray: the same metrics as the local engine for any number of workers, resume across engines,
a worker killed with SIGKILL, restarts used up. One small Ray instance (2 CPUs) for the whole module."""
import csv
import os
import signal

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("torch")

from mlsh_core import cli  # noqa: E402
from mlsh_core.engines import make_trainer  # noqa: E402
from mlsh_core.engines.ray_engine import RayTrainer, WorkerLost  # noqa: E402
from mlsh_core.trainer import MetaTrainer, RunConfig  # noqa: E402

pytestmark = pytest.mark.ray

ITERATIONS = 6
TINY = dict(task="moving_bandits", groups=3, envs_per_group=2, rollout_steps=120, warmup=1, joint=2, seed=3,
            checkpoint_every=2, total_steps=3 * 120 * ITERATIONS)
TIME_COLUMNS = ("time",)


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    started = not ray.is_initialized()
    if started:
        os.environ.setdefault("RAY_worker_niceness", "0")  # as the engine does: Ray's 15 starves them when busy
        ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield
    if started:
        ray.shutdown()


def metrics(folder):
    with open(folder / "metrics.csv") as f:
        return [{k: v for k, v in row.items() if not any(t in k for t in TIME_COLUMNS)} for row in csv.DictReader(f)]


def train(folder, on_iteration=None, **settings):
    trainer = make_trainer(RunConfig(**{**TINY, **settings}), folder)
    try:
        trainer.train(on_iteration)
    finally:
        trainer.close()
    return trainer


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("local")
    train(folder)
    return metrics(folder)


@pytest.mark.parametrize("workers", [1, 2])
def test_ray_gives_the_local_engines_metrics(local_run, tmp_path, workers):
    trainer = train(tmp_path, engine="ray", workers=workers)
    assert isinstance(trainer, RayTrainer) and trainer.num_workers == workers
    assert len(local_run) == 3 * ITERATIONS and any(r["episode_return_mean"] != "nan" for r in local_run)
    assert metrics(tmp_path) == local_run


@pytest.mark.parametrize("first, then", [("local", "ray"), ("ray", "local")])
def test_a_run_resumes_on_the_other_engine(local_run, tmp_path, first, then):
    train(tmp_path, engine=first, workers=2, total_steps=3 * 120 * 3)
    resumed = MetaTrainer.from_checkpoint(tmp_path, engine=then, total_steps=TINY["total_steps"])
    try:
        assert type(resumed) is (RayTrainer if then == "ray" else MetaTrainer) and resumed.iteration == 3
        resumed.train()
    finally:
        resumed.close()
    assert metrics(tmp_path) == local_run


def _killer(trainer, at_iteration):
    """An on_iteration callback that kills worker 0's process with SIGKILL after ``at_iteration``."""
    def kill(rows):
        if trainer.iteration == at_iteration:
            os.kill(trainer.worker_pids()[0], signal.SIGKILL)
    return kill


def test_a_worker_killed_with_sigkill_is_replaced_and_the_run_equals_an_unkilled_one(local_run, tmp_path, capsys):
    trainer = make_trainer(RunConfig(**TINY, engine="ray", workers=2, max_restarts=1), tmp_path)
    try:
        trainer.train(_killer(trainer, 2))
        assert trainer.restarts == 1 and trainer.iteration == ITERATIONS
    finally:
        trainer.close()
    err = capsys.readouterr().err
    assert "Ray worker 0 (groups 0,2) lost in iteration 2" in err and "repeats this iteration" in err
    assert metrics(tmp_path) == local_run  # the repeated iteration is exactly the lost one; no row twice


def test_restarts_used_up_stop_with_status_1_and_a_loadable_checkpoint(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    step = RayTrainer.step

    def step_then_kill(self):
        if self.iteration == 3:  # the worker dies before iteration 3 (checkpoints at 2): nothing to restart
            os.kill(self.worker_pids()[1], signal.SIGKILL)
        return step(self)

    monkeypatch.setattr(RayTrainer, "step", step_then_kill)
    status = cli.main(["--task", "moving_bandits", "--groups", "3", "--envs-per-group", "2", "--rollout-steps", "120",
                       "--warmup", "1", "--joint", "2", "--seed", "3", "--checkpoint-every", "2", "--total-steps",
                       str(TINY["total_steps"]), "--engine", "ray", "--workers", "2", "--max-restarts", "0",
                       "--eval-tasks", "0", "--out", str(run)])
    err = capsys.readouterr().err
    assert status == 1
    assert "engine ray: 2 workers" in err and "restart(s) allowed (--max-restarts) are used up" in err
    kept = MetaTrainer.from_checkpoint(run, engine="local")
    try:
        assert kept.iteration == 3  # the last complete iteration, written when the run stopped
        assert max(int(r["iteration"]) for r in metrics(run)) == 2
    finally:
        kept.close()


def test_worker_lost_is_a_training_error():
    from mlsh_core.trainer import TrainingError

    assert issubclass(WorkerLost, TrainingError)
