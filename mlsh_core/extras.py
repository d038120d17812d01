"""Optional dependencies: which extra of the ``mlsh`` distribution provides a module, and an import that
says how to get it when it is missing."""
from __future__ import annotations

import importlib
from types import ModuleType

EXTRA_OF = {"torch": "torch", "jax": "jax", "jaxlib": "jax", "optax": "jax", "mujoco": "mujoco",
            "matplotlib": "plots", "imageio": "video", "imageio_ffmpeg": "video", "tqdm": "progress", "ray": "ray"}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that provides it."""


def install_hint(extra: str) -> str:
    return f"pip install 'mlsh[{extra}]'"


def extra_for(exc: BaseException) -> str | None:
    """The extra that provides the module an ImportError (or its cause) could not find, if it is one of ours."""
    while exc is not None:
        name = getattr(exc, "name", None)
        if isinstance(exc, ImportError) and name:
            return EXTRA_OF.get(name.split(".")[0])
        exc = exc.__cause__
    return None


def require(module: str, purpose: str) -> ModuleType:
    """Import ``module``; MissingExtraError says what needs it and which extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        extra = extra_for(exc) or EXTRA_OF.get(module.split(".")[0])
        hint = f": {install_hint(extra)}" if extra else ""
        raise MissingExtraError(f"{purpose} needs {module.split('.')[0]}, which is not installed{hint}") from exc
