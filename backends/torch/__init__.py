"""What any PyTorch learner needs: networks, distributions, conversions, RNG and state in numpy form.

Arrays cross module boundaries as numpy (the core sees only numpy); tensors live only inside a learner. Everything
random takes an explicit ``torch.Generator`` or ``numpy.random.Generator``, so a learner is a pure
function of its seed and never touches (or depends on) the global RNGs of torch or numpy. The numpy
pieces of acting (forward, sampling, observation statistics, seeds) come from ``backends.common``.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mlsh_backends.common import (NumpyLayers, RunningMeanStd, categorical_sample_numpy, derive_seeds,
                             diag_gaussian_sample_numpy, numpy_mlp_forward, stack_mlps_numpy)

__all__ = [
    "FusedAdam", "RunningMeanStd", "categorical_log_prob_entropy", "categorical_sample_numpy",
    "clip_grad_norm", "configure_threads", "derive_seeds", "diag_gaussian_log_prob_entropy",
    "diag_gaussian_sample_numpy", "generator_state_from_numpy", "generator_state_to_numpy", "make_generator", "mlp",
    "mlp_forward", "mlp_layers", "mlp_numpy_layers", "module_to_numpy", "numpy_mlp_forward", "numpy_to_module",
    "optimizer_state_from_numpy", "optimizer_state_to_numpy", "stack_mlps_numpy", "to_numpy", "to_tensor",
]

TorchLayers = list[tuple[nn.Parameter, nn.Parameter]]  # (weight (out, in), bias (out,)) of each Linear, live


# ---------------------------------------------------------------------------------------------- threads

def configure_threads(num_threads: int = 1) -> None:
    """Set torch's intra-op threads; ``num_threads <= 0`` leaves torch's default.

    The networks here are tiny: on a 2-core machine extra threads cost more in synchronisation than
    they save, and they compete with the env stepping in the same process.
    """
    if num_threads > 0 and torch.get_num_threads() != num_threads:
        torch.set_num_threads(num_threads)


# ---------------------------------------------------------------------------------------------- RNG

def make_generator(seed: int) -> torch.Generator:
    """A CPU ``torch.Generator`` seeded explicitly (the global one is never used)."""
    return torch.Generator().manual_seed(int(seed))


def generator_state_to_numpy(generator: torch.Generator) -> np.ndarray:
    """The generator's state as a uint8 array (a checkpoint leaf)."""
    return generator.get_state().numpy().copy()


def generator_state_from_numpy(generator: torch.Generator, state: np.ndarray) -> None:
    """Restore what ``generator_state_to_numpy`` returned."""
    generator.set_state(torch.from_numpy(np.array(state, dtype=np.uint8, copy=True)))


# ---------------------------------------------------------------------------------------------- conversion

def to_tensor(x: Any, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """numpy (or array-like) -> tensor; shares memory where the dtype already matches."""
    return torch.as_tensor(np.asarray(x), dtype=dtype)


def to_numpy(t: torch.Tensor) -> np.ndarray:
    """tensor -> numpy, detached (shares memory with the tensor)."""
    return t.detach().cpu().numpy()


# ---------------------------------------------------------------------------------------------- networks

class _UninitLinear(nn.Linear):
    """An ``nn.Linear`` whose constructor leaves the weights uninitialised (``mlp`` sets them): the same
    as ``torch.nn.utils.skip_init(nn.Linear, ...)``, which costs ~1 ms a layer, at ~0.05 ms. A fresh
    master per task builds six layers, hundreds of times in a Quickstart run."""

    def reset_parameters(self) -> None:
        pass


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.Tanh, out_gain: float = 1.0, *,
        generator: torch.Generator, hidden_gain: float = math.sqrt(2)) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation`` between them (none after the last).

    Orthogonal weights (gain ``hidden_gain``, ``out_gain`` for the output layer: 0.01 for a policy
    head keeps the initial policy near uniform, 1.0 for a value head), zero biases. Layers are built
    without torch's default init so the global RNG is neither used nor advanced.
    """
    if len(sizes) < 2:
        raise ValueError(f"an MLP needs at least input and output sizes, got {list(sizes)}")
    layers: list[nn.Module] = []
    last = len(sizes) - 2
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        linear = _UninitLinear(int(n_in), int(n_out))
        with torch.no_grad():
            nn.init.orthogonal_(linear.weight, gain=out_gain if i == last else hidden_gain, generator=generator)
            linear.bias.zero_()
        layers.append(linear)
        if i != last:
            layers.append(activation())
    return nn.Sequential(*layers)


def mlp_layers(module: nn.Sequential) -> TorchLayers:
    """The live (weight, bias) parameters of an ``mlp``'s Linear layers, for ``mlp_forward``."""
    return [(m.weight, m.bias) for m in module if isinstance(m, nn.Linear)]


