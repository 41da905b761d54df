"""A UR3-class arm built from its standard DH parameters, with an FT300-like sensor, a 2F-85-like gripper and an
eye-in-hand RGB-D camera, added to a :class:`mujoco.MjSpec`.

Body ``link{i}`` carries joint *i* (a hinge about its local +Z) and sits at DH frame *i-1*; its child is placed by
``Tz(d_i) Tx(a_i) Rx(alpha_i)``, which is the standard DH convention, so forward kinematics of the compiled
model equal the UR3's. Collision geometry is primitive: capsules along each link, a cylinder for the F/T
sensor, boxes for the palm and fingers.

Inverse kinematics for set-up (initial configuration and reachability of the scene) uses ``mink``: a
maintained differential-IK library on top of MuJoCo, whose QP handles joint limits properly; hand-writing a
damped least-squares loop would duplicate it less well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from pegboard.execution.geometry import (
    ARM_FILTER,
    CONTACT_SOLIMP,
    CONTACT_SOLREF,
    GENERAL_FILTER,
    PAD_CONDIM,
    PAD_FRICTION,
    PAD_HEIGHT_M,
    Bits,
)

# UR3 standard DH parameters (DESIGN.md), metres and radians.
UR3_D_M = (0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819)
UR3_A_M = (0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0)
UR3_ALPHA_RAD = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
UR3_LINK_MASS_KG = (2.0, 3.42, 1.26, 0.8, 0.8, 0.35)
UR3_TORQUE_LIMIT_NM = (56.0, 56.0, 28.0, 12.0, 12.0, 12.0)
"""UR3 CB-series joint torque ratings (size 3 joints for base/shoulder, size 1 for the wrists)."""
UR3_JOINT_LIMIT_RAD = 2 * math.pi
UR3_JOINT_DAMPING_NMS = (2.0, 2.0, 1.0, 0.3, 0.3, 0.2)
UR3_ARMATURE_KGM2 = (0.12, 0.12, 0.06, 0.02, 0.02, 0.02)
"""Reflected rotor inertia of the harmonic drives (gear ratio ~100)."""
LINK_RADIUS_M = (0.045, 0.04, 0.035, 0.03, 0.03, 0.03)

JOINT_NAMES = tuple(f"ur3_joint{i + 1}" for i in range(6))

FT_DIAMETER_M = 0.075
FT_THICKNESS_M = 0.0375
FT_MASS_KG = 0.3
PALM_SIZE_M = (0.085, 0.04, 0.06)
PALM_MASS_KG = 0.7
FINGER_LENGTH_M = 0.045
FINGER_MASS_KG = 0.05
FINGER_STROKE_M = 0.085
"""2F-85 stroke: the fingers open to 85 mm."""
FINGER_HALF_STROKE_M = FINGER_STROKE_M / 2
PAD_WIDTH_M = 0.02
PAD_THICKNESS_M = 0.006
GRIP_FORCE_N = 40.0
"""Closing force per finger (2F-85 range 20-235 N)."""
FINGER_KP_N_M = 4000.0
FINGER_KV_NS_M = 60.0
TCP_OFFSET_M = FT_THICKNESS_M + PALM_SIZE_M[2] + FINGER_LENGTH_M - PAD_HEIGHT_M / 2
"""Flange face to the tool centre point (between the pads' centres), along the tool axis."""

CAMERA_NAME = "wrist_rgbd"
CAMERA_OFFSET_M = (0.06, 0.0, 0.02)
"""Camera position in the palm frame: beside the palm (tool +X, clear of the fingers, which open along Y),
looking along the tool axis."""
CAMERA_FOVY_DEG = 58.0
"""Vertical field of view of a D435i depth stream (87 x 58 degrees)."""

TCP_SITE = "tcp"
FT_SITE = "ft_site"
FT_FORCE_SENSOR = "ft_force"
FT_TORQUE_SENSOR = "ft_torque"


@dataclass(frozen=True)
class RobotNames:
    """Names of the robot's elements in a compiled model."""

    joints: tuple[str, ...] = JOINT_NAMES
    fingers: tuple[str, str] = ("finger_left", "finger_right")
    finger_actuators: tuple[str, str] = ("grip_left", "grip_right")
    arm_actuators: tuple[str, ...] = tuple(f"ur3_motor{i + 1}" for i in range(6))
    gripper_body: str = "gripper"


def _rx_quat(angle: float) -> list[float]:
    return [math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0]


def _capsule(body: mujoco.MjsBody, name: str, a: tuple[float, float, float], b: tuple[float, float, float],
             radius: float, mass: float) -> None:
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = [*a, *b]
    g.size = [radius, 0.0, 0.0]
    g.mass = mass
    g.contype = ARM_FILTER.contype
    g.conaffinity = ARM_FILTER.conaffinity
    g.rgba = [0.55, 0.6, 0.68, 1.0]


def add_ur3(spec: mujoco.MjSpec, base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> RobotNames:
    """Add the arm, F/T sensor, gripper and camera to ``spec``'s world body; returns their names.

    The arm must be added before any free-floating part so that its joints are the model's first six dofs.
    """
    names = RobotNames()
    spec.compiler.degree = False
    parent = spec.worldbody.add_body()
    parent.name = "ur3_base"
    parent.pos = list(base_pos)
    base = parent.add_geom()
    base.name = "ur3_base_geom"
    base.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    base.size = [0.064, 0.045, 0.0]
    base.pos = [0.0, 0.0, 0.045]
    base.contype = 0
    base.conaffinity = 0
    base.rgba = [0.3, 0.3, 0.35, 1.0]
    body = parent
    for i in range(6):
        link = body.add_body()
        link.name = f"link{i + 1}"
        if i > 0:
            link.pos = [UR3_A_M[i - 1], 0.0, UR3_D_M[i - 1]]
            link.quat = _rx_quat(UR3_ALPHA_RAD[i - 1])
        j = link.add_joint()
        j.name = names.joints[i]
        j.type = mujoco.mjtJoint.mjJNT_HINGE
        j.axis = [0.0, 0.0, 1.0]
        j.range = [-UR3_JOINT_LIMIT_RAD, UR3_JOINT_LIMIT_RAD]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.damping = [UR3_JOINT_DAMPING_NMS[i], 0.0, 0.0]
        j.armature = UR3_ARMATURE_KGM2[i]
        end = (UR3_A_M[i], 0.0, UR3_D_M[i])
        if math.hypot(end[0], end[2]) > 1e-6:
            _capsule(link, f"link{i + 1}_geom", (0.0, 0.0, 0.0), end, LINK_RADIUS_M[i], UR3_LINK_MASS_KG[i])
        else:
            _capsule(link, f"link{i + 1}_geom", (0.0, 0.0, -0.02), (0.0, 0.0, 0.02), LINK_RADIUS_M[i],
                     UR3_LINK_MASS_KG[i])
        body = link
    # Body link6 sits at DH frame 5; the tool stack hangs off the flange (frame 6) along +Z.
    _add_tool(spec, body, names)
    for i, jname in enumerate(names.joints):
        act = spec.add_actuator()
        act.name = names.arm_actuators[i]
        act.target = jname
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_motor()
        act.ctrlrange = [-UR3_TORQUE_LIMIT_NM[i], UR3_TORQUE_LIMIT_NM[i]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    for fname, aname in zip(names.fingers, names.finger_actuators, strict=True):
        act = spec.add_actuator()
        act.name = aname
        act.target = f"{fname}_slide"
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=FINGER_KP_N_M, kv=FINGER_KV_NS_M)
        act.ctrlrange = [0.0, FINGER_HALF_STROKE_M]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-GRIP_FORCE_N, GRIP_FORCE_N]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    # The 2F-85's fingers are linked by one linkage, so the grasp self-centres: couple the slides 1:1.
    eq = spec.add_equality()
    eq.name = "finger_coupling"
    eq.type = mujoco.mjtEq.mjEQ_JOINT
    eq.name1 = f"{names.fingers[0]}_slide"
    eq.name2 = f"{names.fingers[1]}_slide"
    eq.solref = [0.005, 1.0]
    for sensor_type, sname in ((mujoco.mjtSensor.mjSENS_FORCE, FT_FORCE_SENSOR),
                               (mujoco.mjtSensor.mjSENS_TORQUE, FT_TORQUE_SENSOR)):
        s = spec.add_sensor()
        s.name = sname
        s.type = sensor_type
        s.objtype = mujoco.mjtObj.mjOBJ_SITE
        s.objname = FT_SITE
    return names


def _add_tool(spec: mujoco.MjSpec, flange: mujoco.MjsBody, names: RobotNames) -> None:
    # Gripper geoms collide with parts and the table (conaffinity GENERAL), not with the arm's links.
    ft = flange.add_body()
    ft.name = "ft300"
    # The last DH transform (d6 along joint 6's axis) puts the flange face in front of link 6's frame.
    ft.pos = [UR3_A_M[5], 0.0, UR3_D_M[5]]
    ft.quat = _rx_quat(UR3_ALPHA_RAD[5])
    g = ft.add_geom()
    g.name = "ft300_geom"
    g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size = [FT_DIAMETER_M / 2, FT_THICKNESS_M / 2, 0.0]
    g.pos = [0.0, 0.0, FT_THICKNESS_M / 2]
    g.mass = FT_MASS_KG
    g.contype = ARM_FILTER.contype
    g.conaffinity = ARM_FILTER.conaffinity
    g.rgba = [0.15, 0.15, 0.15, 1.0]
    grip = ft.add_body()
    grip.name = names.gripper_body
    grip.pos = [0.0, 0.0, FT_THICKNESS_M]
    site = grip.add_site()
    site.name = FT_SITE
    palm = grip.add_geom()
    palm.name = "palm"
    palm.type = mujoco.mjtGeom.mjGEOM_BOX
    palm.size = [PALM_SIZE_M[0] / 2, PALM_SIZE_M[1] / 2, PALM_SIZE_M[2] / 2]
    palm.pos = [0.0, 0.0, PALM_SIZE_M[2] / 2]
    palm.mass = PALM_MASS_KG
    palm.contype = GENERAL_FILTER.contype
    palm.conaffinity = Bits.GENERAL
    palm.rgba = [0.2, 0.2, 0.22, 1.0]
    tcp = grip.add_site()
    tcp.name = TCP_SITE
    tcp.pos = [0.0, 0.0, TCP_OFFSET_M - FT_THICKNESS_M]
    cam = grip.add_camera()
    cam.name = CAMERA_NAME
    cam.pos = list(CAMERA_OFFSET_M)
    # MuJoCo cameras look along their -Z; turn it to look along the tool's +Z (down when the tool points down).
    cam.quat = [0.0, 1.0, 0.0, 0.0]
    cam.fovy = CAMERA_FOVY_DEG
    for side, fname in zip((1.0, -1.0), names.fingers, strict=True):
        fb = grip.add_body()
        fb.name = fname
        fb.pos = [0.0, 0.0, PALM_SIZE_M[2]]
        j = fb.add_joint()
        j.name = f"{fname}_slide"
        j.type = mujoco.mjtJoint.mjJNT_SLIDE
        j.axis = [0.0, side, 0.0]
        j.range = [0.0, FINGER_HALF_STROKE_M]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.damping = [2.0, 0.0, 0.0]
        j.armature = 0.01
        plate = fb.add_geom()
        plate.name = f"{fname}_plate"
        plate.type = mujoco.mjtGeom.mjGEOM_BOX
        plate.size = [PAD_WIDTH_M / 2, 0.004, (FINGER_LENGTH_M - PAD_HEIGHT_M) / 2]
        plate.pos = [0.0, side * (PAD_THICKNESS_M + 0.004), (FINGER_LENGTH_M - PAD_HEIGHT_M) / 2]
        plate.mass = FINGER_MASS_KG
        plate.contype = GENERAL_FILTER.contype
        plate.conaffinity = Bits.GENERAL
        plate.rgba = [0.25, 0.25, 0.27, 1.0]
        pad = fb.add_geom()
        pad.name = f"{fname}_pad"
        pad.type = mujoco.mjtGeom.mjGEOM_BOX
        pad.size = [PAD_WIDTH_M / 2, PAD_THICKNESS_M / 2, PAD_HEIGHT_M / 2]
        pad.pos = [0.0, side * PAD_THICKNESS_M / 2, FINGER_LENGTH_M - PAD_HEIGHT_M / 2]
        pad.mass = 0.01
        pad.contype = GENERAL_FILTER.contype
        pad.conaffinity = Bits.GENERAL
        pad.condim = PAD_CONDIM
        pad.friction = list(PAD_FRICTION)
        pad.solref = list(CONTACT_SOLREF)
        pad.solimp = list(CONTACT_SOLIMP)
        pad.rgba = [0.1, 0.1, 0.1, 1.0]


def tool_down_quat(yaw_rad: float) -> np.ndarray:
    """World orientation (w, x, y, z) of the TCP pointing straight down with the tool X axis at ``yaw_rad``."""
    q = np.empty(4)
    mujoco.mju_mulQuat(q, np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]),
                       np.array([0.0, 1.0, 0.0, 0.0]))
    return q


