"""Names resolve lazily through built-ins and entry points; unknown names list what exists."""
import subprocess
import sys
import warnings
from types import SimpleNamespace

import pytest

from mlsh_core import registry


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(registry.UnknownNameError, match="unknown task 'nope'; valid: .*four_rooms.*moving_bandits"):
        registry.load_task("nope")
    with pytest.raises(registry.UnknownNameError, match="valid: .*ppo-torch"):
        registry.load_learner("nope")


def test_entry_point_plugins_are_found_and_duplicates_warn(monkeypatch):
    eps = [SimpleNamespace(name="extra", value="conftest:ScriptedLearner", dist=SimpleNamespace(name="plug")),
           SimpleNamespace(name="ppo-torch", value="elsewhere:Other", dist=SimpleNamespace(name="rogue"))]
    monkeypatch.setattr(registry, "entry_points", lambda group: eps if group == "mlsh.learners" else [])
    registry.available.cache_clear()
    try:
        with pytest.warns(UserWarning, match="rogue"):
            names = registry.available("mlsh.learners")
        assert names["extra"] == "conftest:ScriptedLearner"
        assert names["ppo-torch"] == "mlsh_learners.ppo_torch:PPOTorch"  # the first registration wins
        assert registry.load_learner("extra").spec.name == "scripted"
    finally:
        registry.available.cache_clear()


def test_a_plugin_that_fails_to_import_is_reported_not_raised(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN["mlsh.learners"], "broken", "no_such_module_xyz:Thing")
    registry.available.cache_clear()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rows = {name: status for name, _, status in registry.describe("mlsh.learners")}
        assert rows["broken"].startswith("failed") and any("broken" in str(w.message) for w in caught)
    finally:
        registry.available.cache_clear()


def test_core_and_cli_help_import_neither_torch_nor_jax():
    code = ("import sys, mlsh_core, mlsh_core.cli, mlsh_envs\n"
            "import contextlib, io\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: mlsh_core.cli.main(['--help'])\n"
            "    except SystemExit: pass\n"
            "print(sorted(m for m in ('torch', 'jax', 'mujoco', 'ray', 'pymunk', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
