"""PPO in JAX (clipped surrogate, GAE, clipped value loss) for either level: the ppo-torch algorithm.

The same config keys, defaults and semantics as ``ppo-torch``: both take their options, config and view
checks, advantages, minibatch plan, diagnostics and Adam state layout from learners/ppo_common.py, and
keep only their loss and optimizer step (nothing is imported from ppo_torch, so this learner works
without torch). The same parameter names and layouts
(``policy.0.weight`` of shape (out, in), ..., ``log_std`` for Box), so parameters and checkpoints move
between the two. From the same parameters, batch and minibatch order both give the same update to
float32 rounding (tests/test_ppo_jax.py).

What is jitted, and why the rest is not:
- the whole update (all epochs and minibatches: a ``lax.scan`` of clip + Adam steps) is one call;
- the pre-update pass (log-probs of the executed actions, values, next values) is one call;
- acting is a numpy forward of the same weights, as in ppo-torch: on a handful of envs per step it is
  faster than dispatching a jitted call (measured: benchmarks/ppo_update.py; the crossover is at
  128-256 rows), and unlike XLA's padded buckets it gives a row the same result to the bit whatever
  the other rows of its batch (``pad_rows``), which the engines' same results for any layout need;
- GAE runs on the host with the reference ``mlsh_core.gae`` (microseconds next to the update), and the
  rollout stays numpy (pymunk and MuJoCo cannot run under jit).

A view's size changes every iteration (a sub-policy sees the rows where it was active). jit compiles
once per shape, so every array is padded to a size of ``bucket`` (by default eight sizes per octave,
<= 12.5% padding; for the update, whose compile takes seconds, two per octave, <= 50%) and the padding
is masked out: the masked means equal ppo-torch's means over the real rows. The minibatch partition
is ppo-torch's exactly: each epoch's permutation split into round(n / minibatch_size) (or
num_minibatches) near-equal contiguous chunks at ``np.linspace`` bounds. The jitted functions
live at module level with the hyperparameters as a static argument, so the many short-lived masters
(one per task) share one compiled update.

Randomness: nothing random runs under jit, so every stream is a numpy Generator seeded from the
learner's seed (initial weights, acting samples, minibatch permutations), ppo-torch's derivation;
the acting and permutation streams are in ``state()``. Acting draws exactly what ppo-torch draws.
"""
from __future__ import annotations

import copy
import functools
from typing import Any, Mapping, NamedTuple, Sequence

import gymnasium as gym
import numpy as np

from mlsh_backends.common import policy_head_gain
from mlsh_backends.jax import (RunningMeanStd, adam_state_from_numpy, adam_state_to_numpy, bucket,
                          categorical_log_prob_entropy, categorical_sample_numpy, configure_threads, derive_seeds,
                          diag_gaussian_log_prob_entropy, diag_gaussian_sample_numpy, init_optimizer_state,
                          make_optimizer, mlp_apply, mlp_init, numpy_layers, numpy_mlp_forward, params_from_numpy,
                          params_to_numpy, stack_mlps_numpy)
from mlsh_backends.jax.executables import DiskCachedJit
from mlsh_core.learner import Learner, LearnerContext, LearnerSpec
from mlsh_core.views import View
from mlsh_learners import ppo_common

import jax  # noqa: E402  (after backends.jax, which picks the CPU platform unless the user chose one)
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

_STACKED_MAX_ROWS = 16  # up to here the stacked policy+value numpy forward is fastest (as in ppo-torch)
LOG_RATIO_BOUND = 20.0  # as ppo-torch's: exp of a larger log ratio overflows float32 (a replaced master choice)
# An update compiles in seconds, an act call in a fraction: the update pads to a coarse grid (<= 50% padding,
# two shapes per octave of view size; on Moving Bandits the 8-per-octave grid spent 3/4 of the time compiling).
_UPDATE_PER_OCTAVE = 2


