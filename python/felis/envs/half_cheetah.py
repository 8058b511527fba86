"""``felis/HalfCheetah-v0``: the robot of Wawrzynski's "A Cat-Like Robot Real-Time Learning to Run".

This is a **reconstruction**. The paper describes its Half-Cheetah only briefly (section 4) and
refers to a description that is not available; Gymnasium's HalfCheetah model was built from this
very robot, so where the paper gives no figure we take Gymnasium's, and what neither gives is our
own choice. The full list, item by item, is in ``docs/envs.md`` and in :class:`HalfCheetahEnv`.
"""

from __future__ import annotations

import copy
import math
from importlib import resources
from typing import Any

from felis.envs._gl import configure_headless_gl

# MuJoCo fixes its OpenGL backend when first imported: choose a headless one before that.
configure_headless_gl()

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402
from gymnasium.error import ResetNeeded  # noqa: E402

__all__ = [
    "ACTION_DIVISOR",
    "CHAIN_POINTS",
    "CONTACT_POINTS",
    "HEIGHT_POINTS",
    "JOINTS",
    "OBSERVATION_NAMES",
    "HalfCheetahEnv",
]

#: The paper's action mapping: control stimulus a0_i = a_j / ACTION_DIVISOR.
ACTION_DIVISOR = 30.0

#: Controllable joints in action order (the paper's joints 1, 2, 3, 6, 7, 8).
JOINTS = ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")

#: Sites of the paper's chain points 0..9 (Fig. 1); 4 and 6 coincide at the front hip.
CHAIN_POINTS = (
    "back_paw",
    "back_ankle",
    "back_knee",
    "back_hip",
    "front_hip",
    "head_tip",
    "front_hip",
    "front_knee",
    "front_ankle",
    "front_paw",
)

#: The 8 chain points whose heights are in the state, in state order.
HEIGHT_POINTS = (
    "back_paw",
    "back_ankle",
    "back_knee",
    "back_hip",
    "head_tip",
    "front_knee",
    "front_ankle",
    "front_paw",
)

#: The 6 contact flags of the state, in state order. "head" is the head tip or either end of the
#: trunk (a trunk on the ground counts as head contact, as in the pilot).
CONTACT_POINTS = ("back_paw", "front_paw", "heel", "back_knee", "front_knee", "head")

#: Names of the 31 state variables, in order.
OBSERVATION_NAMES = (
    ("trunk_height", "trunk_pitch")
    + tuple(f"{j}_angle" for j in JOINTS)
    + ("trunk_forward_speed", "trunk_vertical_speed", "trunk_pitch_rate")
    + tuple(f"{j}_velocity" for j in JOINTS)
    + tuple(f"{p}_height" for p in HEIGHT_POINTS)
    + tuple(f"{c}_contact" for c in CONTACT_POINTS)
)

# Sites read every step, in this order: the 8 state heights, then the front hip (used, with the
# back hip and head tip, for the head/trunk contact flag).
_READ_SITES = HEIGHT_POINTS + ("front_hip",)

