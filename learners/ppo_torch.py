"""PPO in PyTorch (clipped surrogate, GAE, clipped value loss) for either level of the hierarchy.

Reads top to bottom like CleanRL's ppo.py: config, network, act, update, state. The paper trains the
master and the sub-policies with PPO; the defaults follow the paper and the original code
(REFERENCE.md), with the paper's 2x64 networks and sub-policy learning rate 3e-4.

Acting runs on a numpy mirror of the weights (refreshed after every update and load): the core
calls ``act`` on a few rows every env step, where numpy is ~5x cheaper than a torch call. Training
recomputes log-probabilities and values of the stored actions with the current parameters, because
the core may have replaced the master's choice by a random one: the learner trains on what ran.

A master update is ~30 minibatch steps on ~64 rows, where torch's per-call Python costs more than the
arithmetic. So the update calls the networks functionally on their parameters (``mlp_forward``),
keeps (n, 1) columns (no squeeze views in the graph), leaves the diagnostic entropy out of the graph
when it is not in the loss, and clips and steps Adam with the ops that ``clip_grad_norm_`` and
``Adam.step`` run (``clip_grad_norm``, ``adam_step_fn``): the same numbers, bit for bit, ~30% less
time per step (tests/test_ppo_torch.py compares it with the plain formulation).
"""
from __future__ import annotations

import copy
import math
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from mlsh_backends.common import policy_head_gain
from mlsh_backends.torch import (RunningMeanStd, adam_step_fn, categorical_log_prob_entropy, categorical_sample_numpy,
                            clip_grad_norm, configure_threads, derive_seeds, diag_gaussian_log_prob_entropy,
                            diag_gaussian_sample_numpy, generator_state_from_numpy, generator_state_to_numpy,
                            make_generator, mlp, mlp_forward, mlp_layers, mlp_numpy_layers, module_to_numpy,
                            numpy_mlp_forward, numpy_to_module, optimizer_state_from_numpy,
                            optimizer_state_to_numpy, stack_mlps_numpy, to_numpy, to_tensor)
from mlsh_core.learner import Learner, LearnerContext, LearnerSpec
from mlsh_core.views import View, gae
from mlsh_learners import ppo_common
from mlsh_learners.ppo_common import ADV_NORM_MODES

_STACKED_MAX_ROWS = 16  # up to here the stacked policy+value numpy forward is faster (see stack_mlps_numpy)
# |log ratio| bound before exp: a randomly replaced master choice can have log-prob ~ -100 under a committed
# master; once the update raises it by > 88, exp overflows float32 and the clipped loss of a negative
# advantage is inf. Such rows are clipped anyway; the bound changes nothing for |log ratio| < 20.
LOG_RATIO_BOUND = 20.0


