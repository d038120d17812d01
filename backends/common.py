"""What every backend shares, in numpy: acting (the MLP forward, sampling), observation statistics, seeds.

Acting runs on a numpy mirror of a learner's weights (a framework call costs more than the
arithmetic on the few rows of one env step), so the torch and jax learners act, sample and normalise
with the same code: from the same parameters and RNG state they draw the same actions, and a
checkpoint's ``obs_rms`` loads into either.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

__all__ = ["NumpyLayers", "RunningMeanStd", "policy_head_gain", "categorical_sample_numpy", "derive_seeds",
           "diag_gaussian_sample_numpy",
           "numpy_mlp_forward", "pad_rows", "stack_mlps_numpy"]

NumpyLayers = list[tuple[np.ndarray, np.ndarray]]  # (W of shape (in, out), b of shape (out,)) per Linear


def policy_head_gain(configured: Any, role: str, action_space: Any) -> float:
    """The policy head's init gain: a number as configured, or for "auto" 1.0 for a Discrete sub-policy
    (distinct random drifts break the symmetry between sub-policies) and 0.01 otherwise (a near-uniform
    or near-zero-mean start, PPO's usual)."""
    if configured == "auto":
        import gymnasium as gym

        return 1.0 if role == "sub" and isinstance(action_space, gym.spaces.Discrete) else 0.01
    return float(configured)


def derive_seeds(seed: int, n: int) -> list[int]:
    """``n`` independent 63-bit seeds from one, so that each RNG a learner owns has its own stream."""
    states = np.random.SeedSequence(seed).generate_state(n, dtype=np.uint64)
    return [int(s >> np.uint64(1)) for s in states]


ROW_BLOCK = 16  # acting pads a batch to a multiple of this many rows (see pad_rows)


def pad_rows(x: np.ndarray) -> np.ndarray:
    """``x`` with zero rows appended up to a multiple of ``ROW_BLOCK``.

    BLAS computes full blocks of rows with one kernel and a remainder with others, whose rounding
    differs in the last bit: without padding, a row's result would depend on how many other rows share
    its batch. Padded, it does not, so a group's actions are the same whichever groups it is batched
    with (the engines' same-results guarantee). The cost is a copy of the few rows of one env step.
    """
    n = x.shape[0]
    if n % ROW_BLOCK == 0:
        return x
    out = np.zeros((n + ROW_BLOCK - n % ROW_BLOCK,) + x.shape[1:], dtype=x.dtype)
    out[:n] = x
    return out


def numpy_mlp_forward(layers: NumpyLayers, x: np.ndarray, activation: Callable[[np.ndarray], np.ndarray] = np.tanh
                      ) -> np.ndarray:
    """Forward of an ``mlp`` from ``mlp_numpy_layers``: about 5x faster than torch on small batches.

    A torch call costs ~25 µs of dispatch per tiny batch, numpy ~5 µs, and acting calls the policy
    on a handful of rows every env step. ``activation`` must match the module's (tanh by default).
    Each row's result is independent of the other rows in ``x``, to the bit (``pad_rows``).
    """
    n = x.shape[0]
    x = pad_rows(x)
    *hidden, (w_out, b_out) = layers
    for w, b in hidden:
        x = x @ w
        x += b
        x = activation(x)
    x = x @ w_out
    x += b_out
    return x[:n]


def stack_mlps_numpy(a: NumpyLayers, b: NumpyLayers) -> NumpyLayers:
    """Two same-depth MLPs on the same input as one: first layers side by side, the rest block-diagonal.

    The output is ``[out_a, out_b]``. Half the numpy calls make a policy+value forward on a few rows
    about 40% faster; past ~16 rows the zero blocks cost more than the calls saved, so use the two
    networks separately there.
    """
    if len(a) != len(b):
        raise ValueError(f"cannot stack MLPs of depths {len(a)} and {len(b)}")
    (wa, ba), (wb, bb) = a[0], b[0]
    layers = [(np.ascontiguousarray(np.concatenate([wa, wb], axis=1)), np.concatenate([ba, bb]))]
    for (wa, ba), (wb, bb) in zip(a[1:], b[1:]):
        w = np.zeros((wa.shape[0] + wb.shape[0], wa.shape[1] + wb.shape[1]), dtype=np.float32)
        w[:wa.shape[0], :wa.shape[1]], w[wa.shape[0]:, wa.shape[1]:] = wa, wb
        layers.append((w, np.concatenate([ba, bb])))
    return layers


def categorical_sample_numpy(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One int64 sample per row by inverse CDF: one uniform per row, reproducible from ``rng``."""
    cdf = np.exp(logits - logits.max(axis=-1, keepdims=True)).cumsum(axis=-1)
    u = rng.random(logits.shape[0])[:, None] * cdf[:, -1:]
    return np.minimum((cdf <= u).sum(axis=-1, dtype=np.int64), logits.shape[-1] - 1)


def diag_gaussian_sample_numpy(mean: np.ndarray, std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """mean + std * ε with ε ~ N(0, I) from ``rng``, float32, unclipped."""
    return (mean + std * rng.standard_normal(mean.shape, dtype=np.float32)).astype(np.float32, copy=False)


class RunningMeanStd:
    """Running mean and variance of observations (parallel update of Chan et al.), normalising to ±clip.

    Pure numpy; it sits here because every torch learner normalises observations the same way. The
    float32 mean and 1/std used by ``normalize`` are cached, so normalising a single row is cheap.
    """

    def __init__(self, shape: tuple[int, ...], epsilon: float = 1e-4) -> None:
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = float(epsilon)  # a pseudo-count keeps the first update from dividing by zero
        self._refresh()

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape((-1,) + self.mean.shape)
        if x.shape[0] == 0:
            return
        batch_mean, batch_var, batch_count = x.mean(axis=0), x.var(axis=0), float(x.shape[0])
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean = self.mean + delta * (batch_count / total)
        m2 = self.var * self.count + batch_var * batch_count + delta ** 2 * (self.count * batch_count / total)
        self.var = m2 / total
        self.count = total
        self._refresh()

    def normalize(self, x: np.ndarray, clip: float) -> np.ndarray:
        x = (np.asarray(x, dtype=np.float32) - self._mean32) * self._inv_std32
        np.maximum(x, -clip, out=x)  # not np.clip: its dispatch costs more than the work on a few rows
        return np.minimum(x, clip, out=x)

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state(self, state: Mapping[str, Any]) -> None:
        self.mean = np.array(state["mean"], dtype=np.float64).reshape(self.mean.shape)
        self.var = np.array(state["var"], dtype=np.float64).reshape(self.var.shape)
        self.count = float(state["count"])
        self._refresh()

    def _refresh(self) -> None:
        self._mean32 = self.mean.astype(np.float32)
        self._inv_std32 = (1.0 / np.sqrt(self.var + 1e-8)).astype(np.float32)
