"""Task distributions: a task is plain data; an env is put on a task through ``reset(options={"task": task})``."""
from __future__ import annotations

import abc
import json
from dataclasses import dataclass, field
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

Task = Any  # JSON-serialisable data (an int, a list, a dict of numbers)


@dataclass(frozen=True)
class TaskDefaults:
    """A task family's settings: the paper's table (the fields; ``--preset paper``), and ``tuned``, the
    settings measured to work with this framework where the paper's do not (the default preset).

    ``tuned`` holds run settings (``{"warmup": 2}``); ``tuned_opts`` learner options per (role, learner
    name), since an option tuned for one learner means nothing to another
    (``{("master", "ppo-torch"): {"clip_coef": 1.0}}``). The paper's learner settings are the PPO
    learners' own defaults (lr 0.01 master, 3e-4 sub-policies, clip 0.2).
    """

    episode_length: int
    macro_duration: int  # N
    num_subs: int  # K
    warmup: int  # W
    joint: int  # U
    rollout_steps: int = 2000  # D, per group and iteration
    envs_per_group: int = 8
    total_steps: int = 2_000_000  # what `mlsh --task X` trains for unless told otherwise (or ``tuned`` sets)
    tuned: Mapping[str, Any] = field(default_factory=dict)
    tuned_opts: Mapping[tuple[str, str], Mapping[str, Any]] = field(default_factory=dict)


PRESETS = ("default", "paper")
PRESET_FIELDS = ("num_subs", "macro_duration", "warmup", "joint", "rollout_steps", "envs_per_group", "total_steps")


def preset_settings(defaults: TaskDefaults, preset: str) -> dict[str, Any]:
    """The run settings of a named preset: "paper" is the paper's table, "default" the same with the
    task's ``tuned`` settings over it."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    settings = {name: getattr(defaults, name) for name in PRESET_FIELDS}
    if preset == "default":
        unknown = set(defaults.tuned) - set(PRESET_FIELDS)
        if unknown:
            raise ValueError(f"tuned settings {sorted(unknown)} are not run settings; "
                             f"valid: {', '.join(PRESET_FIELDS)}")
        settings.update(defaults.tuned)
    return settings


def preset_opts(defaults: TaskDefaults, preset: str, role: str, learner: str) -> dict[str, Any]:
    """Learner options a preset sets for ``role`` when it is trained by ``learner`` (none for "paper")."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    return dict(defaults.tuned_opts.get((role, learner), {})) if preset == "default" else {}


def describe_presets(defaults: TaskDefaults) -> str:
    """One line: the default preset's settings and where the paper's differ ("paper: same" if nowhere)."""
    d = preset_settings(defaults, "default")
    text = f"K={d['num_subs']} N={d['macro_duration']} W={d['warmup']} U={d['joint']} D={d['rollout_steps']}"
    for (role, learner), opts in sorted(defaults.tuned_opts.items()):
        text += f" {role}[{learner}] " + " ".join(f"{k}={v}" for k, v in opts.items())
    paper = preset_settings(defaults, "paper")
    short = {"num_subs": "K", "macro_duration": "N", "warmup": "W", "joint": "U", "rollout_steps": "D",
             "envs_per_group": "E", "total_steps": "steps"}
    diff = [f"{short[k]}={paper[k]}" for k in PRESET_FIELDS if paper[k] != d[k]]
    if defaults.tuned_opts:
        diff.append("learners' defaults (PPO master: lr 0.01, clip 0.2)")
    return text + "; paper: " + (" ".join(diff) if diff else "same")