class PPOTorch(Learner):
    """PPO with separate policy and value MLPs; categorical (Discrete) or diagonal Gaussian (Box) policy."""

    spec = LearnerSpec(name="ppo-torch", roles=("master", "sub"), action_spaces=(gym.spaces.Discrete, gym.spaces.Box),
                       description="PPO (clip, GAE, value clipping), PyTorch; numpy forward for acting",
                       option_help=ppo_common.OPTION_HELP, option_ranges=ppo_common.OPTION_RANGES,
                       diagnostics=ppo_common.DIAGNOSTICS)

    # ------------------------------------------------------------------------------------------ config

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        """Every hyperparameter, overridable by ``--master-opt``/``--sub-opt`` (``ppo_common``)."""
        return ppo_common.default_config(role)

    # ------------------------------------------------------------------------------------------ network

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, context: LearnerContext,
                 config: Mapping[str, Any], seed: int) -> None:
        super().__init__(observation_space, action_space, context, config, seed)
        cfg = self.config
        self._check_config(observation_space, action_space)
        configure_threads(int(cfg["num_threads"]))
        init_seed, act_seed, shuffle_seed = derive_seeds(seed, 3)

        self._obs_dim = int(np.prod(observation_space.shape))
        self._discrete = isinstance(action_space, gym.spaces.Discrete)
        if self._discrete:
            self._action_start = int(action_space.start)
            num_outputs = int(action_space.n)
        else:
            self._action_shape = tuple(action_space.shape)
            num_outputs = int(np.prod(self._action_shape))
        self._num_outputs = num_outputs

        init = make_generator(init_seed)
        hidden = [int(h) for h in cfg["hidden_sizes"]]
        self.policy = mlp([self._obs_dim, *hidden, num_outputs], out_gain=policy_head_gain(cfg["policy_init_gain"], context.role, action_space),
                          generator=init)
        self.value = mlp([self._obs_dim, *hidden, 1], out_gain=1.0, generator=init)
        # the update calls the networks functionally on these live parameters (no nn.Module call overhead)
        self._policy_layers, self._value_layers = mlp_layers(self.policy), mlp_layers(self.value)
        self._params = [*self.policy.parameters(), *self.value.parameters()]
        self.log_std: nn.Parameter | None = None
        if not self._discrete:
            self.log_std = nn.Parameter(torch.full((num_outputs,), float(cfg["init_log_std"])))
            self._params.append(self.log_std)
        # fused=True: one kernel for all parameters; the fastest Adam on CPU for these tiny tensors
        self.optimizer = torch.optim.Adam(self._params, lr=float(cfg["lr"]), eps=float(cfg["adam_eps"]), fused=True)

        self.obs_rms = RunningMeanStd((self._obs_dim,))
        self._rng = np.random.default_rng(act_seed)  # acting samples
        self._shuffle = make_generator(shuffle_seed)  # minibatch permutations
        self._refresh_numpy_mirror()

    def _check_config(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        cfg = self.config
        if not isinstance(observation_space, gym.spaces.Box):
            raise ValueError(f"ppo-torch needs a Box observation space, got {observation_space}")
        if not isinstance(action_space, self.spec.action_spaces):
            raise ValueError(f"ppo-torch acts in Discrete or Box action spaces, got {action_space}")
        if cfg["adv_norm"] not in ADV_NORM_MODES:
            raise ValueError(f"adv_norm must be one of {ADV_NORM_MODES}, got {cfg['adv_norm']!r}")
        if int(cfg["epochs"]) < 1:
            raise ValueError(f"epochs must be >= 1, got {cfg['epochs']}")
        if int(cfg["minibatch_size"]) <= 0 and int(cfg["num_minibatches"]) <= 0:
            raise ValueError("set minibatch_size > 0 or num_minibatches > 0")

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Observations as the networks see them: flat float32, normalised and clipped if configured."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self._obs_dim)
        return self.obs_rms.normalize(x, float(self.config["obs_clip"])) if self.config["normalize_obs"] else x

    def _refresh_numpy_mirror(self) -> None:
        self._np_policy = mlp_numpy_layers(self.policy)
        self._np_value = mlp_numpy_layers(self.value)
        self._np_stacked = stack_mlps_numpy(self._np_policy, self._np_value)
        self._np_std = None if self.log_std is None else np.exp(to_numpy(self.log_std)).astype(np.float32)

    def _log_prob_entropy(self, obs: torch.Tensor, actions: torch.Tensor, entropy_grad: bool = True,
                          keepdim: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        head = mlp_forward(self._policy_layers, obs)
        if self._discrete:
            return categorical_log_prob_entropy(head, actions, entropy_grad, keepdim)
        return diag_gaussian_log_prob_entropy(head, self.log_std, actions, entropy_grad, keepdim)

    def _values(self, obs: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
        values = mlp_forward(self._value_layers, obs)  # (n, 1)
        return values if keepdim else values.squeeze(-1)

    # ------------------------------------------------------------------------------------------ act

    def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Sample from the policy (also when not training: sub-policies stay stochastic in warmup).

        Actions are int64 for Discrete, float32 and unclipped for Box; extras hold V(obs).
        """
        x = self.normalize(obs)
        if x.shape[0] <= _STACKED_MAX_ROWS:
            out = numpy_mlp_forward(self._np_stacked, x)
            head, value = out[:, :self._num_outputs], out[:, self._num_outputs]
        else:
            head, value = numpy_mlp_forward(self._np_policy, x), numpy_mlp_forward(self._np_value, x)[:, 0]
        if self._discrete:
            actions = categorical_sample_numpy(head, self._rng)
            if self._action_start:
                actions += self._action_start
        else:
            actions = diag_gaussian_sample_numpy(head, self._np_std, self._rng).reshape((-1,) + self._action_shape)
        return actions, {"value": value.astype(np.float32)}

    # ------------------------------------------------------------------------------------------ update

    def update(self, view: View) -> dict[str, float]:
        """Epochs of clipped-surrogate minibatch steps on the view.

        Returns the means over all minibatch steps of policy_loss, value_loss and entropy; approx_kl and
        clip_fraction over all rows seen; explained_variance of the update's starting values (NaN when the
        returns are constant). An empty view returns {} and changes nothing.
        """
        n = len(view)
        if n == 0:
            return {}
        cfg = self.config
        _check_finite(view)
        given = {"advantages", "returns"} & set(view.extras)
        if len(given) == 1:
            raise ValueError(f"view.extras has {given.pop()!r} without its partner; give both advantages and "
                             "returns, or neither")
        actions = self._actions_tensor(view.actions, n)  # validated before anything changes
        if cfg["normalize_obs"]:
            self.obs_rms.update(np.asarray(view.obs).reshape(n, self._obs_dim))

        # What the current parameters say about the executed actions: the "old" policy of this update.
        obs = to_tensor(self.normalize(view.obs))
        with torch.no_grad():
            old_log_prob, _ = self._log_prob_entropy(obs, actions)
            old_values = self._values(obs)
            next_values = self._values(to_tensor(self.normalize(view.next_obs)))
        values = to_numpy(old_values)
        if given:
            advantages = np.asarray(view.extras["advantages"], dtype=np.float32).reshape(n)
            returns = np.asarray(view.extras["returns"], dtype=np.float32).reshape(n)
        else:
            advantages = gae(view.rewards, values, to_numpy(next_values), view.terminated, view.ends,
                             float(cfg["gamma"]), float(cfg["lam"]))
            returns = advantages + values
        if cfg["adv_norm"] == "batch":
            adv64 = advantages.astype(np.float64)  # float32 sums overflow on huge rewards before the loss check
            advantages = ((adv64 - adv64.mean()) / (adv64.std() + 1e-8)).astype(np.float32)
        adv_t, ret_t = to_tensor(advantages), to_tensor(returns)

        clip, ent_coef, vf_coef = float(cfg["clip_coef"]), float(cfg["ent_coef"]), float(cfg["vf_coef"])
        max_grad_norm = float(cfg["max_grad_norm"])
        minibatch_adv_norm, clip_vloss = cfg["adv_norm"] == "minibatch", bool(cfg["clip_vloss"])
        per_row = torch.stack([old_log_prob, old_values, adv_t, ret_t], dim=1)
        bounds = np.linspace(0, n, self._num_minibatches(n) + 1).round().astype(int).tolist()
        params, optimizer_step = self._params, adam_step_fn(self.optimizer)
        # Diagnostics stay detached tensors until the end (one conversion for all steps, not three per step).
        losses: list[torch.Tensor] = []
        ratios: list[torch.Tensor] = []
        log_ratios: list[torch.Tensor] = []
        for permutation in self._epoch_permutations(n):
            # One gather per epoch; the minibatches are then contiguous slices (cheaper than indexing each).
            epoch_obs, epoch_actions, epoch_rows = obs[permutation], actions[permutation], per_row[permutation]
            for start, stop in zip(bounds[:-1], bounds[1:]):
                # (mb, 1) columns throughout the step: no squeeze views in the graph
                mb_old_log_prob, mb_old_values, mb_adv, mb_returns = epoch_rows[start:stop].split(1, dim=1)
                if minibatch_adv_norm:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std(correction=0) + 1e-8)
                mb_obs = epoch_obs[start:stop]
                log_prob, entropy = self._log_prob_entropy(mb_obs, epoch_actions[start:stop], bool(ent_coef),
                                                           keepdim=True)
                log_ratio = (log_prob - mb_old_log_prob).clamp(-LOG_RATIO_BOUND, LOG_RATIO_BOUND)
                ratio = log_ratio.exp()
                neg_adv = -mb_adv
                policy_loss = torch.max(neg_adv * ratio, neg_adv * ratio.clamp(1 - clip, 1 + clip)).mean()

                new_values = self._values(mb_obs, keepdim=True)
                if clip_vloss:
                    clipped = mb_old_values + (new_values - mb_old_values).clamp(-clip, clip)
                    value_loss = 0.5 * torch.max((new_values - mb_returns).square(),
                                                 (clipped - mb_returns).square()).mean()
                else:
                    value_loss = 0.5 * (new_values - mb_returns).square().mean()
                entropy = entropy.mean()
                loss = policy_loss + vf_coef * value_loss
                if ent_coef:  # with the default 0 the entropy stays out of the graph (~10% of a step)
                    loss = loss - ent_coef * entropy
                if not math.isfinite(loss.item()):
                    raise FloatingPointError(
                        f"ppo-torch ({self.context.role} {self.context.index}) loss became {loss.item()} "
                        f"(policy {policy_loss.item()}, value {value_loss.item()}); the update stopped at this "
                        f"minibatch (earlier steps were applied); try a lower lr (now {cfg['lr']}) or check the "
                        f"rewards' scale")

                for p in params:  # cheaper than optimizer.zero_grad on ~1 ms steps
                    p.grad = None
                loss.backward()
                if max_grad_norm > 0:  # clip_grad_norm_(params, max_grad_norm, foreach=True), the same ops
                    clip_grad_norm([p.grad for p in params if p.grad is not None], max_grad_norm)
                optimizer_step()  # optimizer.step(), the same fused Adam kernel
                losses += (policy_loss.detach(), value_loss.detach(), entropy.detach())
                ratios.append(ratio.detach())
                log_ratios.append(log_ratio.detach())
        self._refresh_numpy_mirror()

        policy_loss, value_loss, entropy = torch.stack(losses).view(-1, 3).mean(0).tolist()
        ratio, log_ratio = torch.cat(ratios), torch.cat(log_ratios)
        approx_kl = ((ratio - 1) - log_ratio).mean().item()  # the low-variance k3 estimator, over all rows
        clip_fraction = ((ratio - 1).abs() > clip).float().mean().item()
        var_returns = float(np.var(returns))
        explained = float("nan") if var_returns == 0 else 1.0 - float(np.var(returns - values)) / var_returns
        return {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy, "approx_kl": approx_kl,
                "clip_fraction": clip_fraction, "explained_variance": explained}

    def _epoch_permutations(self, n: int) -> list[torch.Tensor]:
        """Each epoch's row order (a seam: tests/test_ppo_jax.py gives both backends the same orders)."""
        return [torch.randperm(n, generator=self._shuffle) for _ in range(int(self.config["epochs"]))]

    def _num_minibatches(self, n: int) -> int:
        size = int(self.config["minibatch_size"])
        count = max(1, round(n / size)) if size > 0 else int(self.config["num_minibatches"])
        return min(count, n)

    def _actions_tensor(self, actions: np.ndarray, n: int) -> torch.Tensor:
        if self._discrete:
            index = np.asarray(actions).reshape(n).astype(np.int64) - self._action_start
            if index.size and (index.min() < 0 or index.max() >= self._num_outputs):
                raise ValueError(f"view.actions outside {self.action_space}: {np.unique(index + self._action_start)}")
            return torch.as_tensor(index)
        return to_tensor(np.asarray(actions, dtype=np.float32).reshape(n, self._num_outputs))

    # ------------------------------------------------------------------------------------------ state

    def parameters(self) -> dict[str, np.ndarray]:
        """``policy.*`` and ``value.*`` weights (and ``log_std`` for Box), as copied float32 arrays."""
        params = {**module_to_numpy(self.policy, "policy."), **module_to_numpy(self.value, "value.")}
        if self.log_std is not None:
            params["log_std"] = to_numpy(self.log_std).copy()
        return params

    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        """Set the weights (optimizer moments and statistics stay, as the original's master reset did)."""
        expected = set(self.parameters())
        if set(params) != expected:
            raise ValueError(f"parameters do not match this learner: missing {sorted(expected - set(params))}, "
                             f"unexpected {sorted(set(params) - expected)}")
        numpy_to_module(self.policy, {k: v for k, v in params.items() if k.startswith("policy.")}, "policy.")
        numpy_to_module(self.value, {k: v for k, v in params.items() if k.startswith("value.")}, "value.")
        if self.log_std is not None:
            log_std = np.asarray(params["log_std"], dtype=np.float32)
            if log_std.shape != tuple(self.log_std.shape):
                raise ValueError(f"log_std has shape {log_std.shape}, expected {tuple(self.log_std.shape)}")
            with torch.no_grad():
                self.log_std.copy_(torch.from_numpy(log_std.copy()))
        self._refresh_numpy_mirror()

    def state(self) -> dict[str, Any]:
        """Parameters, Adam state, observation statistics and both RNG states: an exact resume point."""
        return {"parameters": self.parameters(),
                "optimizer": optimizer_state_to_numpy(self.optimizer),
                "obs_rms": self.obs_rms.state(),
                "numpy_rng": copy.deepcopy(self._rng.bit_generator.state),
                "torch_rng": generator_state_to_numpy(self._shuffle)}

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Restore what ``state()`` returned; afterwards act and update continue exactly as the original's.

        Adam's ``lr`` and ``eps`` come from this learner's config, not the saved state, so a resumed run
        can change them. A ppo-jax state of the same architecture loads too (parameters, Adam moments and
        step, statistics, acting RNG; the minibatch order continues from this learner's own stream).
        """
        self.load_parameters(state["parameters"])
        optimizer = state["optimizer"]
        if "param_groups" not in optimizer:  # a ppo-jax state: Adam step and moments keyed by parameter name
            optimizer = self._torch_adam_state(optimizer)
        if optimizer is not None:
            optimizer_state_from_numpy(self.optimizer, optimizer)
        for group in self.optimizer.param_groups:
            group["lr"], group["eps"] = float(self.config["lr"]), float(self.config["adam_eps"])
        self.obs_rms.load_state(state["obs_rms"])
        self._rng.bit_generator.state = copy.deepcopy(dict(state["numpy_rng"]))
        if "torch_rng" in state:  # a ppo-jax state has none: the minibatch order continues from our own stream
            generator_state_from_numpy(self._shuffle, state["torch_rng"])

    def _torch_adam_state(self, named: Mapping[str, Any]) -> dict[str, Any] | None:
        """ppo-jax's Adam state ({"step", "exp_avg": {name: m}, "exp_avg_sq": {name: v}}) in torch's layout."""
        step = int(np.asarray(named["step"]))
        if step == 0:
            return None  # never stepped: the fresh optimizer is the same
        names = list(self.parameters())
        if set(named["exp_avg"]) != set(names):
            raise ValueError(f"the optimizer state is for parameters {sorted(named['exp_avg'])}, this learner has "
                             f"{sorted(names)}")
        current = optimizer_state_to_numpy(self.optimizer)
        return {"state": {str(i): {"step": np.array(float(step), np.float32),
                                   "exp_avg": np.asarray(named["exp_avg"][k], np.float32),
                                   "exp_avg_sq": np.asarray(named["exp_avg_sq"][k], np.float32)}
                          for i, k in enumerate(names)},
                "param_groups": current["param_groups"]}


def _check_finite(view: View) -> None:
    """Refuse non-finite inputs before anything changes, naming the field (NaN would spread silently)."""
    for name in ("obs", "rewards", "next_obs"):
        if not np.all(np.isfinite(getattr(view, name))):
            raise FloatingPointError(f"view.{name} contains NaN or inf; ppo-torch refuses to update on it")
    for name in ("advantages", "returns"):
        if name in view.extras and not np.all(np.isfinite(view.extras[name])):
            raise FloatingPointError(f"view.extras[{name!r}] contains NaN or inf; ppo-torch refuses to update on it")
