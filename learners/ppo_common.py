"""What ppo-torch and ppo-jax share, backend-neutral (numpy only): the options and their defaults, the
checks of a config and of a view, the advantages, the minibatch plan, the diagnostics, and one Adam
state layout keyed by parameter name. Each learner keeps only its loss and its optimizer step.

Both learners are the same algorithm with the same options, defaults, parameter names and layouts, so
parameters and whole learner states move between the two backends.
"""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from mlsh_core.learner import ROLES, LearnerContext, Range
from mlsh_core.views import View, gae

ADV_NORM_MODES = ("batch", "minibatch", "none")

OPTION_HELP = {
    "lr": "Adam learning rate (paper: master 0.01, sub-policies 3e-4; the original code had 3e-5)",
    "hidden_sizes": "hidden layer widths of the policy and the value MLPs (tanh)",
    "epochs": "passes over the view per update",
    "minibatch_size": "> 0: minibatches of about this many rows (n rows become round(n / size) near-equal "
                      "minibatches, never a tiny remainder); 0: use num_minibatches",
    "num_minibatches": "minibatches per epoch when minibatch_size is 0 (the original's 15 for sub-policies)",
    "clip_coef": "PPO clip range of the probability ratio (and of the value change with clip_vloss)",
    "clip_vloss": "clip the value change to ±clip_coef around the update's old values and take the worse of "
                  "clipped and unclipped errors (the original's value clipping)",
    "ent_coef": "entropy bonus coefficient",
    "vf_coef": "value loss coefficient, on a value loss that already has the factor 1/2 (CleanRL's convention)",
    "max_grad_norm": "clip the joint gradient norm to this (<= 0: no clipping)",
    "gamma": "discount per env step (a master bootstraps a macro step with gamma^duration)",
    "lam": "GAE lambda",
    "adv_norm": "advantage standardisation: 'batch' over the whole view once (the original), 'minibatch' "
                "per minibatch (CleanRL), 'none'",
    "normalize_obs": "running mean/std of observations, clipped to ±obs_clip (off for a master: a master "
                     "lives for one task and a normaliser started from its first batch keeps shifting its inputs)",
    "obs_clip": "bound of the normalised observations",
    "policy_init_gain": "orthogonal-init gain of the policy's last layer; 'auto' is 1.0 for a sub-policy with "
                        "Discrete actions (distinct sub-policies from the start) and 0.01 otherwise",
    "init_log_std": "Box actions only: the state-independent log-std at the start",
    "adam_eps": "Adam epsilon",
    "num_threads": "torch intra-op threads set at construction (<= 0 leaves torch's setting)",
}

BIG = 1e6  # upper bound of counts and widths: far beyond any useful setting, well below an allocation that hangs

OPTION_RANGES = {
    "lr": Range(float, 0, 1, open_low=True),
    "hidden_sizes": Range("ints", 1, 65536),
    "epochs": Range(int, 1, 10_000),
    "minibatch_size": Range(int, 0, BIG),
    "num_minibatches": Range(int, 1, BIG),
    "clip_coef": Range(float, 0, 10, open_low=True),
    "clip_vloss": Range(bool),
    "ent_coef": Range(float, 0, 100),
    "vf_coef": Range(float, 0, 100),
    "max_grad_norm": Range(float),
    "gamma": Range(float, 0, 1),
    "lam": Range(float, 0, 1),
    "adv_norm": Range(str, choices=ADV_NORM_MODES),
    "normalize_obs": Range(bool),
    "obs_clip": Range(float, 0, open_low=True),
    "policy_init_gain": Range(float, 0, 100, choices=("auto",)),
    "init_log_std": Range(float, -20, 5),
    "adam_eps": Range(float, 0, 1, open_low=True),
    "num_threads": Range(int, -1, 1024),
}
DIAGNOSTICS = ("explained_variance",)  # NaN when the returns of a view are constant; feeds no update


