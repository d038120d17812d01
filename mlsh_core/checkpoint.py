"""Backend-neutral checkpoints: one ``.npz`` file of numpy arrays plus JSON metadata, written atomically.

A nested state (dicts and lists whose leaves are numpy arrays or JSON values) is split into arrays,
stored under their path, and a JSON skeleton that points at them. The file is written to a
temporary name in the same folder, flushed to disk, then renamed over the old one, so a crash at any
moment leaves the previous checkpoint intact and loadable.
"""
from __future__ import annotations

import io
import json
import os
import struct
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "mlsh-checkpoint-1"
ARRAY_KEY = "__array__"
TMP_GLOB = "*.mlsh.*.tmp"  # what save() leaves behind when the process is killed mid-write
# what reading a damaged zip, JSON or .npy file can raise (zipfile: BadZipFile, NotImplementedError for an
# unknown compression method, RuntimeError for encryption; json: RecursionError for deep nesting)
_READ_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, KeyError, ValueError, OSError, EOFError,
                NotImplementedError, RuntimeError, zlib.error, struct.error, OverflowError, MemoryError)


class CheckpointError(ValueError):
    """The one error of reading a checkpoint: missing, unreadable, corrupt or not an mlsh checkpoint."""


def _split(obj: Any, path: str, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, np.ndarray):
        arrays[path] = obj
        return {ARRAY_KEY: path}
    if isinstance(obj, dict):
        bad = [k for k in obj if not isinstance(k, str)]
        if bad:
            raise TypeError(f"state keys must be strings, got {bad!r} under {path!r}")
        return {k: _split(v, f"{path}/{k}", arrays) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_split(v, f"{path}/{i}", arrays) for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot checkpoint {type(obj).__name__} at {path!r}: use numpy arrays or JSON values")


def _join(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {ARRAY_KEY}:
            key = obj[ARRAY_KEY]
            if not isinstance(key, str) or key not in arrays:
                raise KeyError(f"array {key!r} is not in the file")
            return arrays[key]
        return {k: _join(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_join(v, arrays) for v in obj]
    return obj


def save(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    skeleton = _split(state, "", arrays)
    meta = json.dumps({"format": FORMAT, "state": skeleton})
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED) as zf:
                zf.writestr("meta.json", meta)
                for i, value in enumerate(arrays.values()):
                    buf = io.BytesIO()
                    np.save(buf, np.ascontiguousarray(value), allow_pickle=False)
                    zf.writestr(f"arrays/{i}.npy", buf.getvalue())
                zf.writestr("index.json", json.dumps(list(arrays)))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint; CheckpointError (and no other exception) names what is wrong with an unreadable,
    corrupt or foreign file. No pickle is ever loaded."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path} (expected a file written by mlsh)")
    try:
        with zipfile.ZipFile(path) as zf:
            meta = json.loads(zf.read("meta.json"))
            if not isinstance(meta, dict):
                raise ValueError(f"meta.json holds a {type(meta).__name__}, not an object")
            if meta.get("format") != FORMAT:
                raise CheckpointError(f"{path} is not an mlsh checkpoint (format {meta.get('format')!r}, "
                                      f"expected {FORMAT!r})")
            if not isinstance(meta.get("state"), dict):
                raise ValueError("meta.json has no state object")
            index = json.loads(zf.read("index.json"))
            if not isinstance(index, list) or not all(isinstance(k, str) for k in index):
                raise ValueError("index.json is not a list of array names")
            arrays = {key: np.load(io.BytesIO(zf.read(f"arrays/{i}.npy")), allow_pickle=False)
                      for i, key in enumerate(index)}
            return _join(meta["state"], arrays)
    except CheckpointError:
        raise
    except _READ_ERRORS as exc:
        raise CheckpointError(f"checkpoint {path} is corrupt or unreadable ({type(exc).__name__}: {exc}); "
                              "resume from an intact mlsh checkpoint") from exc


def remove_orphans(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files of checkpoint writes that were killed (only call with the run's lock held)."""
    removed = []
    for tmp in Path(folder).glob(TMP_GLOB):
        tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


def space_state(space: Any) -> dict[str, Any] | None:
    """A Box or Discrete space as checkpoint data (None for other spaces), so a hierarchy loads without an env."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "low": np.asarray(space.low), "high": np.asarray(space.high),
                "dtype": np.dtype(space.dtype).name}
    return None


def space_from_state(state: dict[str, Any]) -> Any:
    import gymnasium as gym

    if state["type"] == "Discrete":
        return gym.spaces.Discrete(int(state["n"]), start=int(state["start"]))
    if state["type"] == "Box":
        return gym.spaces.Box(state["low"], state["high"], dtype=np.dtype(state["dtype"]))
    raise CheckpointError(f"unknown space type {state['type']!r} in the checkpoint")
