"""``felis render``: a clip (GIF or MP4) of one trial of the mean action, and a filmstrip PNG in
the style of the paper's Fig. 3 (the robot's poses drawn along the track)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

from felis import envs
from felis.atomic import atomic_file
from felis.config import make_environment
from felis.envs.render import filmstrip as draw_filmstrip
from felis.envs.render import save_clip, save_pose_clip
from felis.envs.robot import control_period
from felis.envs.rollout import rollout
from felis.errors import FelisError
from felis.runs import check_fits_env, policy_source

__all__ = ["render_trial"]


def render_trial(
    source: Any,
    *,
    video: str | Path | None = None,
    filmstrip: str | Path | None = None,
    env: str | None = None,
    seed: int = 1_000_000,
    seconds: float | None = None,
    start: float = 0.0,
    renderer: str = "stick",
    poses: int | None = None,
    spread: float | None = None,
    fps: float = 25.0,
    title: str | None = None,
) -> dict[str, Path]:
    """Runs one trial of the mean action of ``source`` (an agent, a run folder or a
    checkpoint) and draws it.

    Args:
        video: A ``.gif`` or ``.mp4`` path (MP4 needs imageio-ffmpeg), or ``None``.
        filmstrip: A ``.png`` path, or ``None``.
        env: Environment id; the run's by default.
        seed: Seed of the trial's reset.
        seconds: Robot seconds to draw at most (the rest of the trial by default).
        start: Robot seconds of the trial to run before drawing (e.g. past the start-up).
        renderer: ``"stick"`` (matplotlib, no OpenGL) or ``"mujoco"`` (MuJoCo's renderer,
            headless through EGL); environments other than felis/HalfCheetah-v0 always use
            their own ``rgb_array`` rendering.
        poses: Poses in the filmstrip; by default about one per body length of track covered.
        spread: Extra metres between consecutive poses of the filmstrip, to separate them; by
            default what keeps them about a body length apart.
        fps: Frame rate of the clip (robot time runs at real speed).
        title: The filmstrip's title (says the run's robot time by default).

    Returns:
        The paths written, by kind (``"video"``, ``"filmstrip"``).
    """
    if renderer not in ("stick", "mujoco"):
        raise FelisError(f"renderer must be 'stick' or 'mujoco', got {renderer!r}")
    if video is None and filmstrip is None:
        raise FelisError("nothing to render: give a video path, a filmstrip path or both")
    if video is not None and Path(video).suffix.lower() not in (".gif", ".mp4"):
        raise FelisError(f"the clip must be a .gif or .mp4, got {Path(video).name!r}")
    for name, value, least in (("seconds", seconds, 0.0), ("fps", fps, 0.0)):
        if value is not None and not (math.isfinite(value) and value > least):
            raise FelisError(f"{name} must be a number > {least:g}, got {value!r}")
    if not (math.isfinite(start) and start >= 0):
        raise FelisError(f"start must be >= 0 seconds, got {start!r}")
    if spread is not None and not (math.isfinite(spread) and spread >= 0):
        raise FelisError(f"spread must be >= 0 metres, got {spread!r}")
    if poses is not None and poses < 1:
        raise FelisError(f"poses must be >= 1, got {poses}")
    if seed < 0:
        raise FelisError(f"seed must be >= 0, got {seed}")
    agent, config, run_steps = policy_source(source)
    env_id = env or (config.env if config else None)
    if env_id is None:
        raise FelisError("rendering a bare agent needs env=... (an environment id)")
    options = dict(config.env_options) if config and env_id == config.env else {}
    half_cheetah = env_id == envs.HALF_CHEETAH_ID
    use_frames = not half_cheetah or renderer == "mujoco"
    if use_frames:
        options["render_mode"] = "rgb_array"
    environment = make_environment(env_id, options)
    check_fits_env(source, agent, env_id, environment)
    dt = control_period(environment)
    first = int(round(start / dt))
    max_steps = None if seconds is None else first + max(1, int(round(seconds / dt)))
    stride = max(1, round(1.0 / (fps * dt)))

    written: dict[str, Path] = {}
    frames: list[np.ndarray] = []
    trace: list[np.ndarray] = []
    base = environment.unwrapped
    steps = 0
    try:
        for step in rollout(
            environment, lambda s: agent.act(s, explore=False), seed=seed, max_steps=max_steps
        ):
            if step.info.get("unstable"):  # the state is the last good one: already drawn
                break
            steps = step.index
            if steps < first:
                continue
            if half_cheetah:
                trace.append(base.chain_points())
            if use_frames and (steps - first) % stride == 0:
                frames.append(_frame(environment, env_id))
    finally:
        environment.close()
    if (half_cheetah and not trace) or (use_frames and not frames):
        raise FelisError(f"the trial ended after {steps * dt:g} s, before start={start:g} s")

    robot = "" if run_steps is None else f" after {run_steps * dt / 3600:.2f} robot hours"
    caption = title or f"{agent.algorithm}, mean action{robot}"
    if video is not None:
        try:
            if use_frames:
                written["video"] = save_clip(video, frames, fps=1.0 / (stride * dt))
            else:
                written["video"] = save_pose_clip(video, trace, dt=dt, fps=fps)
        except ImportError as err:  # MP4 without imageio-ffmpeg: the message says what to install
            raise FelisError(str(err)) from None
    if filmstrip is not None:
        path = Path(filmstrip)
        if path.suffix.lower() != ".png":
            raise FelisError(f"the filmstrip must be a .png, got {path.name!r}")
        if half_cheetah:
            fig = draw_filmstrip(
                trace, count=poses, spread=spread, dt=dt, start=first * dt, title=caption
            )
        else:
            fig = _frame_strip(frames, poses or 12, caption)
        with atomic_file(path) as f:
            fig.savefig(f, dpi=100, format="png")
        written["filmstrip"] = path
    return written


def _frame(environment: Any, env_id: str) -> np.ndarray:
    try:
        return environment.render()
    except DependencyNotInstalled as err:  # e.g. pygame, for Gymnasium's classic-control tasks
        raise FelisError(
            f"rendering {env_id} takes its own renderer, which needs a package that is not "
            f"installed: {str(err).splitlines()[0]} (felis' stick renderer draws only "
            f"{envs.HALF_CHEETAH_ID})"
        ) from None


def _frame_strip(frames: list[np.ndarray], count: int, title: str) -> Any:
    # Environments without chain points: a row of evenly spaced rendered frames.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    chosen = np.unique(np.round(np.linspace(0, len(frames) - 1, min(count, len(frames)))))
    fig = Figure(figsize=(2.0 * len(chosen), 2.4))
    FigureCanvasAgg(fig)
    for i, index in enumerate(chosen.astype(int)):
        ax = fig.add_subplot(1, len(chosen), i + 1)
        ax.imshow(frames[index])
        ax.set_axis_off()
    fig.suptitle(title)
    return fig
