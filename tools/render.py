"""What a trained hierarchy does, as pictures: a video of an episode, and each sub-policy's movement.

``episode`` plays one episode of a run's hierarchy in a single rendering env: the master of a group
picks a sub-policy every N steps (or one sub-policy is forced for the whole episode, as the
original's ``--force_subpolicy``). Every frame carries a strip along its top in the colour of the
sub-policy that acted, so a video shows the switches. ``movement_picture`` draws, for a 2D task,
where each sub-policy takes the agent when it alone acts: the mean step direction in each patch
of the world, as arrows on a frame of the world.

Learners act with ``training=False`` here (a population learner acts with its mean). imageio
(video, the ``video`` extra) and matplotlib (pictures, the ``plots`` extra) are imported only when a
file is written.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mlsh_core.extras import MissingExtraError, require
from mlsh_core.learner import LearnerContext
from mlsh_core.rollout import collect_rollout
from mlsh_core.tasks import Task, TaskDistribution
from mlsh_learners.baseline_masters import FixedChoice

# one colour per sub-policy (matplotlib's tab10), as RGB bytes
SUB_COLORS = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                       (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)], np.uint8)
VIDEO_SUFFIXES = (".gif", ".mp4")
PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")
_STRIP = 6  # pixels of the sub-policy colour strip on each frame
FPS = 20.0  # frames per second of a video
PICTURE_EPISODES = 8  # forced episodes per sub-policy in a movement picture


@dataclass
class Episode:
    task: Task
    subs: np.ndarray  # (T,) the sub-policy that acted at each step
    rewards: np.ndarray  # (T,)
    frames: list[np.ndarray] = field(default_factory=list)  # T + 1 frames (the first after reset) if rendered
    positions: list[Any] = field(default_factory=list)  # T + 1 agent positions (pixels or xy) if recorded
    final_info: dict = field(default_factory=dict)  # the env's info after the episode's last step

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())


def _check_sub(sub: int | None, num_subs: int) -> None:
    if sub is not None and not 0 <= sub < num_subs:
        raise ValueError(f"--sub must be a sub-policy index in 0..{num_subs - 1}, got {sub}")


class _Recorder(gym.Wrapper):
    """Keeps what the rollout does not: every frame, the exact rewards and the agent's position, after the
    reset and after each step (before the vector env's autoreset replaces the final state). The caller owns
    the env, so closing the vector env around it leaves the env open."""

    def __init__(self, env: gym.Env, render: bool, position: str | None) -> None:
        super().__init__(env)
        self.draw, self.position = render, position
        self.frames: list[np.ndarray] = []
        self.positions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.infos: list[dict] = []

    def _record(self) -> None:
        if self.draw:
            self.frames.append(self.env.render())
        if self.position:
            self.positions.append(np.array(getattr(self.env.unwrapped, self.position), float))

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        out = self.env.reset(**kwargs)
        self._record()
        return out

    def step(self, action: Any) -> tuple[Any, ...]:
        out = self.env.step(action)
        self.rewards.append(float(out[1]))
        self.infos.append(out[4])
        self._record()
        return out

    def close(self) -> None:
        pass


def episode(env: Any, subs: list, macro_duration: int, task: Task, *, master: Any = None, master_env_id: int = 0,
            sub: int | None = None, seed: int = 0, max_steps: int | None = None, render: bool = True,
            position: str | None = None) -> Episode:
    """Play one episode on ``task``; the master chooses every ``macro_duration`` steps unless ``sub`` is forced.

    ``env`` is a single gymnasium env (made with ``render_mode="rgb_array"`` when ``render``);
    ``position`` names an attribute of ``env.unwrapped`` (e.g. ``agent_pixel`` or ``agent_xy``) to
    record after every step. The hierarchy runs through the training rollout (``collect_rollout``, a
    forced sub-policy as a ``fixed-choice`` master) on a one-env vector env, for ``max_steps`` steps or
    the env's time limit, cut at the end of the first episode.
    """
    _check_sub(sub, len(subs))
    if sub is None and master is None:
        raise ValueError("give a master to choose the sub-policies, or force one with sub=k")
    steps = max_steps or getattr(env.spec, "max_episode_steps", None)
    if not steps:
        raise ValueError("the env has no time limit (env.spec.max_episode_steps): give max_steps")
    if sub is not None:
        space = gym.spaces.Discrete(len(subs))
        context = LearnerContext(role="master", index=0, num_envs=1, macro_duration=macro_duration, warmup=1,
                                 joint=1, rollout_steps=steps)
        master = FixedChoice(env.observation_space, space, context, {"choice": sub}, 0)
    recorder = _Recorder(env, render, position)
    vec = gym.vector.SyncVectorEnv([lambda: recorder], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    try:
        rollout = collect_rollout(vec, master, subs, task=task, steps=steps, macro_duration=macro_duration,
                                  rng=np.random.default_rng(seed), env_ids=np.array([master_env_id]),
                                  train_master=False)
    finally:
        vec.close()
    ended = np.flatnonzero(rollout.terminated[:, 0] | rollout.truncated[:, 0])
    length = int(ended[0]) + 1 if ended.size else steps
    chosen = rollout.sub_choice[:length, 0].copy()
    frames = recorder.frames[:1] + [_with_strip(f, int(k)) for f, k in zip(recorder.frames[1:length + 1], chosen)]
    return Episode(task, chosen, np.array(recorder.rewards[:length]), frames, recorder.positions[:length + 1],
                   dict(recorder.infos[length - 1]) if recorder.infos else {})


def _with_strip(frame: np.ndarray, k: int) -> np.ndarray:
    frame = np.array(frame, dtype=np.uint8, copy=True)
    frame[:_STRIP] = SUB_COLORS[k % len(SUB_COLORS)]
    return frame


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = FPS) -> Path:
    """Write frames as a GIF or an MP4 (by the suffix); MP4 needs imageio-ffmpeg."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"video file must end in one of {', '.join(VIDEO_SUFFIXES)}, got {path.name!r}")
    if not frames:
        raise ValueError("no frames to write")
    imageio = require("imageio.v2", f"writing {path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial" + path.suffix)  # an interrupted write never leaves a broken file
    if suffix == ".gif":
        imageio.mimsave(tmp, [np.asarray(f, np.uint8) for f in frames], duration=1000.0 / fps, loop=0)
    else:
        try:
            writer = imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1, quality=7)
        except (ImportError, ValueError, RuntimeError) as exc:
            raise MissingExtraError(f"writing {path.name} needs ffmpeg through imageio-ffmpeg: pip install "
                                    f"'mlsh[video]', or write a .gif ({exc})") from exc
        with writer:
            for f in frames:
                writer.append_data(np.asarray(f, np.uint8))
    tmp.replace(path)
    return path


