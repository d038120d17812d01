"""The paper's experiments, one command each: every method with the same budgets and seeds, a table
(printed, and written as Markdown) and a paper-style figure (all methods on one axis, mean ± std over
seeds).

    python benchmarks/paper.py four_rooms [--seeds 0 1 2 3 4] [--jobs 2] [--out runs/paper]
    python benchmarks/paper.py moving_bandits ...
    python benchmarks/paper.py key_door ...

Each experiment lives in ``benchmarks/experiments/<name>.py`` with a ``main(argv)``; its ``--help``
lists its own options.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import experiments  # noqa: E402


def available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(experiments.__path__) if m.name != "common")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    names = available()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in names:
        print(__doc__)
        print("experiments: " + ", ".join(names))
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    module = importlib.import_module(f"experiments.{argv[0]}")
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
