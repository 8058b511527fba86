"""Rendering of felis/HalfCheetah-v0: the stick figure (always) and MuJoCo's OpenGL renderer."""

from __future__ import annotations

import importlib.util

from felis.envs._gl import configure_headless_gl, gl_unavailable_reason

configure_headless_gl()  # before mujoco is imported

import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from felis.envs.half_cheetah import HalfCheetahEnv  # noqa: E402
from felis.envs.render import (  # noqa: E402
    StickFigureRenderer,
    filmstrip,
    record_poses,
    save_clip,
    save_pose_clip,
)

BACKGROUND = np.array([0xF4, 0xF4, 0xF0])


def link_pixels(image):
    """Mask of the stick figure's brown links: red well above blue."""
    rgb = image.astype(int)
    return (rgb[..., 0] - rgb[..., 2] > 60) & (rgb[..., 0] > 80)


def standing_pose(seed=0):
    env = HalfCheetahEnv()
    env.reset(seed=seed)
    return env.chain_points()


def test_stick_figure_draws_the_robot_where_it_is():
    renderer = StickFigureRenderer(320, 240, view_width=2.5)
    pose = standing_pose()
    image = renderer.render(pose)
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    mask = link_pixels(image)
    assert mask.sum() > 300
    rows, cols = np.nonzero(mask)
    # The trunk (about 1 m of the 2.5 m view) is centred; the robot stands on the ground line,
    # which is at 12% of the height from the bottom, and reaches up to about 0.8 m.
    assert 0.5 * 320 / 2.5 < np.ptp(cols) < 1.8 * 320 / 2.5
    assert abs(cols.mean() - 160) < 40
    ground_row = 240 - 0.12 * 240
    assert ground_row - 15 < rows.max() <= ground_row + 2
    # Another pose (lifted, tilted) draws differently; empty sky stays background.
    lifted = pose + [0.0, 0.3]
    other = renderer.render(lifted)
    assert link_pixels(other).sum() > 300 and not np.array_equal(other, image)
    assert np.all(image[2, 2] == BACKGROUND)
    renderer.close()
    with pytest.raises(ValueError, match="shape"):
        StickFigureRenderer().render(np.zeros((9, 2)))


def test_env_renders_stick_frames_without_opengl():
    env = HalfCheetahEnv(render_mode="rgb_array", renderer="stick", width=200, height=150)
    env.reset(seed=0)
    frame = env.render()
    assert frame is not None and frame.shape == (150, 200, 3) and link_pixels(frame).sum() > 100
    env.close()
    assert HalfCheetahEnv().render() is None


def gait(k, obs):
    a = np.zeros(6)
    a[0] = a[3] = 30.0 * np.sin(2 * np.pi * 3.0 * k * 0.01)
    return a


def test_filmstrip_and_clips(tmp_path):
    env = HalfCheetahEnv()
    steps = iter(range(10**6))
    poses = record_poses(env, lambda obs: gait(next(steps), obs), seed=0, max_steps=60)
    assert poses.shape == (61, 10, 2)
    np.testing.assert_array_equal(poses[0][4], poses[0][6])

    fig = filmstrip(poses, count=6, dt=0.01, title="test")
    assert sum(len(ax.lines) for ax in fig.axes) >= 12  # two artists per pose
    fig.savefig(tmp_path / "strip.png")
    strip = iio.imread(tmp_path / "strip.png")
    assert strip.shape[1] > strip.shape[0] and link_pixels(strip).sum() > 0
    with pytest.raises(ValueError):
        filmstrip([])

    gif = save_pose_clip(tmp_path / "trial.gif", poses, dt=0.01, fps=25, width=160, height=90)
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == len(poses[::4]) and frames.shape[1:3] == (90, 160)
    assert not np.array_equal(frames[0], frames[-1])  # it moved

    renderer = StickFigureRenderer(65, 49)  # odd sizes, which H.264 cannot take as they are
    mp4 = tmp_path / "trial.mp4"
    stills = [renderer.render(p) for p in poses[:5]]
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(ImportError, match="imageio-ffmpeg"):
            save_clip(mp4, stills)
    else:
        import imageio_ffmpeg

        save_clip(mp4, stills)
        # (Reading the clip back with imageio leaks ffmpeg's pipes: count frames instead.)
        assert imageio_ffmpeg.count_frames_and_secs(str(mp4))[0] == 5
    with pytest.raises(ValueError, match="gif or .mp4"):
        save_clip(tmp_path / "trial.avi", [renderer.render(poses[0])])