class TaskDistribution(abc.ABC):
    """A distribution over tasks that share one observation and one action space.

    Subclasses set ``name``, ``env_id`` and ``defaults`` and implement ``sample`` or ``task_set``; the
    package that defines a subclass registers ``env_id`` with gymnasium when it is imported (as ``envs``
    does), so the core needs to know no task package. ``make_vec`` builds a gymnasium vector env with
    same-step autoreset, which is what the rollout expects.
    """

    name: str
    env_id: str
    defaults: TaskDefaults

    def __init__(self, **env_kwargs: Any) -> None:
        self.env_kwargs = env_kwargs

    def task_set(self) -> list[Task] | None:
        """The tasks, where the distribution is uniform over a finite set (enables balanced sampling)."""
        return None

    def sample(self, rng: np.random.Generator) -> Task:
        """Draw one task (plain data); by default uniformly from ``task_set()``."""
        tasks = self.task_set()
        if tasks is None:
            raise NotImplementedError(f"{type(self).__name__} must implement sample() or task_set()")
        return tasks[int(rng.integers(len(tasks)))]

    def make_env(self, **kwargs: Any) -> gym.Env:
        return gym.make(self.env_id, **{**self.env_kwargs, **kwargs})

    def make_vec(self, num_envs: int) -> gym.vector.VectorEnv:
        spec = gym.spec(self.env_id)
        mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
        vector_kwargs = {} if mode == "vector_entry_point" else {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
        return gym.make_vec(self.env_id, num_envs=num_envs, vectorization_mode=mode,
                            vector_kwargs=vector_kwargs, **self.env_kwargs)

    def oracle_return(self) -> float | None:
        """Expected episode return of a policy that knows the task, where one is easy to compute."""
        return None

    def describe(self, task: Task) -> str:
        return str(task)

    def stratum(self, task: Task) -> str:
        """The kind of task that ``stratified`` sampling spreads the groups over; by default each task is its
        own kind. Twowalk's, for one: the edge its goal lies on."""
        return json.dumps(task, sort_keys=True)


SAMPLING_MODES = ("balanced", "stratified", "independent")


class TaskSampler:
    """Draws the tasks of a run, for all groups.

    ``"balanced"`` deals from a shuffled deck of ``task_set()`` (reshuffled when used up): the marginal
    is still uniform, but groups that start together get different tasks, so the first φ updates
    already mix tasks. Without it, Moving Bandits often starts with most groups on one goal and both
    sub-policies learn that goal (the collapse users of the original code reported).

    ``"stratified"`` keeps the groups spread over the distribution's strata (``stratum(task)``) all run
    long: each task comes from the stratum least represented among the ``groups - 1`` tasks dealt
    before it (ties broken at random), and within a stratum from its own shuffled deck. Staggered
    groups finish their tasks in the order they were dealt, so those are the other groups' current
    tasks: with Twowalk's two edges and 4 groups, always 2 on each, where a deck lets 3 or 4 groups
    share an edge for a whole task and φ learns from that edge alone meanwhile.

    ``"independent"`` (or a distribution without a finite task set) draws i.i.d. with
    ``distribution.sample``.
    """

    def __init__(self, distribution: TaskDistribution, rng: np.random.Generator, mode: str = "balanced",
                 groups: int = 1) -> None:
        if mode not in SAMPLING_MODES:
            raise ValueError(f"task sampling must be one of {', '.join(SAMPLING_MODES)}, got {mode!r}")
        self.distribution, self.rng, self.mode = distribution, rng, mode
        self.tasks = distribution.task_set() if mode != "independent" else None
        if mode == "stratified" and self.tasks is None:
            raise ValueError(f"stratified task sampling needs a finite task set, and {distribution.name!r} has "
                             "none (it implements sample() only); use balanced or independent")
        self.deck: list[int] = []
        self.window = max(int(groups) - 1, 0)
        self.strata: dict[str, list[int]] = {}  # stratum -> indices into tasks, in task-set order
        if mode == "stratified":
            for i, task in enumerate(self.tasks):
                self.strata.setdefault(str(distribution.stratum(task)), []).append(i)  # str: JSON checkpoint keys
        self.decks: dict[str, list[int]] = {name: [] for name in self.strata}
        self.recent: list[str] = []  # the strata of the last `window` tasks dealt

    def __call__(self) -> Task:
        if self.tasks is None:
            return self.distribution.sample(self.rng)
        if self.mode == "stratified":
            return self.tasks[self._stratified()]
        if not self.deck:
            self.deck = self.rng.permutation(len(self.tasks)).tolist()
        return self.tasks[self.deck.pop()]

    def _stratified(self) -> int:
        counts = {name: self.recent.count(name) for name in self.strata}
        fewest = min(counts.values())
        candidates = [name for name in self.strata if counts[name] == fewest]
        name = candidates[int(self.rng.integers(len(candidates)))] if len(candidates) > 1 else candidates[0]
        if not self.decks[name]:
            members = self.strata[name]
            self.decks[name] = [members[i] for i in self.rng.permutation(len(members))]
        if self.window:
            self.recent = (self.recent + [name])[-self.window:]
        return self.decks[name].pop()

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "deck": list(self.deck),
                "decks": {k: list(v) for k, v in self.decks.items()}, "recent": list(self.recent)}

    def load_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.deck = list(state["deck"])
        # checkpoints from before stratified sampling have neither key (and were not stratified)
        self.decks.update({k: list(v) for k, v in state.get("decks", {}).items() if k in self.decks})
        self.recent = [k for k in state.get("recent", []) if k in self.strata]


def check_same_spaces(distribution: TaskDistribution, rng: np.random.Generator, samples: int = 8) -> None:
    """Every task of a distribution must present the same spaces (learners are built once for all) and be
    JSON data (tasks are logged and checkpointed)."""
    env = distribution.make_env()
    try:
        ref = (env.observation_space, env.action_space)
        for _ in range(samples):
            task = distribution.sample(rng)
            try:
                json.dumps(task)
            except TypeError as exc:
                raise ValueError(f"task {task!r} of {distribution.name!r} is not JSON data ({exc}); a task is plain "
                                 "data: numbers, strings, lists, dicts") from None
            env.reset(options={"task": task})
            if (env.observation_space, env.action_space) != ref:
                raise ValueError(f"task {task!r} of {distribution.name!r} changes the spaces from {ref} to "
                                 f"{(env.observation_space, env.action_space)}; all tasks must share them")
    finally:
        env.close()
