"""PPO in PyTorch (clipped surrogate, GAE, clipped value loss) for either level of the hierarchy.

Reads top to bottom like CleanRL's ppo.py: config, network, act, update, state. The paper trains the
master and the sub-policies with PPO; the defaults follow the paper and the original code, with the
paper's 2x64 networks and sub-policy learning rate 3e-4 (``ppo_common.default_config``).

Acting runs on a numpy mirror of the weights (refreshed after every update and load): the core
calls ``act`` on a few rows every env step, where numpy is ~5x cheaper than a torch call. Training
recomputes log-probabilities and values of the stored actions with the current parameters, because
the core may have replaced the master's choice by a random one: the learner trains on what ran.

A master update is ~30 minibatch steps on ~64 rows, where torch's per-call Python costs more than the
arithmetic. So the update calls the networks functionally on their parameters (``mlp_forward``),
keeps (n, 1) columns (no squeeze views in the graph), leaves the diagnostic entropy out of the graph
when it is not in the loss, and clips and steps Adam with the ops that ``clip_grad_norm_`` and
``Adam(fused=True).step`` run (``clip_grad_norm``, ``FusedAdam``, which also spares every process the
2-3 s import of ``torch._dynamo`` that torch.optim's first call makes): the same numbers, bit for bit,
~30% less time per step (tests/test_ppo_torch.py compares it with the plain formulation). The stacked update
of ``update_many``, which the trainer uses, goes further: it writes the loss's backward out by hand
(``_stacked_loss_and_grads``) and takes tanh as 2 sigmoid(2a) - 1, which torch computes 3x faster:
together 30-50% less time per update on these sizes. It is tested against autograd's gradients of the
plain formulation and against ``update``.
"""
from __future__ import annotations

import copy
import math
from typing import Any, Mapping, NamedTuple, Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from mlsh_backends.common import policy_head_gain
from mlsh_backends.torch import (FusedAdam, RunningMeanStd, categorical_log_prob_entropy, categorical_sample_numpy,
                            clip_grad_norm, configure_threads, derive_seeds, diag_gaussian_log_prob_entropy,
                            diag_gaussian_sample_numpy, generator_state_from_numpy, generator_state_to_numpy,
                            make_generator, mlp, mlp_forward, mlp_layers, mlp_numpy_layers, module_to_numpy,
                            numpy_mlp_forward, numpy_to_module, stack_mlps_numpy, to_numpy, to_tensor)
from mlsh_core.learner import Learner, LearnerContext, LearnerSpec
from mlsh_core.views import View
from mlsh_learners import ppo_common

_STACKED_MAX_ROWS = 16  # up to here the stacked policy+value numpy forward is faster (see stack_mlps_numpy)
# |log ratio| bound before exp: a randomly replaced master choice can have log-prob ~ -100 under a committed
# master; once the update raises it by > 88, exp overflows float32 and the clipped loss of a negative
# advantage is inf. Such rows are clipped anyway; the bound changes nothing for |log ratio| < 20.
LOG_RATIO_BOUND = 20.0


