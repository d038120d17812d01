"""Evolution strategies (Salimans et al. 2017, OpenAI style) for sub-policies, in numpy only.

No gradient passes between the levels of MLSH, so a sub-policy can be trained without any gradient
at all. Reads top to bottom: config, policy (a numpy MLP on a flat parameter vector), population,
act, update (fitness -> centred ranks -> antithetic gradient estimate -> Adam on the mean with weight
decay), state.

How the population maps onto the rollout: the context says how many env ids may call ``act``
(G*E for a sub-policy). Env id ``e`` acts with member ``m = e // envs_per_member`` (default 1:
every env its own member), ``(pair = m // 2, sign = +1 if m is even else -1)``, i.e. with parameters
``mean + sign * noise_std * eps[pair]``. Env ids of a group are
consecutive, so with an even E both members of a pair run in the same group, on the same task and
under the same master: the difference of their fitnesses cancels how easy that task is. Rows acted
with ``training=False`` (groups in their warmup, evaluation) use the mean: that experience never
reaches ``update``. A generation lasts one iteration: ``update`` scores it and draws the next.

Which pairs are scored: only pairs whose two members both appear in the view. A member is missing
when its group was in warmup (staggered groups: how many env ids train varies between iterations)
or when its master never chose this sub-policy in that env; a pair without its partner carries no
antithetic difference and is dropped.

Fitness (``fitness`` option): ``"segment"`` (default), the mean reward per step over the steps
where this sub-policy was active in that env, i.e. the return of its segments normalised by how long
it was in control; or ``"episode"``, the env's whole return over the rollout (``extras
["env_return"]``, one episode at the paper's Four Rooms and Moving Bandits settings), whatever the
other sub-policies did. The segment fitness is this sub-policy's own credit: the episode return also
moves with the other K-1 sub-policies' perturbations in the same env and with how often the master
picked each, noise that the antithetic difference does not cancel. Measured on uniform-goal Four Rooms
(``four_rooms_uniform``) in benchmarks/four_rooms_hierarchy.py (``--es-fitness episode``): 2.92 (segment)
vs 1.86 (episode) at 5M steps, one seed.

What this learner does not achieve on uniform-goal Four Rooms (measured, see ``default_config``): meta-training
adds little. After 5M steps a DQN master on the ES φ scores 2.92 (oracle 46.4), clearly above a random
master on the same φ (0.71), but a DQN master on φ at its initialisation (random deterministic tabular
sub-policies) already scores 2.05, and a flat PPO policy from scratch scores 17.8. The reward is one
cell out of 104 and a generation scores each member on one 100-step episode: nearly all fitnesses
are 0 and tie. A ppo-torch/ppo-torch hierarchy at the same budget scored 3.78, also far below flat PPO.
"""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from mlsh_backends.common import pad_rows
from mlsh_core.learner import Learner, LearnerContext, LearnerSpec, Range
from mlsh_core.views import View

FITNESS_MODES = ("segment", "episode")


