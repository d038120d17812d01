"""The one protocol every learner implements, at either level of the hierarchy.

A learner sees the world only through numpy: ``act`` maps observations to actions, ``update`` takes
its own view of a rollout (see ``mlsh_core.views``) and returns its losses. It owns everything it
needs to learn: parameters, optimizer state, replay buffer, population, RNG. That covers
on-policy (PPO: update on the view, discard it), off-policy (DQN: push the view into a replay
buffer, sample from it) and population methods (ES: ``act`` uses the perturbation assigned to
``env_ids``, ``update`` scores the population from the view, moves the mean and asks for the next
population). A master is never reset in place: a new task gets a new learner instance.
"""
from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, ClassVar, Mapping, Sequence

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:  # views -> rollout -> learner: a runtime import here would be circular
    from mlsh_core.views import View

ROLES = ("master", "sub")


@dataclass(frozen=True)
class Range:
    """The valid values of one learner option, declared once by the learner and checked before a run starts.

    ``kind`` is ``int``, ``float``, ``bool``, ``str`` or ``"ints"`` (a list of integers, e.g. layer widths).
    Numbers must be finite and within ``low``/``high`` (``open_low``/``open_high`` exclude the bound); a
    value in ``choices`` is valid too (for a string option: the only valid values).
    """

    kind: Any
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple[Any, ...] = ()

    def describe(self) -> str:
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        what = {int: "an integer", float: "a finite number", "ints": "a list of integers"}[self.kind]
        bounds = []
        if self.low is not None:
            bounds.append(f"{'>' if self.open_low else '>='} {self.low:g}")
        if self.high is not None:
            bounds.append(f"{'<' if self.open_high else '<='} {self.high:g}")
        if bounds:
            what += (" with each " if self.kind == "ints" else " ") + " and ".join(bounds)
        return what + "".join(f" or {c!r}" for c in self.choices)

    def _number_ok(self, value: Any, integer: bool) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if not math.isfinite(value) or (integer and not float(value).is_integer()):
            return False
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return not (self.high is not None and (value >= self.high if self.open_high else value > self.high))

    def accepts(self, value: Any) -> bool:
        if any(type(value) is type(c) and value == c for c in self.choices):
            return True
        if self.kind is bool:
            return isinstance(value, bool)
        if self.kind is str:
            return False
        if self.kind == "ints":
            return isinstance(value, (list, tuple)) and all(self._number_ok(v, True) for v in value)
        return self._number_ok(value, self.kind is int)


@dataclass(frozen=True)
class LearnerSpec:
    """What a learner declares about itself; the core checks a run's choice against it."""

    name: str
    roles: tuple[str, ...]
    action_spaces: tuple[type[gym.Space], ...]  # e.g. (gym.spaces.Discrete, gym.spaces.Box)
    description: str = ""
    option_help: Mapping[str, str] = field(default_factory=dict)  # option -> its meaning (mlsh list --options)
    learns: bool = True  # False: a fixed rule (a baseline) with no parameters, whose update returns no losses
    # What it exchanges with the core beyond the basic View: the per-row extras its ``act`` returns
    # ("value": V(obs)), and the extras the core computes that its ``update`` reads from a sub-policy
    # view ("advantages": the advantages and returns of --switch-mode across; "env_return"). The core
    # computes only what is declared, and refuses a run that needs what a learner does not declare.
    act_extras: tuple[str, ...] = ()
    view_extras: tuple[str, ...] = ()
    option_ranges: Mapping[str, Range] = field(default_factory=dict)  # option -> its valid values
    # metrics that describe an update but feed none (e.g. explained variance, NaN when returns are constant):
    # a non-finite value here does not stop the run
    diagnostics: tuple[str, ...] = ()
    # False: ``act`` gives the same actions and extras whatever its ``training`` flag (PPO's sub-policies
    # stay stochastic in warmup), so the rollout acts once per step over the rows of training and
    # non-training groups together (``training`` is then True if any of them trains), not once for each
    act_reads_training: bool = True


@dataclass(frozen=True)
class LearnerContext:
    """Facts about the run a learner may use (schedules, population sizes, discounting)."""

    role: str  # "master" or "sub"
    index: int  # sub-policy index k, or group index for a master
    num_envs: int  # distinct env_ids that may call act: E for a master, G*E for a sub-policy
    macro_duration: int
    warmup: int
    joint: int
    rollout_steps: int
    extra: Mapping[str, Any] = field(default_factory=dict)
    # whether the core reads the "value" extra of ``act`` (only a sub-policy's, with --switch-mode across);
    # when False a learner may leave it out and save the forward (PPO computes its values at update time)
    act_values: bool = True


