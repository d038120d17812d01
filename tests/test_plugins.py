"""Third-party learners and tasks: the example packages installed for real (a dist-info on the path), found
by name from the CLI; broken and duplicate plugins give a warning naming their distribution, never a crash."""
import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]


def install_example(name: str, target: Path, scratch: Path) -> None:
    """pip-install examples/NAME into ``target`` (no network, the system site-packages untouched); skip when
    this Python cannot build a package offline (setuptools missing, or an old one without ``wheel``)."""
    import importlib.util

    setuptools = importlib.util.find_spec("setuptools")
    if setuptools is None:
        pytest.skip("building the example needs setuptools")
    from importlib.metadata import version

    major, minor = (int(x) for x in version("setuptools").split(".")[:2])
    if (major, minor) < (70, 1) and importlib.util.find_spec("wheel") is None:
        pytest.skip(f"setuptools {major}.{minor} builds wheels only with the 'wheel' package installed")
    source = scratch / name  # a copy: the build leaves build/ and egg-info
    shutil.copytree(REPO / "examples" / name, source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    res = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                          "--quiet", "--target", str(target), str(source)],
                         capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """Both example packages installed into a private folder, as a user would install them."""
    target = tmp_path_factory.mktemp("site")
    install_example("learner_plugin", target, tmp_path_factory.mktemp("src"))
    install_example("task_plugin", target, tmp_path_factory.mktemp("src"))
    assert list(target.glob("mlsh_reinforce_example-*.dist-info")) and list(target.glob("mlsh_corridor_example-*"))
    return target


def mlsh(site, *args, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO)])}
    return subprocess.run([sys.executable, "-m", "mlsh_core.cli", *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=240)


def _fake_dist(site: Path, name: str, entry_points: str) -> None:
    info = site / f"{name.replace('-', '_')}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[mlsh.learners]\n{entry_points}\n")


def test_the_installed_plugin_is_listed_and_trains_by_name(site, tmp_path):
    res = mlsh(site, "list", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    line = next(line for line in res.stdout.splitlines() if line.strip().startswith("reinforce"))
    assert "mlsh_reinforce_example:Reinforce" in line and "master,sub" in line.split()
    out = tmp_path / "run"
    res = mlsh(site, "--task", "four_rooms", "--master", "reinforce", "--sub", "reinforce", "--groups", "2",
               "--envs-per-group", "4", "--rollout-steps", "200", "--warmup", "1", "--joint", "1", "--no-stagger",
               "--total-steps", "1600", "--eval-tasks", "0", "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "master=reinforce sub=reinforce" in res.stderr
    header = (out / "metrics.csv").read_text().splitlines()[0]
    assert "master/entropy" in header and "sub0/return_mean" in header


def test_broken_and_duplicate_plugins_warn_naming_the_distribution(site, tmp_path):
    bad = tmp_path / "bad-site"
    bad.mkdir()
    _fake_dist(bad, "broken-plugin", "broken = no_such_module_xyz:Thing")
    _fake_dist(bad, "dup-plugin", "es = elsewhere:Other")
    res = mlsh(os.pathsep.join([str(site), str(bad)]), "list", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "broken" in res.stdout and "reinforce" in res.stdout and "es " in res.stdout
    warnings = [w for w in res.stderr.splitlines() if w.startswith("warning:")]
    assert any("'broken'" in w and "broken-plugin" in w and "failed to load" in w for w in warnings), res.stderr
    assert any("'es'" in w and "dup-plugin" in w and "already registered by mlsh (built-in)" in w
               for w in warnings), res.stderr
    res = mlsh(os.pathsep.join([str(site), str(bad)]), "--task", "four_rooms", "--master", "reinforce",
               "--sub", "broken",
               cwd=tmp_path)  # a numpy master: the error is the broken plugin's, with or without torch
    assert res.returncode == 2 and "'broken'" in res.stderr and "cannot be imported" in res.stderr


def test_the_installed_task_is_listed_checked_and_trains_by_name(site, tmp_path):
    res = mlsh(site, "list", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    line = next(line for line in res.stdout.splitlines() if line.strip().startswith("corridor"))
    assert "mlsh_corridor_example:CorridorTasks" in line and line.split()[2:7] == ["40", "K=2", "N=5", "W=2", "U=5"]
    code = ("from gymnasium.utils.env_checker import check_env\n"
            "import numpy as np\n"
            "from mlsh_core import registry\n"
            "from mlsh_core.tasks import check_same_spaces\n"
            "tasks = registry.load_task('corridor')()\n"
            "check_same_spaces(tasks, np.random.default_rng(0))\n"
            "env = tasks.make_env()\n"
            "check_env(env.unwrapped)\n"
            "obs, _ = env.reset(options={'task': 'right'})\n"
            "print(sum(env.step(1)[1] for _ in range(40)), tasks.oracle_return())")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO)])}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["8.0", "8.0"]  # walking right on the right task is the oracle
    out = tmp_path / "run"
    res = mlsh(site, "--task", "corridor", "--master", "reinforce", "--sub", "reinforce", "--groups", "2",
               "--total-steps", "3200", "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 2 and {r["task"] for r in rows} <= {'"left"', '"right"'}  # 3200 / (2 x 400) iterations