class PPOTorch(Learner):
    """PPO with separate policy and value MLPs; categorical (Discrete) or diagonal Gaussian (Box) policy."""

    spec = LearnerSpec(name="ppo-torch", roles=("master", "sub"), action_spaces=(gym.spaces.Discrete, gym.spaces.Box),
                       description="PPO (clip, GAE, value clipping), PyTorch; numpy forward for acting",
                       option_help=ppo_common.OPTION_HELP, act_extras=("value",), view_extras=("advantages",),
                       option_ranges=ppo_common.OPTION_RANGES, diagnostics=ppo_common.DIAGNOSTICS,
                       act_reads_training=False)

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
        ppo_common.check_config("ppo-torch", cfg, observation_space, action_space)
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
        head_gain = policy_head_gain(cfg["policy_init_gain"], context.role, action_space)
        self.policy = mlp([self._obs_dim, *hidden, num_outputs], out_gain=head_gain,
                          generator=init)
        self.value = mlp([self._obs_dim, *hidden, 1], out_gain=1.0, generator=init)
        # the update calls the networks functionally on these live parameters (no nn.Module call overhead)
        self._policy_layers, self._value_layers = mlp_layers(self.policy), mlp_layers(self.value)
        self._params = [*self.policy.parameters(), *self.value.parameters()]
        self.log_std: nn.Parameter | None = None
        if not self._discrete:
            self.log_std = nn.Parameter(torch.full((num_outputs,), float(cfg["init_log_std"])))
            self._params.append(self.log_std)
        # Adam(fused=True): one kernel for all parameters, the fastest Adam on CPU for these tiny tensors
        self.optimizer = FusedAdam(self._params, lr=float(cfg["lr"]), eps=float(cfg["adam_eps"]))

        self._hp = _Hyper(clip=float(cfg["clip_coef"]), ent_coef=float(cfg["ent_coef"]), vf_coef=float(cfg["vf_coef"]),
                          max_grad_norm=float(cfg["max_grad_norm"]), clip_vloss=bool(cfg["clip_vloss"]),
                          minibatch_adv_norm=cfg["adv_norm"] == "minibatch")

        self.obs_rms = RunningMeanStd((self._obs_dim,))
        self._rng = np.random.default_rng(act_seed)  # acting samples
        # the acting path by the most rows a call can have, not by each call's rows: the two round differently
        # in the last bit, and a row's action must not depend on the other rows of its batch
        self._stacked = int(context.num_envs) <= _STACKED_MAX_ROWS
        self._shuffle = make_generator(shuffle_seed)  # minibatch permutations
        self._refresh_numpy_mirror()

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

        Actions are int64 for Discrete, float32 and unclipped for Box; extras hold V(obs), except on
        the unstacked path when the core does not read it (``context.act_values``): there the value is
        a second forward that the update recomputes anyway. (The stacked path keeps it: it costs one
        wider matmul, and the policy alone would round its head differently in the last bit.)
        """
        x = self.normalize(obs)
        if self._stacked:
            out = numpy_mlp_forward(self._np_stacked, x)
            head, value = out[:, :self._num_outputs], out[:, self._num_outputs]
        else:
            head = numpy_mlp_forward(self._np_policy, x)
            value = numpy_mlp_forward(self._np_value, x)[:, 0] if self.context.act_values else None
        if self._discrete:
            actions = categorical_sample_numpy(head, self._rng)
            if self._action_start:
                actions += self._action_start
        else:
            actions = diag_gaussian_sample_numpy(head, self._np_std, self._rng).reshape((-1,) + self._action_shape)
        return actions, {} if value is None else {"value": value.astype(np.float32)}

    # ------------------------------------------------------------------------------------------ update

    def update(self, view: View) -> dict[str, float]:
        """Epochs of clipped-surrogate minibatch steps on the view.

        Returns ``ppo_common.diagnostics``: the means over all minibatch steps of policy_loss, value_loss
        and entropy, approx_kl and clip_fraction over all rows seen, explained_variance of the update's
        starting values. An empty view returns {} and changes nothing.
        """
        n = len(view)
        if n == 0:
            return {}
        obs, actions, per_row, values, returns = self._prepare(view)
        bounds = ppo_common.minibatch_bounds(self.config, n).tolist()
        optimizer_step = self.optimizer.step
        # Diagnostics stay detached tensors until the end (one conversion for all steps, not three per step).
        losses: list[torch.Tensor] = []
        ratios: list[torch.Tensor] = []
        log_ratios: list[torch.Tensor] = []
        for permutation in self._epoch_permutations(n):
            # One gather per epoch; the minibatches are then contiguous slices (cheaper than indexing each).
            epoch_obs, epoch_actions, epoch_rows = obs[permutation], actions[permutation], per_row[permutation]
            for start, stop in zip(bounds[:-1], bounds[1:]):
                *step_losses, ratio, log_ratio = self._minibatch_step(
                    epoch_obs[start:stop], epoch_actions[start:stop], epoch_rows[start:stop], optimizer_step)
                losses += step_losses
                ratios.append(ratio)
                log_ratios.append(log_ratio)
        self._refresh_numpy_mirror()

        policy_loss, value_loss, entropy = torch.stack(losses).view(-1, 3).mean(0).tolist()
        ratio, log_ratio = torch.cat(ratios), torch.cat(log_ratios)
        approx_kl = ((ratio - 1) - log_ratio).mean().item()  # the low-variance k3 estimator, over all rows
        clip_fraction = ((ratio - 1).abs() > self._hp.clip).float().mean().item()
        return ppo_common.diagnostics(policy_loss, value_loss, entropy, approx_kl, clip_fraction, returns, values)

    def _prepare(self, view: View) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, np.ndarray, np.ndarray]:
        """Check the view, update the observation statistics, and evaluate the executed actions under the
        current parameters (the update's "old" policy): the rows every minibatch step reads."""
        n, cfg = len(view), self.config
        given = ppo_common.check_view("ppo-torch", view)
        actions = self._actions_tensor(view.actions, n)  # validated before anything changes
        if cfg["normalize_obs"]:
            self.obs_rms.update(np.asarray(view.obs).reshape(n, self._obs_dim))
        obs = to_tensor(self.normalize(view.obs))
        with torch.no_grad():
            old_log_prob, _ = self._log_prob_entropy(obs, actions)
            old_values = self._values(obs)
            next_values = self._values(to_tensor(self.normalize(view.next_obs)))
        values = to_numpy(old_values)
        advantages, returns = ppo_common.advantages_and_returns(view, cfg, values, to_numpy(next_values), given)
        per_row = torch.stack([old_log_prob, old_values, to_tensor(advantages), to_tensor(returns)], dim=1)
        return obs, actions, per_row, values, returns

    def _minibatch_step(self, mb_obs: torch.Tensor, mb_actions: torch.Tensor, mb_rows: torch.Tensor,
                        optimizer_step: Any) -> tuple[torch.Tensor, ...]:
        """The loss on one minibatch and one clipped Adam step; returns the detached losses, ratio, log ratio."""
        hp = self._hp
        # (mb, 1) columns throughout the step: no squeeze views in the graph
        mb_old_log_prob, mb_old_values, mb_adv, mb_returns = mb_rows.split(1, dim=1)
        if hp.minibatch_adv_norm:
            mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std(correction=0) + 1e-8)
        log_prob, entropy = self._log_prob_entropy(mb_obs, mb_actions, bool(hp.ent_coef), keepdim=True)
        log_ratio = (log_prob - mb_old_log_prob).clamp(-LOG_RATIO_BOUND, LOG_RATIO_BOUND)
        ratio = log_ratio.exp()
        neg_adv = -mb_adv
        policy_loss = torch.max(neg_adv * ratio, neg_adv * ratio.clamp(1 - hp.clip, 1 + hp.clip)).mean()

        new_values = self._values(mb_obs, keepdim=True)
        if hp.clip_vloss:
            clipped = mb_old_values + (new_values - mb_old_values).clamp(-hp.clip, hp.clip)
            value_loss = 0.5 * torch.max((new_values - mb_returns).square(), (clipped - mb_returns).square()).mean()
        else:
            value_loss = 0.5 * (new_values - mb_returns).square().mean()
        entropy = entropy.mean()
        loss = policy_loss + hp.vf_coef * value_loss
        if hp.ent_coef:  # with the default 0 the entropy stays out of the graph (~10% of a step)
            loss = loss - hp.ent_coef * entropy
        if not math.isfinite(loss.item()):
            raise ppo_common.loss_error("ppo-torch", self.context, self.config, loss.item(), policy_loss.item(),
                                        value_loss.item())

        for p in self._params:  # cheaper than optimizer.zero_grad on ~1 ms steps
            p.grad = None
        loss.backward()
        if hp.max_grad_norm > 0:  # clip_grad_norm_(params, max_grad_norm, foreach=True), the same ops
            clip_grad_norm([p.grad for p in self._params if p.grad is not None], hp.max_grad_norm)
        optimizer_step()  # Adam(fused=True).step(), the same fused Adam kernel
        return policy_loss.detach(), value_loss.detach(), entropy.detach(), ratio.detach(), log_ratio.detach()

    # ------------------------------------------------------------------------------------------ update_many

    @classmethod
    def update_many(cls, learners: Sequence["PPOTorch"], views: Sequence[View]) -> list[dict[str, float]]:
        """``update`` of every learner on its view, with stacked parameters: one batched step for all.

        L learners of ~30 minibatch steps each cost L x 30 torch steps of ~1 ms of per-op overhead in the
        loop; stacked, each op runs once for all learners (batched matmuls on (L, rows, features)). The
        trainer calls it for the K sub-policies of an iteration and for the masters of all groups.
        Each learner keeps its own parameters, Adam moments and step count (one fused Adam kernel over
        the learners' rows), statistics and minibatch generator; views of different sizes are padded
        and masked (masked means, no-op steps after a shorter plan). The result is each learner's
        ``update`` to float32 rounding (tests/test_ppo_torch.py). A learner whose loss becomes non-finite
        stops there (its earlier steps applied) while the others finish; then the error is raised.
        Learners of different architectures or hyperparameters take the loop; an empty view changes
        nothing.

        Masters are stacked only with masters whose minibatch plan has the same shape, and a master
        alone beside a copy of itself (whose results are dropped): padding and a one-slice stack both
        round differently, and a master's numbers must not depend on which other groups' masters share
        its process (the Ray engine's workers each update their own). Same-shape stacks give each
        learner the same bits whatever else is in them (tests/test_ppo_torch.py).
        """
        learners, out = list(learners), [{} for _ in views]
        todo = [i for i, v in enumerate(views) if len(v)]

        def key(lr: "PPOTorch") -> tuple:
            return (lr._hp, lr._discrete, lr.config["lr"], lr.config["adam_eps"], lr.config["epochs"],
                    tuple(tuple(p.shape) for p in lr._params))
        if not todo or len({key(learners[i]) for i in todo}) > 1:
            return [lr.update(v) for lr, v in zip(learners, views)]
        # checks, statistics, old policy; then each learner's minibatch plan from its own generator
        prepared = {i: learners[i]._prepare(views[i]) for i in todo}
        plans = {i: learners[i]._plan(len(views[i])) for i in todo}
        if learners[todo[0]].context.role == "master":
            stacks: dict[tuple, list[int]] = {}
            for i in todo:
                stacks.setdefault(plans[i][1].shape, []).append(i)
            parts = [idx * 2 if len(idx) == 1 else idx for idx in stacks.values()]
        else:
            parts = [todo]
        failure: tuple["PPOTorch", list[float]] | None = None
        for idx in parts:
            metrics, failed = PPOTorch._update_stacked([learners[i] for i in idx], [prepared[i] for i in idx],
                                                  [plans[i] for i in idx])
            for i, m in zip(idx, metrics):
                out[i] = m
            failure = failure or failed
        if failure is not None:
            lr, losses = failure
            raise ppo_common.loss_error("ppo-torch", lr.context, lr.config, *losses)
        return out

    def _plan(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """This learner's epochs of minibatches over n rows: (steps, size) row indices and their 0/1 mask."""
        bounds = ppo_common.minibatch_bounds(self.config, n)
        cuts = np.diff(bounds)
        which = np.repeat(np.arange(len(cuts)), cuts)
        position = np.arange(n) - np.repeat(bounds[:-1], cuts)
        perms = self._epoch_permutations(n)
        m = len(cuts)
        rows = np.zeros((len(perms) * m, int(cuts.max())), np.int64)
        mask = np.zeros(rows.shape, np.float32)
        for e, perm in enumerate(perms):
            rows[e * m + which, position] = perm.numpy()
            mask[e * m + which, position] = 1.0
        return rows, mask

    @staticmethod
    @torch.no_grad()
    def _update_stacked(group: list["PPOTorch"], prepared: list[tuple], plans: list[tuple[np.ndarray, np.ndarray]]
                        ) -> tuple[list[dict[str, float]], tuple["PPOTorch", list[float]] | None]:
        """The stacked update of ``update_many`` on these learners (one may appear twice: its second copy's
        results are dropped): each learner's metrics ({} for one that failed), and the first failure."""
        first, L = group[0], len(group)
        hp = first._hp
        width = max(p[0].shape[0] for p in prepared)

        def stack_rows(tensors: list[torch.Tensor]) -> torch.Tensor:
            out_t = tensors[0].new_zeros((L, width) + tuple(tensors[0].shape[1:]))
            for j, t in enumerate(tensors):
                out_t[j, :t.shape[0]] = t
            return out_t
        obs, actions, per_row = (stack_rows([p[c] for p in prepared]) for c in range(3))
        steps = max(r.shape[0] for r, _ in plans)
        size = max(r.shape[1] for r, _ in plans)
        rows = np.zeros((L, steps, size), np.int64)
        mask = np.zeros((L, steps, size), np.float32)
        for j, (r, m_) in enumerate(plans):
            rows[j, :r.shape[0], :r.shape[1]] = r
            mask[j, :r.shape[0], :r.shape[1]] = m_
        counts = mask.sum(axis=2)  # (L, steps): 0 for a padding step
        valid = counts > 0
        # step-major copies, so that each step reads contiguous rows; each step's per-row weight of its
        # learner's masked mean, d (mean) / d row, computed once for all steps (the same bits as per step)
        mask_steps = torch.from_numpy(np.ascontiguousarray(mask.transpose(1, 0, 2)))  # (steps, L, size)
        count_steps = torch.from_numpy(np.ascontiguousarray(counts.T)).clamp(min=1.0)  # (steps, L)
        weight_steps = mask_steps / count_steps.unsqueeze(2)

        # stacked parameters: one (L, ...) tensor per parameter. Learner j's rows of them are its own tensors in
        # the fused Adam call, as in its own optimizer. No autograd: _stacked_loss_and_grads writes the backward out.
        names = list(first.parameters())
        leaves = [torch.stack([lr._params[i].detach() for lr in group]) for i in range(len(names))]
        adam = [lr._adam_state() for lr in group]
        exp_avg = [torch.from_numpy(np.stack([a["exp_avg"][k] for a in adam]).astype(np.float32, copy=False))
                   for k in names]
        exp_avg_sq = [torch.from_numpy(np.stack([a["exp_avg_sq"][k] for a in adam]).astype(np.float32, copy=False))
                      for k in names]
        step_counts = [torch.tensor(float(a["step"])) for a in adam]
        depth = len(first._policy_layers)
        policy = [(leaves[2 * i], leaves[2 * i + 1]) for i in range(depth)]
        value = [(leaves[2 * (depth + i)], leaves[2 * (depth + i) + 1]) for i in range(depth)]
        log_std = None if first._discrete else leaves[4 * depth]
        beta1, beta2 = first.optimizer.betas
        lr_value, eps = float(first.config["lr"]), float(first.config["adam_eps"])
        rows_of = [[leaf[j] for leaf in leaves] for j in range(L)]
        avg_of = [[t[j] for t in exp_avg] for j in range(L)]
        sq_of = [[t[j] for t in exp_avg_sq] for j in range(L)]
        # the minibatches' rows as indices into the (L * width) stacked rows: one index_select per tensor
        flat_rows = torch.from_numpy(np.ascontiguousarray((rows + (np.arange(L) * width)[:, None, None])
                                                          .transpose(1, 0, 2)).reshape(steps, L * size))
        # the gradients land in these buffers every step, so the per-learner views that the clipping and
        # the fused Adam call take are made once, not ~50 small ops per step
        grads = [torch.empty_like(leaf) for leaf in leaves]
        grad_norms = [g.view(L, -1) for g in grads]
        coef = torch.empty(L)
        coef_views = [coef.view((L,) + (1,) * (g.dim() - 1)) for g in grads]
        grads_of = [[g[j] for g in grads] for j in range(L)]
        adam_lists: dict[tuple[int, ...], tuple[list, ...]] = {}

        def adam_args(active: tuple[int, ...]) -> tuple[list, ...]:
            if active not in adam_lists:
                adam_lists[active] = ([p for j in active for p in rows_of[j]], [g for j in active for g in grads_of[j]],
                                      [t for j in active for t in avg_of[j]], [t for j in active for t in sq_of[j]],
                                      [step_counts[j] for j in active for _ in range(len(leaves))],
                                      [step_counts[j] for j in active])
            return adam_lists[active]
        obs_rows, action_rows, per_rows = (t.reshape((L * width,) + tuple(t.shape[2:]))
                                           for t in (obs, actions, per_row))

        failed = [False] * L
        failure: tuple[PPOTorch, list[float]] | None = None
        record = torch.zeros((steps, 6, L))  # policy, value, entropy, kl sum, clipped rows, count
        valid_rows = valid.T.tolist()  # (steps, L) as lists: read once per step
        for s in range(steps):
            active = [j for j in range(L) if valid_rows[s][j] and not failed[j]]
            if not active:
                continue
            idx, m, count, weight = flat_rows[s], mask_steps[s], count_steps[s], weight_steps[s]
            mb_obs, mb_actions, mb_rows = (t.index_select(0, idx).view((L, size) + tuple(t.shape[1:]))
                                           for t in (obs_rows, action_rows, per_rows))
            old_log_prob, old_values, adv, returns = mb_rows.unbind(-1)
            mean = lambda x: (x * m).sum(1) / count  # noqa: E731  (each learner's mean over its real rows)
            if hp.minibatch_adv_norm:
                centred = adv - mean(adv).unsqueeze(1)
                adv = centred / (mean(centred.square()).sqrt().unsqueeze(1) + 1e-8)
            loss, policy_loss, value_loss, entropy, ratio, log_ratio = _stacked_loss_and_grads(
                policy, value, log_std, mb_obs, mb_actions, old_log_prob, old_values, adv, returns, m, count, hp,
                weight=weight, out=grads)[0]
            finite = torch.isfinite(loss).tolist()
            for j in list(active):
                if not finite[j]:
                    failed[j] = True
                    active.remove(j)
                    if failure is None:
                        failure = (group[j], [loss[j].item(), policy_loss[j].item(), value_loss[j].item()])
            if not active:
                continue
            if hp.max_grad_norm > 0:  # each learner's joint norm, as clip_grad_norm on its own parameters
                norms = torch.stack([torch.linalg.vector_norm(g, 2.0, dim=1) for g in grad_norms], 1)
                total = torch.linalg.vector_norm(norms, 2.0, dim=1)
                torch.clamp((total + 1e-6).reciprocal() * hp.max_grad_norm, max=1.0, out=coef)
                torch._foreach_mul_(grads, coef_views)
            params, grad_list, avgs, sqs, steps_per_tensor, steps_active = adam_args(tuple(active))
            torch._foreach_add_(steps_active, 1)
            torch._fused_adam_(params, grad_list, avgs, sqs, [], steps_per_tensor, amsgrad=False,
                               lr=lr_value, beta1=float(beta1), beta2=float(beta2), weight_decay=0.0, eps=eps,
                               maximize=False, grad_scale=None, found_inf=None)
            record[s] = torch.stack([policy_loss, value_loss, entropy, ((ratio - 1) - log_ratio).mul(m).sum(1),
                                     ((ratio - 1).abs() > hp.clip).float().mul(m).sum(1), m.sum(1)])
            if len(active) < L:
                for j in range(L):
                    if j not in active:
                        record[s, :, j] = 0.0
                        valid[j, s] = False

        stats = record.numpy().astype(np.float64)

        def row(tensors: list[torch.Tensor], j: int) -> dict[str, np.ndarray]:
            return {k: t.detach()[j].numpy().copy() for k, t in zip(names, tensors)}
        out: list[dict[str, float]] = []
        for j, lr in enumerate(group):
            if any(lr is x for x in group[:j]):  # a lone master's copy: its results are dropped
                continue
            lr.load_parameters(row(leaves, j))
            lr._load_adam_state(ppo_common.adam_state(int(step_counts[j].item()), row(exp_avg, j), row(exp_avg_sq, j)))
            if failed[j]:
                out.append({})
                continue
            pl, vl, ent, kl, clip_rows, n_rows = stats[valid[j], :, j].T
            values, returns = prepared[j][3], prepared[j][4]
            out.append(ppo_common.diagnostics(pl.mean(), vl.mean(), ent.mean(), kl.sum() / n_rows.sum(),
                                              clip_rows.sum() / n_rows.sum(), returns, values))
        return out, failure

    def _epoch_permutations(self, n: int) -> list[torch.Tensor]:
        """Each epoch's row order (a seam: tests/test_ppo_jax.py gives both backends the same orders)."""
        return [torch.randperm(n, generator=self._shuffle) for _ in range(int(self.config["epochs"]))]

    def _actions_tensor(self, actions: np.ndarray, n: int) -> torch.Tensor:
        rows = ppo_common.action_rows(actions, n, self.action_space)
        return torch.as_tensor(rows) if self._discrete else to_tensor(rows)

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

    def acting_state(self) -> dict[str, Any]:
        """What ``act`` reads: the parameters and the observation statistics (no Adam moments)."""
        return {"parameters": self.parameters(), "obs_rms": self.obs_rms.state()}

    def load_acting_state(self, state: Mapping[str, Any]) -> None:
        self.load_parameters(state["parameters"])
        self.obs_rms.load_state(state["obs_rms"])

    def use_acting_rng(self, rng: Any) -> Any:
        """Acting draws one uniform (Discrete) or one normal per action dimension (Box) per row."""
        own, self._rng = self._rng, rng
        return own

    def state(self) -> dict[str, Any]:
        """Parameters, Adam state (``ppo_common.adam_state``), observation statistics and both RNG states:
        an exact resume point."""
        return {"parameters": self.parameters(),
                "optimizer": self._adam_state(),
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
        self._load_adam_state(ppo_common.read_adam_state(state["optimizer"], self.parameters()))
        self.obs_rms.load_state(state["obs_rms"])
        self._rng.bit_generator.state = copy.deepcopy(dict(state["numpy_rng"]))
        if "torch_rng" in state:  # a ppo-jax state has none: the minibatch order continues from our own stream
            generator_state_from_numpy(self._shuffle, state["torch_rng"])

    def _adam_state(self) -> dict[str, Any]:
        """The Adam state (step count, moments by parameter name) in ``ppo_common``'s layout."""
        step, exp_avg, exp_avg_sq = self.optimizer.state()
        names = list(self.parameters())
        return ppo_common.adam_state(step, dict(zip(names, exp_avg)), dict(zip(names, exp_avg_sq)))

    def _load_adam_state(self, named: Mapping[str, Any]) -> None:
        names = list(self.parameters())
        self.optimizer.load_state(int(named["step"]), [named["exp_avg"][k] for k in names],
                                  [named["exp_avg_sq"][k] for k in names])
        self.optimizer.lr, self.optimizer.eps = float(self.config["lr"]), float(self.config["adam_eps"])


def _bmm_mlp(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor,
             inputs: list[torch.Tensor] | None = None) -> torch.Tensor:
    """``mlp_forward`` of L stacked MLPs at once: x (L, rows, in), weights (L, out, in), biases (L, out).
    ``inputs``: a list that receives each layer's input, for ``_bmm_mlp_backward``."""
    *hidden, (w_out, b_out) = layers
    for w, b in hidden:
        if inputs is not None:
            inputs.append(x)
        # tanh(a) = 2 sigmoid(2a) - 1, in place on 2a from the matmul itself: torch's float32 tanh takes
        # ~7 ns per element on the CPUs measured here, its sigmoid ~2 (the two differ by < 2e-7)
        x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2), beta=2.0, alpha=2.0)
        x = torch.sigmoid(x, out=x).mul_(2.0).sub_(1.0)
    if inputs is not None:
        inputs.append(x)
    return torch.baddbmm(b_out.unsqueeze(1), x, w_out.transpose(1, 2))