def movement_field(tracks: list[np.ndarray], shape: tuple[int, int], bins: int) -> tuple[np.ndarray, ...]:
    """Mean step (d_row, d_col) per patch of a ``bins`` x ``bins`` grid over an image of ``shape``.

    ``tracks`` are (T+1, 2) pixel positions; a step counts in the patch it starts in. Returns patch
    centres (rows, cols), mean steps (d_rows, d_cols) and step counts, each (bins, bins).
    """
    height, width = shape
    sums = np.zeros((bins, bins, 2))
    counts = np.zeros((bins, bins))
    for track in tracks:
        track = np.asarray(track, float)
        if len(track) < 2:
            continue
        start, step = track[:-1], np.diff(track, axis=0)
        r = np.clip((start[:, 0] / height * bins).astype(int), 0, bins - 1)
        c = np.clip((start[:, 1] / width * bins).astype(int), 0, bins - 1)
        np.add.at(sums, (r, c), step)
        np.add.at(counts, (r, c), 1)
    mean = np.where(counts[..., None] > 0, sums / np.maximum(counts, 1)[..., None], 0.0)
    centres_r = (np.arange(bins) + 0.5) * height / bins
    centres_c = (np.arange(bins) + 0.5) * width / bins
    rows, cols = np.meshgrid(centres_r, centres_c, indexing="ij")
    return rows, cols, mean[..., 0], mean[..., 1], counts