def default_config(role: str) -> dict[str, Any]:
    """Every hyperparameter of a PPO learner in ``role``, overridable by ``--master-opt``/``--sub-opt``.

    The defaults follow the paper and the original code (2x64 tanh MLPs, master lr 0.01, sub lr 3e-4,
    clip 0.2, 10 epochs, master minibatch 64, 15 sub minibatches, GAE 0.99/0.98, value clipping), with
    two measured here (docs/results.md): a master does not normalise its observations (on Moving
    Bandits a fresh master reached 0.85 of the oracle over 9 iterations with it, 0.93 without), and a
    Discrete sub-policy's policy head starts with gain 1 rather than 0.01 (sub-policies that all start
    uniform look alike to their masters, and on Moving Bandits they often learned the same goal). For
    Gaussian sub-policies (the Ant) the usual 0.01 mean head learned faster and further.
    """
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    master = role == "master"
    return {
        "lr": 0.01 if master else 3e-4,
        "hidden_sizes": (64, 64),
        "epochs": 10,
        "minibatch_size": 64 if master else 0,
        "num_minibatches": 15,
        "clip_coef": 0.2,
        "clip_vloss": True,
        "ent_coef": 0.0,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "gamma": 0.99,
        "lam": 0.98,
        "adv_norm": "batch",
        "normalize_obs": not master,
        "obs_clip": 5.0,
        "policy_init_gain": "auto",
        "init_log_std": 0.0,
        "adam_eps": 1e-5,
        "num_threads": 1,
    }


def check_config(name: str, cfg: Mapping[str, Any], observation_space: gym.Space, action_space: gym.Space) -> None:
    """ValueError naming the bad setting, before anything is built."""
    if not isinstance(observation_space, gym.spaces.Box):
        raise ValueError(f"{name} needs a Box observation space, got {observation_space}")
    if not isinstance(action_space, (gym.spaces.Discrete, gym.spaces.Box)):
        raise ValueError(f"{name} acts in Discrete or Box action spaces, got {action_space}")
    if cfg["adv_norm"] not in ADV_NORM_MODES:
        raise ValueError(f"adv_norm must be one of {ADV_NORM_MODES}, got {cfg['adv_norm']!r}")
    if int(cfg["epochs"]) < 1:
        raise ValueError(f"epochs must be >= 1, got {cfg['epochs']}")
    if int(cfg["minibatch_size"]) <= 0 and int(cfg["num_minibatches"]) <= 0:
        raise ValueError("set minibatch_size > 0 or num_minibatches > 0")


def check_view(name: str, view: View) -> bool:
    """Refuse non-finite inputs before anything changes, naming the field (NaN would spread silently).
    Returns whether the view brings its own ``advantages`` and ``returns`` (both, or neither)."""
    for field in ("obs", "rewards", "next_obs"):
        if not np.all(np.isfinite(getattr(view, field))):
            raise FloatingPointError(f"view.{field} contains NaN or inf; {name} refuses to update on it")
    for field in ("advantages", "returns"):
        if field in view.extras and not np.all(np.isfinite(view.extras[field])):
            raise FloatingPointError(f"view.extras[{field!r}] contains NaN or inf; {name} refuses to update on it")
    given = {"advantages", "returns"} & set(view.extras)
    if len(given) == 1:
        raise ValueError(f"view.extras has {given.pop()!r} without its partner; give both advantages and returns, "
                         "or neither")
    return bool(given)


def action_rows(actions: np.ndarray, n: int, action_space: gym.Space) -> np.ndarray:
    """The view's actions as update rows: int64 indices from 0 (Discrete, checked) or float32 (n, outputs)."""
    if isinstance(action_space, gym.spaces.Discrete):
        start, count = int(action_space.start), int(action_space.n)
        index = np.asarray(actions).reshape(n).astype(np.int64) - start
        if index.size and (index.min() < 0 or index.max() >= count):
            raise ValueError(f"view.actions outside {action_space}: {np.unique(index + start)}")
        return index
    return np.asarray(actions, dtype=np.float32).reshape(n, int(np.prod(action_space.shape)))


def advantages_and_returns(view: View, cfg: Mapping[str, Any], values: np.ndarray, next_values: np.ndarray,
                           given: bool) -> tuple[np.ndarray, np.ndarray]:
    """GAE on the update's starting values (or the view's own advantages and returns), then the batch-wide
    standardisation when ``adv_norm`` is "batch" (per-minibatch standardisation is the loss's)."""
    n = len(view)
    if given:
        advantages = np.asarray(view.extras["advantages"], dtype=np.float32).reshape(n)
        returns = np.asarray(view.extras["returns"], dtype=np.float32).reshape(n)
    else:
        advantages = gae(view.rewards, values, next_values, view.terminated, view.ends, float(cfg["gamma"]),
                         float(cfg["lam"]))
        returns = advantages + values
    if cfg["adv_norm"] == "batch":
        adv64 = advantages.astype(np.float64)  # float32 sums overflow on huge rewards before the loss check
        advantages = ((adv64 - adv64.mean()) / (adv64.std() + 1e-8)).astype(np.float32)
    return advantages, returns