_MODEL_FILE = "half_cheetah.xml"
_STATE_VERSION = 1
_INTEGRATION_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
_INFO_REWARD_KEYS = (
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


def _load_model() -> mujoco.MjModel:
    xml = resources.files("felis.envs").joinpath(_MODEL_FILE).read_text(encoding="utf-8")
    return mujoco.MjModel.from_xml_string(xml)


def _as_six(name: str, value: Any) -> np.ndarray:
    message = f"{name} must be one or 6 finite non-negative numbers (action order), got {value!r}"
    try:
        array = np.broadcast_to(np.asarray(value, dtype=np.float64), (6,)).copy()
    except (TypeError, ValueError) as err:
        raise ValueError(message) from err
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ValueError(message)
    return array


def _number(name: str, value: Any, *, positive: bool = False) -> float:
    """``value`` as a float, or a ValueError naming the option: a penalty of NaN or text would
    otherwise pass here and fail only in the first step's reward."""
    want = "a positive number" if positive else "a finite number >= 0"
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {want}, got {value!r}") from None
    if not math.isfinite(number) or number < 0 or (positive and number == 0):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return number


class HalfCheetahEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Wawrzynski's Half-Cheetah, reconstructed on MuJoCo (``felis/HalfCheetah-v0``).

    A planar chain of 9 links (joints 0..9, paws 0 and 9; 4 and 5 fixed, so links 4-6 form a
    rigid trunk with a head), 6 controlled joints, about 1 m long, 10 kg. This is a
    *reconstruction*: the paper gives the structure, the torque law, the action mapping, the
    kinds of reward terms and the trial length; the geometry, joint ranges, strengths, armature,
    friction and contact softness are Gymnasium's HalfCheetah figures; the rest are our choices,
    listed below with their defaults (all are keyword arguments).

    **Control** [paper]. The action ``a`` (6 numbers, the paper's units; its policy has sigma 5)
    is clipped to ``[-action_limit, action_limit]`` and mapped to control stimuli
    ``a0 = a / 30``. At every physics step the torque at joint i is
    ``tau_i = T_i clip(tau0_i + a0_i, -1, 1)`` with the saturated PD "spontaneous" torque
    ``tau0_i = clip(pd_kp_i (0 - q_i) - pd_kd_i qdot_i, -1, 1)`` holding the initial angle 0;
    strengths ``T = (120, 90, 60, 120, 60, 30)`` N m.

    **State** (31 numbers, each divided by a fixed constant): trunk height and pitch, 6 joint
    angles; trunk forward, vertical and pitch velocities, 6 joint velocities; heights of 8 chain
    points (back paw, back ankle, back knee, back hip, head tip, front knee, front ankle, front
    paw); contact flags of back paw, front paw, heel, back knee, front knee and head (head tip or
    trunk). See :data:`OBSERVATION_NAMES`. Pitch is MuJoCo's angle about +y (nose down > 0).

    **Reward** per control step, each term reported in ``info`` (keys ``reward_*``, summing to
    the reward)::

        r = vx - torque_penalty * mean_substeps(sum_i max(|tau0_i + a0_i| - 1, 0))
               - limit_penalty * mean_substeps(sum_i |f_limit_i| / T_i)
               - [vx < slow_speed] (not_up_penalty [vz <= 0] + paws_penalty * n_paws_on_ground)
               - heel_penalty * heel - knee_penalty * n_knees - head_penalty * head
               - fall_penalty [fall]

    with ``vx``, ``vz`` the trunk's displacement over the control step divided by its duration,
    ``f_limit`` MuJoCo's joint-limit constraint force, and the contact counts from the state's
    flags after the step.

    **Trials** start in the standing pose of the paper's Fig. 1 (all joints 0, lowest point
    ``init_clearance`` above the ground) with joint angles U(-init_joint_noise, init_joint_noise)
    and velocities N(0, init_velocity_noise); they are truncated after ``trial_duration`` seconds
    of robot time and terminated when the robot falls (``|pitch| > fall_pitch``). A numerically
    unstable simulation truncates the trial with ``info["unstable"] = True``: that step returns
    the last good state and zero reward.

    Our choices ([ours] in the design), as constructor arguments:

    - ``total_mass=10.0`` kg: Gymnasium's masses scaled to the paper's 10 kg (theirs total 14).
    - ``pd_kp=(2, 2, 2, 1.5, 2, 2)`` per rad, ``pd_kd=(0.05, 0.05, 0.05, 0.0375, 0.05, 0.05)``
      s per rad: Gymnasium's joint stiffness and damping divided by T_i; the model has no
      passive springs or damping, the PD plays that role.
    - ``action_limit=60.0``: since ``tau0`` lies in [-1, 1], any ``|a0| > 2`` saturates anyway,
      so clipping changes no torque. Agents should keep the unclipped sample they drew.
    - ``control_dt=0.01`` s and ``physics_dt=0.005`` s: the paper's compute budget fits a 100 Hz
      loop; the physics step is part of the task's definition.
    - ``trial_duration=5.0`` s of robot time (the paper's mean trial length) and
      ``fall_pitch=pi/2``.
    - ``init_clearance=0.001`` m, ``init_joint_noise=0.02`` rad, ``init_velocity_noise=0.02``.
    - ``contact_distance=0.01`` m: a chain point touches the ground when its capsule surface is
      within this distance of it.
    - State divisors ``scale_height=0.5``, ``scale_pitch=1``, ``scale_joint_angle=1``,
      ``scale_forward_speed=2``, ``scale_vertical_speed=1``, ``scale_pitch_rate=5``,
      ``scale_joint_velocity=10``, ``scale_point_height=0.5``, ``scale_contact=1``: they keep the
      hidden pre-activations of N(0, 1)-initialised networks on random-action states at a
      standard deviation of about 1 to 4 (inputs of magnitude 1 would give about 5.7).
    - Reward weights ``torque_penalty=0.1``, ``limit_penalty=0.05``, ``slow_speed=0.2`` m/s,
      ``not_up_penalty=0.05``, ``paws_penalty=0.025``, ``heel_penalty=0.1``,
      ``knee_penalty=0.1``, ``head_penalty=2.0``, ``fall_penalty=300.0``.

    Why ``head_penalty`` and ``fall_penalty`` are large: with gamma = 0.99 at 100 Hz a learner
    looks about 1 s ahead, and a forward lunge earns about 100 reward units per metre (speed
    summed over 0.01 s steps). In the pilot, a fall penalty of 10 or a head penalty of 0.5 per
    step made the learners dive forward and fall, or lunge and stand on their heads, within one
    or two robot hours; 300 and 2.0 removed that.

    Rendering: ``render_mode="rgb_array"`` draws with MuJoCo's renderer (``renderer="mujoco"``,
    headless through EGL or OSMesa) or, needing no OpenGL, with the matplotlib stick figure of
    :mod:`felis.envs.render` (``renderer="stick"``).

    Checkpointing: :meth:`get_state` / :meth:`set_state` save and restore the full physics
    state, the random generator and the trial clock, so a resumed run is bit-identical.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        control_dt: float = 0.01,
        physics_dt: float = 0.005,
        trial_duration: float = 5.0,
        total_mass: float = 10.0,
        pd_kp: Any = (2.0, 2.0, 2.0, 1.5, 2.0, 2.0),
        pd_kd: Any = (0.05, 0.05, 0.05, 0.0375, 0.05, 0.05),
        action_limit: float = 60.0,
        init_clearance: float = 0.001,
        init_joint_noise: float = 0.02,
        init_velocity_noise: float = 0.02,
        contact_distance: float = 0.01,
        fall_pitch: float = math.pi / 2,
        scale_height: float = 0.5,
        scale_pitch: float = 1.0,
        scale_joint_angle: float = 1.0,
        scale_forward_speed: float = 2.0,
        scale_vertical_speed: float = 1.0,
        scale_pitch_rate: float = 5.0,
        scale_joint_velocity: float = 10.0,
        scale_point_height: float = 0.5,
        scale_contact: float = 1.0,
        torque_penalty: float = 0.1,
        limit_penalty: float = 0.05,
        slow_speed: float = 0.2,
        not_up_penalty: float = 0.05,
        paws_penalty: float = 0.025,
        heel_penalty: float = 0.1,
        knee_penalty: float = 0.1,
        head_penalty: float = 2.0,
        fall_penalty: float = 300.0,
        renderer: str = "mujoco",
        width: int = 640,
        height: int = 480,
        camera: str = "side",
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if renderer not in ("mujoco", "stick"):
            raise ValueError(f"renderer must be 'mujoco' or 'stick', got {renderer!r}")
        scales = {
            "scale_height": scale_height,
            "scale_pitch": scale_pitch,
            "scale_joint_angle": scale_joint_angle,
            "scale_forward_speed": scale_forward_speed,
            "scale_vertical_speed": scale_vertical_speed,
            "scale_pitch_rate": scale_pitch_rate,
            "scale_joint_velocity": scale_joint_velocity,
            "scale_point_height": scale_point_height,
            "scale_contact": scale_contact,
        }
        self.config: dict[str, Any] = {
            "control_dt": _number("control_dt", control_dt, positive=True),
            "physics_dt": _number("physics_dt", physics_dt, positive=True),
            "trial_duration": _number("trial_duration", trial_duration, positive=True),
            "total_mass": _number("total_mass", total_mass, positive=True),
            "pd_kp": tuple(float(v) for v in _as_six("pd_kp", pd_kp)),
            "pd_kd": tuple(float(v) for v in _as_six("pd_kd", pd_kd)),
            "action_limit": _number("action_limit", action_limit, positive=True),
            "init_clearance": _number("init_clearance", init_clearance),
            "init_joint_noise": _number("init_joint_noise", init_joint_noise),
            "init_velocity_noise": _number("init_velocity_noise", init_velocity_noise),
            "contact_distance": _number("contact_distance", contact_distance),
            "fall_pitch": _number("fall_pitch", fall_pitch, positive=True),
            "scales": tuple(_number(k, v, positive=True) for k, v in scales.items()),
            "torque_penalty": _number("torque_penalty", torque_penalty),
            "limit_penalty": _number("limit_penalty", limit_penalty),
            "slow_speed": _number("slow_speed", slow_speed),
            "not_up_penalty": _number("not_up_penalty", not_up_penalty),
            "paws_penalty": _number("paws_penalty", paws_penalty),
            "heel_penalty": _number("heel_penalty", heel_penalty),
            "knee_penalty": _number("knee_penalty", knee_penalty),
            "head_penalty": _number("head_penalty", head_penalty),
            "fall_penalty": _number("fall_penalty", fall_penalty),
        }
        """The settings that define the task (everything but rendering), as plain numbers."""
        substeps = self.config["control_dt"] / self.config["physics_dt"]
        if abs(substeps - round(substeps)) > 1e-9 * substeps:
            raise ValueError(
                f"control_dt ({control_dt}) must be a whole multiple of physics_dt ({physics_dt})"
            )

        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": max(1, round(1.0 / control_dt))}
        self._renderer_kind = renderer
        self._width, self._height, self._camera = int(width), int(height), camera
        self._renderer: Any = None

        # --- model -------------------------------------------------------------------------
        self.model = _load_model()
        self.model.opt.timestep = physics_dt
        mujoco.mj_setTotalmass(self.model, total_mass)
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        # Recompute what depends on the masses (subtree masses, the inverse weights that scale
        # constraint softness); mj_setTotalmass alone leaves them at the compiled values.
        mujoco.mj_setConst(m, d)
        if renderer == "mujoco" and (
            width > m.vis.global_.offwidth or height > m.vis.global_.offheight
        ):
            raise ValueError(
                f"MuJoCo frames are at most {m.vis.global_.offwidth}x{m.vis.global_.offheight} "
                f"pixels (half_cheetah.xml), got {width}x{height}"
            )

        self.control_dt = float(control_dt)
        self.physics_dt = float(physics_dt)
        self._substeps = round(substeps)
        self._trial_steps = max(1, math.ceil(trial_duration / control_dt - 1e-9))

        joint_ids = [m.joint(j).id for j in JOINTS]
        qadr = [int(m.jnt_qposadr[j]) for j in joint_ids]
        vadr = [int(m.jnt_dofadr[j]) for j in joint_ids]
        # The layout below relies on the model's order: x, z, pitch, then the joints of JOINTS.
        if qadr != list(range(3, 9)) or vadr != list(range(3, 9)) or m.nq != 9 or m.nv != 9:
            raise RuntimeError("unexpected joint layout in half_cheetah.xml")
        actuator_joints = [int(m.actuator_trnid[i, 0]) for i in range(m.nu)]
        if actuator_joints != joint_ids:
            raise RuntimeError("actuators of half_cheetah.xml must follow the JOINTS order")
        self.strengths = m.actuator_gear[:, 0].copy()
        """Joint strengths T_i (N m), action order."""
        # 1/T_i by joint id, to weigh the joint-limit forces MuJoCo reports per joint.
        self._inv_strength_by_joint = np.zeros(m.njnt)
        self._inv_strength_by_joint[joint_ids] = 1.0 / self.strengths

        # PD gains, negated: neg_kp q + neg_kd qdot = kp (q0 - q) - kd qdot with q0 = 0, the
        # initial pose. Python floats, see step().
        self._gains = [
            (-kp, -kd) for kp, kd in zip(self.config["pd_kp"], self.config["pd_kd"], strict=True)
        ]
        self._a0_limit = action_limit / ACTION_DIVISOR

        site_ids = np.array([m.site(s).id for s in _READ_SITES], dtype=np.intp)
        self._read_sites = site_ids
        self._chain_sites = np.array([m.site(s).id for s in CHAIN_POINTS], dtype=np.intp)
        # Each chain point sits on a capsule's axis: it touches when its height is below the
        # capsule radius plus contact_distance.
        radius = float(m.geom_size[m.geom("torso").id, 0])
        self._touch_height = radius + contact_distance
        self._body_geoms = np.array(
            [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0], dtype=np.intp
        )

        divisors = np.concatenate(
            [
                [scale_height, scale_pitch],
                np.full(6, scale_joint_angle),
                [scale_forward_speed, scale_vertical_speed, scale_pitch_rate],
                np.full(6, scale_joint_velocity),
                np.full(8, scale_point_height),
                np.full(6, scale_contact),
            ]
        )
        self.state_divisors = divisors
        """The 31 fixed constants the raw state is divided by (see OBSERVATION_NAMES)."""
        self._inv_divisors = 1.0 / divisors

        self.action_space = spaces.Box(-action_limit, action_limit, (6,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (31,), np.float64)

        # --- views into MuJoCo's arrays and scratch buffers (no per-step allocation) --------
        self._qpos, self._qvel = d.qpos, d.qvel
        self._q, self._qd = d.qpos[3:9], d.qvel[3:9]
        self._ctrl = d.ctrl
        self._site_z = d.site_xpos[:, 2]
        self._warnings = d.warning.number
        self._no_warnings = np.zeros_like(self._warnings).tobytes()
        self._inv_divisor = 1.0 / ACTION_DIVISOR
        self._raw = np.zeros(31)
        self._inv_control_dt = 1.0 / self.control_dt

        self._steps = 0
        self._needs_reset = True
        self._has_reset = False
        self._last_obs = np.zeros(31)

    # ------------------------------------------------------------------------------------------
    # Gymnasium API
    # ------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a trial in the standing pose with small random noise.

        ``options`` is accepted for Gymnasium compatibility and ignored.
        """
        super().reset(seed=seed)
        m, d, cfg = self.model, self.data, self.config
        mujoco.mj_resetData(m, d)
        rng = self.np_random
        noise_q, noise_v = cfg["init_joint_noise"], cfg["init_velocity_noise"]
        self._q[:] = rng.uniform(-noise_q, noise_q, 6) if noise_q > 0 else 0.0
        self._qvel[:] = rng.normal(0.0, noise_v, 9) if noise_v > 0 else 0.0
        # Place the trunk so that the lowest capsule surface is init_clearance above the ground.
        self._qpos[:3] = 0.0
        mujoco.mj_kinematics(m, d)
        self._qpos[1] = cfg["init_clearance"] - self._lowest_surface()
        # Invariant between steps: MuJoCo's position/velocity stages are computed for the
        # current state (mj_step1 or mj_forward), so site positions are current.
        mujoco.mj_forward(m, d)
        self._steps = 0
        self._needs_reset = False
        self._has_reset = True
        obs, _ = self._observe()
        self._last_obs = obs
        info = {"x_position": float(self._qpos[0]), "trial_time": 0.0, "unstable": False}
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (paper units) for one control period; see the class docstring."""
        if self._needs_reset:
            if not self._has_reset:
                raise ResetNeeded("call reset() before step()")
            raise ResetNeeded("the trial has ended (terminated or truncated): call reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {a.shape}")
        actions = a.tolist()
        # A sum is finite unless some element is NaN or infinite (or, harmlessly, all are huge).
        if not math.isfinite(sum(actions)) and not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a!r}")

        # The arithmetic on these 6-vectors is done on Python floats: for so few numbers it is
        # several times faster than NumPy calls, and it runs at every physics step.
        a0 = [x * self._inv_divisor for x in actions]  # a0 = a / 30
        lim = self._a0_limit
        if max(a0) > lim or min(a0) < -lim:  # a clipped to the action space
            a0 = [min(max(x, -lim), lim) for x in a0]
        m, d, cfg = self.model, self.data, self.config
        gains = self._gains
        q, qd, ctrl = self._q, self._qd, self._ctrl

        qpos = self._qpos
        x_before, z_before = qpos.item(0), qpos.item(1)
        excess = 0.0  # sum over physics steps of sum_i max(|tau0_i + a0_i| - 1, 0)
        limit = 0.0  # sum over physics steps of sum_i |f_limit_i| / T_i
        for _ in range(self._substeps):
            # The plant's saturated PD "spontaneous" torque tau0, recomputed at every physics
            # step, plus the stimulus; MuJoCo's motors apply T_i times the clipped sum.
            stimulus = []
            for (neg_kp, neg_kd), angle, rate, a0_i in zip(
                gains, q.tolist(), qd.tolist(), a0, strict=True
            ):
                tau0 = neg_kp * angle + neg_kd * rate
                tau0 = 1.0 if tau0 > 1.0 else (-1.0 if tau0 < -1.0 else tau0)
                u = tau0 + a0_i
                if u > 1.0:
                    excess += u - 1.0
                    u = 1.0
                elif u < -1.0:
                    excess -= u + 1.0
                    u = -1.0
                stimulus.append(u)
            ctrl[:] = stimulus
            mujoco.mj_step2(m, d)
            if d.nl:
                # Joint-limit rows follow the equality and friction rows; they belong to the
                # state this physics step started from and must be read before mj_step1.
                start = d.ne + d.nf
                rows = slice(start, start + d.nl)
                force = np.abs(d.efc_force[rows])
                limit += float(force @ self._inv_strength_by_joint[d.efc_id[rows]])
            mujoco.mj_step1(m, d)
        self._steps += 1
        trial_time = self._steps * self.control_dt

        # MuJoCo checks positions, velocities and accelerations for NaN or huge values at every
        # physics step and warns (and resets); so no NaN can reach the state below unwarned.
        if self._warnings.tobytes() != self._no_warnings:
            return self._unstable(x_before, trial_time)
        obs, contacts = self._observe()
        back_paw, front_paw, heel, back_knee, front_knee, head = contacts

        x, z, pitch = qpos.item(0), qpos.item(1), qpos.item(2)
        inv_dt = self._inv_control_dt
        vx = (x - x_before) * inv_dt
        vz = (z - z_before) * inv_dt
        r_torque = -cfg["torque_penalty"] * excess / self._substeps
        r_limit = -cfg["limit_penalty"] * limit / self._substeps
        if vx < cfg["slow_speed"]:
            r_not_up = -cfg["not_up_penalty"] if vz <= 0.0 else 0.0
            r_paws = -cfg["paws_penalty"] * (back_paw + front_paw)
        else:
            r_not_up = r_paws = 0.0
        r_heel = -cfg["heel_penalty"] * heel
        r_knees = -cfg["knee_penalty"] * (back_knee + front_knee)
        r_head = -cfg["head_penalty"] * head
        fell = abs(pitch) > cfg["fall_pitch"]
        r_fall = -cfg["fall_penalty"] if fell else 0.0
        reward = vx + r_torque + r_limit + r_not_up + r_paws + r_heel + r_knees + r_head + r_fall

        truncated = not fell and self._steps >= self._trial_steps
        self._needs_reset = fell or truncated
        self._last_obs = obs
        info = {
            "reward_speed": vx,
            "reward_torque": r_torque,
            "reward_limit": r_limit,
            "reward_not_up": r_not_up,
            "reward_paws": r_paws,
            "reward_heel": r_heel,
            "reward_knees": r_knees,
            "reward_head": r_head,
            "reward_fall": r_fall,
            "x_position": x,
            "trial_time": trial_time,
            "unstable": False,
            "fell": fell,
        }
        return obs, reward, fell, truncated, info

    def _unstable(
        self, x_before: float, trial_time: float
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        # MuJoCo resets a diverged simulation to its default pose: neither that state nor the
        # NaN it came from is anything a learner should see. End the trial by truncation.
        self._needs_reset = True
        info: dict[str, Any] = dict.fromkeys(_INFO_REWARD_KEYS, 0.0)
        info.update(x_position=x_before, trial_time=trial_time, unstable=True, fell=False)
        return self._last_obs.copy(), 0.0, False, True, info

    def render(self) -> np.ndarray | None:
        """Return an RGB frame (height, width, 3) of the current state, or ``None``."""
        if self.render_mode is None:
            return None
        if self._renderer_kind == "stick":
            if self._renderer is None:
                from felis.envs.render import StickFigureRenderer

                self._renderer = StickFigureRenderer(width=self._width, height=self._height)
            return self._renderer.render(self.chain_points())
        if self._renderer is None:
            self._renderer = _make_mujoco_renderer(self.model, self._width, self._height)
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        """Release the renderer, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------------------------
    # Beyond Gymnasium: chain points, clocks and exact checkpoints
    # ------------------------------------------------------------------------------------------
    def chain_points(self) -> np.ndarray:
        """Positions (x, z) in metres of the chain points 0..9 of the paper's Fig. 1, shape (10, 2).

        Order: back paw, back ankle, back knee, back hip, front hip (4), head tip (5), front hip
        (6, the same point as 4), front knee, front ankle, front paw. A new array.
        """
        return self.data.site_xpos[self._chain_sites][:, (0, 2)]

    @property
    def trial_time(self) -> float:
        """Robot time elapsed in the current trial (s)."""
        return self._steps * self.control_dt

    @property
    def trial_steps(self) -> int:
        """Control steps in a full (untruncated) trial."""
        return self._trial_steps

    def get_state(self) -> dict[str, Any]:
        """Everything needed to resume this environment exactly (a deep copy).

        The dictionary holds MuJoCo's full integration state (``mj_getState`` with
        ``mjSTATE_INTEGRATION``: time, positions, velocities, controls, warm start, ...), the
        random generator's state, the trial's step count and whether a reset is due. It contains
        only numbers, strings, lists, dicts and one float64 array, so it pickles and fits in an
        ``.npz`` or JSON (after ``tolist()``).
        """
        physics = np.empty(mujoco.mj_stateSize(self.model, _INTEGRATION_STATE))
        mujoco.mj_getState(self.model, self.data, physics, _INTEGRATION_STATE)
        return {
            "version": _STATE_VERSION,
            "config": copy.deepcopy(self.config),
            "physics": physics,
            "rng": copy.deepcopy(self.np_random.bit_generator.state),
            "rng_seed": self.np_random_seed,
            "steps": self._steps,
            "trial_time": self.trial_time,
            "needs_reset": self._needs_reset,
            "has_reset": self._has_reset,
            "last_obs": self._last_obs.copy(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (of an environment with the same settings)."""
        if state.get("version") != _STATE_VERSION:
            raise ValueError(
                f"unsupported state version {state.get('version')!r} (expected {_STATE_VERSION})"
            )
        if _normalise(state["config"]) != _normalise(self.config):
            raise ValueError(
                "the state was saved by an environment with other settings; create the "
                "environment with the same keyword arguments before restoring it"
            )
        physics = np.asarray(state["physics"], dtype=np.float64)
        expected = mujoco.mj_stateSize(self.model, _INTEGRATION_STATE)
        if physics.shape != (expected,):
            raise ValueError(f"physics state must have shape ({expected},), got {physics.shape}")
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_setState(self.model, self.data, physics, _INTEGRATION_STATE)
        # Re-establish the between-steps invariant exactly as a step leaves it.
        mujoco.mj_step1(self.model, self.data)
        self.np_random.bit_generator.state = copy.deepcopy(state["rng"])
        self._np_random_seed = state["rng_seed"]
        self._steps = int(state["steps"])
        self._needs_reset = bool(state["needs_reset"])
        self._has_reset = bool(state["has_reset"])
        self._last_obs = np.array(state["last_obs"], dtype=np.float64)

    # ------------------------------------------------------------------------------------------
    # internals
    # ------------------------------------------------------------------------------------------
    def _observe(self) -> tuple[np.ndarray, tuple[bool, ...]]:
        """The scaled state (a new array) and the contact flags, from the current MuJoCo data."""
        raw = self._raw
        raw[0:8] = self._qpos[1:9]
        raw[8:17] = self._qvel
        z = self._site_z.take(self._read_sites).tolist()
        raw[17:25] = z[:8]
        touch = self._touch_height
        head = z[4] < touch or z[3] < touch or z[8] < touch  # head tip or either trunk end
        contacts = (z[0] < touch, z[7] < touch, z[1] < touch, z[2] < touch, z[5] < touch, head)
        raw[25:31] = contacts
        return raw * self._inv_divisors, contacts

    def _lowest_surface(self) -> float:
        d, g = self.data, self._body_geoms
        # Capsules (fromto): the local z axis is the axis; the lowest surface point is the lower
        # end cap's bottom.
        axis_z = np.abs(d.geom_xmat[g, 8])
        low = d.geom_xpos[g, 2] - axis_z * self.model.geom_size[g, 1] - self.model.geom_size[g, 0]
        return float(low.min())


def _normalise(config: dict[str, Any]) -> dict[str, Any]:
    return {k: (tuple(v) if isinstance(v, list | tuple) else v) for k, v in config.items()}


def _make_mujoco_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    from felis.envs._gl import gl_unavailable_reason
    from felis.errors import RendererUnavailable

    reason = gl_unavailable_reason()
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # MuJoCo raises several kinds depending on the backend
        hint = f" ({reason})" if reason else ""
        raise RendererUnavailable(
            f"MuJoCo's OpenGL renderer could not start{hint}: {err}. On a headless Linux "
            "machine install EGL (Debian: libegl1 libgl1 libgles2 libgl1-mesa-dri) or OSMesa "
            "(libosmesa6) and set MUJOCO_GL=egl or osmesa before importing mujoco, or use "
            "renderer='stick', which needs no OpenGL."
        ) from err
