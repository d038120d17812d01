"""Compiled executables kept on disk, so that a second run neither traces nor compiles a jitted function.

jax's persistent compilation cache skips XLA's compile, but a new process still traces and lowers a
function for every new shape before it can look the compile up: ~0.3 s for a PPO update here (and
0.1 s to load it), and a run meets a dozen shapes. ``DiskCachedJit`` keeps the compiled executable
itself (``jax.experimental.serialize_executable``) and loads it in 0.05-0.1 s.

An entry's key is everything that could change the executable: the function's name, the source of
this project's jax code (``mlsh_backends``, ``mlsh_learners`` and the function's own module), the
jax, jaxlib and optax versions, ``XLA_FLAGS``, the device, the host CPU's model and flags (XLA
compiles for the host's instruction set), the static arguments, and the shapes, dtypes and tree of
the array arguments. A loaded executable gives the same bits as a fresh compile of the same function.

The entries live in ``executables/`` under jax's compilation cache folder (``mlsh_backends.jax``:
``MLSH_JAX_CACHE``; ``off`` turns both off, and then the function is plain ``jax.jit``); the folder
can be deleted at any time. An entry is written atomically; one that cannot be read or run is
compiled again and replaced. Loading an entry runs code from that folder, as jax's own cache does:
keep it private to its user.
"""
from __future__ import annotations

import functools
import hashlib
import os
import pickle
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import jax
import jaxlib
import numpy as np
import optax

from mlsh_backends import jax as _backend

_FORMAT = "mlsh-executable-1"


def cache_folder() -> Path | None:
    """Where executables are kept: ``executables/`` in the compilation cache, None when it is off."""
    return None if _backend.COMPILATION_CACHE is None else Path(_backend.COMPILATION_CACHE) / "executables"


class DiskCachedJit:
    """A ``jax.jit`` function whose compiled executables persist across processes (see the module's docstring).

    Call it as the jitted function, with the arrays (any pytrees of arrays) as positional arguments
    and the static arguments as keywords. Each new combination of shapes and statics is loaded from
    disk or traced, compiled and stored once per process; later calls run the kept executable.
    """

    def __init__(self, jitted: Callable[..., Any]) -> None:
        self.jitted = jitted
        self.name = f"{getattr(jitted, '__module__', '?')}.{getattr(jitted, '__qualname__', repr(jitted))}"
        self._executables: dict[tuple, Any] = {}
        self.__wrapped__, self.__doc__ = jitted, jitted.__doc__

    def __call__(self, *args: Any, **static: Any) -> Any:
        folder = cache_folder()
        if folder is None:
            return self.jitted(*args, **static)
        leaves, tree = jax.tree.flatten(args)
        signature = (tree, tuple((np.shape(x), _dtype(x), bool(getattr(x, "weak_type", False))) for x in leaves),
                     tuple(sorted(static.items())))
        executable = self._executables.get(signature)
        if executable is not None:
            return executable(*args)
        path = folder / f"{self._key(signature)}.bin"
        executable = _load(path)
        if executable is not None:
            try:  # run it once to the end: a broken entry fails here, not later in the caller's hands
                out = jax.block_until_ready(executable(*args))
                self._executables[signature] = executable
                return out
            except Exception:  # noqa: BLE001  (any failure of a stored executable: compile it again)
                pass
        executable = self._compile(args, static)
        out = executable(*args)
        self._executables[signature] = executable
        _store(path, executable, args, out)
        return out

    def _compile(self, args: tuple, static: dict[str, Any]) -> Any:
        lowered = self.jitted.lower(*args, **static)
        # A fresh compile, not one loaded from jax's cache: an executable that jax loaded from its cache
        # serializes without its kernels here (it then fails to run once loaded, and ``_store`` keeps
        # it out of the folder). jax decides once per process whether its cache is on, so that decision
        # is reset around the compile.
        try:
            from jax.experimental.compilation_cache import compilation_cache
            was = jax.config.jax_enable_compilation_cache
        except (ImportError, AttributeError):  # a jax without these: compile as jax would
            return lowered.compile()
        jax.config.update("jax_enable_compilation_cache", False)
        compilation_cache.reset_cache()
        try:
            return lowered.compile()
        finally:
            jax.config.update("jax_enable_compilation_cache", was)
            compilation_cache.reset_cache()

    def _key(self, signature: tuple) -> str:
        tree, avals, static = signature
        parts = [_FORMAT, self.name, _code_fingerprint(getattr(self.jitted, "__module__", "")), _environment(),
                 repr(static), str(tree), repr(avals)]
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _dtype(x: Any) -> str:
    dtype = getattr(x, "dtype", None)
    return np.dtype(dtype if dtype is not None else np.asarray(x).dtype).str


def _load(path: Path) -> Any | None:
    """The executable stored at ``path``, or None when there is none or it cannot be loaded."""
    from jax.experimental.serialize_executable import deserialize_and_load
    try:
        with open(path, "rb") as f:
            blob, in_tree, out_tree = pickle.load(f)
        return deserialize_and_load(blob, in_tree, out_tree)
    except Exception:  # noqa: BLE001  (none yet, or a truncated, stale or foreign entry: compile again)
        return None


def _store(path: Path, executable: Any, args: tuple, out: Any) -> None:
    """Write ``executable`` to ``path`` atomically, once it has been loaded back and given ``out`` on ``args``
    to the bit; one that cannot be serialized, or does not run the same once loaded, stays in memory only."""
    from jax.experimental.serialize_executable import deserialize_and_load, serialize
    try:
        parts = serialize(executable)
        again = deserialize_and_load(*parts)(*args)
        if not _same_bits(again, out):
            return
        data = pickle.dumps(parts, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001  (a backend without serialization: keep it in memory)
        return
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:  # a read-only or full cache folder: the run goes on without it
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def _same_bits(a: Any, b: Any) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
                                      for x, y in zip(la, lb))


@functools.lru_cache(maxsize=None)
def _code_fingerprint(module_name: str) -> str:
    """sha256 of this project's jax-facing sources and of ``module_name``'s file."""
    digest = hashlib.sha256()
    files: set[Path] = set()
    for package in ("mlsh_backends", "mlsh_learners"):
        mod = sys.modules.get(package)
        for root in getattr(mod, "__path__", []):
            files.update(Path(root).rglob("*.py"))
    own = getattr(sys.modules.get(module_name), "__file__", None)
    if own:
        files.add(Path(own))
    for file in sorted(files):
        digest.update(str(file.name).encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


@functools.lru_cache(maxsize=None)
def _environment() -> str:
    """The versions, flags, device and host CPU an executable was compiled for."""
    device = jax.devices()[0]
    return repr((jax.__version__, jaxlib.__version__, optax.__version__, os.environ.get("XLA_FLAGS", ""),
                 device.platform, device.device_kind, getattr(device.client, "platform_version", ""),
                 bool(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision), _cpu()))


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            lines = [line for line in f.read().split("\n\n", 1)[0].splitlines()
                     if line.startswith(("vendor_id", "model name", "flags"))]
        return "\n".join(lines)
    except OSError:
        return f"{platform.machine()} {platform.processor()}"