def num_minibatches(cfg: Mapping[str, Any], n: int) -> int:
    """round(n / minibatch_size) near-equal minibatches (never a tiny remainder), or num_minibatches."""
    size = int(cfg["minibatch_size"])
    count = max(1, round(n / size)) if size > 0 else int(cfg["num_minibatches"])
    return min(count, n)


def minibatch_bounds(cfg: Mapping[str, Any], n: int) -> np.ndarray:
    """Where each epoch's permutation is cut into its minibatches: ``num_minibatches + 1`` row offsets."""
    return np.linspace(0, n, num_minibatches(cfg, n) + 1).round().astype(np.int64)


def diagnostics(policy_loss: float, value_loss: float, entropy: float, approx_kl: float, clip_fraction: float,
                returns: np.ndarray, values: np.ndarray) -> dict[str, float]:
    """What an update reports: the means over its minibatch steps of the losses and the entropy, approx_kl
    and clip_fraction over all rows seen, and the explained variance of its starting values (NaN when
    the returns are constant)."""
    var_returns = float(np.var(returns))
    explained = float("nan") if var_returns == 0 else 1.0 - float(np.var(returns - values)) / var_returns
    return {"policy_loss": float(policy_loss), "value_loss": float(value_loss), "entropy": float(entropy),
            "approx_kl": float(approx_kl), "clip_fraction": float(clip_fraction), "explained_variance": explained}


def loss_error(name: str, context: LearnerContext, cfg: Mapping[str, Any], loss: float, policy_loss: float,
               value_loss: float) -> FloatingPointError:
    return FloatingPointError(
        f"{name} ({context.role} {context.index}) loss became {loss} (policy {policy_loss}, value {value_loss}); the "
        f"update stopped at this minibatch (earlier steps were applied); try a lower lr (now {cfg['lr']}) or check "
        "the rewards' scale")


# ---------------------------------------------------------------------------------------------- Adam state

def adam_state(step: int, exp_avg: Mapping[str, np.ndarray], exp_avg_sq: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The one Adam state layout both backends save and load: the step count and the two moments by parameter
    name (``policy.0.weight``, ..., ``log_std``)."""
    return {"step": int(step), "exp_avg": {k: np.asarray(v, np.float32).copy() for k, v in exp_avg.items()},
            "exp_avg_sq": {k: np.asarray(v, np.float32).copy() for k, v in exp_avg_sq.items()}}


def read_adam_state(saved: Mapping[str, Any], params: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """A saved Adam state in the named layout, checked against this learner's parameters.

    Also reads the layout ppo-torch checkpoints had before the named one (torch's ``state_dict``:
    moments by parameter index, in ``parameters()`` order), so older runs still resume.
    """
    names = list(params)
    if "param_groups" in saved:  # torch's state_dict layout
        indexed = saved["state"]
        if not indexed:  # an optimizer that never stepped
            zeros = {k: np.zeros_like(v, np.float32) for k, v in params.items()}
            return adam_state(0, zeros, zeros)
        if len(indexed) != len(names):
            raise ValueError(f"the optimizer state has {len(indexed)} parameters, this learner {len(names)}")
        saved = adam_state(_step_count(indexed["0"]["step"]),
                           {k: indexed[str(i)]["exp_avg"] for i, k in enumerate(names)},
                           {k: indexed[str(i)]["exp_avg_sq"] for i, k in enumerate(names)})
    if set(saved["exp_avg"]) != set(names) or set(saved["exp_avg_sq"]) != set(names):
        raise ValueError(f"the optimizer state is for parameters {sorted(saved['exp_avg'])}, this learner has "
                         f"{sorted(names)}")
    return adam_state(_step_count(saved["step"]), saved["exp_avg"], saved["exp_avg_sq"])


def _step_count(step: Any) -> int:
    """Adam's step count from a scalar or a one-element array (torch saved it with shape (1,) in some runs)."""
    value = np.asarray(step)
    if value.size != 1:
        raise ValueError(f"the optimizer state's step count must be one number, got an array of shape {value.shape}")
    return int(value.reshape(-1)[0])