def mlp_forward(layers: TorchLayers, x: torch.Tensor,
                activation: Callable[[torch.Tensor], torch.Tensor] = torch.tanh) -> torch.Tensor:
    """The forward of an ``mlp`` from ``mlp_layers``: the same ops as calling the module, bit for bit.

    Calling an ``nn.Sequential`` costs ~4 µs of Python per module (hooks, ``_call_impl``) on top of the
    ops, ~45 µs for a policy and a value net, in a minibatch step of ~0.7 ms: worth skipping in a training loop.
    ``activation`` must match the module's (tanh, the ``mlp`` default).
    """
    *hidden, (w_out, b_out) = layers
    for w, b in hidden:
        x = activation(F.linear(x, w, b))
    return F.linear(x, w_out, b_out)


def mlp_numpy_layers(module: nn.Sequential) -> NumpyLayers:
    """The Linear layers of an ``mlp`` as float32 (W.T, b) pairs, laid out for ``x @ W + b``."""
    return [(np.ascontiguousarray(to_numpy(m.weight).T, dtype=np.float32), to_numpy(m.bias).astype(np.float32))
            for m in module if isinstance(m, nn.Linear)]


# ---------------------------------------------------------------------------------------------- distributions

def categorical_log_prob_entropy(logits: torch.Tensor, actions: torch.Tensor, entropy_grad: bool = True,
                                 keepdim: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """log π(a) and the entropy of a categorical from its logits, from one log-softmax.

    ``entropy_grad=False``: the entropy is computed from detached values (a diagnostic only: the same
    numbers, without autograd nodes that the backward pass would never use). ``keepdim``: both come
    back with a trailing dimension of 1 (shape (n, 1) for (n, K) logits), which spares a view per call.
    """
    log_p = torch.log_softmax(logits, dim=-1)
    log_prob = log_p.gather(-1, actions.unsqueeze(-1))
    if not entropy_grad:
        log_p = log_p.detach()
    entropy = -(log_p.exp() * log_p).sum(-1, keepdim=True)
    if not keepdim:
        log_prob, entropy = log_prob.squeeze(-1), entropy.squeeze(-1)
    return log_prob, entropy


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def diag_gaussian_log_prob_entropy(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor,
                                   entropy_grad: bool = True, keepdim: bool = False
                                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """log π(a) and the entropy of a diagonal Gaussian (summed over the action dimensions).

    ``entropy_grad`` and ``keepdim`` as for ``categorical_log_prob_entropy``.
    """
    z = (actions - mean) * torch.exp(-log_std)
    log_prob = (-0.5 * z.square() - log_std - _HALF_LOG_2PI).sum(-1, keepdim=keepdim)
    entropy = (0.5 + _HALF_LOG_2PI + (log_std if entropy_grad else log_std.detach())).sum(-1, keepdim=keepdim)
    return log_prob, entropy.expand(log_prob.shape)


# ---------------------------------------------------------------------------------------------- optimisation

def clip_grad_norm(grads: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scale ``grads`` in place to a joint 2-norm of at most ``max_norm``; returns the norm before.

    The ops of ``torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)`` for gradients of one
    device and dtype (the same result, bit for bit), without its ~25 µs of Python per call (grouping by
    device, ``no_grad`` wrappers). ``grads`` must be the non-None gradients, in parameter order.
    """
    if not grads:
        return torch.tensor(0.0)
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
    coef = (total + 1e-6).reciprocal() * float(max_norm)  # what ``max_norm / tensor`` runs (Tensor.__rdiv__)
    torch._foreach_mul_(grads, torch.clamp(coef, max=1.0))
    return total


class FusedAdam:
    """``torch.optim.Adam(params, lr=lr, eps=eps, fused=True)`` for CPU float32 parameters, without torch.optim.

    ``step()`` makes the two calls that ``Adam.step`` makes for such an optimizer (``_foreach_add_`` on
    the step counts, then the fused kernel) on state tensors that Adam would create alike: the same
    numbers, bit for bit (tests/test_ppo_torch.py). torch.optim's optimizers import ``torch._dynamo`` on
    their first method call, 2-3 s of every process's start, and ``Adam.step`` adds ~40 µs of Python per
    step. Parameters without a gradient are skipped, as Adam skips them. ``lr`` and ``eps`` may be set.
    """

    def __init__(self, params: Sequence[torch.Tensor], lr: float, eps: float = 1e-8,
                 betas: tuple[float, float] = (0.9, 0.999)) -> None:
        self.params = list(params)
        if not all(p.device.type == "cpu" and p.dtype == torch.float32 for p in self.params):
            raise ValueError("FusedAdam takes CPU float32 parameters")
        self.lr, self.eps, self.betas = float(lr), float(eps), (float(betas[0]), float(betas[1]))
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.steps = [torch.zeros((), dtype=torch.float32) for _ in self.params]

    def step(self) -> None:
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        params, avg, sq, steps = ([t[i] for i in live]
                                  for t in (self.params, self.exp_avg, self.exp_avg_sq, self.steps))
        with torch.no_grad():
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, [p.grad for p in params], avg, sq, [], steps, amsgrad=False, lr=self.lr,
                               beta1=self.betas[0], beta2=self.betas[1], weight_decay=0.0, eps=self.eps,
                               maximize=False, grad_scale=None, found_inf=None)

    def state(self) -> tuple[int, list[np.ndarray], list[np.ndarray]]:
        """(the first parameter's step count, the first moments, the second moments), as numpy copies."""
        return (int(self.steps[0].item()) if self.steps else 0, [to_numpy(t).copy() for t in self.exp_avg],
                [to_numpy(t).copy() for t in self.exp_avg_sq])

    def load_state(self, step: int, exp_avg: Sequence[np.ndarray], exp_avg_sq: Sequence[np.ndarray]) -> None:
        """Every parameter's step count and moments from ``state()``'s layout. All shapes are checked
        before anything changes."""
        pairs = []
        for own, given in ((self.exp_avg, exp_avg), (self.exp_avg_sq, exp_avg_sq)):
            if len(given) != len(own):
                raise ValueError(f"Adam state for {len(given)} parameters, this optimizer has {len(own)}")
            for t, a in zip(own, given):
                a = np.array(a, dtype=np.float32)  # a writable copy, for torch.from_numpy
                if a.shape != tuple(t.shape):
                    raise ValueError(f"Adam moment of shape {a.shape}, expected {tuple(t.shape)}")
                pairs.append((t, a))
        for t, a in pairs:
            t.copy_(torch.from_numpy(a))
        for t in self.steps:
            t.fill_(float(step))


# ---------------------------------------------------------------------------------------------- state as numpy

def module_to_numpy(module: nn.Module, prefix: str = "") -> dict[str, np.ndarray]:
    """The module's state_dict as copied numpy arrays, keys prefixed (e.g. ``"policy."``)."""
    return {prefix + k: to_numpy(v).copy() for k, v in module.state_dict().items()}


def numpy_to_module(module: nn.Module, arrays: Mapping[str, np.ndarray], prefix: str = "") -> None:
    """Copy the ``prefix``-ed arrays into the module; the key set and every shape must match exactly."""
    own = module.state_dict()
    given = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    if set(given) != set(own):
        missing, extra = sorted(set(own) - set(given)), sorted(set(given) - set(own))
        raise ValueError(f"parameters under {prefix!r} do not match the network: missing {missing}, unexpected {extra}")
    with torch.no_grad():
        for k, target in own.items():
            value = np.asarray(given[k])
            if value.shape != tuple(target.shape):
                raise ValueError(f"parameter {prefix + k!r} has shape {value.shape}, expected {tuple(target.shape)}")
            target.copy_(torch.from_numpy(np.array(value, dtype=np.float32 if target.is_floating_point()
                                                   else value.dtype)))


def optimizer_state_to_numpy(optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """The optimizer's state_dict with tensors as numpy arrays, int keys as strings, tuples as lists."""
    sd = optimizer.state_dict()

    def leaf(v: Any) -> Any:
        if isinstance(v, torch.Tensor):
            return to_numpy(v).copy()
        return list(v) if isinstance(v, tuple) else v

    return {"state": {str(i): {k: leaf(v) for k, v in s.items()} for i, s in sd["state"].items()},
            "param_groups": [{k: leaf(v) for k, v in g.items()} for g in sd["param_groups"]]}


def optimizer_state_from_numpy(optimizer: torch.optim.Optimizer, state: Mapping[str, Any]) -> None:
    """Restore what ``optimizer_state_to_numpy`` returned (moments, step counts, hyperparameters)."""
    def leaf(v: Any) -> Any:
        return torch.from_numpy(np.array(v, copy=True)) if isinstance(v, np.ndarray) else v

    groups = []
    for g in state["param_groups"]:
        group = {k: leaf(v) for k, v in g.items()}
        if "betas" in group:
            group["betas"] = tuple(group["betas"])
        group["params"] = [int(p) for p in group["params"]]
        groups.append(group)
    optimizer.load_state_dict({"state": {int(i): {k: leaf(v) for k, v in s.items()} for i, s in state["state"].items()},
                               "param_groups": groups})
