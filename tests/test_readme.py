"""The README's Python API example runs as written, with a tiny budget."""
import re
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytestmark = pytest.mark.torch

README = Path(__file__).resolve().parents[1] / "README.md"


def _section_code(title: str) -> str:
    text = README.read_text()
    section = text[text.index(f"## {title}\n"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_python_api_example_runs(tmp_path, monkeypatch):
    code = _section_code("Python API")
    tiny, count = re.subn(r"^STEPS, EVAL_TASKS = .*$", "STEPS, EVAL_TASKS = 16_000, 1", code, flags=re.M)
    assert count == 1, "the example sets its budget in one line: STEPS, EVAL_TASKS = ..."
    monkeypatch.chdir(tmp_path)
    exec(compile(tiny, str(README), "exec"), {"__name__": "readme_example"})
    assert (tmp_path / "runs" / "notebook" / "checkpoint.mlsh").is_file()
    assert (tmp_path / "runs" / "notebook" / "config.json").is_file()
