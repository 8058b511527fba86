"""Pictures of the Half-Cheetah that need no OpenGL: stick figures, filmstrips and clips.

Everything here works from *poses*: arrays of shape (10, 2) holding the (x, z) positions of the
paper's chain points 0..9 (see :meth:`felis.envs.half_cheetah.HalfCheetahEnv.chain_points`), so a
trial can be recorded cheaply and drawn later.

- :class:`StickFigureRenderer` draws one pose as an RGB frame, side view, following the robot.
- :func:`filmstrip` draws a sequence of poses along the ground, in the style of the paper's Fig. 3;
  :func:`filmstrips` draws several, one under the other at one scale.
- :func:`record_poses` runs a policy for a trial and returns its poses.
- :func:`save_clip` writes frames as a GIF (imageio) or MP4 (needs the optional imageio-ffmpeg);
  :func:`save_pose_clip` renders poses to frames at a real-time frame rate and writes them.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from felis.envs.rollout import rollout

__all__ = [
    "StickFigureRenderer",
    "filmstrip",
    "filmstrips",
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


#: Inches of picture per metre of track: the robot (about 1 m long) is drawn about 1.2 in long.
_INCHES_PER_METRE = 1.2
_LABEL_POINTS = 8.0
_MARGIN = 0.3  # inches left and right of the rows
_TICKS = 0.45  # inches under each row for its x ticks
_TITLE = 0.35  # inches over a row that has a title


def filmstrip(
    poses: Sequence[Any] | np.ndarray,
    *,
    count: int | None = None,
    spread: float | None = None,
    dt: float | None = None,
    start: float = 0.0,
    title: str | None = None,
    width: float = 10.0,
) -> Any:
    """Draw a sequence of poses along the ground, as in the paper's Fig. 3.

    Each pose is drawn at its own x position, so a running robot's poses spread out along the
    track; ``spread`` adds a further horizontal offset per drawn pose to separate the poses of
    a slow one. Later poses are drawn darker. The scale is fixed (the robot about 1.2 in long):
    a strip longer than ``width`` is wrapped into rows. Time labels that would overlap are
    left out.

    Args:
        poses: Poses of shape (10, 2), e.g. from :func:`record_poses`, in time order.
        count: How many poses to draw, evenly spaced over the sequence (all if it is larger);
            by default about one per body length of track covered (6 at least).
        spread: Extra horizontal offset in metres between consecutive drawn poses; by default
            what keeps consecutive poses about a body length apart.
        dt: Time between consecutive poses in seconds; if given, the drawn poses' times are
            written under them.
        start: The time of the first pose (for the labels).
        title: Optional title.
        width: Width of the figure in inches.

    Returns:
        The matplotlib Figure (save it with ``fig.savefig(path)``).
    """
    return filmstrips([(title, poses)], count=count, spread=spread, dt=dt, start=start, width=width)


def filmstrips(
    strips: Sequence[tuple[str | None, Sequence[Any] | np.ndarray]],
    *,
    count: int | None = None,
    spread: float | None = None,
    dt: float | None = None,
    start: float = 0.0,
    width: float = 10.0,
) -> Any:
    """Several sequences of poses (title, poses), each a :func:`filmstrip` of its own, one
    under the other at the same scale (the paper's Fig. 3: one trial per stage of learning)."""
    if not strips:
        raise ValueError("filmstrips needs at least one (title, poses) strip")
    if count is not None and count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if not width > 2 * _MARGIN + 1:
        raise ValueError(f"width must be more than {2 * _MARGIN + 1:g} inches, got {width!r}")
    row_length = (width - 2 * _MARGIN) / _INCHES_PER_METRE
    rows: list[_Row] = []
    for title, poses in strips:
        if len(poses) == 0:
            raise ValueError("filmstrip needs at least one pose")
        stack = np.stack([_check_pose(p) for p in poses])
        chosen, offset = _choose(stack, count, spread, row_length)
        drawn = stack[chosen].copy()
        drawn[:, :, 0] += offset * np.arange(len(chosen))[:, None]
        times = None if dt is None else start + chosen * dt
        strip = _wrap(drawn, times, title, row_length)
        strip[-1].x_label = "x (m)" + (
            f", each pose shifted {offset:.2f} m further than the one before" if offset else ""
        )
        rows += strip
    return _draw(rows, width, row_length)


@dataclass
class _Row:
    """Poses drawn on one stretch of ground."""

    poses: np.ndarray  # (n, 10, 2), as drawn
    times: np.ndarray | None  # seconds, for the labels
    left: float  # metres: the row's left edge
    title: str | None
    shades: np.ndarray  # one colour per pose, darker later in the strip
    x_label: str | None = None  # under a strip's last row


def _choose(
    stack: np.ndarray, count: int | None, spread: float | None, row_length: float
) -> tuple[np.ndarray, float]:
    # Which poses to draw and how far to shift each from the last: about a body length apart,
    # and at least a row's worth of poses for a robot that hardly moves.
    n = len(stack)
    centre = stack[:, :, 0].mean(axis=1)
    body = max(float(np.median(np.ptp(stack[:, :, 0], axis=1))), 0.3)
    gap = 1.1 * body
    if count is None:
        fewest = max(2, int((row_length - body - 0.3) / gap) + 1)
        count = int(np.clip(round(abs(centre[-1] - centre[0]) / gap) + 1, fewest, 40))
    chosen = (
        np.arange(n)
        if count >= n
        else np.unique(np.round(np.linspace(0, n - 1, count)).astype(int))
    )
    if spread is None:
        advance = np.diff(centre[chosen])
        spread = max(0.0, gap - float(np.median(advance))) if len(advance) else 0.0
        spread = spread if spread > 0.25 * gap else 0.0  # a running robot: its true positions
    return chosen, float(spread)


def _wrap(drawn: np.ndarray, times: Any, title: str | None, row_length: float) -> list[_Row]:
    # As few rows as the strip needs, with about as many poses in each; a row starts just left
    # of its first pose, so every row fits however unevenly the robot moved.
    from matplotlib import colormaps

    shades = colormaps["copper"](np.linspace(0.75, 0.15, len(drawn)))
    pad = 0.15
    rows_needed = np.ceil((np.ptp(drawn[:, :, 0]) + 2 * pad) / row_length)
    per_row = int(np.ceil(len(drawn) / max(1, rows_needed)))
    rows, first = [], 0
    while first < len(drawn):
        left = float(drawn[first, :, 0].min()) - pad
        last = first + 1
        while (
            last < min(len(drawn), first + per_row)
            and float(drawn[last, :, 0].max()) + pad <= left + row_length
        ):
            last += 1
        part = slice(first, last)
        times_part = None if times is None else times[part]
        rows.append(
            _Row(drawn[part], times_part, left, title if first == 0 else None, shades[part])
        )
        first = last
    return rows


def _draw(rows: list[_Row], width: float, row_length: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scale = _INCHES_PER_METRE
    label_band = 1.6 * _LABEL_POINTS / 72 / scale + 0.04  # metres under the ground for labels
    layout = []  # per row: its z range and its height in inches with ticks and title
    for row in rows:
        top = max(float(row.poses[:, :, 1].max()), 0.8) + 0.05
        bottom = -label_band if row.times is not None else -0.05
        layout.append((bottom, top, (top - bottom) * scale + _TICKS + (_TITLE if row.title else 0)))
    height = sum(h for _, _, h in layout) + 0.1
    fig = Figure(figsize=(width, height), facecolor="white")
    FigureCanvasAgg(fig)
    y = height
    axes = []
    for row, (bottom, top, h) in zip(rows, layout, strict=True):
        y -= h
        ax = fig.add_axes(
            (
                _MARGIN / width,
                (y + _TICKS) / height,
                row_length * scale / width,
                (top - bottom) * scale / height,
            )
        )
        # The box is sized in inches from the limits, so a metre is as long across as up.
        ax.set_xlim(row.left, row.left + row_length)
        ax.set_ylim(bottom, top)
        for pose, shade in zip(row.poses, row.shades, strict=True):
            ax.plot(pose[:, 0], pose[:, 1], color=shade, linewidth=2.0, solid_capstyle="round")
            ax.plot(
                pose[:, 0], pose[:, 1], linestyle="none", marker="o", markersize=2.5, color=shade
            )
        ax.axhline(0.0, color=_GROUND_COLOR, linewidth=1.0)
        if row.times is not None:
            for pose, t in zip(row.poses, row.times, strict=True):
                x = float(pose[:, 0].mean())
                ax.text(x, -0.03, f"{t:.2f} s", ha="center", va="top", fontsize=_LABEL_POINTS)
        ax.set_yticks([])
        for side in ("left", "right", "top"):
            ax.spines[side].set_visible(False)
        if row.title:
            ax.set_title(row.title, fontsize=10)
        axes.append(ax)
    for ax, row in zip(axes, rows, strict=True):
        ax.tick_params(labelsize=7)
        if row.x_label:
            ax.set_xlabel(row.x_label, fontsize=8, labelpad=1)
    _drop_overlapping_labels(fig)
    return fig


def _drop_overlapping_labels(fig: Any) -> None:
    # A label that would touch the one before it (close poses of a slow gait) is left out.
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        kept = None
        for text in list(ax.texts):
            box = text.get_window_extent(renderer).expanded(1.15, 1.0)
            if kept is not None and box.overlaps(kept):
                text.remove()
            else:
                kept = box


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
    poses: Sequence[Any] | np.ndarray,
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