HOME_Q_RAD = (math.pi, -1.9, 1.9, -1.57, -1.57, 0.0)
"""Seed configuration for IK: elbow up, wrist down (UR convention)."""
IK_TOLERANCE_M = 1e-4
IK_MAX_ITERS = 400
IK_DT_S = 0.05
IK_POSTURE_COST = 1e-2
"""Weak pull towards the seed so IK picks the nearby (elbow-up, wrist-down) branch."""


class ReachError(ValueError):
    """A TCP pose the arm cannot reach."""


def solve_ik(model: mujoco.MjModel, position: np.ndarray, yaw_rad: float, q_seed: np.ndarray) -> np.ndarray:
    """Joint angles (first six qpos) putting the TCP at ``position`` pointing down at ``yaw_rad``, via mink.

    ``model`` may be the full cell; only the arm's joints are moved (every other dof is frozen).
    Raises :class:`ReachError` when the solver cannot get within :data:`IK_TOLERANCE_M`.
    """
    cfg = mink.Configuration(model)
    q = cfg.q.copy()
    q[:6] = q_seed
    cfg.update(q)
    task = mink.FrameTask(TCP_SITE, "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-3)
    target = mink.SE3.from_rotation_and_translation(mink.SO3(tool_down_quat(yaw_rad)), np.asarray(position))
    task.set_target(target)
    posture = mink.PostureTask(model, cost=IK_POSTURE_COST)
    posture.set_target(q)
    limits = [mink.ConfigurationLimit(model)]
    frozen = [i for i in range(model.nv) if i >= 6]
    constraints = [mink.DofFreezingTask(model, dof_indices=frozen)] if frozen else None
    err = np.inf
    for it in range(IK_MAX_ITERS):
        # The posture pull picks the branch near the seed; dropping it later lets the frame task converge.
        tasks = [task, posture] if it < IK_MAX_ITERS // 4 else [task]
        vel = mink.solve_ik(cfg, tasks, IK_DT_S, "daqp", damping=1e-3, limits=limits, constraints=constraints)
        cfg.integrate_inplace(vel, IK_DT_S)
        e = task.compute_error(cfg)
        err = float(np.linalg.norm(e[:3]))
        if err < IK_TOLERANCE_M and float(np.linalg.norm(e[3:])) < 1e-3:
            return cfg.q[:6].copy()
    raise ReachError(f"TCP pose {np.round(position, 4).tolist()} yaw {math.degrees(yaw_rad):.1f} deg is out of "
                     f"reach (IK residual {err * 1000:.1f} mm)")
