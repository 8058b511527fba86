"""felis/HalfCheetah-v0 against the checks of docs/design half-cheetah.md.

Figures used as thresholds come from the design (pilot: stands at about 0.58 m; an open-loop gait
moves it forward, its reverse backward) and are loose on purpose: they tell a broken build from a
sane one, not one good build from another.
"""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
import warnings

from felis.envs._gl import configure_headless_gl, gl_unavailable_reason

# MuJoCo fixes its OpenGL backend when first imported; headless machines need EGL or OSMesa.
configure_headless_gl()

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium import spaces  # noqa: E402
from gymnasium.error import ResetNeeded  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import felis.envs  # noqa: E402, F401  (registers felis/HalfCheetah-v0)
from felis.envs.half_cheetah import (  # noqa: E402
    ACTION_DIVISOR,
    CHAIN_POINTS,
    HEIGHT_POINTS,
    OBSERVATION_NAMES,
    HalfCheetahEnv,
)

ENV_ID = "felis/HalfCheetah-v0"
REWARD_KEYS = (
    "reward_speed",
    "reward_torque",
    "reward_limit",
    "reward_not_up",
    "reward_paws",
    "reward_heel",
    "reward_knees",
    "reward_head",
    "reward_fall",
)
# Indices into the state (see OBSERVATION_NAMES).
HEIGHT, PITCH = 0, 1
HEEL_FLAG, BACK_KNEE_FLAG, FRONT_KNEE_FLAG, HEAD_FLAG = 27, 28, 29, 30


def make(**kwargs) -> HalfCheetahEnv:
    return HalfCheetahEnv(**kwargs)


def run(env, policy, seed=0, steps=None):
    """One trial; returns (states, rewards, infos, terminated)."""
    obs, _ = env.reset(seed=seed)
    states, rewards, infos = [obs], [], []
    terminated = truncated = False
    k = 0
    while not (terminated or truncated) and (steps is None or k < steps):
        obs, reward, terminated, truncated, info = env.step(policy(k, obs))
        states.append(obs)
        rewards.append(reward)
        infos.append(info)
        k += 1
    return np.array(states), np.array(rewards), infos, terminated


def zero_policy(k, obs):
    return np.zeros(6)


def sine_gait(amplitude=20.0, frequency=2.5, front_lag=math.pi / 2, control_dt=0.01):
    """Open-loop gait: each leg's hip and knee swing a quarter period apart, the front leg
    `front_lag` behind the back one."""

    def policy(k, obs):
        w = 2 * math.pi * frequency * k * control_dt
        a = np.zeros(6)
        a[0], a[1] = amplitude * math.sin(w), amplitude * math.sin(w + math.pi / 2)
        a[3] = amplitude * math.sin(w + front_lag)
        a[4] = amplitude * math.sin(w + front_lag + math.pi / 2)
        return a

    return policy


def place(env, pitch, joints, touching=None, velocities=None, height=1.0):
    """Put the robot in a pose, its trunk at `height`; if `touching` names a chain point, lower
    the robot instead until that point's capsule surface just meets the ground."""
    m, d = env.model, env.data
    d.qpos[:] = 0.0
    d.qpos[2] = pitch
    d.qpos[3:9] = joints
    d.qvel[:] = 0.0 if velocities is None else velocities
    mujoco.mj_kinematics(m, d)
    if touching is None:
        d.qpos[1] = height
    else:
        radius = m.geom_size[m.geom("torso").id, 0]
        d.qpos[1] = radius - 0.002 - d.site_xpos[m.site(touching).id, 2]
    mujoco.mj_forward(m, d)


