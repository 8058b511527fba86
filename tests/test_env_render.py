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
    assert frame.shape == (150, 200, 3) and link_pixels(frame).sum() > 100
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
    assert len(fig.axes[0].lines) >= 12  # two artists per pose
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
    frames = [renderer.render(p) for p in poses[:5]]
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(ImportError, match="imageio-ffmpeg"):
            save_clip(mp4, frames)
    else:
        import imageio_ffmpeg

        save_clip(mp4, frames)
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
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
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