def movement_picture(tasks: TaskDistribution, subs: list, path: str | Path, *, episodes: int = PICTURE_EPISODES,
                     seed: int = 0,
                     max_steps: int | None = None, bins: int = 13, task: Task = None) -> Path:
    """One panel per sub-policy: arrows of its mean movement over ``episodes`` forced episodes on the world.

    All episodes start from the same reset (``seed``), the world drawn underneath; they differ by the
    sub-policies' own sampling. Needs a 2D task whose env says where its agent is drawn (``env.unwrapped.agent_pixel``).
    """
    env = tasks.make_env(render_mode="rgb_array")
    try:
        if not hasattr(env.unwrapped, "agent_pixel"):
            raise ValueError(f"task {tasks.name!r} has no agent_pixel on its env: the movement picture is for the "
                             "2D tasks; write a video instead (--out FILE.gif or .mp4)")
        task = tasks.sample(np.random.default_rng(seed)) if task is None else task
        panels, background = [], None
        for k in range(len(subs)):  # every episode in the same world (one env seed): the policy's sampling varies
            tracks = []
            for _ in range(episodes):
                ep = episode(env, subs, 1, task, sub=k, seed=seed, max_steps=max_steps, render=background is None,
                             position="agent_pixel")
                background = ep.frames[0] if background is None else background  # the world after the reset
                tracks.append(ep.positions)
            panels.append(tracks)
    finally:
        env.close()
    return _draw_movement(background, panels, Path(path), bins, f"{tasks.name}, task {tasks.describe(task)}")


def _draw_movement(background: np.ndarray, panels: list[list[np.ndarray]], path: Path, bins: int,
                   title: str) -> Path:
    if path.suffix.lower() not in PICTURE_SUFFIXES:
        raise ValueError(f"picture file must end in one of {', '.join(PICTURE_SUFFIXES)}, got {path.name!r}")
    from mlsh_tools.plots import pyplot

    plt = pyplot(f"drawing {path.name}")
    height, width = background.shape[:2]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.4), squeeze=False)
    for k, (ax, tracks) in enumerate(zip(axes[0], panels)):
        ax.imshow(background, alpha=0.45)
        color = SUB_COLORS[k % len(SUB_COLORS)] / 255.0
        for track in tracks:  # faint trajectories under the arrows
            track = np.asarray(track)
            ax.plot(track[:, 1], track[:, 0], color=color, alpha=0.3, lw=1.0)
        rows, cols, dr, dc, counts = movement_field(tracks, (height, width), bins)
        seen = counts > 0
        norm = np.hypot(dr, dc)
        scale = np.where(norm > 0, 1.0 / np.maximum(norm, 1e-9), 0.0) * (0.4 * min(height, width) / bins)
        ax.quiver(cols[seen], rows[seen], (dc * scale)[seen], (-dr * scale)[seen], color=color, angles="xy",
                  scale_units="xy", scale=1.0, width=0.012)
        ax.set_title(f"sub-policy {k}")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def displacements(env: Any, subs: list, macro_duration: int, task: Task, master: Any = None, *, episodes: int = 4,
                  seed: int = 0, position: str = "agent_xy", master_env_id: int = 0,
                  max_steps: int | None = None, final_infos: list | None = None) -> dict[int, np.ndarray]:
    """Displacement of the agent over each macro step, grouped by the sub-policy that acted in it.

    With a master, it chooses (``episodes`` episodes); without one, each sub-policy in turn is forced
    for ``episodes`` whole episodes. Returns k -> (macro steps, dim): the mean row is the direction
    that sub-policy moves the agent in one macro step. ``final_infos``, if given, gets (forced sub-policy
    or None, the env's info after the episode's last step) per episode (e.g. the Ant's ``falls``).
    """
    rng = np.random.default_rng(seed)
    out: dict[int, list[np.ndarray]] = {k: [] for k in range(len(subs))}
    plays = [None] * episodes if master is not None else [k for k in range(len(subs)) for _ in range(episodes)]
    for forced in plays:
        ep = episode(env, subs, macro_duration, task, master=master, master_env_id=master_env_id, sub=forced,
                     seed=int(rng.integers(2**31)), render=False, position=position, max_steps=max_steps)
        if final_infos is not None:
            final_infos.append((forced, ep.final_info))
        pos = np.asarray(ep.positions)
        for start in range(0, len(ep.subs), macro_duration):
            stop = min(start + macro_duration, len(ep.subs))
            out[int(ep.subs[start])].append(pos[stop] - pos[start])
    dim = next((len(d) for v in out.values() for d in v), 2)
    return {k: np.array(v, dtype=float).reshape(len(v), dim) for k, v in out.items()}  # (0, dim): never chosen