# --------------------------------------------------------------------------------------------
# registration, spaces, layout
# --------------------------------------------------------------------------------------------
def test_registration_does_not_import_mujoco():
    code = (
        "import sys, gymnasium, felis.envs; "
        f"assert {ENV_ID!r} in gymnasium.registry; "
        "assert 'mujoco' not in sys.modules, 'mujoco imported eagerly'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_make_through_gymnasium():
    env = gymnasium.make(ENV_ID, fall_penalty=123.0)
    assert isinstance(env.unwrapped, HalfCheetahEnv)
    assert env.unwrapped.config["fall_penalty"] == 123.0
    obs, _ = env.reset(seed=1)
    assert obs.shape == (31,)
    env.close()


def test_body_and_spaces_follow_the_design():
    env = make()
    assert env.action_space.shape == (6,)
    assert isinstance(env.action_space, spaces.Box)
    assert np.all(env.action_space.low == -60) and np.all(env.action_space.high == 60)
    assert env.observation_space.shape == (31,) and len(OBSERVATION_NAMES) == 31
    assert mujoco.mj_getTotalmass(env.model) == pytest.approx(10.0)
    np.testing.assert_array_equal(env.strengths, [120, 90, 60, 120, 60, 30])
    ranges = [env.model.joint(j).range for j in ("bthigh", "bshin", "bfoot")]
    ranges += [env.model.joint(j).range for j in ("fthigh", "fshin", "ffoot")]
    np.testing.assert_allclose(
        ranges,
        [[-0.52, 1.05], [-0.785, 0.785], [-0.4, 0.785], [-1, 0.7], [-1.2, 0.87], [-0.5, 0.5]],
    )
    # No passive springs or damping: the PD "spontaneous" torque plays that role.
    assert not np.any(env.model.jnt_stiffness) and not np.any(env.model.dof_damping)
    assert env.model.opt.timestep == 0.005 and env.trial_steps == 500
    # Trunk length about 1 m between the hips; head and hips chain points 4 and 6 coincide.
    env.reset(seed=0)
    p = env.chain_points()
    assert p.shape == (10, 2)
    np.testing.assert_array_equal(p[4], p[6])
    assert np.linalg.norm(p[4] - p[3]) == pytest.approx(1.0)


def test_state_layout_and_scaling():
    env = make()
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
    d = env.data
    raw = obs * env.state_divisors
    np.testing.assert_allclose(raw[0:8], d.qpos[1:9], rtol=1e-12)
    np.testing.assert_allclose(raw[8:17], d.qvel, rtol=1e-12)
    heights = [d.site_xpos[env.model.site(s).id, 2] for s in HEIGHT_POINTS]
    np.testing.assert_allclose(raw[17:25], heights, rtol=1e-12)
    assert set(np.unique(raw[25:31])) <= {0.0, 1.0}
    # The documented divisors.
    expected = [0.5, 1] + [1] * 6 + [2, 1, 5] + [10] * 6 + [0.5] * 8 + [1] * 6
    np.testing.assert_array_equal(env.state_divisors, expected)
    # Chain points are the sites, (x, z).
    sites = [env.model.site(s).id for s in CHAIN_POINTS]
    np.testing.assert_array_equal(env.chain_points(), d.site_xpos[sites][:, [0, 2]])


# --------------------------------------------------------------------------------------------
# standing, torque law, gait
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("physics_dt", [0.005, 0.01])
def test_stands_still_for_ten_seconds_under_zero_action(physics_dt):
    env = make(trial_duration=10.0, physics_dt=physics_dt)
    states, rewards, infos, terminated = run(env, zero_policy, seed=0)
    assert not terminated and len(rewards) == 1000 and infos[-1]["trial_time"] == 10.0
    height = states[:, HEIGHT] * 0.5
    assert 0.62 < height[0] < 0.63  # lowest point just above the ground
    settled = height[200:]  # after 2 s
    assert np.all(np.abs(settled - 0.582) < 0.02), (settled.min(), settled.max())
    assert np.ptp(settled) < 0.005
    assert np.all(np.abs(states[:, PITCH]) < 0.1)
    assert abs(infos[-1]["x_position"]) < 0.05
    # No heel, knee or head contact, no joint at a limit, both paws on the ground.
    assert not np.any(states[:, [HEEL_FLAG, BACK_KNEE_FLAG, FRONT_KNEE_FLAG, HEAD_FLAG]])
    assert np.all(states[200:, 25:27] == 1.0)
    angles = states[:, 2:8]
    low = np.array([-0.52, -0.785, -0.4, -1, -1.2, -0.5])
    high = np.array([1.05, 0.785, 0.785, 0.7, 0.87, 0.5])
    assert np.all(angles > low + 0.05) and np.all(angles < high - 0.05)
    assert all(i["reward_limit"] == 0 and i["reward_torque"] == 0 for i in infos)
    # Standing still earns only the "not moving forward" penalties.
    assert np.all(rewards[200:] > -0.11) and np.all(rewards[200:] < 0.01)


def reference_step(model, data, a, kp, kd, substeps):
    """The paper's torque law on plain MuJoCo, written independently of the environment."""
    a0 = np.clip(np.asarray(a, float), -60, 60) / 30.0
    excess = 0.0
    for _ in range(substeps):
        q, qd = data.qpos[3:9], data.qvel[3:9]
        tau0 = np.clip(kp * (0.0 - q) - kd * qd, -1, 1)
        data.ctrl[:] = np.clip(tau0 + a0, -1, 1)
        excess += np.sum(np.maximum(np.abs(tau0 + a0) - 1, 0))
        mujoco.mj_step(model, data)
    return excess / substeps


def test_torque_law_and_action_mapping_are_exact():
    env = make()
    kp = np.array([2, 2, 2, 1.5, 2, 2.0])
    kd = np.array([0.05, 0.05, 0.05, 0.0375, 0.05, 0.05])
    env.reset(seed=5)
    ref = mujoco.MjData(env.model)
    state = np.empty(mujoco.mj_stateSize(env.model, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(env.model, env.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_setState(env.model, ref, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    rng = np.random.default_rng(0)
    steps = 0
    for _ in range(150):
        steps += 1
        # Large actions, beyond the action space too, so that both clips are exercised.
        a = rng.normal(0, 40, 6)
        obs, _, terminated, truncated, info = env.step(a)
        excess = reference_step(env.model, ref, a, kp, kd, substeps=2)
        np.testing.assert_allclose(env.data.qpos, ref.qpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(env.data.qvel, ref.qvel, rtol=0, atol=1e-9)
        assert info["reward_torque"] == pytest.approx(-0.1 * excess, abs=1e-12)
        if terminated or truncated:
            break
    assert steps > 50


def test_torque_saturation_cases():
    # One physics step per control step, so the torque applied is the one computed from the
    # state we set.
    env = make(control_dt=0.005, physics_dt=0.005)
    env.reset(seed=0)
    joints = np.array([0.6, -0.3, 0.0, -0.9, 0.5, 0.1])
    rates = np.array([30.0, -2.0, 0.0, 5.0, -50.0, 0.0])
    place(env, 0.0, joints, velocities=np.r_[0, 0, 0, rates])
    kp = np.array([2, 2, 2, 1.5, 2, 2.0])
    kd = np.array([0.05, 0.05, 0.05, 0.0375, 0.05, 0.05])
    tau0 = np.clip(-kp * joints - kd * rates, -1, 1)
    # Raw PD terms -2.7, 0.7, 0, 1.16, 1.5, -0.2: tau0 saturates on three joints.
    assert tau0[0] == -1.0 and tau0[4] == 1.0 and -1 < tau0[1] < 1
    a = np.array([60.0, -60.0, 15.0, 0.0, 45.0, -100.0])
    a0 = np.clip(a, -60, 60) / ACTION_DIVISOR  # -100 is clipped to the action space
    np.testing.assert_allclose(a0, [2, -2, 0.5, 0, 1.5, -2])
    _, _, _, _, info = env.step(a)
    expected = np.clip(tau0 + a0, -1, 1)
    np.testing.assert_allclose(env.data.ctrl, expected, rtol=0, atol=1e-15)
    # MuJoCo's motors apply T_i times it to the joints.
    np.testing.assert_allclose(
        env.data.qfrc_actuator[3:9], env.strengths * expected, rtol=0, atol=1e-12
    )
    excess = np.maximum(np.abs(tau0 + a0) - 1, 0).sum()
    assert excess > 1  # the case does exercise the penalty
    assert info["reward_torque"] == pytest.approx(-0.1 * excess, abs=1e-12)
    # |a0| = 2 saturates whatever tau0 is: clipping to the action space changes no torque.
    env.reset(seed=1)
    for _ in range(5):
        env.step(np.full(6, 60.0))
        assert np.all(env.data.ctrl == 1.0)


def test_open_loop_gait_moves_forward_and_its_reverse_backward():
    env = make()
    for seed in (0, 1):
        fwd_states, fwd_rewards, fwd_infos, fwd_fell = run(env, sine_gait(), seed=seed)
        back_states, back_rewards, back_infos, back_fell = run(
            env, sine_gait(front_lag=-math.pi / 2), seed=seed
        )
        assert not fwd_fell and not back_fell
        forward = fwd_infos[-1]["x_position"] / fwd_infos[-1]["trial_time"]
        backward = back_infos[-1]["x_position"] / back_infos[-1]["trial_time"]
        assert forward > 0.3, forward
        assert backward < -0.2, backward
        # The reward follows the speed.
        assert fwd_rewards.mean() > 0.2 and back_rewards.mean() < -0.2
        speed_fwd = sum(i["reward_speed"] for i in fwd_infos) * 0.01
        assert speed_fwd == pytest.approx(fwd_infos[-1]["x_position"], abs=0.01)


# --------------------------------------------------------------------------------------------
# determinism, env checker, reward terms
# --------------------------------------------------------------------------------------------
def random_policy(seed):
    rng = np.random.default_rng(seed)
    return lambda k, obs: rng.normal(0, 5, 6)


def test_same_seed_same_trajectory():
    s1, r1, i1, _ = run(make(), random_policy(7), seed=11, steps=200)
    s2, r2, i2, _ = run(make(), random_policy(7), seed=11, steps=200)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(r1, r2)
    assert i1 == i2
    s3, *_ = run(make(), random_policy(7), seed=12, steps=1)
    assert not np.array_equal(s1[0], s3[0])


ADVISORY = (
    "we recommend using a symmetric and normalized space",  # the paper's units, by design
    "observation space minimum value is -infinity",
    "observation space maximum value is infinity",
)


@pytest.mark.parametrize("kwargs", [{}, {"render_mode": "rgb_array", "renderer": "stick"}])
def test_gymnasium_env_checker_passes(kwargs):
    env = gymnasium.make(ENV_ID, **kwargs)
    # Without a render mode the checker renders with each declared mode, i.e. through OpenGL.
    skip_render = not kwargs and gl_unavailable_reason() is not None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=skip_render)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ADVISORY)]
    assert not unexpected
    env.close()


def test_reward_is_the_sum_of_its_terms():
    env = make()
    _, rewards, infos, _ = run(env, random_policy(3), seed=2)
    for reward, info in zip(rewards, infos, strict=True):
        assert reward == pytest.approx(sum(info[k] for k in REWARD_KEYS), abs=1e-12)
    # x_position differences give the speed term.
    xs = np.array([0.0] + [i["x_position"] for i in infos])
    xs[0] = xs[1] - infos[0]["reward_speed"] * 0.01
    np.testing.assert_allclose(
        np.diff(xs) / 0.01, [i["reward_speed"] for i in infos], rtol=1e-9, atol=1e-9
    )


# Poses in which one chain point is the lowest by at least 15 cm (found by a search over
# random poses); the robot is lowered until that point touches the ground.
CONTACT_POSES = {
    "back_ankle": (-0.76, [-0.4, -0.71, -0.38, 0.4, -0.02, -0.2], "reward_heel", HEEL_FLAG),
    "back_knee": (-0.4, [1.05, 0.76, 0.56, -0.31, -0.36, 0.29], "reward_knees", BACK_KNEE_FLAG),
    "front_knee": (0.33, [0.35, 0.3, -0.06, -0.99, -1.12, -0.03], "reward_knees", FRONT_KNEE_FLAG),
    "head_tip": (1.19, [0.47, 0.29, -0.26, 0.68, 0.79, -0.07], "reward_head", HEAD_FLAG),
}


@pytest.mark.parametrize("point", sorted(CONTACT_POSES))
def test_contact_penalties_are_triggered_by_touching_the_ground(point):
    pitch, joints, key, flag = CONTACT_POSES[point]
    weight = {"reward_heel": 0.1, "reward_knees": 0.1, "reward_head": 2.0}[key]
    env = make()
    env.reset(seed=0)
    place(env, pitch, joints, touching=point)
    obs, _, _, _, info = env.step(np.zeros(6))
    assert obs[flag] == 1.0
    assert info[key] == pytest.approx(-weight)
    others = {HEEL_FLAG, BACK_KNEE_FLAG, FRONT_KNEE_FLAG, HEAD_FLAG} - {flag}
    assert not any(obs[i] for i in others)
    # Lifted 5 cm, the same pose touches nothing and is not penalised.
    env.reset(seed=0)
    place(env, pitch, joints, touching=point)
    env.data.qpos[1] += 0.05
    mujoco.mj_forward(env.model, env.data)
    obs, _, _, _, info = env.step(np.zeros(6))
    assert obs[flag] == 0.0 and info[key] == 0.0


def test_trunk_on_the_ground_counts_as_head_contact():
    env = make()
    env.reset(seed=0)
    # Sitting: nose up, back hip (a trunk end) on the ground.
    place(env, -1.13, [-0.49, -0.77, 0.66, 0.31, 0.55, -0.01], touching="back_hip")
    obs, _, _, _, info = env.step(np.zeros(6))
    assert obs[HEAD_FLAG] == 1.0 and info["reward_head"] == pytest.approx(-2.0)


def test_torque_and_limit_penalties():
    env = make()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(6))
    assert info["reward_torque"] == 0.0 and info["reward_limit"] == 0.0
    # Full stimulus on the back hip drives it onto its upper limit (1.05 rad): the "tendon"
    # force is penalised; the stimulus beyond the permissible interval too.
    a = np.zeros(6)
    a[0] = 60.0
    limits, torques = [], []
    for _ in range(60):
        obs, _, _, _, info = env.step(a)
        limits.append(info["reward_limit"])
        torques.append(info["reward_torque"])
    # At first tau0 is about 0, so tau0 + a0 is about 2: one unit outside [-1, 1].
    assert torques[0] == pytest.approx(-0.1, abs=0.01)
    assert obs[2] > 1.0  # the joint is at its bound
    assert min(limits) < -0.01
    assert limits[0] == 0.0


def test_idle_penalties_when_not_moving_forward():
    env = make()
    _, _, infos, _ = run(env, zero_policy, seed=0, steps=300)
    late = infos[200:]
    # Standing: both paws down, trunk not rising.
    assert all(i["reward_paws"] == pytest.approx(-0.05) for i in late)
    assert all(i["reward_not_up"] in (0.0, -0.05) for i in late)
    assert sum(i["reward_not_up"] == -0.05 for i in late) > 30
    # Running forward faster than 0.2 m/s: no idle penalties on those steps.
    _, _, infos, _ = run(env, sine_gait(25, 3.0), seed=0)
    fast = [i for i in infos if i["reward_speed"] >= 0.2]
    assert fast and all(i["reward_paws"] == 0 and i["reward_not_up"] == 0 for i in fast)


def test_fall_terminates_with_the_fall_penalty():
    env = make()
    env.reset(seed=0)
    place(env, 1.5, np.zeros(6), velocities=[0, 0, 8.0, 0, 0, 0, 0, 0, 0])
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.zeros(6))
        steps += 1
        if terminated or truncated or steps > 100:
            break
    assert terminated and not truncated and info["fell"]
    assert abs(obs[PITCH]) > math.pi / 2
    assert info["reward_fall"] == -300.0 and reward < -299


def test_falling_is_never_better_than_standing_still():
    env = make()
    standing = run(env, zero_policy, seed=0)[1].sum()
    assert -60 < standing < -40  # about -0.1 per step for 500 steps

    falls = []
    # Dives from the standing pose: a kick in pitch (nose down or up), with and without a
    # forward speed, under constant extreme actions.
    for pitch_rate in (-10.0, 6.0, 10.0):
        for forward in (0.0, 2.0):
            for a in (np.zeros(6), np.full(6, 60.0), np.full(6, -60.0)):
                env.reset(seed=0)
                env.data.qvel[0] += forward
                env.data.qvel[2] += pitch_rate
                mujoco.mj_forward(env.model, env.data)
                total, terminated, truncated = 0.0, False, False
                while not (terminated or truncated):
                    _, r, terminated, truncated, _ = env.step(a)
                    total += r
                if terminated:
                    falls.append(total)
    # Open-loop gaits violent enough to tip it over within 2 s (before it could run).
    for amplitude in (30.0, 60.0):
        for lag in (0.0, math.pi / 2, math.pi, 3 * math.pi / 2):
            _, rewards, infos, fell = run(env, sine_gait(amplitude, 3.0, lag), seed=0)
            if fell and infos[-1]["trial_time"] <= 2.0:
                falls.append(rewards.sum())
    assert len(falls) >= 8  # the scenarios do produce falls
    assert max(falls) < standing


def test_hidden_preactivations_start_in_range():
    # The untrained policy: mean 0 (zero output weights), Gaussian with sigma 5.
    env = make()
    states = np.concatenate([run(env, random_policy(s), seed=s)[0] for s in range(3)])
    inputs = np.hstack([states, np.ones((len(states), 1))])  # 31 state inputs and the bias
    rng = np.random.default_rng(0)
    for _ in range(5):
        w = rng.normal(0.0, 1.0, (32, 80))  # N(0, 1) hidden weights, 80 units
        pre = inputs @ w
        assert 1.0 <= pre.std() <= 4.0, pre.std()
    # Per state, the spread over weight draws is sqrt(|s|^2 + 1): in range for almost all states.
    scale = np.sqrt((inputs**2).sum(axis=1))
    assert np.percentile(scale, 5) >= 1.0 and np.percentile(scale, 95) <= 4.0


# --------------------------------------------------------------------------------------------
# bad input, instability
# --------------------------------------------------------------------------------------------
def test_bad_actions_raise_clear_errors():
    env = make()
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(np.zeros(6))
    env.reset(seed=0)
    for bad in (np.zeros(5), np.zeros((6, 1)), np.zeros((2, 6)), 0.0):
        with pytest.raises(ValueError, match="shape"):
            env.step(bad)
    for value in (np.nan, np.inf, -np.inf):
        a = np.zeros(6)
        a[2] = value
        with pytest.raises(ValueError, match="finite"):
            env.step(a)
    env.step([0, 0, 0, 0, 0, 0])  # lists are fine
    env.step(np.zeros(6, dtype=np.float32))


def test_step_after_the_end_of_a_trial_needs_a_reset():
    env = make(trial_duration=0.05)
    env.reset(seed=0)
    for _ in range(4):
        assert env.step(np.zeros(6))[3] is False
    _, _, terminated, truncated, _ = env.step(np.zeros(6))
    assert truncated and not terminated
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(np.zeros(6))
    env.reset()
    env.step(np.zeros(6))


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="multiple"):
        make(control_dt=0.01, physics_dt=0.003)
    with pytest.raises(ValueError, match="render_mode"):
        make(render_mode="human")
    with pytest.raises(ValueError, match="pd_kp"):
        make(pd_kp=(1, 2, 3))
    with pytest.raises(ValueError, match="positive"):
        make(trial_duration=0.0)