def test_mujoco_renderer_shows_the_robot():
    reason = gl_unavailable_reason()
    if reason is not None:
        pytest.skip(f"no OpenGL for MuJoCo's renderer: {reason}")
    env = HalfCheetahEnv(render_mode="rgb_array", width=320, height=240)
    env.reset(seed=0)
    try:
        frame = env.render()
    except RuntimeError as err:
        pytest.skip(f"MuJoCo's OpenGL renderer cannot start here: {err}")
    assert frame is not None and frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    # The robot's capsules are the only warm colours in the scene (sky and floor are grey-blue).
    rgb = frame.astype(int)
    robot = (rgb[..., 0] - rgb[..., 2] > 40) & (rgb[..., 0] > 100)
    assert robot.mean() > 0.01
    rows, cols = np.nonzero(robot)
    assert abs(cols.mean() - 160) < 60  # the tracking camera keeps it in view
    env.close()


@pytest.mark.parametrize(
    ("libraries", "expected"),
    [({"EGL", "OSMesa"}, "egl"), ({"OSMesa"}, "osmesa"), (set(), None)],
)
def test_headless_backend_prefers_egl_then_osmesa(monkeypatch, libraries, expected):
    import ctypes.util
    import sys

    from felis.envs import _gl

    for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delitem(sys.modules, "mujoco")  # as if not imported yet; restored afterwards
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(ctypes.util, "find_library", lambda n: n if n in libraries else None)
    assert _gl.configure_headless_gl() == expected
    assert _gl.os.environ.get("MUJOCO_GL") == expected
    # A user's choice is kept.
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    assert _gl.configure_headless_gl() == "glfw"


@pytest.mark.parametrize(
    ("libraries", "expected"),
    [
        ({"EGL", "OSMesa"}, "no display for MUJOCO_GL='glfw'; set MUJOCO_GL=egl"),
        ({"OSMesa"}, "no display for MUJOCO_GL='glfw'; set MUJOCO_GL=osmesa"),
        (set(), "neither libEGL nor libOSMesa found"),
    ],
)
def test_a_backend_that_needs_a_display_is_told_the_one_installed(monkeypatch, libraries, expected):
    import ctypes.util
    import sys

    from felis.envs import _gl

    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(ctypes.util, "find_library", lambda n: n if n in libraries else None)
    reason = _gl.gl_unavailable_reason()
    assert reason is not None and expected in reason


def test_a_renderer_that_cannot_start_is_one_line_and_still_a_runtime_error(
    monkeypatch, tmp_path, capsys
):
    import mujoco

    import felis
    from felis import cli

    run = tmp_path / "run"
    felis.train(steps=300, run_dir=run, settings={"c0": 3, "database_size": 2000})

    def no_context(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded")

    monkeypatch.setattr(mujoco, "Renderer", no_context)
    argv = ["render", str(run), "--renderer", "mujoco", "--no-video", "--seconds", "0.1"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("felis: error: MuJoCo's OpenGL renderer could not start")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(RuntimeError, match="could not start"):  # as callers caught it before
        felis.render_trial(run, filmstrip=tmp_path / "strip.png", renderer="mujoco", seconds=0.1)


def _labels_clear(fig) -> int:
    """Asserts that no time label of `fig` overlaps another or the ground; returns how many."""
    renderer = fig.canvas.get_renderer()
    count = 0
    for ax in fig.axes:
        boxes = [t.get_window_extent(renderer) for t in ax.texts]
        ground = ax.transData.transform((0.0, 0.0))[1]
        for i, box in enumerate(boxes):
            assert box.y1 < ground - 1, f"label {ax.texts[i].get_text()!r} touches the ground"
            for other in boxes[i + 1 :]:
                assert not box.overlaps(other), "two time labels overlap"
        count += len(boxes)
    return count


def test_filmstrip_defaults_give_a_readable_picture_of_any_trial(tmp_path):
    env = HalfCheetahEnv()
    env.reset(seed=0)
    stand = env.chain_points()
    body = np.ptp(stand[:, 0])
    t = np.arange(501) * 0.01
    running = [stand + [5.0 * s, 0.0] for s in t]  # a 5-second trial at 5 m/s: 25 m
    standing = [stand] * 201
    for poses in (running, standing):
        fig = filmstrip(poses, dt=0.01, title="trial")
        fig.savefig(tmp_path / "strip.png")
        labels = _labels_clear(fig)
        drawn = sum((len(ax.lines) - 1) // 2 for ax in fig.axes)  # two plots a pose, a ground
        assert labels >= drawn - 1 >= 4, "almost every pose keeps its time label"
        for ax in fig.axes:  # the robot at a size one can see: about 1.2 inches long
            (x0, _), (x1, _) = ax.transData.transform([(0.0, 0.0), (body, 0.0)])
            assert x1 - x0 >= 1.0 * fig.dpi
        assert fig.get_size_inches()[0] == 10.0
    assert len(filmstrip(running, dt=0.01).axes) >= 3, "a 25 m strip is wrapped into rows"
    # Poses crowded on purpose (a still robot, no spread): the labels that would collide go.
    crowded = filmstrip(standing, count=12, spread=0.0, dt=0.01)
    assert _labels_clear(crowded) == 1