class _Static(NamedTuple):
    """The hyperparameters the jitted functions are specialised on (hashable: a static argument)."""

    discrete: bool
    depth: int  # linear layers per network
    clip: float
    vf_coef: float
    ent_coef: float
    clip_vloss: bool
    minibatch_adv_norm: bool
    lr: float
    adam_eps: float
    max_grad_norm: float


# ---------------------------------------------------------------------------------------------- jitted functions

def _heads(params: dict, obs: jax.Array, hp: _Static) -> tuple[jax.Array, jax.Array]:
    return mlp_apply(params, "policy", hp.depth, obs), mlp_apply(params, "value", hp.depth, obs)[:, 0]


def _log_prob_entropy(params: dict, head: jax.Array, actions: jax.Array, hp: _Static) -> tuple[jax.Array, jax.Array]:
    if hp.discrete:
        return categorical_log_prob_entropy(head, actions)
    return diag_gaussian_log_prob_entropy(head, params["log_std"], actions)


@functools.partial(jax.jit, static_argnames="hp")
def _act_forward(params: dict, obs: jax.Array, hp: _Static) -> tuple[jax.Array, jax.Array]:
    """The jitted forward that acting does not use (see the module's docstring); benchmarks/ppo_update.py
    times it against the numpy one."""
    return _heads(params, obs, hp)


@functools.partial(jax.jit, static_argnames="hp")
def _evaluate(params: dict, obs: jax.Array, actions: jax.Array, next_obs: jax.Array, hp: _Static
              ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """log π(executed action), V(obs), V(next_obs) under the current parameters: the update's "old" policy."""
    head, values = _heads(params, obs, hp)
    log_prob, _ = _log_prob_entropy(params, head, actions, hp)
    return log_prob, values, mlp_apply(params, "value", hp.depth, next_obs)[:, 0]


@functools.partial(jax.jit, static_argnames="hp")
def _update(params: dict, opt_state: Any, data: dict, rows: jax.Array, mask: jax.Array, hp: _Static):
    """All epochs and minibatches: one scan step per minibatch (``rows``/``mask`` of shape (steps, size)).

    A step whose mask is empty (padding) changes nothing. A non-finite loss stops the updates there
    (that step and all later ones change nothing) and is reported, as ppo-torch raises at that step.
    """
    optimizer = make_optimizer(hp.lr, hp.adam_eps, hp.max_grad_norm)

    def loss_fn(p, mb, m, count):
        head, new_values = _heads(p, mb["obs"], hp)
        log_prob, entropy = _log_prob_entropy(p, head, mb["actions"], hp)
        mean = lambda x: (x * m).sum() / count  # noqa: E731  (the mean over the real rows)
        adv = mb["advantages"]
        if hp.minibatch_adv_norm:
            centred = adv - mean(adv)
            adv = centred / (jnp.sqrt(mean(jnp.square(centred))) + 1e-8)
        log_ratio = jnp.clip(log_prob - mb["old_log_prob"], -LOG_RATIO_BOUND, LOG_RATIO_BOUND)
        ratio = jnp.exp(log_ratio)
        policy_loss = mean(jnp.maximum(-adv * ratio, -adv * jnp.clip(ratio, 1 - hp.clip, 1 + hp.clip)))
        errors = jnp.square(new_values - mb["returns"])
        if hp.clip_vloss:
            clipped = mb["old_values"] + jnp.clip(new_values - mb["old_values"], -hp.clip, hp.clip)
            errors = jnp.maximum(errors, jnp.square(clipped - mb["returns"]))
        value_loss = 0.5 * mean(errors)
        entropy = mean(entropy)
        loss = policy_loss + hp.vf_coef * value_loss
        if hp.ent_coef:
            loss = loss - hp.ent_coef * entropy
        kl_sum = (((ratio - 1) - log_ratio) * m).sum()  # the k3 estimator, summed over the real rows
        clipped_rows = ((jnp.abs(ratio - 1) > hp.clip) * m).sum()
        return loss, (policy_loss, value_loss, entropy, kl_sum, clipped_rows)

    def step(carry, xs):
        p, s, failed = carry
        idx, m = xs
        count = m.sum()
        valid = count > 0
        mb = jax.tree.map(lambda a: a[idx], data)
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, mb, m, jnp.maximum(count, 1.0))
        updates, s_new = optimizer.update(grads, s, p)
        finite = jnp.isfinite(loss)
        apply = valid & finite & ~failed
        keep = lambda new, old: jnp.where(apply, new, old)  # noqa: E731
        p, s = jax.tree.map(keep, optax.apply_updates(p, updates), p), jax.tree.map(keep, s_new, s)
        bad = valid & ~finite & ~failed
        return (p, s, failed | bad), (jnp.stack([loss, *aux, count]), valid & ~failed, bad)

    (params, opt_state, _), outs = jax.lax.scan(step, (params, opt_state, jnp.asarray(False)), (rows, mask))
    return params, opt_state, outs


