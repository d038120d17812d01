"""Double DQN in PyTorch, for a master (Discrete(K)) or a sub-policy on a Discrete-action task.

Reads top to bottom: config, network and buffer, act (epsilon-greedy), update (push the view into the
replay buffer, then gradient steps), state. MLSH is learner-agnostic: nothing here knows about the
other level. What is specific to the hierarchy is only the bootstrap of a macro transition: the master's
view has ``rewards`` = the undiscounted sum of the N env rewards of the macro step and ``durations`` =
N (fewer where an episode ended inside it), so the target is

    r_sum + γ^duration * (1 - terminated) * Q_target(s', argmax_a Q_online(s', a))

(a sub-policy's rows have duration 1: plain one-step double DQN). A row that ends a segment without
terminating (macro boundary, time limit, switch to another sub-policy) still bootstraps from its
``next_obs``: those are artificial truncations.

Lifetime: a master is a new instance per task, so its replay buffer, optimizer and epsilon schedule
start fresh on every task (nothing is kept at class level). Epsilon decays linearly over the first
``exploration_updates`` update calls (default: a quarter of the task's warmup W, from the context) and then stays at
``eps_final``. A sub-policy's buffer lives for the whole run; it only ever sees rows of joint-phase
groups, so its epsilon counts φ updates, not iterations.

Acting runs on a numpy mirror of the online network (refreshed after each update), like ppo-torch:
the core calls ``act`` on a few rows every env step, where numpy is much cheaper than a torch call.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from mlsh_backends.torch import (configure_threads, derive_seeds, make_generator, mlp, mlp_forward, mlp_layers,
                            mlp_numpy_layers, module_to_numpy, numpy_mlp_forward, numpy_to_module,
                            optimizer_state_from_numpy, optimizer_state_to_numpy, to_tensor)
from mlsh_core.learner import ROLES, Learner, LearnerContext, LearnerSpec, Range
from mlsh_core.views import View


class DQN(Learner):
    """Double DQN with a hard-updated target network, Huber loss, Adam, and a replay ratio."""

    spec = LearnerSpec(name="dqn", roles=("master", "sub"), action_spaces=(gym.spaces.Discrete,),
                       description="double DQN (replay, target network, epsilon-greedy), PyTorch",
                       act_extras=("value",),  # max_a Q; it learns from its own TD targets, not given advantages
                       option_help={
                           "lr": "Adam learning rate",
                           "hidden_sizes": "hidden layer widths of the Q-network (tanh)",
                           "gamma": "discount per env step (a macro transition of N steps is discounted by gamma^N)",
                           "batch_size": "rows per gradient step",
                           "buffer_size": "replay buffer rows (oldest overwritten)",
                           "learning_starts": "rows in the buffer before the first gradient step",
                           "replay_ratio": "sampled rows per new transition: ceil(replay_ratio * new / batch_size) "
                                           "gradient steps per update",
                           "target_update_interval": "gradient steps between hard copies into the target network",
                           "eps_start": "exploration rate at the first act",
                           "eps_final": "exploration rate after the decay (and when acting with training=False)",
                           "exploration_updates": "update calls of the linear epsilon decay (0: a quarter of W)",
                           "max_grad_norm": "clip the gradient norm to this (<= 0: no clipping)",
                           "huber_delta": "Huber loss threshold",
                           "adam_eps": "Adam epsilon",
                           "num_threads": "torch intra-op threads set at construction (<= 0 leaves torch's setting)",
                       },
                       option_ranges={
                           "lr": Range(float, 0, 1, open_low=True), "hidden_sizes": Range("ints", 1, 65536),
                           "gamma": Range(float, 0, 1), "batch_size": Range(int, 1, 1e6),
                           "buffer_size": Range(int, 1, 1e8), "learning_starts": Range(int, 0, 1e8),
                           "replay_ratio": Range(float, 0, 1000, open_low=True),
                           "target_update_interval": Range(int, 1, 1e9), "eps_start": Range(float, 0, 1),
                           "eps_final": Range(float, 0, 1), "exploration_updates": Range(int, 0, 1e9),
                           "max_grad_norm": Range(float), "huber_delta": Range(float, 0, open_low=True),
                           "adam_eps": Range(float, 0, 1, open_low=True), "num_threads": Range(int, -1, 1024),
                       })

    # ------------------------------------------------------------------------------------------ config

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        """Every hyperparameter, overridable by ``--master-opt``/``--sub-opt``.

        - ``replay_ratio``: sampled rows per new transition; an update makes
          ``ceil(replay_ratio * new_rows / batch_size)`` gradient steps (at least 1 once the buffer holds
          ``learning_starts`` rows). A master gets few transitions per iteration (D/N: 80 on Four Rooms)
          and only W+U iterations to live, so it replays each of them more (8 vs 2).
        - ``target_update_interval``: gradient steps between hard copies of the online network into the
          target network.
        - ``eps_start``/``eps_final``/``exploration_updates``: linear decay over that many update calls
          (0: a quarter of the warmup W, rounded up: 5 on Four Rooms), then ``eps_final``. A fresh master
          is scored by its return over its whole life on the task, so it must stop exploring early. Acting with
          ``training=False`` (experience that
          no update will see) uses ``eps_final``: exploring there would only cost return.
        - ``buffer_size``: rows kept (oldest overwritten). A master's whole life on Four Rooms is
          50 x 80 = 4000 macro transitions, so its default buffer never overflows.
        - ``gamma`` is per env step; a macro transition of N steps is discounted by gamma^N.
        """
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        master = role == "master"
        return {
            "lr": 1e-3 if master else 5e-4,
            "hidden_sizes": (64, 64),
            "gamma": 0.99,
            "batch_size": 64 if master else 128,
            "buffer_size": 10_000 if master else 100_000,
            "learning_starts": 64 if master else 1000,
            "replay_ratio": 8.0 if master else 2.0,
            "target_update_interval": 25 if master else 250,
            "eps_start": 1.0,
            "eps_final": 0.05,
            "exploration_updates": 0,  # 0: a quarter of the context's warmup W (at least 1)
            "max_grad_norm": 10.0,  # <= 0 disables clipping
            "huber_delta": 1.0,
            "adam_eps": 1e-5,
            "num_threads": 1,
        }

    # ------------------------------------------------------------------------------------------ network, buffer

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, context: LearnerContext,
                 config: Mapping[str, Any], seed: int) -> None:
        super().__init__(observation_space, action_space, context, config, seed)
        cfg = self.config
        if not isinstance(action_space, gym.spaces.Discrete):
            raise ValueError(f"dqn needs a Discrete action space (one Q-value per action), got {action_space}; "
                             "use ppo-torch or es for Box actions")
        if not isinstance(observation_space, gym.spaces.Box):
            raise ValueError(f"dqn needs a Box observation space, got {observation_space}")
        for key in ("batch_size", "buffer_size", "target_update_interval"):
            if int(cfg[key]) < 1:
                raise ValueError(f"dqn option {key} must be >= 1, got {cfg[key]}")
        if float(cfg["replay_ratio"]) <= 0:
            raise ValueError(f"dqn option replay_ratio must be > 0, got {cfg['replay_ratio']}")
        configure_threads(int(cfg["num_threads"]))
        init_seed, act_seed, sample_seed = derive_seeds(seed, 3)
        self._obs_dim = int(np.prod(observation_space.shape))
        self._num_actions = int(action_space.n)
        self._action_start = int(action_space.start)

        sizes = [self._obs_dim, *[int(h) for h in cfg["hidden_sizes"]], self._num_actions]
        self.q = mlp(sizes, out_gain=1.0, generator=make_generator(init_seed))
        self.q_target = mlp(sizes, out_gain=1.0, generator=make_generator(init_seed))
        self.q_target.load_state_dict(self.q.state_dict())
        self._layers, self._target_layers = mlp_layers(self.q), mlp_layers(self.q_target)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=float(cfg["lr"]), eps=float(cfg["adam_eps"]))

        cap = int(cfg["buffer_size"])
        self.buffer = {"obs": np.zeros((cap, self._obs_dim), np.float32),
                       "actions": np.zeros(cap, np.int64),
                       "rewards": np.zeros(cap, np.float32),
                       "next_obs": np.zeros((cap, self._obs_dim), np.float32),
                       "discounts": np.zeros(cap, np.float32)}  # gamma^duration * (1 - terminated)
        self._pos = self._size = 0
        self._updates = self._grad_steps = 0
        self._act_rng = np.random.default_rng(act_seed)
        self._sample_rng = np.random.default_rng(sample_seed)
        self._np_q = mlp_numpy_layers(self.q)

    def epsilon(self, training: bool = True) -> float:
        """The exploration rate for the next act call: the linear schedule over update calls, then the floor."""
        cfg = self.config
        start, final = float(cfg["eps_start"]), float(cfg["eps_final"])
        if not training:
            return final
        horizon = int(cfg["exploration_updates"]) or max(1, -(-int(self.context.warmup) // 4))
        frac = min(1.0, self._updates / horizon)
        return start + frac * (final - start)

    # ------------------------------------------------------------------------------------------ act

    def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Epsilon-greedy on Q; extras hold ``value`` = max_a Q(obs, a) (usable for advantages across switches)."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self._obs_dim)
        q = numpy_mlp_forward(self._np_q, x)
        actions = q.argmax(axis=1).astype(np.int64)
        # one uniform and one random action per row, used or not: a row's draws never depend on the others'
        explore = self._act_rng.random(x.shape[0]) < self.epsilon(training)
        random_actions = self._act_rng.integers(self._num_actions, size=x.shape[0])
        actions = np.where(explore, random_actions, actions)
        return actions + self._action_start, {"value": q.max(axis=1).astype(np.float32)}

    # ------------------------------------------------------------------------------------------ update

    def _push(self, view: View) -> None:
        n = len(view)
        cap = int(self.config["buffer_size"])
        actions = np.asarray(view.actions).reshape(n).astype(np.int64) - self._action_start
        if n and (actions.min() < 0 or actions.max() >= self._num_actions):
            raise ValueError(f"view.actions outside {self.action_space}: {np.unique(actions + self._action_start)}")
        discounts = (float(self.config["gamma"]) ** np.asarray(view.durations, np.float64)
                     * (1.0 - np.asarray(view.terminated, np.float64)))
        rows = {"obs": np.asarray(view.obs, np.float32).reshape(n, self._obs_dim), "actions": actions,
                "rewards": np.asarray(view.rewards, np.float32).reshape(n),
                "next_obs": np.asarray(view.next_obs, np.float32).reshape(n, self._obs_dim),
                "discounts": discounts.astype(np.float32)}
        if n > cap:  # only the newest rows fit
            rows = {k: v[-cap:] for k, v in rows.items()}
            n = cap
        idx = (self._pos + np.arange(n)) % cap
        for key, value in rows.items():
            self.buffer[key][idx] = value
        self._pos = int((self._pos + n) % cap)
        self._size = int(min(cap, self._size + n))

    def update(self, view: View) -> dict[str, float]:
        """Store the view's transitions, then ``replay_ratio``-proportional double-DQN steps.

        Returns ``epsilon`` (the rate acting will use next) and ``buffer_size``, plus the means over the
        gradient steps of ``loss`` (Huber) and ``q_mean`` once any step was taken.
        """
        n = len(view)
        if n == 0:
            return {}
        if not (np.all(np.isfinite(view.rewards)) and np.all(np.isfinite(view.obs))
                and np.all(np.isfinite(view.next_obs))):
            raise FloatingPointError("dqn got a view with non-finite rewards or observations")
        cfg = self.config
        self._push(view)
        self._updates += 1
        out = {"epsilon": self.epsilon(), "buffer_size": float(self._size)}
        if self._size < int(cfg["learning_starts"]):
            return out
        batch = int(cfg["batch_size"])
        steps = max(1, math.ceil(float(cfg["replay_ratio"]) * n / batch))
        losses, qs = [], []
        for _ in range(steps):
            idx = self._sample_rng.integers(self._size, size=batch)
            obs, next_obs = to_tensor(self.buffer["obs"][idx]), to_tensor(self.buffer["next_obs"][idx])
            actions = torch.as_tensor(self.buffer["actions"][idx])
            rewards, discounts = to_tensor(self.buffer["rewards"][idx]), to_tensor(self.buffer["discounts"][idx])
            with torch.no_grad():  # double DQN: the online net picks a', the target net scores it
                best = mlp_forward(self._layers, next_obs).argmax(dim=1, keepdim=True)
                next_q = mlp_forward(self._target_layers, next_obs).gather(1, best).squeeze(1)
                target = rewards + discounts * next_q
            q = mlp_forward(self._layers, obs).gather(1, actions.unsqueeze(1)).squeeze(1)
            loss = F.huber_loss(q, target, delta=float(cfg["huber_delta"]))
            if not math.isfinite(loss.item()):
                raise FloatingPointError(f"dqn ({self.context.role} {self.context.index}) loss became {loss.item()}; "
                                         f"try a lower lr (now {cfg['lr']}) or check the rewards' scale")
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if float(cfg["max_grad_norm"]) > 0:
                torch.nn.utils.clip_grad_norm_(self.q.parameters(), float(cfg["max_grad_norm"]))
            self.optimizer.step()
            self._grad_steps += 1
            if self._grad_steps % int(cfg["target_update_interval"]) == 0:
                self.q_target.load_state_dict(self.q.state_dict())
            losses.append(loss.detach())
            qs.append(q.detach().mean())
        self._np_q = mlp_numpy_layers(self.q)
        out.update(loss=float(torch.stack(losses).mean()), q_mean=float(torch.stack(qs).mean()),
                   grad_steps=float(steps))
        return out

    # ------------------------------------------------------------------------------------------ state

    def parameters(self) -> dict[str, np.ndarray]:
        """The online Q-network's weights (``q.*``): all that acting needs."""
        return module_to_numpy(self.q, "q.")

    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        """Set the online and target networks to ``params`` (buffer and optimizer stay)."""
        numpy_to_module(self.q, params, "q.")
        self.q_target.load_state_dict(self.q.state_dict())
        self._np_q = mlp_numpy_layers(self.q)

    def acting_state(self) -> dict[str, Any]:
        """What ``act`` reads: the online network and the update count of the exploration schedule."""
        return {"q": self.parameters(), "updates": self._updates}

    def load_acting_state(self, state: Mapping[str, Any]) -> None:
        self.load_parameters(state["q"])
        self._updates = int(state["updates"])

    def use_acting_rng(self, rng: Any) -> Any:
        own, self._act_rng = self._act_rng, rng
        return own

    def state(self) -> dict[str, Any]:
        """Networks, optimizer, the filled part of the buffer, counters and both RNGs."""
        return {"q": module_to_numpy(self.q), "q_target": module_to_numpy(self.q_target),
                "optimizer": optimizer_state_to_numpy(self.optimizer),
                "buffer": {k: v[:self._size].copy() for k, v in self.buffer.items()},
                "pos": self._pos, "size": self._size, "updates": self._updates, "grad_steps": self._grad_steps,
                "act_rng": self._act_rng.bit_generator.state, "sample_rng": self._sample_rng.bit_generator.state}

    def load_state(self, state: Mapping[str, Any]) -> None:
        numpy_to_module(self.q, state["q"])
        numpy_to_module(self.q_target, state["q_target"])
        optimizer_state_from_numpy(self.optimizer, state["optimizer"])
        size = int(state["size"])
        if size > int(self.config["buffer_size"]):
            raise ValueError(f"the saved replay buffer holds {size} rows, more than buffer_size "
                             f"{self.config['buffer_size']}")
        for key, value in state["buffer"].items():
            self.buffer[key][:size] = np.asarray(value).reshape(self.buffer[key][:size].shape)
        self._pos, self._size = int(state["pos"]), size
        self._updates, self._grad_steps = int(state["updates"]), int(state["grad_steps"])
        self._act_rng.bit_generator.state = state["act_rng"]
        self._sample_rng.bit_generator.state = state["sample_rng"]
        self._np_q = mlp_numpy_layers(self.q)
