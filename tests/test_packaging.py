"""The installed distribution: import names only this project uses, and a slim base install."""
from __future__ import annotations

import ast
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