# Several learners of the same architecture and hyperparameters in one call: the same functions mapped
# over a leading learner axis (each learner's own parameters, Adam state, data and minibatch rows).
@functools.partial(jax.jit, static_argnames="hp")
def _evaluate_many(params: dict, obs: jax.Array, actions: jax.Array, next_obs: jax.Array, hp: _Static):
    return jax.vmap(functools.partial(_evaluate, hp=hp))(params, obs, actions, next_obs)


@functools.partial(jax.jit, static_argnames="hp")
def _update_many(params: dict, opt_state: Any, data: dict, rows: jax.Array, mask: jax.Array, hp: _Static):
    return jax.vmap(functools.partial(_update, hp=hp))(params, opt_state, data, rows, mask)


# What ``update`` and ``log_prob_value`` call: the same functions, their compiled executables kept on disk
# (a run meets a dozen padded shapes, and tracing one costs more than loading its executable).
_evaluate_cached, _update_cached = DiskCachedJit(_evaluate), DiskCachedJit(_update)


def _pad(x: np.ndarray, size: int) -> np.ndarray:
    """Rows padded with zeros to ``size`` (zeros stay finite through every function here)."""
    if x.shape[0] == size:
        return x
    out = np.zeros((size,) + x.shape[1:], dtype=x.dtype)
    out[:x.shape[0]] = x
    return out


def _pad_2d(x: np.ndarray, rows: int, cols: int) -> np.ndarray:
    out = np.zeros((rows, cols), dtype=x.dtype)
    out[:x.shape[0], :x.shape[1]] = x
    return out


def _stack(trees: Sequence[Any]) -> Any:
    """Pytrees of the same structure stacked on a new leading (learner) axis."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


class _Prepared(NamedTuple):
    """A view's rows as an update reads them (checked, normalised), before the padding."""

    n: int
    given: bool  # the view brings its own advantages and returns
    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray


# ---------------------------------------------------------------------------------------------- the learner

