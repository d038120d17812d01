"""What any JAX learner needs: networks, distributions, optax, state as numpy.

Arrays cross module boundaries as numpy (the core sees only numpy); jax arrays live only inside a learner. Parameters
are a flat ``{name: array}`` dict with the names and layouts of the torch backend's ``state_dict``
(``"policy.0.weight"`` of shape (out, in), ``"policy.0.bias"``, ...), so parameters and checkpoints
move between backends unchanged. Everything random takes an explicit ``numpy.random.Generator``
(what a PPO learner samples is sampled on the host; a learner that samples under jit would pass
``jax.random`` keys); nothing global is used or changed (no x64, no global RNG).

JAX runs on the CPU unless the user chose otherwise (``JAX_PLATFORMS`` is only set if unset): the
networks are tiny and the rollout is numpy, so a GPU would only add transfers.

The numpy pieces (the acting forward, sampling, running observation statistics, seeds) come from
``backends.common``, shared with the torch backend: the two learners act the same from the same state.
"""
from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import functools  # noqa: E402
import math  # noqa: E402
from typing import Any, Callable, Mapping, Sequence  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from mlsh_backends.common import (NumpyLayers, RunningMeanStd, categorical_sample_numpy, derive_seeds,  # noqa: E402
                             diag_gaussian_sample_numpy, numpy_mlp_forward, stack_mlps_numpy)  # noqa: E402



def _compilation_cache() -> str | None:
    """Turn on jax's persistent compilation cache, so that a second run compiles nothing.

    The folder is ``JAX_COMPILATION_CACHE_DIR`` when set (jax's own variable), else
    ``$MLSH_JAX_CACHE``, else ``$XDG_CACHE_HOME/mlsh/jax`` (``~/.cache/mlsh/jax``);
    ``MLSH_JAX_CACHE=off`` leaves it off. Every compile is kept (the learners' update compiles take
    seconds, their act and evaluate compiles a fraction of one).
    """
    chosen = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.environ.get("MLSH_JAX_CACHE")
    if chosen and chosen.lower() in ("off", "0", "none"):
        return None
    if not chosen:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        chosen = os.path.join(base, "mlsh", "jax")
    try:
        jax.config.update("jax_compilation_cache_dir", chosen)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except (AttributeError, ValueError):  # a jax without these options: compile as before
        return None
    return chosen


COMPILATION_CACHE = _compilation_cache()

__all__ = [
    "COMPILATION_CACHE", "RunningMeanStd",
    "adam_state_from_numpy", "adam_state_to_numpy", "bucket", "categorical_log_prob_entropy",
    "categorical_sample_numpy", "configure_threads", "derive_seeds", "diag_gaussian_log_prob_entropy",
    "diag_gaussian_sample_numpy", "init_optimizer_state", "linear_names", "make_optimizer", "mlp_apply", "mlp_init",
    "numpy_layers", "numpy_mlp_forward", "orthogonal", "params_from_numpy", "params_to_numpy", "stack_mlps_numpy",
    "torch_clip_by_global_norm",
]

Params = dict[str, jax.Array]  # torch names and layouts: "<net>.<i>.weight" (out, in), "<net>.<i>.bias" (out,)


# ---------------------------------------------------------------------------------------------- threads

_EIGEN_SINGLE = "--xla_cpu_multi_thread_eigen=false"


def configure_threads(num_threads: int = 1) -> bool:
    """``num_threads == 1``: ask XLA for single-threaded CPU kernels; returns whether it took effect.

    XLA reads its flags once, when its CPU backend starts (the first jax computation in the process),
    and cannot change them afterwards, so this works only before that (the first learner built).
    ``num_threads != 1`` leaves XLA's default (its own thread pool over all cores). One thread is the
    default for the same reason as torch's: the networks are tiny, and the env stepping in the same
    process needs the other core.
    """
    if num_threads != 1:
        return False
    try:
        from jax._src import xla_bridge
        started = xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # a jax without this private helper: leave XLA alone
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    if _EIGEN_SINGLE in flags:
        return True
    if started:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {_EIGEN_SINGLE}".strip()
    return True


# ---------------------------------------------------------------------------------------------- networks

def linear_names(prefix: str, depth: int) -> list[tuple[str, str]]:
    """(weight, bias) names of an MLP's linear layers as torch's ``nn.Sequential`` numbers them (0, 2, 4, ...:
    the activations take the odd indices)."""
    return [(f"{prefix}.{2 * i}.weight", f"{prefix}.{2 * i}.bias") for i in range(depth)]


