"""felis.envs.make and ScaleAction: felis' agents on other Gymnasium Box/Box tasks."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

from felis.envs._gl import configure_headless_gl

configure_headless_gl()  # before anything imports mujoco (Gymnasium's HalfCheetah-v5 does)

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium import spaces  # noqa: E402

import felis.envs  # noqa: E402
from felis.envs import HALF_CHEETAH_ID, ScaleAction, adapter  # noqa: E402


class _BoxEnv(gymnasium.Env):
    """A do-nothing environment with a chosen action Box; records the last action."""

    def __init__(self, low, high):
        self.action_space = spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32))
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.last_action: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.last_action = action
        return np.zeros(2, np.float32), 0.0, False, False, {}


def test_scale_maps_paper_units_onto_the_box():
    box_env = _BoxEnv([0.0, -2.0], [1.0, 6.0])  # centres 0.5 and 2, half-widths .5 and 4
    env = ScaleAction(box_env)
    assert env.action_space == spaces.Box(-30.0, 30.0, (2,), np.float64)
    env.reset(seed=0)
    cases = {
        (0.0, 0.0): [0.5, 2.0],
        (30.0, 30.0): [1.0, 6.0],
        (-30.0, -30.0): [0.0, -2.0],
        (15.0, -15.0): [0.75, 0.0],
        (90.0, -1e9): [1.0, -2.0],  # clipped to the Box
    }
    for agent_action, expected in cases.items():
        env.step(np.array(agent_action))
        assert box_env.last_action is not None and box_env.last_action.dtype == np.float32
        np.testing.assert_allclose(box_env.last_action, np.array(expected), rtol=1e-6)


def test_scale_is_a_setting():
    env = ScaleAction(_BoxEnv([-2.0], [2.0]), scale=10.0)
    assert isinstance(env.action_space, spaces.Box) and env.action_space.high[0] == 10.0
    np.testing.assert_allclose(env.action(np.array([5.0])), [1.0])
    with pytest.raises(ValueError, match="scale"):
        ScaleAction(_BoxEnv([-1.0], [1.0]), scale=0.0)


def test_scale_rejects_bad_actions_and_spaces():
    env = ScaleAction(_BoxEnv([-1.0, -1.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match="shape"):
        env.action(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.action(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="bounded"):
        ScaleAction(_BoxEnv([-np.inf], [np.inf]))


def test_make_returns_our_env_as_is():
    env = felis.envs.make(HALF_CHEETAH_ID)
    assert not any(isinstance(w, ScaleAction) for w in _wrappers(env))
    assert isinstance(env.action_space, spaces.Box) and env.action_space.high[0] == 60.0
    env.close()
    with pytest.raises(ValueError, match="action_scale"):
        felis.envs.make(HALF_CHEETAH_ID, action_scale=30.0)


def _wrappers(env):
    while isinstance(env, gymnasium.Wrapper):
        yield env
        env = env.env


@pytest.mark.parametrize(
    ("env_id", "expected_high"), [("Pendulum-v1", [2.0]), ("HalfCheetah-v5", [1.0] * 6)]
)
def test_agents_run_unchanged_on_other_box_tasks(env_id, expected_high):
    env = felis.envs.make(env_id)
    assert isinstance(env, ScaleAction) and env.scale == 30.0
    box = env.env.action_space
    assert isinstance(box, spaces.Box)
    np.testing.assert_allclose(box.high, expected_high)
    # An untrained felis policy: Gaussian, sigma 5, in paper units.
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        a = rng.normal(0.0, 5.0, env.action_space.shape)
        obs, reward, terminated, truncated, _ = env.step(a)
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    np.testing.assert_allclose(env.action(np.full(env.action_space.shape, 30.0)), expected_high)
    env.close()


def test_make_rejects_unknown_ids_and_non_box_spaces():
    with pytest.raises(ValueError, match="unknown environment id"):
        felis.envs.make("NoSuchTask-v0")
    with pytest.raises(TypeError, match="Box"):
        felis.envs.make("CartPole-v1")


def test_gymnasiums_half_cheetah_is_made_without_mujocos_deprecation_notice(
    tmp_path: Path, monkeypatch, capfd
) -> None:
    import mujoco

    monkeypatch.chdir(tmp_path)  # where MuJoCo appends its notices to MUJOCO_LOG.TXT
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = felis.envs.make("HalfCheetah-v5")
    env.close()
    assert "settotalmass" not in capfd.readouterr().err  # MuJoCo prints from C, to fd 2
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is None  # MuJoCo's own handler is back
    # Its mass is still the one the attribute sets: the model is Gymnasium's, unchanged.
    cheetah: Any = env.unwrapped
    model = cheetah.model
    assert math.isclose(float(model.body_mass.sum()), 14.0, rel_tol=1e-9)


def test_mujocos_other_warnings_during_the_make_are_passed_on() -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body></worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    data.qpos[0] = float("nan")
    with pytest.warns(RuntimeWarning, match="MuJoCo: .*QPOS"):
        with adapter._gymnasium_model_notices("HalfCheetah-v5"):
            mujoco.mj_checkPos(model, data)  # a warning of MuJoCo's that is not the notice
    assert mujoco.get_mju_user_warning() is None