class PPOJax(Learner):
    """PPO with separate policy and value MLPs; categorical (Discrete) or diagonal Gaussian (Box) policy."""

    spec = LearnerSpec(name="ppo-jax", roles=("master", "sub"), action_spaces=(gym.spaces.Discrete, gym.spaces.Box),
                       description="PPO (clip, GAE, value clipping), JAX: jitted update and batched act",
                       act_extras=("value",), view_extras=("advantages",), act_reads_training=False,
                       option_help={**ppo_common.OPTION_HELP,
                                    "num_threads": "1: single-threaded XLA CPU kernels (only before the first jax "
                                                   "computation in the process); other values leave XLA as it is"},
                       option_ranges=ppo_common.OPTION_RANGES, diagnostics=ppo_common.DIAGNOSTICS)

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        """ppo-torch's options and defaults, with the same meaning (``ppo_common``), except ``num_threads``:
        1 (the default) asks XLA for single-threaded CPU kernels, which XLA can only take before its CPU
        backend starts (the first jax computation in the process); any other value, or a later learner,
        leaves XLA's threading as it is (``mlsh_backends.jax.configure_threads``).
        """
        return ppo_common.default_config(role)

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, context: LearnerContext,
                 config: Mapping[str, Any], seed: int) -> None:
        super().__init__(observation_space, action_space, context, config, seed)
        cfg = self.config
        ppo_common.check_config("ppo-jax", cfg, observation_space, action_space)
        configure_threads(int(cfg["num_threads"]))
        init_seed, act_seed, shuffle_seed = derive_seeds(seed, 3)

        self._obs_dim = int(np.prod(observation_space.shape))
        self._discrete = isinstance(action_space, gym.spaces.Discrete)
        if self._discrete:
            self._action_start = int(action_space.start)
            self._num_outputs = int(action_space.n)
        else:
            self._action_shape = tuple(action_space.shape)
            self._num_outputs = int(np.prod(self._action_shape))
        hidden = [int(h) for h in cfg["hidden_sizes"]]
        self._hp = _Static(discrete=self._discrete, depth=len(hidden) + 1, clip=float(cfg["clip_coef"]),
                           vf_coef=float(cfg["vf_coef"]), ent_coef=float(cfg["ent_coef"]),
                           clip_vloss=bool(cfg["clip_vloss"]), minibatch_adv_norm=cfg["adv_norm"] == "minibatch",
                           lr=float(cfg["lr"]), adam_eps=float(cfg["adam_eps"]),
                           max_grad_norm=float(cfg["max_grad_norm"]))

        init = np.random.default_rng(init_seed)
        params = {**mlp_init(init, [self._obs_dim, *hidden, self._num_outputs], "policy",
                             out_gain=policy_head_gain(cfg["policy_init_gain"], context.role, action_space)),
                  **mlp_init(init, [self._obs_dim, *hidden, 1], "value", out_gain=1.0)}
        if not self._discrete:
            params["log_std"] = np.full(self._num_outputs, float(cfg["init_log_std"]), np.float32)
        self._names = list(params)  # ppo-torch's parameter order (its optimizer's param indices)
        self._optimizer = make_optimizer(self._hp.lr, self._hp.adam_eps, self._hp.max_grad_norm)
        self._set_params(params)
        self._opt_state = init_optimizer_state(self._optimizer, self._params)

        self.obs_rms = RunningMeanStd((self._obs_dim,))
        self._rng = np.random.default_rng(act_seed)  # acting samples
        # the acting path by the most rows a call can have, not by each call's rows (see forward)
        self._stacked = int(context.num_envs) <= _STACKED_MAX_ROWS
        self._shuffle = np.random.default_rng(shuffle_seed)  # minibatch permutations

    def _set_params(self, params: Mapping[str, Any]) -> None:
        """Adopt new parameters (numpy or jax) and refresh the numpy mirror that small-batch acting uses.

        numpy arrays (this learner's own copies: a fresh init, ``params_from_numpy``) are kept as they are:
        the jitted update takes them as well, and converting each one here cost more than a fresh master's
        other work (a run makes hundreds)."""
        self._params = {k: params[k] for k in self._names}
        host = {k: np.asarray(v) for k, v in self._params.items()}
        depth = self._hp.depth
        self._np_policy, self._np_value = numpy_layers(host, "policy", depth), numpy_layers(host, "value", depth)
        self._np_stacked = stack_mlps_numpy(self._np_policy, self._np_value)
        self._np_std = None if self._discrete else np.exp(host["log_std"]).astype(np.float32)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Observations as the networks see them: flat float32, normalised and clipped if configured."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self._obs_dim)
        return self.obs_rms.normalize(x, float(self.config["obs_clip"])) if self.config["normalize_obs"] else x

    # ------------------------------------------------------------------------------------------ act

    def forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Policy head (logits or mean) and value of normalised observations.

        The stacked policy+value forward or the two apart, fixed per learner by the most rows a call can
        have (``context.num_envs``), not by this call's rows: the two round differently in the last bit,
        and a row's result must not depend on the other rows of its batch (the engines give the same run
        for any layout of the groups).
        """
        if self._stacked:
            out = numpy_mlp_forward(self._np_stacked, obs)
            return out[:, :self._num_outputs], out[:, self._num_outputs]
        return numpy_mlp_forward(self._np_policy, obs), numpy_mlp_forward(self._np_value, obs)[:, 0]

    def _act_forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``forward`` for acting: on the unstacked path without the value when the core does not read
        it (``context.act_values``); the update recomputes values anyway."""
        if self._stacked or self.context.act_values:
            return self.forward(obs)
        return numpy_mlp_forward(self._np_policy, obs), None

    def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Sample from the policy (also when not training: sub-policies stay stochastic in warmup).

        Actions are int64 for Discrete, float32 and unclipped for Box; extras hold V(obs) (left out as in
        ``_act_forward``). The draws from the learner's numpy Generator are ppo-torch's, so both give
        the same actions from the same parameters and RNG state.
        """
        head, value = self._act_forward(self.normalize(obs))
        if self._discrete:
            actions = categorical_sample_numpy(head, self._rng)
            if self._action_start:
                actions += self._action_start
        else:
            actions = diag_gaussian_sample_numpy(head, self._np_std, self._rng).reshape((-1,) + self._action_shape)
        return actions, {} if value is None else {"value": np.asarray(value, dtype=np.float32)}

    def log_prob_value(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """log π(actions | obs) and V(obs) under the current parameters (raw observations, as ``act`` takes)."""
        n = np.asarray(obs).reshape(-1, self._obs_dim).shape[0]
        x, a, size = self.normalize(obs), self._actions_array(actions, n), bucket(n, _UPDATE_PER_OCTAVE)
        log_prob, values, _ = _evaluate_cached(self._params, _pad(x, size), _pad(a, size), _pad(x, size),
                                               hp=self._hp)
        return np.asarray(log_prob)[:n], np.asarray(values)[:n]

    # ------------------------------------------------------------------------------------------ update

    def update(self, view: View) -> dict[str, float]:
        """Epochs of clipped-surrogate minibatch steps on the view, as ppo-torch's ``update``.

        Returns the means over all minibatch steps of policy_loss, value_loss and entropy; approx_kl and
        clip_fraction over all rows seen; explained_variance of the update's starting values (NaN when the
        returns are constant). An empty view returns {} and changes nothing.
        """
        n = len(view)
        if n == 0:
            return {}
        cfg, b = self.config, self._prepare(view)
        size = bucket(n, _UPDATE_PER_OCTAVE)
        obs, padded_actions = _pad(b.obs, size), _pad(b.actions, size)
        old_log_prob, old_values, next_values = _evaluate_cached(self._params, obs, padded_actions,
                                                                 _pad(b.next_obs, size), hp=self._hp)
        values = np.asarray(old_values)[:n]
        advantages, returns = ppo_common.advantages_and_returns(view, cfg, values, np.asarray(next_values)[:n],
                                                                b.given)

        rows, mask = self._minibatch_rows(n)
        data = {"obs": obs, "actions": padded_actions, "old_log_prob": old_log_prob, "old_values": old_values,
                "advantages": _pad(advantages, size), "returns": _pad(returns, size)}
        params, opt_state, (stats, valid, bad) = _update_cached(self._params, self._opt_state, data, rows, mask,
                                                                hp=self._hp)
        self._opt_state = opt_state
        self._set_params(params)
        stats, valid, bad = np.asarray(stats, dtype=np.float64), np.asarray(valid), np.asarray(bad)
        if bad.any():
            raise ppo_common.loss_error("ppo-jax", self.context, cfg, *stats[int(np.argmax(bad)), :3])
        return self._diagnostics(stats, valid, returns, values)

    def _prepare(self, view: View) -> "_Prepared":
        """Check the view (before anything changes), update the observation statistics, normalise its rows."""
        n = len(view)
        given = ppo_common.check_view("ppo-jax", view)
        actions = self._actions_array(view.actions, n)
        if self.config["normalize_obs"]:
            self.obs_rms.update(np.asarray(view.obs).reshape(n, self._obs_dim))
        return _Prepared(n, given, self.normalize(view.obs), actions, self.normalize(view.next_obs))

    @staticmethod
    def _diagnostics(stats: np.ndarray, valid: np.ndarray, returns: np.ndarray, values: np.ndarray
                     ) -> dict[str, float]:
        _, policy_loss, value_loss, entropy, kl_sum, clipped, count = stats[valid].T
        return ppo_common.diagnostics(policy_loss.mean(), value_loss.mean(), entropy.mean(), kl_sum.sum() / count.sum(),
                                      clipped.sum() / count.sum(), returns, values)

    @classmethod
    def update_many(cls, learners: Sequence["PPOJax"], views: Sequence[View]) -> list[dict[str, float]]:
        """``update`` of every learner on its view: on an accelerator one vmapped call (``update_vmapped``),
        on the CPU the loop.

        On the CPU each jitted update is already one call whose time is arithmetic (~13 ms for a master
        here), so there is no per-call overhead to save, and the vmapped call measured 0.6-0.8x of the
        loop (benchmarks/update_many.py: batched gathers, padding to the largest view). On a GPU one
        launch for all learners instead of one each is the point of it.
        """
        if jax.default_backend() == "cpu":
            return [lr.update(v) for lr, v in zip(learners, views)]
        return cls.update_vmapped(learners, views)

    @classmethod
    def update_vmapped(cls, learners: Sequence["PPOJax"], views: Sequence[View]) -> list[dict[str, float]]:
        """``update`` of every learner on its view, as one jitted call mapped over the learners (``jax.vmap``).

        Each learner keeps its own parameters, Adam state, statistics and minibatch RNG; the views are
        padded to one size (masked rows, and masked no-op steps after a shorter plan), so every learner
        gets the update ``update`` would give it, to float32 rounding (tests/test_ppo_jax.py). Learners
        of different architectures or hyperparameters, and empty views, take the loop.
        """
        learners, out = list(learners), [{} for _ in views]
        todo = [i for i, v in enumerate(views) if len(v)]
        arch = {(lr._hp, lr._obs_dim, tuple(v.shape for v in lr._params.values())) for lr in learners}
        if len(todo) < 2 or len(arch) > 1:
            return [lr.update(v) for lr, v in zip(learners, views)]
        batch = [learners[i]._prepare(views[i]) for i in todo]  # checks, statistics, normalised rows
        size = bucket(max(b.n for b in batch), _UPDATE_PER_OCTAVE)
        hp = learners[todo[0]]._hp
        params = _stack([learners[i]._params for i in todo])
        old_log_prob, old_values, next_values = _evaluate_many(
            params, np.stack([_pad(b.obs, size) for b in batch]), np.stack([_pad(b.actions, size) for b in batch]),
            np.stack([_pad(b.next_obs, size) for b in batch]), hp)
        old_values_host, next_values_host = np.asarray(old_values), np.asarray(next_values)
        data = {"obs": [], "actions": [], "advantages": [], "returns": []}
        plans, results = [], []
        for j, (i, b) in enumerate(zip(todo, batch)):
            values = old_values_host[j, :b.n]
            advantages, returns = ppo_common.advantages_and_returns(views[i], learners[i].config, values,
                                                                    next_values_host[j, :b.n], b.given)
            results.append((returns, values))
            for key, value in (("obs", b.obs), ("actions", b.actions), ("advantages", advantages),
                               ("returns", returns)):
                data[key].append(_pad(value, size))
            plans.append(learners[i]._minibatch_rows(b.n))
        steps, width = max(r.shape[0] for r, _ in plans), max(r.shape[1] for r, _ in plans)
        rows = np.stack([_pad_2d(r, steps, width) for r, _ in plans])
        mask = np.stack([_pad_2d(m, steps, width) for _, m in plans])
        stacked = {k: np.stack(v) for k, v in data.items()}
        stacked.update(old_log_prob=old_log_prob, old_values=old_values)
        opt_state = _stack([learners[i]._opt_state for i in todo])
        params, opt_state, (stats, valid, bad) = _update_many(params, opt_state, stacked, rows, mask, hp)
        params, opt_state = jax.tree.map(np.asarray, params), jax.tree.map(np.asarray, opt_state)
        stats, valid, bad = np.asarray(stats, dtype=np.float64), np.asarray(valid), np.asarray(bad)
        failed = None
        for j, i in enumerate(todo):
            learner = learners[i]
            learner._opt_state = jax.tree.map(lambda x: jnp.asarray(x[j]), opt_state)
            learner._set_params({k: v[j] for k, v in params.items()})
            if bad[j].any():
                failed = failed or (learner, stats[j, int(np.argmax(bad[j])), :3])
                continue
            out[i] = learner._diagnostics(stats[j], valid[j], *results[j])
        if failed is not None:
            learner, losses = failed
            raise ppo_common.loss_error("ppo-jax", learner.context, learner.config, *losses)
        return out

    def _epoch_permutations(self, n: int) -> list[np.ndarray]:
        """Each epoch's row order (a seam: the equality test gives both backends the same orders)."""
        return [self._shuffle.permutation(n) for _ in range(int(self.config["epochs"]))]

    def _minibatch_rows(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(steps, size) row indices and masks: ppo-torch's partition, padded to bucketed shapes.

        Each epoch's permutation is cut at ``np.linspace(0, n, m + 1).round()`` into m chunks; a chunk
        fills the front of its row (mask 1), the rest of the row and any padding step have mask 0. The
        step count is padded only when it depends on n (``minibatch_size`` > 0).
        """
        bounds = ppo_common.minibatch_bounds(self.config, n)
        m = len(bounds) - 1
        sizes = np.diff(bounds)
        steps = bucket(m, _UPDATE_PER_OCTAVE) if int(self.config["minibatch_size"]) > 0 else m
        which, position = np.repeat(np.arange(m), sizes), np.arange(n) - np.repeat(bounds[:-1], sizes)
        permutations = self._epoch_permutations(n)
        rows = np.zeros((len(permutations), steps, bucket(int(sizes.max()), _UPDATE_PER_OCTAVE)), np.int32)
        mask = np.zeros(rows.shape, np.float32)
        for epoch, permutation in enumerate(permutations):
            rows[epoch, which, position] = np.asarray(permutation)
            mask[epoch, which, position] = 1.0
        return rows.reshape(-1, rows.shape[-1]), mask.reshape(-1, rows.shape[-1])

    def _actions_array(self, actions: np.ndarray, n: int) -> np.ndarray:
        rows = ppo_common.action_rows(actions, n, self.action_space)
        return rows.astype(np.int32) if self._discrete else rows

    # ------------------------------------------------------------------------------------------ state

    def parameters(self) -> dict[str, np.ndarray]:
        """``policy.*`` and ``value.*`` weights (and ``log_std`` for Box): ppo-torch's names, shapes and order."""
        return params_to_numpy(self._params)

    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        """Set the weights (optimizer moments and statistics stay, as the original's master reset did)."""
        self._set_params(params_from_numpy(self._params, params))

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
                "optimizer": ppo_common.adam_state(**adam_state_to_numpy(self._opt_state)),
                "obs_rms": self.obs_rms.state(),
                "numpy_rng": copy.deepcopy(self._rng.bit_generator.state),
                "shuffle_rng": copy.deepcopy(self._shuffle.bit_generator.state)}

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Restore what ``state()`` returned, or a ppo-torch learner's state of the same architecture.

        From a ppo-torch state: parameters, Adam moments and step, observation statistics and the acting
        RNG carry over; the minibatch permutations continue from this learner's own stream (a torch
        generator has no numpy equivalent). Adam's lr and eps always come from this learner's config.
        """
        self.load_parameters(state["parameters"])
        named = ppo_common.read_adam_state(state["optimizer"], self.parameters())
        self._opt_state = adam_state_from_numpy(init_optimizer_state(self._optimizer, self._params), named)
        self.obs_rms.load_state(state["obs_rms"])
        self._rng.bit_generator.state = copy.deepcopy(dict(state["numpy_rng"]))
        if "shuffle_rng" in state:
            self._shuffle.bit_generator.state = copy.deepcopy(dict(state["shuffle_rng"]))