class Learner(abc.ABC):
    """Base class of all learners (built-in and plugins)."""

    spec: ClassVar[LearnerSpec]

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, context: LearnerContext,
                 config: Mapping[str, Any], seed: int) -> None:
        self.observation_space = observation_space
        self.action_space = action_space
        self.context = context
        self.check_options(context.role, config)
        self.config = {**self.default_config(context.role), **config}
        self.seed = seed

    @classmethod
    def check_options(cls, role: str, config: Mapping[str, Any]) -> None:
        """Refuse unknown options and values outside their declared range (ValueError naming the key and
        what is valid); cheap, so a run checks its options before it builds or writes anything."""
        defaults = cls.default_config(role)
        unknown = set(config) - set(defaults)
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)} for learner {cls.spec.name!r} "
                             f"({role}); valid: {sorted(defaults)}")
        for key, value in config.items():
            valid = cls.spec.option_ranges.get(key)
            if valid is None:
                _check_option_type(cls.spec.name, key, value, defaults[key])
            elif not valid.accepts(value):
                raise ValueError(f"option {key} of learner {cls.spec.name!r} ({role}) must be {valid.describe()}, "
                                 f"got {value!r}")

    @classmethod
    def default_config(cls, role: str) -> dict[str, Any]:
        """Hyperparameters and their defaults for a role; ``--master-opt``/``--sub-opt`` override them."""
        return {}

    @abc.abstractmethod
    def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Actions for a batch of observations, and per-row extras (e.g. ``value``) kept in the rollout.

        ``env_ids`` name the envs the rows come from (stable within a run, distinct across groups);
        ``training`` says whether this experience will be used to update this learner.
        """

    @abc.abstractmethod
    def update(self, view: "View") -> dict[str, float]:
        """Learn from this learner's view of the experience; return scalar losses/diagnostics."""

    @classmethod
    def update_many(cls, learners: Sequence["Learner"], views: Sequence["View"]) -> list[dict[str, float]]:
        """``learners[i].update(views[i])`` for every i (distinct learners of this class), in one call.

        The trainer updates all sub-policies of an iteration with one call (on the driver, whatever the
        engine), and the masters of all groups in a process with another (each Ray worker calls it
        for its own groups). A learner may override it to update them together (stacked parameters);
        each keeps its own parameters, optimizer state and RNG, and the results must be the loop's (to
        float32 rounding). For the masters, each learner's result must also not depend on which others
        share the call, or a run's numbers would depend on how groups are spread over processes. The
        default is the loop.
        """
        return [learner.update(view) for learner, view in zip(learners, views)]

    @abc.abstractmethod
    def parameters(self) -> dict[str, np.ndarray]:
        """The policy's parameters as numpy arrays (what acting needs)."""

    @abc.abstractmethod
    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        """Set the policy's parameters from numpy arrays of the shapes ``parameters()`` returns."""

    @abc.abstractmethod
    def state(self) -> dict[str, Any]:
        """All that an exact resume needs: parameters, optimizer state, statistics, RNG state.

        A nested dict whose leaves are numpy arrays or JSON-serialisable scalars/strings/lists.
        """

    @abc.abstractmethod
    def load_state(self, state: Mapping[str, Any]) -> None:
        """Restore what ``state()`` returned."""

    # -- optional: what running the groups elsewhere needs (defaults that are always correct) -------

    def acting_state(self) -> dict[str, Any]:
        """All that ``act`` reads (weights, observation statistics, exploration schedule, population),
        and nothing only ``update`` needs: what a copy of this learner in another process loads with
        ``load_acting_state`` to act exactly as this one. The default is the whole ``state()``; a learner
        with a large state (optimizer moments, a replay buffer) returns less."""
        return self.state()

    def load_acting_state(self, state: Mapping[str, Any]) -> None:
        """Take what ``acting_state()`` returned; afterwards ``act`` gives what the source's would."""
        self.load_state(state)

    def use_acting_rng(self, rng: Any) -> Any:
        """Make ``act`` draw all its randomness from ``rng`` and return the generator it drew from, or
        None where this learner does not support it (the default).

        The rollout hands a sub-policy each group's own stream this way (``mlsh_core.rollout.RowStreams``,
        a numpy ``Generator`` stand-in), so a group's actions do not depend on the other groups in the
        batch. What ``act`` draws must be row-aligned: ``random``, ``standard_normal`` or ``integers``
        with a size that starts with the number of rows."""
        return None


def _by_class(learners: Sequence[Learner]) -> dict[type, list[int]]:
    groups: dict[type, list[int]] = {}
    for i, learner in enumerate(learners):
        groups.setdefault(type(learner), []).append(i)
    return groups


def update_all(learners: Sequence[Learner], views: Sequence["View"]) -> list[dict[str, float]]:
    """Each learner's ``update`` on its own view, through one ``update_many`` call per learner class."""
    out: list[Any] = [None] * len(learners)
    for cls, idx in _by_class(learners).items():
        for i, metrics in zip(idx, cls.update_many([learners[i] for i in idx], [views[i] for i in idx])):
            out[i] = metrics
    return out