def orthogonal(rng: np.random.Generator, shape: tuple[int, int], gain: float) -> np.ndarray:
    """An orthogonal (out, in) float32 matrix times ``gain``, by torch's algorithm (QR of a Gaussian, signs
    fixed). In numpy: built once per learner, and eager jax ops would compile one by one (seconds)."""
    rows, cols = shape
    q, r = np.linalg.qr(rng.standard_normal((max(rows, cols), min(rows, cols))))
    q = q * np.sign(np.diagonal(r))
    return np.ascontiguousarray((q if rows >= cols else q.T) * gain, dtype=np.float32)


def mlp_init(rng: np.random.Generator, sizes: Sequence[int], prefix: str, out_gain: float = 1.0,
             hidden_gain: float = math.sqrt(2.0)) -> dict[str, np.ndarray]:
    """Orthogonal weights (``out_gain`` on the last layer: 0.01 keeps a policy near uniform), zero biases,
    as numpy arrays under torch's names."""
    if len(sizes) < 2:
        raise ValueError(f"an MLP needs at least input and output sizes, got {list(sizes)}")
    names = linear_names(prefix, len(sizes) - 1)
    params = {}
    for i, ((w_name, b_name), n_in, n_out) in enumerate(zip(names, sizes[:-1], sizes[1:])):
        params[w_name] = orthogonal(rng, (int(n_out), int(n_in)), out_gain if i == len(names) - 1 else hidden_gain)
        params[b_name] = np.zeros(int(n_out), np.float32)
    return params


def mlp_apply(params: Mapping[str, jax.Array], prefix: str, depth: int, x: jax.Array,
              activation: Callable[[jax.Array], jax.Array] = jnp.tanh) -> jax.Array:
    """The forward of an MLP stored under ``prefix`` (``x @ W.T + b``, tanh between layers), traceable."""
    names = linear_names(prefix, depth)
    for w, b in names[:-1]:
        x = activation(x @ params[w].T + params[b])
    w, b = names[-1]
    return x @ params[w].T + params[b]


def numpy_layers(params: Mapping[str, np.ndarray], prefix: str, depth: int) -> NumpyLayers:
    """An MLP's layers as float32 (W.T, b) pairs for ``numpy_mlp_forward``."""
    return [(np.ascontiguousarray(np.asarray(params[w], np.float32).T), np.asarray(params[b], np.float32))
            for w, b in linear_names(prefix, depth)]


def params_to_numpy(params: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Copied float32 numpy arrays, in the given (torch) order."""
    return {k: np.array(v, dtype=np.float32) for k, v in params.items()}


def params_from_numpy(own: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """``given`` checked against ``own`` (the same names and shapes) and copied as float32, in ``own``'s order."""
    if set(given) != set(own):
        raise ValueError(f"parameters do not match this learner: missing {sorted(set(own) - set(given))}, "
                         f"unexpected {sorted(set(given) - set(own))}")
    out = {}
    for k, target in own.items():
        value = np.asarray(given[k])
        if value.shape != tuple(np.shape(target)):
            raise ValueError(f"parameter {k!r} has shape {value.shape}, expected {tuple(np.shape(target))}")
        out[k] = np.array(value, dtype=np.float32)
    return out


def bucket(n: int, per_octave: int = 8) -> int:
    """The smallest size >= n on a grid of ``per_octave`` sizes per octave (a power of 2; exact up to
    2 * per_octave).

    Jitted functions compile once per input shape; padding to these sizes (with masks) keeps the
    number of shapes logarithmic in the largest batch, with at most 1 / per_octave of padding.
    """
    if per_octave < 1 or per_octave & (per_octave - 1):
        raise ValueError(f"per_octave must be a power of 2, got {per_octave}")
    if n <= 2 * per_octave:
        return max(int(n), 1)
    step = 1 << ((int(n) - 1).bit_length() - per_octave.bit_length())
    return -(-int(n) // step) * step


# ---------------------------------------------------------------------------------------------- distributions

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def categorical_log_prob_entropy(logits: jax.Array, actions: jax.Array) -> tuple[jax.Array, jax.Array]:
    """log π(a) and the entropy of a categorical from its logits (one log-softmax), per row."""
    log_p = jax.nn.log_softmax(logits, axis=-1)
    log_prob = jnp.take_along_axis(log_p, actions[:, None], axis=-1)[:, 0]
    entropy = -(jnp.exp(log_p) * log_p).sum(-1)
    return log_prob, entropy


def diag_gaussian_log_prob_entropy(mean: jax.Array, log_std: jax.Array, actions: jax.Array
                                   ) -> tuple[jax.Array, jax.Array]:
    """log π(a) and the entropy of a diagonal Gaussian, summed over the action dimensions, per row."""
    z = (actions - mean) * jnp.exp(-log_std)
    log_prob = (-0.5 * jnp.square(z) - log_std - _HALF_LOG_2PI).sum(-1)
    entropy = jnp.broadcast_to((0.5 + _HALF_LOG_2PI + log_std).sum(), log_prob.shape)
    return log_prob, entropy


# ---------------------------------------------------------------------------------------------- optimisation

def torch_clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
    """Scale the gradients by min(1, max_norm / (norm + 1e-6)), as ``torch.nn.utils.clip_grad_norm_`` does.

    optax's ``clip_by_global_norm`` divides by the norm itself (no 1e-6) and only above the threshold;
    this keeps the two backends' updates equal to float32 rounding. ``max_norm <= 0``: no clipping.
    """
    def update(updates: Any, state: optax.EmptyState, params: Any = None) -> tuple[Any, optax.EmptyState]:
        if max_norm <= 0:
            return updates, state
        norm = jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(updates)))
        coef = jnp.minimum(max_norm / (norm + 1e-6), 1.0)
        return jax.tree.map(lambda g: g * coef, updates), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


