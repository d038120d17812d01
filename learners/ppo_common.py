"""What ppo-torch and ppo-jax share, backend-neutral (numpy only): options and their defaults.

Both learners are the same algorithm with the same options, defaults, parameter names and layouts, so
parameters and whole learner states move between the two backends.
"""
from __future__ import annotations

from typing import Any

from mlsh_core.learner import ROLES, Range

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
