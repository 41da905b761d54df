"""A minimal insertion rig: one female part on the table and a male held rigidly by a Cartesian hand.

The hand is a body on three slide joints (x, y, z) with a fixed tilt about +X, driven by stiff position
servos in x/y and a force-or-position servo in z. It isolates contact physics from the arm: the regression
tests of DESIGN.md (aligned inserts, offsets jam, 1 degree tilt inserts, penetration under 10 N) and the
spiral-search benchmark run on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from pegboard.execution.geometry import (
    PartGeometry,
    build_part,
    configure_physics,
    yaw_quat,
)
from pegboard.scenes.catalogue import CatalogueEntry

RIG_XY_STIFFNESS_N_M = 20000.0
"""Lateral servo stiffness of the hand: stiff, so a rim contact cannot be pushed sideways into the hole."""
RIG_XY_DAMPING_NS_M = 200.0
RIG_Z_DAMPING_NS_M = 1000.0
"""Viscous damping on the hand's z slide: a 10 N push then approaches at 10 mm/s, the insert skill's approach
speed. (An unthrottled push reaches ~0.15 m/s and its impact pushes a 0.35 mm offset peg past the rim.)"""
HAND_MASS_KG = 0.5
START_GAP_M = 0.002
"""Initial clearance between the male's bottom face and the female's top."""


@dataclass
class Rig:
    """A compiled rig: model, data and the ids a test needs."""

    model: mujoco.MjModel
    data: mujoco.MjData
    male: PartGeometry
    female: PartGeometry
    hand_body: int
    male_body: int
    z_joint_qpos: int
    start_bottom_z_m: float
    """Height of the male's bottom face at qpos_z = 0."""

    def male_bottom_z(self) -> float:
        """Current height of the male's bottom face above the table (its body origin)."""
        return float(self.data.xpos[self.male_body][2])

    def set_xy(self, x_m: float, y_m: float) -> None:
        """Command the hand's lateral servos."""
        self.data.ctrl[0] = x_m
        self.data.ctrl[1] = y_m

    def push(self, force_n: float) -> None:
        """Apply a constant downward force (N, positive pushes down) on the hand."""
        self.data.ctrl[2] = -force_n

    def step(self, seconds: float) -> None:
        """Advance the physics; raises FloatingPointError on a numerical blow-up."""
        n = max(1, round(seconds / self.model.opt.timestep))
        mujoco.mj_step(self.model, self.data, n)
        if not np.isfinite(self.data.qpos).all():
            raise FloatingPointError("rig simulation diverged (non-finite qpos)")

    def depth_below_top_m(self) -> float:
        """How far the male's bottom face is below the female's top (the insertion depth)."""
        return self.female.height_m - self.male_bottom_z()


def build_rig(
    male: CatalogueEntry,
    female: CatalogueEntry,
    *,
    offset_m: tuple[float, float] = (0.0, 0.0),
    tilt_deg: float = 0.0,
    male_yaw_deg: float = 0.0,
    female_yaw_deg: float = 0.0,
    start_gap_m: float = START_GAP_M,
) -> Rig:
    """Build a rig with ``female`` at the origin and ``male`` above it, offset and tilted as given.

    The tilt rotates the male about +X around the centre of its bottom face, so the bottom centre stays over
    the commanded XY.
    """
    spec = mujoco.MjSpec()
    configure_physics(spec)
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_PLANE
    table.size = [0.3, 0.3, 0.01]
    fbody = spec.worldbody.add_body()
    fbody.name = "female"
    fbody.quat = yaw_quat(math.radians(female_yaw_deg))
    fgeo = build_part(spec, fbody, "female", female)
    start_z = fgeo.height_m + start_gap_m
    hand = spec.worldbody.add_body()
    hand.name = "hand"
    hand.pos = [0.0, 0.0, start_z]
    for axis, name in (((1, 0, 0), "x"), ((0, 1, 0), "y"), ((0, 0, 1), "z")):
        j = hand.add_joint()
        j.name = f"hand_{name}"
        j.type = mujoco.mjtJoint.mjJNT_SLIDE
        j.axis = list(axis)
        j.range = [-0.05, 0.05]
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    hgeom = hand.add_geom()
    hgeom.name = "hand_mass"
    hgeom.type = mujoco.mjtGeom.mjGEOM_SPHERE
    hgeom.size = [0.005, 0, 0]
    hgeom.pos = [0.0, 0.0, 0.06]
    hgeom.mass = HAND_MASS_KG
    hgeom.contype = 0
    hgeom.conaffinity = 0
    mbody = hand.add_body()
    mbody.name = "male"
    tilt = math.radians(tilt_deg)
    yaw = math.radians(male_yaw_deg)
    # q = Rx(tilt) * Rz(yaw)
    qx = np.array([math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0])
    qz = np.array(yaw_quat(yaw))
    q = np.empty(4)
    mujoco.mju_mulQuat(q, qx, qz)
    mbody.quat = q.tolist()
    mgeo = build_part(spec, mbody, "male", male)
    for name in ("x", "y"):
        a = spec.add_actuator()
        a.name = f"servo_{name}"
        a.target = f"hand_{name}"
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=RIG_XY_STIFFNESS_N_M, kv=RIG_XY_DAMPING_NS_M)
    fz = spec.add_actuator()
    fz.name = "force_z"
    fz.target = "hand_z"
    fz.trntype = mujoco.mjtTrn.mjTRN_JOINT
    fz.set_to_motor()
    model = spec.compile()
    # Damping on z so a constant push settles instead of ringing; gravity is cancelled by the z motor bias.
    zid = model.joint("hand_z").id
    model.dof_damping[model.jnt_dofadr[zid]] = RIG_Z_DAMPING_NS_M
    data = mujoco.MjData(model)
    data.qpos[model.jnt_qposadr[model.joint("hand_x").id]] = offset_m[0]
    data.qpos[model.jnt_qposadr[model.joint("hand_y").id]] = offset_m[1]
    data.ctrl[0], data.ctrl[1] = offset_m
    mujoco.mj_forward(model, data)
    rig = Rig(
        model=model,
        data=data,
        male=mgeo,
        female=fgeo,
        hand_body=model.body("hand").id,
        male_body=model.body("male").id,
        z_joint_qpos=int(model.jnt_qposadr[zid]),
        start_bottom_z_m=start_z,
    )
    # Cancel the hand's weight so ``push`` applies exactly the requested force.
    model.body_gravcomp[rig.hand_body] = 1.0
    model.body_gravcomp[rig.male_body] = 1.0
    return rig