@functools.lru_cache(maxsize=64)
def make_optimizer(lr: float, eps: float, max_grad_norm: float) -> optax.GradientTransformation:
    """Gradient-norm clip then Adam, the torch learner's optimizer (one object per setting, so that
    ``init_optimizer_state`` finds its traced structure again).

    torch's Adam divides by sqrt(v̂) + eps, and so does optax's ``scale_by_adam`` with ``eps_root=0``
    (its default): the same update up to float rounding.
    """
    return optax.chain(torch_clip_by_global_norm(float(max_grad_norm)),
                       optax.scale_by_adam(b1=0.9, b2=0.999, eps=float(eps), eps_root=0.0),
                       optax.scale_by_learning_rate(float(lr)))


def init_optimizer_state(optimizer: optax.GradientTransformation, params: Any) -> Any:
    """``optimizer.init(params)`` without compiling: the structure by tracing, the zeros as numpy arrays.

    Eagerly, optax's init compiles one op per parameter shape; Adam's state starts as all zeros. The
    traced structure is kept per optimizer and parameter layout: tracing costs ~20 ms, and a run makes
    a fresh master for every task (over 500 in a 1M-step Moving Bandits run). The leaves stay numpy
    (a jitted update takes them as they are; converting each costs ~40 µs).
    """
    leaves, tree = jax.tree.flatten(params)
    shapes = _optimizer_state_shapes(optimizer, tree, tuple((np.shape(x), jnp.result_type(x)) for x in leaves))
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)


@functools.lru_cache(maxsize=64)
def _optimizer_state_shapes(optimizer: optax.GradientTransformation, tree: Any, leaves: tuple) -> Any:
    """The traced state structure for parameters of this tree and these (shape, dtype) leaves."""
    return jax.eval_shape(optimizer.init, jax.tree.unflatten(tree, [jax.ShapeDtypeStruct(*x) for x in leaves]))


def _adam_state(state: Any) -> optax.ScaleByAdamState:
    found = [s for s in state if isinstance(s, optax.ScaleByAdamState)]
    if len(found) != 1:
        raise ValueError("the optimizer state has no single ScaleByAdamState (not a make_optimizer state)")
    return found[0]


def adam_state_to_numpy(state: Any) -> dict[str, Any]:
    """``make_optimizer``'s state as {"step": int, "exp_avg": {name: array}, "exp_avg_sq": {name: array}}."""
    adam = _adam_state(state)
    return {"step": int(adam.count), "exp_avg": params_to_numpy(adam.mu), "exp_avg_sq": params_to_numpy(adam.nu)}


def adam_state_from_numpy(template: Any, moments: Mapping[str, Any]) -> Any:
    """The ``template`` state (from ``optimizer.init``) with the step count and moments of ``moments``."""
    adam = _adam_state(template)
    mu, nu = params_from_numpy(adam.mu, moments["exp_avg"]), params_from_numpy(adam.nu, moments["exp_avg_sq"])
    new = optax.ScaleByAdamState(count=jnp.asarray(int(moments["step"]), dtype=adam.count.dtype),
                                 mu={k: jnp.asarray(v) for k, v in mu.items()},
                                 nu={k: jnp.asarray(v) for k, v in nu.items()})
    return tuple(new if isinstance(s, optax.ScaleByAdamState) else s for s in template)
