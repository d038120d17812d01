"""The installed distribution: import names only this project uses, a slim base install, and what importing
the core sets up."""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from importlib.metadata import distribution

import pytest

GENERIC = {"envs", "learners", "backends", "tools", "core", "tests", "examples", "benchmarks", "utils", "common"}


def _top_level_names() -> set[str]:
    """top_level.txt, and for an installed dist-info what its RECORD installs: the first folder of each
    .py file (a wheel), or the names an editable install's finder maps."""
    dist = distribution("mlsh")
    names = {line.strip() for line in (dist.read_text("top_level.txt") or "").splitlines() if line.strip()}
    if dist.read_text("RECORD") is not None:
        for f in dist.files or []:
            path = str(f)
            if f.name.startswith("__editable__") and f.name.endswith("finder.py"):
                text = f.read_text()
                start = text.index("MAPPING")
                names |= set(ast.literal_eval(text[text.index("{", start):text.index("}", start) + 1]))
            elif f.suffix == ".py" and "/" in path and not path.startswith(".."):
                names.add(path.split("/")[0])
    return {n for n in names if not n.endswith((".dist-info", ".egg-info"))}


def test_installed_import_names_are_the_projects_own():
    names = _top_level_names()
    assert {"mlsh_core", "mlsh_envs", "mlsh_learners", "mlsh_backends", "mlsh_tools"} <= names, names
    assert not names & GENERIC, f"generic top-level import names installed: {sorted(names & GENERIC)}"
    assert all(n.startswith("mlsh") for n in names), sorted(names)


def test_base_install_is_numpy_gymnasium_and_pymunk():
    from packaging.requirements import Requirement

    reqs = [Requirement(r) for r in distribution("mlsh").requires or []]
    base = sorted(r.name for r in reqs if r.marker is None)
    assert base == ["gymnasium", "numpy", "pymunk"]
    torch = [r for r in reqs if r.name == "torch"]
    assert torch and all(not str(r.specifier).startswith("==") for r in torch)  # a range, not a pin


@pytest.mark.parametrize("name", ["mlsh_core", "mlsh_envs", "mlsh_learners", "mlsh_backends", "mlsh_tools"])
def test_each_name_imports_from_this_project(name):
    module = __import__(name)
    assert module.__file__ is not None


@pytest.mark.parametrize("given, expected", [(None, "1"), ("2", "2")])
def test_the_command_runs_numpy_blas_on_one_thread_unless_told_otherwise(given, expected):
    """Importing mlsh_core (the mlsh command's first import) asks OpenBLAS for one thread before numpy loads;
    an OPENBLAS_NUM_THREADS the user set is kept. Needs no backend: the core alone does it."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    code = ("import os, sys\n"
            "class Seen:  # prints the setting at the moment numpy starts loading\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'numpy':\n"
            "            print(os.environ.get('OPENBLAS_NUM_THREADS'))\n"
            "sys.meta_path.insert(0, Seen())\n"
            "import mlsh_core.cli\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [expected]
