"""Third-party learners: the example plugin installed for real (a dist-info on the path), found by name
from the CLI; broken and duplicate plugins give a warning naming their distribution, never a crash."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The example package installed into a private folder: no network, the system site-packages untouched."""
    target = tmp_path_factory.mktemp("site")
    source = tmp_path_factory.mktemp("src") / "learner_plugin"  # a copy: the build leaves build/ and egg-info
    shutil.copytree(REPO / "examples" / "learner_plugin", source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    res = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                          "--quiet", "--target", str(target), str(source)],
                         capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr
    assert list(target.glob("mlsh_reinforce_example-*.dist-info"))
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
    line = next(l for l in res.stdout.splitlines() if l.strip().startswith("reinforce"))
    assert "mlsh_reinforce_example:Reinforce" in line and "roles=master,sub" in line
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
    warnings = [l for l in res.stderr.splitlines() if l.startswith("warning:")]
    assert any("'broken'" in w and "broken-plugin" in w and "failed to load" in w for w in warnings), res.stderr
    assert any("'es'" in w and "dup-plugin" in w and "already registered by mlsh (built-in)" in w
               for w in warnings), res.stderr
    res = mlsh(os.pathsep.join([str(site), str(bad)]), "--task", "four_rooms", "--master", "reinforce", "--sub", "broken",
               cwd=tmp_path)  # a numpy master: the error is the broken plugin's, with or without torch
    assert res.returncode == 2 and "'broken'" in res.stderr and "cannot be imported" in res.stderr
