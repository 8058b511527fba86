"""Pictures of the Half-Cheetah that need no OpenGL: stick figures, filmstrips and clips.

Everything here works from *poses*: arrays of shape (10, 2) holding the (x, z) positions of the
paper's chain points 0..9 (see :meth:`felis.envs.half_cheetah.HalfCheetahEnv.chain_points`), so a
trial can be recorded cheaply and drawn later.

- :class:`StickFigureRenderer` draws one pose as an RGB frame, side view, following the robot.
- :func:`filmstrip` draws a sequence of poses along the ground, in the style of the paper's Fig. 3.
- :func:`record_poses` runs a policy for a trial and returns its poses.
- :func:`save_clip` writes frames as a GIF (imageio) or MP4 (needs the optional imageio-ffmpeg);
  :func:`save_pose_clip` renders poses to frames at a real-time frame rate and writes them.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from felis.envs.rollout import rollout

__all__ = [
    "StickFigureRenderer",
    "filmstrip",
    "record_poses",
    "save_clip",
    "save_pose_clip",
]

_LINK_COLOR = "#8c5a2b"
_JOINT_COLOR = "#2b2b2b"
_GROUND_COLOR = "#555555"
_SKY_COLOR = "#f4f4f0"


def _check_pose(points: Any) -> np.ndarray:
    pose = np.asarray(points, dtype=np.float64)
    if pose.shape != (10, 2):
        raise ValueError(
            f"a pose must have shape (10, 2) (chain points 0..9, x and z), got {pose.shape}"
        )
    return pose


def _new_figure(width: int, height: int, dpi: int) -> tuple[Any, Any]:
    # The object-oriented API with an Agg canvas: no pyplot state, no GUI backend, thread-safe.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor=_SKY_COLOR)
    FigureCanvasAgg(fig)
    return fig, fig.canvas


class StickFigureRenderer:
    """Draw poses of the chain as RGB frames, a side view that follows the robot.

    The figure is built once and only the line data change per frame, so a frame costs a few
    milliseconds.

    Args:
        width: Frame width in pixels.
        height: Frame height in pixels.
        view_width: Width of the visible strip of ground in metres.
        ground_marks: Spacing in metres of the marks on the ground that show the motion.
        dpi: Resolution used to size lines and text.
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        *,
        view_width: float = 2.5,
        ground_marks: float = 0.25,
        dpi: int = 100,
    ) -> None:
        if width < 16 or height < 16:
            raise ValueError(f"frame size must be at least 16x16 pixels, got {width}x{height}")
        if view_width <= 0 or ground_marks <= 0:
            raise ValueError("view_width and ground_marks must be positive")
        self.width, self.height = int(width), int(height)
        self.view_width = float(view_width)
        self._marks = float(ground_marks)
        self._fig, self._canvas = _new_figure(self.width, self.height, dpi)
        ax = self._fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        ax.set_facecolor(_SKY_COLOR)
        view_height = self.view_width * self.height / self.width
        self._z_range = (-0.12 * view_height, 0.88 * view_height)
        ax.set_ylim(*self._z_range)
        # The limits keep the frame's aspect ratio, so metres are square without set_aspect.
        ax.axhspan(self._z_range[0], 0.0, color="#d9d6cc", zorder=0)
        ax.axhline(0.0, color=_GROUND_COLOR, linewidth=1.5, zorder=1)
        (self._marks_line,) = ax.plot([], [], color=_GROUND_COLOR, linewidth=1.0, zorder=1)
        (self._links,) = ax.plot(
            [], [], color=_LINK_COLOR, linewidth=4.0, solid_capstyle="round", zorder=3
        )
        (self._joints,) = ax.plot(
            [], [], linestyle="none", marker="o", markersize=4.5, color=_JOINT_COLOR, zorder=4
        )
        self._ax = ax

    def render(self, points: Any, center_x: float | None = None) -> np.ndarray:
        """Return the frame (height, width, 3) uint8 of one pose.

        Args:
            points: A pose, shape (10, 2).
            center_x: Horizontal centre of the view in metres; the pose's mean x by default.
        """
        pose = _check_pose(points)
        cx = float(pose[:, 0].mean()) if center_x is None else float(center_x)
        left, right = cx - self.view_width / 2, cx + self.view_width / 2
        self._ax.set_xlim(left, right)
        first = np.ceil(left / self._marks) * self._marks
        xs = np.arange(first, right + self._marks, self._marks)
        # Short slanted strokes below the ground line, one polyline with NaN breaks.
        marks = np.full((len(xs), 3, 2), np.nan)
        marks[:, 0] = np.column_stack([xs, np.zeros_like(xs)])
        marks[:, 1] = np.column_stack([xs - 0.04, np.full_like(xs, -0.05)])
        self._marks_line.set_data(marks[:, :, 0].ravel(), marks[:, :, 1].ravel())
        self._links.set_data(pose[:, 0], pose[:, 1])
        self._joints.set_data(pose[:, 0], pose[:, 1])
        self._canvas.draw()
        return np.asarray(self._canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        """Release the figure."""
        self._fig.clear()


def filmstrip(
    poses: Sequence[Any],
    *,
    count: int | None = 12,
    spread: float = 0.0,
    dt: float | None = None,
    ax: Any = None,
    title: str | None = None,
    width: float = 10.0,
) -> Any:
    """Draw a sequence of poses along the ground, as in the paper's Fig. 3.

    Each pose is drawn at its own x position, so a running robot's poses spread out along the
    track; ``spread`` adds a further horizontal offset per drawn pose to separate the poses of a
    slow one. Later poses are drawn darker.

    Args:
        poses: Poses of shape (10, 2), e.g. from :func:`record_poses`, in time order.
        count: How many poses to draw, evenly spaced over the sequence (all if ``None``).
        spread: Extra horizontal offset in metres between consecutive drawn poses.
        dt: Time between consecutive poses in seconds; if given, the drawn poses' times are
            written under them.
        ax: A matplotlib Axes to draw into; a new figure is made if ``None``.
        title: Optional title.
        width: Width in inches of a new figure.

    Returns:
        The matplotlib Figure (save it with ``fig.savefig(path)``).
    """
    if len(poses) == 0:
        raise ValueError("filmstrip needs at least one pose")
    if count is not None and count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    stack = np.stack([_check_pose(p) for p in poses])
    n = len(stack)
    chosen = (
        np.arange(n)
        if count is None or count >= n
        else np.unique(np.round(np.linspace(0, n - 1, count)).astype(int))
    )
    drawn = stack[chosen].copy()
    drawn[:, :, 0] += spread * np.arange(len(chosen))[:, None]

    if ax is None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        x_extent = float(np.ptp(drawn[:, :, 0])) + 0.4
        z_extent = max(float(drawn[:, :, 1].max()), 0.8) + 0.3
        height = max(1.5, min(6.0, width * z_extent / x_extent + 0.6))
        fig = Figure(figsize=(width, height), facecolor="white")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
    fig = ax.figure

    from matplotlib import colormaps

    shades = colormaps["copper"](np.linspace(0.75, 0.15, len(chosen)))
    for pose, shade in zip(drawn, shades, strict=True):
        ax.plot(pose[:, 0], pose[:, 1], color=shade, linewidth=2.0, solid_capstyle="round")
        ax.plot(pose[:, 0], pose[:, 1], linestyle="none", marker="o", markersize=2.5, color=shade)
    x_low, x_high = float(drawn[:, :, 0].min()) - 0.2, float(drawn[:, :, 0].max()) + 0.2
    ax.axhline(0.0, color=_GROUND_COLOR, linewidth=1.0)
    if dt is not None:
        last_label = -np.inf
        for index, pose in zip(chosen, drawn, strict=True):
            x = float(pose[:, 0].mean())
            if x - last_label < 0.3:  # overlapping poses: label only the first of a cluster
                continue
            last_label = x
            ax.text(x, -0.08, f"{index * dt:.2f} s", ha="center", va="top", fontsize=7)
    ax.set_xlim(x_low, x_high)
    ax.set_ylim(-0.2 if dt is not None else -0.05, max(float(drawn[:, :, 1].max()), 0.8) + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_yticks([])
    for side in ("left", "right", "top"):
        ax.spines[side].set_visible(False)
    if title:
        ax.set_title(title)
    return fig


def record_poses(
    env: Any,
    policy: Callable[[np.ndarray], Any],
    *,
    seed: int | None = None,
    max_steps: int | None = None,
) -> np.ndarray:
    """Run ``policy`` for one trial of ``env`` and return its poses, shape (steps + 1, 10, 2).

    Args:
        env: A ``felis/HalfCheetah-v0`` environment (wrapped or not).
        policy: Maps a state to an action.
        seed: Seed for the trial's reset.
        max_steps: Stop after this many control steps even if the trial goes on.
    """
    base = env.unwrapped
    if not hasattr(base, "chain_points"):
        raise TypeError(f"{base!r} has no chain_points(); record_poses needs felis/HalfCheetah-v0")
    poses = []
    for step in rollout(env, policy, seed=seed, max_steps=max_steps):
        if step.info.get("unstable"):  # the state is the last good one: already drawn
            break
        poses.append(base.chain_points())
    return np.stack(poses)


def save_clip(path: str | Path, frames: Iterable[np.ndarray], fps: float = 25.0) -> Path:
    """Write RGB frames (height, width, 3) uint8 as a GIF or MP4 clip, chosen by the suffix.

    GIF needs only imageio (and Pillow, which matplotlib brings). MP4 needs the optional
    ``imageio-ffmpeg`` package (``pip install imageio-ffmpeg`` or ``pip install felis[video]``).

    Returns:
        The path written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"clip path must end in .gif or .mp4, got {path.name!r}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    if suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise ImportError(
            "writing MP4 clips needs the optional package imageio-ffmpeg: "
            "pip install imageio-ffmpeg (or pip install 'felis[video]'), or write a .gif"
        )
    stack = [np.asarray(f) for f in frames]
    if not stack:
        raise ValueError("a clip needs at least one frame")
    shape = stack[0].shape
    for frame in stack:
        if frame.shape != shape or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(
                f"frames must all have the same shape (height, width, 3), got {frame.shape} "
                f"and {shape}"
            )
    import imageio.v3 as iio

    pixels = np.stack(stack).astype(np.uint8, copy=False)
    if suffix == ".gif":
        # GIF stores durations in milliseconds; loop=0 repeats forever.
        iio.imwrite(path, pixels, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        # H.264 (yuv420p) needs even sizes: repeat the last row/column where needed.
        pad_rows, pad_cols = pixels.shape[1] % 2, pixels.shape[2] % 2
        if pad_rows or pad_cols:
            pixels = np.pad(pixels, ((0, 0), (0, pad_rows), (0, pad_cols), (0, 0)), mode="edge")
        iio.imwrite(path, pixels, extension=".mp4", fps=fps, macro_block_size=1)
    return path


def save_pose_clip(
    path: str | Path,
    poses: Sequence[Any],
    *,
    dt: float = 0.01,
    fps: float = 25.0,
    width: int = 480,
    height: int = 270,
) -> Path:
    """Render poses recorded every ``dt`` seconds as a real-time stick-figure clip.

    Poses are subsampled to about ``fps`` frames per second of robot time.

    Returns:
        The path written.
    """
    if len(poses) == 0:
        raise ValueError("a clip needs at least one pose")
    stride = max(1, round(1.0 / (fps * dt)))
    renderer = StickFigureRenderer(width, height)
    try:
        frames = [renderer.render(p) for p in list(poses)[::stride]]
    finally:
        renderer.close()
    return save_clip(path, frames, fps=1.0 / (stride * dt))