class ES(Learner):
    """Antithetic Gaussian ES with centred-rank fitness shaping and Adam on the mean; deterministic policy."""

    spec = LearnerSpec(name="es", roles=("sub",), action_spaces=(gym.spaces.Discrete, gym.spaces.Box),
                       description="evolution strategies (antithetic, centred ranks, Adam), numpy only",
                       view_extras=("env_return",),  # fitness="episode" scores members by it
                       option_help={
                           "lr": "Adam step size on the mean parameters",
                           "noise_std": "sigma of the antithetic Gaussian perturbations",
                           "weight_decay": "L2 decay of the mean parameters per update",
                           "hidden_sizes": "hidden layer widths (tanh); [] is a linear policy",
                           "fitness": "'segment': mean reward per step while this sub-policy was in control; "
                                      "'episode': the env's whole return",
                           "stochastic": "Discrete: sample from the softmax instead of the argmax",
                           "adam_beta1": "Adam beta1", "adam_beta2": "Adam beta2", "adam_eps": "Adam epsilon",
                           "output_init_scale": "normalised-column init scale of the last layer",
                           "envs_per_member": "consecutive env ids that act with the same population member",
                       },
                       option_ranges={
                           "lr": Range(float, 0, 1, open_low=True), "noise_std": Range(float, 0, 100, open_low=True),
                           "weight_decay": Range(float, 0, 1, open_high=True), "hidden_sizes": Range("ints", 1, 65536),
                           "fitness": Range(str, choices=FITNESS_MODES), "stochastic": Range(bool),
                           "adam_beta1": Range(float, 0, 1, open_high=True),
                           "adam_beta2": Range(float, 0, 1, open_high=True),
                           "adam_eps": Range(float, 0, 1, open_low=True), "output_init_scale": Range(float, 0, 100),
                           "envs_per_member": Range(int, 1, 1e6),
                       })

    # ------------------------------------------------------------------------------------------ config

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        """Every hyperparameter, overridable by ``--sub-opt``.

        Measured on uniform-goal Four Rooms (benchmarks/four_rooms_hierarchy.py, DQN master, 20 unseen goals, mean
        return over the fresh master's W=20 iterations; oracle 46.4): the previous defaults (2x32 tanh MLP,
        σ 0.02, lr 0.01, sampled actions) gave 1.18, the same as a random master; the defaults below give
        about 3 (random master on the same φ: 0.6-0.9). See the module docstring for what this does not fix.

        - ``hidden_sizes`` () (linear: obs -> logits or means). The variance of the antithetic estimate
          grows with the parameter count and a generation has at most G*E/2 pairs (80 at the paper's
          Four Rooms settings, about 30 scored while groups are in warmup): 2x64 on a 104-dim obs is 11k
          parameters, a linear map 420. On a one-hot observation (Four Rooms) it is a tabular policy.
          Linear policies are what Mania et al. (2018, ARS) found enough for locomotion; hidden layers
          stay configurable (tanh between them).
        - ``stochastic`` False (Discrete): act with the argmax of the logits, as OpenAI's ES evaluated
          deterministic policies; exploration comes from the parameter noise. Measured on Four Rooms:
          sampling from the softmax gave 1.35 against 2.9 (deterministic): sampled sub-policies are
          near-uniform random walks, which a master cannot tell apart. Box actions are the output
          clipped to the space's finite bounds.
        - ``noise_std`` (σ) 0.3 and ``lr`` 0.03 (Adam step size): a tabular policy's logits must move by
          O(1) to change an argmax, so OpenAI's σ 0.02 (tuned for MLPs on normalised inputs) changed almost no
          action of a perturbed member. Measured: σ 1.0 / lr 0.1 gave 2.4, σ 0.3 / lr 0.1 2.8, σ 0.3 / lr
          0.03 2.9. The estimate is Σ_pairs (rank+ - rank-) ε / (number of scored members), σ folded
          into the step size as OpenAI did; ``weight_decay`` 0.005 as theirs.
        - ``fitness`` "segment" (default) or "episode" (module docstring). Four Rooms benchmark, 5M steps,
          seed 0: segment 2.92, episode 1.86 (untrained φ 2.05); at 1.5M steps 2.9 vs 3.1 (one seed each,
          so the gap is not firmly established; segment kept as the credit-assignment argument favours it).
        - ``envs_per_member`` 1: consecutive env ids that act with the same member (its fitness averages
          their episodes; fewer pairs per generation). Measured 5 and 10 on Four Rooms: 2.8, 2.9 (no gain).
        - ``output_init_scale`` 1.0: normalised-column init of the last layer (OpenAI's normc).
        """
        return {"lr": 0.03, "noise_std": 0.3, "weight_decay": 0.005, "hidden_sizes": (),
                "fitness": "segment", "stochastic": False, "adam_beta1": 0.9, "adam_beta2": 0.999, "adam_eps": 1e-8,
                "output_init_scale": 1.0, "envs_per_member": 1}

    # ------------------------------------------------------------------------------------------ policy

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, context: LearnerContext,
                 config: Mapping[str, Any], seed: int) -> None:
        super().__init__(observation_space, action_space, context, config, seed)
        cfg = self.config
        if not isinstance(action_space, self.spec.action_spaces):
            raise ValueError(f"es acts in Discrete or Box action spaces, got {action_space}")
        if not isinstance(observation_space, gym.spaces.Box):
            raise ValueError(f"es needs a Box observation space, got {observation_space}")
        if cfg["fitness"] not in FITNESS_MODES:
            raise ValueError(f"es option fitness must be one of {FITNESS_MODES}, got {cfg['fitness']!r}")
        if float(cfg["noise_std"]) <= 0:
            raise ValueError(f"es option noise_std must be > 0, got {cfg['noise_std']}")
        self._obs_dim = int(np.prod(observation_space.shape))
        self._discrete = isinstance(action_space, gym.spaces.Discrete)
        if self._discrete:
            out = int(action_space.n)
            self._action_start = int(action_space.start)
        else:
            self._action_shape = tuple(action_space.shape)
            out = int(np.prod(self._action_shape))
            low, high = np.broadcast_to(action_space.low, self._action_shape), np.broadcast_to(action_space.high,
                                                                                              self._action_shape)
            self._low = np.where(np.isfinite(low), low, -np.inf).astype(np.float32).reshape(-1)
            self._high = np.where(np.isfinite(high), high, np.inf).astype(np.float32).reshape(-1)
        sizes = [self._obs_dim, *[int(h) for h in cfg["hidden_sizes"]], out]
        # (offset, shape) of each weight and bias in the flat parameter vector
        self._shapes: list[tuple[tuple[int, int], int]] = []
        offset = 0
        for n_in, n_out in zip(sizes[:-1], sizes[1:]):
            self._shapes.append(((n_in, n_out), offset))
            offset += n_in * n_out + n_out
        self.num_params = offset
        if int(cfg["envs_per_member"]) < 1:
            raise ValueError(f"es option envs_per_member must be >= 1, got {cfg['envs_per_member']}")
        self._per_member = int(cfg["envs_per_member"])
        self.num_pairs = max(1, -(-int(context.num_envs) // (2 * self._per_member)))

        self._rng = np.random.default_rng(seed)  # init and generations
        self._act_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])  # action samples
        self.mean = self._init_params(sizes)
        self._m = np.zeros(self.num_params, np.float64)  # Adam moments
        self._v = np.zeros(self.num_params, np.float64)
        self._t = 0
        self._new_generation()

    def _init_params(self, sizes: list[int]) -> np.ndarray:
        """Normalised-column Gaussian weights (OpenAI ES's normc), a small output layer, zero biases."""
        theta = np.zeros(self.num_params, np.float32)
        last = len(self._shapes) - 1
        for i, ((n_in, n_out), off) in enumerate(self._shapes):
            w = self._rng.standard_normal((n_in, n_out))
            scale = float(self.config["output_init_scale"]) if i == last else 1.0
            w *= scale / np.sqrt((w ** 2).sum(0, keepdims=True))
            theta[off:off + n_in * n_out] = w.reshape(-1)
        return theta

    def _layers(self, flat: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(W, b) views of a flat parameter vector (..., num_params) -> W (..., in, out), b (..., out)."""
        lead = flat.shape[:-1]
        return [(flat[..., off:off + n_in * n_out].reshape(lead + (n_in, n_out)),
                 flat[..., off + n_in * n_out:off + n_in * n_out + n_out]) for (n_in, n_out), off in self._shapes]

    def _forward(self, x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """tanh MLP; per-row weights when the layers carry a leading row dimension."""
        last = len(layers) - 1
        for i, (w, b) in enumerate(layers):
            x = x @ w + b if w.ndim == 2 else np.matmul(x[:, None, :], w)[:, 0, :] + b
            if i != last:
                x = np.tanh(x)
        return x

    # ------------------------------------------------------------------------------------------ population

    def _new_generation(self) -> None:
        """Draw the next generation's noise from a fresh seed (the seed alone restores it on resume)."""
        self._gen_seed = int(self._rng.integers(2**63 - 1))
        self._noise = np.random.default_rng(self._gen_seed).standard_normal(
            (self.num_pairs, self.num_params), dtype=np.float32)

    def members(self, env_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pair index, sign ±1) of the population member that acts in each env id."""
        member = np.asarray(env_ids, dtype=np.int64) // self._per_member
        return (member // 2) % self.num_pairs, np.where(member % 2 == 0, 1.0, -1.0).astype(np.float32)

    # ------------------------------------------------------------------------------------------ act

    def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The mean policy where ``training`` is False, each env id's perturbation where it is True."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self._obs_dim)
        if training:  # per-row weights: each row is its own product
            pair, sign = self.members(env_ids)
            params = self.mean + (sign * float(self.config["noise_std"]))[:, None] * self._noise[pair]
            out = self._forward(x, self._layers(params))
        else:  # padded, so that a row's result does not depend on the other rows (see pad_rows)
            out = self._forward(pad_rows(x), self._layers(self.mean))[:x.shape[0]]
        if self._discrete:
            if not self.config["stochastic"]:
                return out.argmax(axis=1).astype(np.int64) + self._action_start, {}
            cdf = np.exp(out - out.max(axis=1, keepdims=True)).cumsum(axis=1)
            u = self._act_rng.random(out.shape[0])[:, None] * cdf[:, -1:]
            actions = np.minimum((cdf <= u).sum(axis=1), out.shape[1] - 1).astype(np.int64)
            return actions + self._action_start, {}
        return np.clip(out, self._low, self._high).astype(np.float32).reshape((-1,) + self._action_shape), {}

    # ------------------------------------------------------------------------------------------ update

    def fitness(self, view: View) -> tuple[np.ndarray, np.ndarray]:
        """(env ids, fitness) of the members that acted in this view, by the configured fitness."""
        ids, inverse, counts = np.unique(np.asarray(view.env_ids, np.int64), return_inverse=True, return_counts=True)
        if self.config["fitness"] == "segment":
            return ids, np.bincount(inverse, weights=view.rewards.astype(np.float64)) / counts
        if "env_return" not in view.extras:
            raise ValueError("es fitness 'episode' needs view.extras['env_return'] "
                             "(sub_policy_views(..., env_return=True) provides it)")
        total = np.bincount(inverse, weights=np.asarray(view.extras["env_return"], np.float64))
        return ids, total / counts  # constant within an env: its mean is the value

    def update(self, view: View) -> dict[str, float]:
        """Score the current generation from the view, move the mean, draw the next generation.

        Returns ``pairs`` (complete antithetic pairs scored), ``fitness_mean``/``fitness_max`` over their
        members, ``grad_norm`` (of the shaped estimate before weight decay) and ``param_norm``. With no
        complete pair the mean does not move and the same generation acts again.
        """
        if len(view) == 0:
            return {}
        if not np.all(np.isfinite(view.rewards)):
            raise FloatingPointError("es got a view with non-finite rewards")
        ids, fit = self.fitness(view)
        pair, sign = self.members(ids)
        plus = np.full(self.num_pairs, np.nan)
        minus = np.full(self.num_pairs, np.nan)
        # env ids that map to the same member (only beyond num_envs) are averaged
        for target, mask in ((plus, sign > 0), (minus, sign < 0)):
            sums = np.bincount(pair[mask], weights=fit[mask], minlength=self.num_pairs)
            cnt = np.bincount(pair[mask], minlength=self.num_pairs)
            target[cnt > 0] = sums[cnt > 0] / cnt[cnt > 0]
        complete = np.flatnonzero(np.isfinite(plus) & np.isfinite(minus))
        out = {"pairs": float(complete.size), "param_norm": float(np.linalg.norm(self.mean))}
        if complete.size == 0:
            return out
        scores = np.concatenate([plus[complete], minus[complete]])
        ranks = centred_ranks(scores)
        weights = ranks[:complete.size] - ranks[complete.size:]
        grad = (weights.astype(np.float64) @ self._noise[complete].astype(np.float64)) / scores.size
        step = grad - float(self.config["weight_decay"]) * self.mean  # ascent on fitness, decay on the mean
        self._t += 1
        b1, b2 = float(self.config["adam_beta1"]), float(self.config["adam_beta2"])
        self._m = b1 * self._m + (1 - b1) * step
        self._v = b2 * self._v + (1 - b2) * step ** 2
        a = float(self.config["lr"]) * np.sqrt(1 - b2 ** self._t) / (1 - b1 ** self._t)
        self.mean = (self.mean + a * self._m / (np.sqrt(self._v) + float(self.config["adam_eps"]))).astype(np.float32)
        self._new_generation()
        out.update(fitness_mean=float(scores.mean()), fitness_max=float(scores.max()),
                   grad_norm=float(np.linalg.norm(grad)), param_norm=float(np.linalg.norm(self.mean)))
        return out

    # ------------------------------------------------------------------------------------------ state

    def parameters(self) -> dict[str, np.ndarray]:
        """The mean policy (what acts outside training) as ``w{i}``/``b{i}`` arrays."""
        out = {}
        for i, (w, b) in enumerate(self._layers(self.mean)):
            out[f"w{i}"], out[f"b{i}"] = w.copy(), b.copy()
        return out

    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        own = self.parameters()
        if set(params) != set(own):
            raise ValueError(f"parameters do not match this learner: missing {sorted(set(own) - set(params))}, "
                             f"unexpected {sorted(set(params) - set(own))}")
        mean = self.mean.copy()
        for i, (w, b) in enumerate(self._layers(mean)):
            for key, target in ((f"w{i}", w), (f"b{i}", b)):
                value = np.asarray(params[key], np.float32)
                if value.shape != target.shape:
                    raise ValueError(f"parameter {key!r} has shape {value.shape}, expected {target.shape}")
                target[...] = value
        self.mean = mean

    def acting_state(self) -> dict[str, Any]:
        """What ``act`` reads: the mean and the seed of the generation's noise (the noise is redrawn from it)."""
        return {"mean": self.mean.copy(), "generation_seed": self._gen_seed, "num_pairs": self.num_pairs}

    def load_acting_state(self, state: Mapping[str, Any]) -> None:
        if int(state["num_pairs"]) != self.num_pairs or np.asarray(state["mean"]).shape != (self.num_params,):
            raise ValueError(f"es acting state is for {state['num_pairs']} pairs and {np.asarray(state['mean']).shape}"
                             f" parameters; this learner has {self.num_pairs} and ({self.num_params},)")
        self.mean = np.array(state["mean"], np.float32)
        if int(state["generation_seed"]) != self._gen_seed:
            self._gen_seed = int(state["generation_seed"])
            self._noise = np.random.default_rng(self._gen_seed).standard_normal(
                (self.num_pairs, self.num_params), dtype=np.float32)

    def use_acting_rng(self, rng: Any) -> Any:
        own, self._act_rng = self._act_rng, rng
        return own

    def state(self) -> dict[str, Any]:
        """Mean, Adam moments and count, the RNG, and the seed of the current generation's noise."""
        return {"mean": self.mean.copy(), "adam_m": self._m.copy(), "adam_v": self._v.copy(), "adam_t": self._t,
                "rng": self._rng.bit_generator.state, "act_rng": self._act_rng.bit_generator.state,
                "generation_seed": self._gen_seed,
                "num_pairs": self.num_pairs}

    def load_state(self, state: Mapping[str, Any]) -> None:
        if int(state["num_pairs"]) != self.num_pairs or np.asarray(state["mean"]).shape != (self.num_params,):
            raise ValueError(f"es state is for {state['num_pairs']} pairs and {np.asarray(state['mean']).shape} "
                             f"parameters; this learner has {self.num_pairs} and ({self.num_params},)")
        self.mean = np.array(state["mean"], np.float32)
        self._m, self._v = np.array(state["adam_m"], np.float64), np.array(state["adam_v"], np.float64)
        self._t = int(state["adam_t"])
        self._rng.bit_generator.state = state["rng"]
        self._act_rng.bit_generator.state = state["act_rng"]
        self._gen_seed = int(state["generation_seed"])
        self._noise = np.random.default_rng(self._gen_seed).standard_normal(
            (self.num_pairs, self.num_params), dtype=np.float32)


def centred_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks scaled to [-0.5, 0.5], ties sharing their average rank (equal fitness, equal weight).

    Averaging ties matters with sparse rewards: when every member scored 0, the estimate is exactly 0
    instead of a random direction from an arbitrary tie order.
    """
    x = np.asarray(x, np.float64)
    n = x.size
    if n == 1:
        return np.zeros(1)
    order = np.argsort(x, kind="stable")
    ranks = np.empty(n)
    ranks[order] = np.arange(n, dtype=np.float64)
    _, inverse = np.unique(x, return_inverse=True)
    ranks = np.bincount(inverse, weights=ranks) / np.bincount(inverse)  # average rank of each distinct value
    return ranks[inverse] / (n - 1) - 0.5