def _bmm_mlp_backward(layers: list[tuple[torch.Tensor, torch.Tensor]], inputs: list[torch.Tensor],
                      grad: torch.Tensor, out: list[torch.Tensor] | None = None) -> list[torch.Tensor]:
    """The gradients [w0, b0, w1, b1, ...] of a ``_bmm_mlp`` from ``grad``, d loss / d its output (L, rows, out);
    written into ``out`` (tensors of those shapes) where given."""
    out = [None] * (2 * len(layers)) if out is None else out
    grads: list[torch.Tensor] = [torch.empty(0)] * (2 * len(layers))
    for i in range(len(layers) - 1, -1, -1):
        grads[2 * i] = torch.bmm(grad.transpose(1, 2), inputs[i], out=out[2 * i])
        grads[2 * i + 1] = torch.sum(grad, 1, out=out[2 * i + 1])
        if i:  # inputs[i] is layer i-1's tanh output
            grad = torch.ops.aten.tanh_backward(torch.bmm(grad, layers[i][0]), inputs[i])
    return grads


def _stacked_loss_and_grads(policy: list[tuple[torch.Tensor, torch.Tensor]],
                            value: list[tuple[torch.Tensor, torch.Tensor]], log_std: torch.Tensor | None,
                            obs: torch.Tensor, actions: torch.Tensor, old_log_prob: torch.Tensor,
                            old_values: torch.Tensor, adv: torch.Tensor, returns: torch.Tensor, m: torch.Tensor,
                            count: torch.Tensor, hp: _Hyper, *, weight: torch.Tensor | None = None,
                            out: list[torch.Tensor] | None = None
                            ) -> tuple[tuple[torch.Tensor, ...], list[torch.Tensor]]:
    """The stacked minibatch loss of L learners and its gradients, written out instead of taken by autograd.

    The same loss as ``_minibatch_step`` (each learner's masked mean over its m rows), and what autograd's
    backward of it gives to float32 rounding (tests/test_ppo_torch.py): autograd's graph of ~40 nodes
    per step costs more than its arithmetic on these small tensors. Returns (loss, policy loss, value
    loss, entropy, ratio, log ratio), each per learner or per row, and the gradients in the order of
    the stacked leaves: policy layers' (w, b), value layers' (w, b), then log_std for a Gaussian.
    ``weight``: m / count, if the caller has it; ``out``: tensors of the gradients' shapes to write them into.
    """
    if weight is None:
        weight = m / count.unsqueeze(1)  # d (masked mean) / d row
    p_in: list[torch.Tensor] = []
    head = _bmm_mlp(policy, obs, p_in)
    if log_std is None:  # categorical_log_prob_entropy's ops, keeping log p and p for the backward
        log_p = torch.log_softmax(head, dim=-1)
        log_prob = log_p.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        p = log_p.exp()
        entropy_rows = -(p * log_p).sum(-1)
    else:
        log_prob, entropy_rows = diag_gaussian_log_prob_entropy(head, log_std.unsqueeze(1), actions)
        inv_std = torch.exp(-log_std).unsqueeze(1)
        z = (actions - head) * inv_std  # the backward's standardised actions
    diff = log_prob - old_log_prob
    log_ratio = diff.clamp(-LOG_RATIO_BOUND, LOG_RATIO_BOUND)
    ratio = log_ratio.exp()
    unclipped, clipped = -adv * ratio, -adv * ratio.clamp(1 - hp.clip, 1 + hp.clip)
    policy_loss = (torch.max(unclipped, clipped) * weight).sum(1)
    # d/d ratio of max(unclipped, clipped): -adv where the unclipped term is taken or the clamp is inactive
    # (there the two are equal, and torch.max's backward halves the gradient between them), else 0
    live = ((ratio >= 1 - hp.clip) & (ratio <= 1 + hp.clip)) | (unclipped > clipped)
    live &= (diff >= -LOG_RATIO_BOUND) & (diff <= LOG_RATIO_BOUND)
    d_log_prob = torch.where(live, -adv * ratio * weight, 0.0)  # d loss / d log_prob

    v_in: list[torch.Tensor] = []
    new_values = _bmm_mlp(value, obs, v_in).squeeze(-1)
    errors = (new_values - returns).square()
    if hp.clip_vloss:
        delta = new_values - old_values
        clipped_errors = (old_values + delta.clamp(-hp.clip, hp.clip) - returns).square()
        value_live = ((delta >= -hp.clip) & (delta <= hp.clip)) | (errors > clipped_errors)
        errors = torch.max(errors, clipped_errors)
        d_values = torch.where(value_live, (new_values - returns) * weight * hp.vf_coef, 0.0)
    else:
        d_values = (new_values - returns) * weight * hp.vf_coef  # d (vf_coef * 0.5 * mean(e^2)) / d v
    value_loss = 0.5 * (errors * weight).sum(1)
    entropy = (entropy_rows * weight).sum(1)
    loss = policy_loss + hp.vf_coef * value_loss
    if hp.ent_coef:
        loss = loss - hp.ent_coef * entropy

    grad_log_std = None
    if log_std is None:  # d log π(a) / d logits = onehot(a) - p;  d (-c H) / d logits = c p (log p + H)
        grad_head = torch.zeros_like(head).scatter_(-1, actions.unsqueeze(-1), 1.0).sub_(p)
        grad_head.mul_(d_log_prob.unsqueeze(-1))
        if hp.ent_coef:
            grad_head += (hp.ent_coef * weight).unsqueeze(-1) * p * (log_p + entropy_rows.unsqueeze(-1))
    else:  # d log π(a) / d mean = z / std;  d / d log_std = z^2 - 1;  d (-c H) / d log_std = -c
        grad_head = z * inv_std * d_log_prob.unsqueeze(-1)
        grad_log_std = ((z.square() - 1) * d_log_prob.unsqueeze(-1)).sum(1)
        if hp.ent_coef:
            grad_log_std = grad_log_std - hp.ent_coef * weight.sum(1, keepdim=True)
    n_policy = 2 * len(policy)
    p_out, v_out = (None, None) if out is None else (out[:n_policy], out[n_policy:])
    grads = _bmm_mlp_backward(policy, p_in, grad_head, p_out)
    grads += _bmm_mlp_backward(value, v_in, d_values.unsqueeze(-1), v_out)
    if grad_log_std is not None:
        if out is not None:
            grad_log_std = out[-1].copy_(grad_log_std)
        grads.append(grad_log_std)
    return (loss, policy_loss, value_loss, entropy, ratio, log_ratio), grads


class _Hyper(NamedTuple):
    """The loss's hyperparameters, read from the config once (a minibatch step takes about a millisecond)."""

    clip: float
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    clip_vloss: bool
    minibatch_adv_norm: bool