@pytest.mark.parametrize("poison", [np.nan, 1e12])
def test_unstable_simulation_truncates_with_a_flag(poison):
    env = make()
    env.reset(seed=0)
    env.step(np.zeros(6))
    env.data.qvel[4] = poison
    obs, reward, terminated, truncated, info = env.step(np.zeros(6))
    assert truncated and not terminated and info["unstable"]
    assert np.all(np.isfinite(obs)) and reward == 0.0
    assert all(info[k] == 0.0 for k in REWARD_KEYS)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(6))
    obs, _ = env.reset(seed=0)
    obs, _, _, _, info = env.step(np.zeros(6))
    assert not info["unstable"] and np.all(np.isfinite(obs))


# --------------------------------------------------------------------------------------------
# checkpoints
# --------------------------------------------------------------------------------------------
def plain(value):
    """Nested lists of Python numbers, for exact comparison of trajectories."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def test_get_and_set_state_resume_exactly():
    env = make()
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(137):
        env.step(rng.normal(0, 5, 6))
    saved = pickle.loads(pickle.dumps(env.get_state()))
    assert saved["trial_time"] == pytest.approx(1.37)
    actions = rng.normal(0, 5, (600, 6))

    def continue_from(e):
        out = []
        for a in actions:
            obs, r, te, tr, info = e.step(a)
            out.append((obs, r, te, tr, info))
            if te or tr:
                out.append(e.reset())  # unseeded: uses the restored generator
                out.append(e.step(a)[0])
        return out

    first = continue_from(env)
    env.set_state(saved)
    assert env.trial_time == pytest.approx(1.37)
    again = continue_from(env)
    fresh = make()
    fresh.set_state(saved)
    other = continue_from(fresh)
    assert plain(first) == plain(again) == plain(other)
    with pytest.raises(ValueError, match="settings"):
        make(fall_penalty=10.0).set_state(saved)


def test_state_restores_the_need_for_a_reset():
    env = make(trial_duration=0.02)
    env.reset(seed=0)
    env.step(np.zeros(6))
    env.step(np.zeros(6))
    ended = env.get_state()
    env.reset(seed=0)
    env.set_state(ended)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(6))