def _check_option_type(learner: str, key: str, value: Any, default: Any) -> None:
    """A value of the wrong kind for its default (a string for a number, a number for a flag) is refused here,
    not in the middle of training. Only where the default says it plainly: a string default may accept more."""
    if isinstance(default, bool):
        ok, kind = isinstance(value, bool), "true or false"
    elif isinstance(default, (int, float)):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        kind = "a finite number"
        if isinstance(default, int) and not isinstance(value, int):
            ok = ok and float(value).is_integer()
            kind = "an integer"
    elif isinstance(default, (tuple, list)):
        ok, kind = isinstance(value, (tuple, list)), "a list"
    else:
        return
    if not ok:
        raise ValueError(f"option {key} of learner {learner!r} must be {kind} like its default "
                         f"{default!r}, got {value!r}")


def check_learner_fits(learner_cls: type[Learner], role: str, action_space: gym.Space) -> None:
    """Raise ValueError naming the problem when a learner cannot take this role or action space."""
    spec = learner_cls.spec
    if role not in spec.roles:
        raise ValueError(f"learner {spec.name!r} cannot be the {role} (it supports: {', '.join(spec.roles)})")
    if not isinstance(action_space, spec.action_spaces):
        valid = ", ".join(s.__name__ for s in spec.action_spaces)
        raise ValueError(f"learner {spec.name!r} cannot act in {action_space} as the {role} "
                         f"(it supports action spaces: {valid})")



VIEW_EXTRAS = ("advantages", "env_return")  # what the core can compute into a sub-policy view


def check_switch_mode(sub_cls: type[Learner], switch_mode: str) -> None:
    """``--switch-mode across`` runs GAE over the whole rollout on the sub-policies' ``value`` extras and
    hands the advantages to the sub-policies: both ends must be declared (before training, not at the
    first joint iteration)."""
    spec = sub_cls.spec
    if switch_mode != "across":
        return
    if "value" not in spec.act_extras:
        raise ValueError(f"--switch-mode across needs the sub-policy learner to return a 'value' extra from act; "
                         f"{spec.name!r} does not (LearnerSpec.act_extras={spec.act_extras}); use --switch-mode "
                         "truncate")
    if "advantages" not in spec.view_extras:
        raise ValueError(f"--switch-mode across hands advantages to the sub-policies, but {spec.name!r} does not "
                         f"use them (LearnerSpec.view_extras={spec.view_extras}); use --switch-mode truncate")


MASTER_OBS = ("full", "none")  # what a master observes: the env's observation, or nothing (a constant)


class BlindMaster(Learner):
    """A master that observes nothing: ``inner`` (built for a one-dimensional Box) sees a constant 0 in place
    of every observation, so its choice cannot depend on the state. Its policy is then a bandit over the
    sub-policies, one per task, which is what a task whose observation does not show the task asks for
    (Twowalk: the ant's joints do not tell which goal pays; there, masters that saw them fitted their first
    noisy updates to the state and ran both sub-policies on every task).

    Everything else is ``inner``'s: options, parameters, state, RNG, and its ``update_many``, so masters
    stacked in one call stay stacked."""

    OBS_SPACE = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, inner: Learner, observation_space: gym.Space) -> None:
        self.inner = inner
        self.spec = inner.spec  # type: ignore[misc]  # the instance reports the learner it wraps
        self.observation_space, self.action_space = observation_space, inner.action_space
        self.context, self.config, self.seed = inner.context, inner.config, inner.seed

    @staticmethod
    def blind_view(view: "View") -> "View":
        n = len(view)
        zeros = np.zeros((n, 1), np.float32)
        return replace(view, obs=zeros, next_obs=zeros.copy())

    def act(self, obs: np.ndarray, env_ids: np.ndarray, training: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.inner.act(np.zeros((len(obs), 1), np.float32), env_ids, training)

    def update(self, view: "View") -> dict[str, float]:
        return self.inner.update(self.blind_view(view))

    @classmethod
    def update_many(cls, learners: Sequence[Learner], views: Sequence["View"]) -> list[dict[str, float]]:
        return update_all([lr.inner for lr in learners], [cls.blind_view(v) for v in views])  # type: ignore[attr-defined]

    def parameters(self) -> dict[str, np.ndarray]:
        return self.inner.parameters()

    def load_parameters(self, params: Mapping[str, np.ndarray]) -> None:
        self.inner.load_parameters(params)

    def state(self) -> dict[str, Any]:
        return self.inner.state()

    def load_state(self, state: Mapping[str, Any]) -> None:
        self.inner.load_state(state)

    def acting_state(self) -> dict[str, Any]:
        return self.inner.acting_state()

    def load_acting_state(self, state: Mapping[str, Any]) -> None:
        self.inner.load_acting_state(state)

    def use_acting_rng(self, rng: Any) -> Any:
        return self.inner.use_acting_rng(rng)
