"""The insertion policy's interface to the robot: the 7-D action mapping and the 12-D F/T observation fusion.

This module is robot-side: it reads only what a real cell gives (F/T samples, the TCP pose by forward
kinematics) and produces impedance-controller targets. The Gymnasium environment
(:mod:`pegboard.execution.insertion.env`) and, later, the hybrid insert skill use the same functions, so a
policy trained in the environment sees the same observation and commands the same motion on the cell.

Action (paper, section V-B). ``a in [-1, 1]^7``:

* ``a[0], a[1]``: planar displacement ``dx = 1 mm * a[0]``, ``dy = 1 mm * a[1]`` (table frame);
* ``a[2]``: a **depth command** along the insertion axis (world -Z): the depth target moves
  :data:`DEPTH_STEP_M` ``* a[2]`` deeper per decision step (negative lifts). The paper leaves open whether
  ``a[2]`` is a force or a depth command. It is a depth command here because the cell's controller is an
  impedance (position-based) controller that runs at 1 kHz while the policy decides at 10 Hz: a depth target
  that moves at most 2 mm per step bounds the speed in free space (no slamming into the rim), and the
  target's lead over the measured TCP depth is capped at :data:`DEPTH_LEAD_MAX_M`, which bounds the push
  in contact at ``k_z * lead`` (16 N with :data:`INSERTION_STIFFNESS`). A force command realised as a
  feed-forward push has no speed bound between decisions: measured on this cell, a 10 N feed-forward push
  from 1 mm above an *aligned* 0.5 mm-clearance hole reaches the rim at speed, the arm's dynamic tilt puts
  the peg onto the rim and it jams there (a 3 N push from 1 mm inserts); the same aligned case inserts
  smoothly with the depth command at full ``a[2] = 1``;
* ``a[3]``: rotation angle ``theta = 1 degree * a[3]``;
* ``a[4:7]``: rotation axis ``u`` (normalised here; an axis shorter than :data:`AXIS_EPS` means no rotation),
  in the tool frame. The commanded orientation is composed on SO(3) with the exponential map,
  ``R_{t+1} = R_t exp(theta u)`` (right composition: ``u`` is a tool-frame axis).

Increments accumulate on the *commanded* pose (:class:`ToolTarget`), not on the measured one, so a lateral
command in contact builds up a lateral push; the target's lead over the measured pose is capped (position
:data:`XY_LEAD_MAX_M`, depth :data:`DEPTH_LEAD_MAX_M`, rotation :data:`ROT_LEAD_MAX_DEG`) so nothing winds up,
and it stays inside an envelope around the hand-off pose (:data:`XY_ENVELOPE_M`, :data:`LIFT_ENVELOPE_M`,
:data:`ROT_ENVELOPE_DEG`) so no policy output can wander off the hole. Within a decision step the increment is
applied in equal parts at every F/T sample (a straight-line reference, not a step).

Observation (paper, eq. for ``o_t``): up to :data:`MAX_FUSION_SAMPLES` F/T samples of one decision step are
fused into ``[mean wrench; absolute peak per axis]`` (12 values), each axis divided by the cell's safety
threshold (:data:`OBS_FORCE_SCALE_N`, :data:`OBS_TORQUE_SCALE_NM`) so that 1.0 reads "at the hard limit".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

ACTION_DIM = 7
OBS_DIM = 12
XY_STEP_M = 0.001
"""Planar displacement per decision step at ``|a[0]|, |a[1]| = 1`` (paper: 0.001 a_t[0])."""
ROT_STEP_DEG = 1.0
"""Rotation per decision step at ``|a[3]| = 1`` (paper: a_t[3] pi / 180)."""
DEPTH_STEP_M = 0.002
"""Depth-target change per decision step at ``|a[2]| = 1``: 20 mm/s at 10 decisions per second, twice the
insert skill's 10 mm/s approach."""
DEPTH_LEAD_MAX_M = 0.008
"""The depth target stays within this of the measured TCP height: at most 16 N of push (or pull) through the
insertion stiffness's 2000 N/m."""
XY_LEAD_MAX_M = 0.002
"""The planar target stays within this of the measured TCP: at most 6 N of lateral push at 3000 N/m."""
ROT_LEAD_MAX_DEG = 3.0
"""The orientation target stays within this of the measured TCP orientation (~3 N m at 60 N m/rad)."""
XY_ENVELOPE_M = 0.012
"""The planar target stays within this of the hand-off position."""
LIFT_ENVELOPE_M = 0.015
"""The depth target never rises more than this above the hand-off height."""
ROT_ENVELOPE_DEG = 8.0
"""The orientation target stays within this of the nominal insertion orientation."""
AXIS_EPS = 1e-6
"""Rotation axes shorter than this carry no direction: the step commands no rotation."""
INSERTION_STIFFNESS = (3000.0, 3000.0, 2000.0, 60.0, 60.0, 60.0)
"""Impedance stiffness (N/m x3, N m/rad x3) while the policy acts: the spiral search's lateral and rotational
stiffness, and a z stiffness that turns the capped depth lead into a push of up to 16 N."""

HAND_OFF_GAP_M = 0.001
"""At hand-off the male's bottom hangs this far above the female's top (plus :func:`hand_off_gap_m`'s tilt
allowance): free of contact, so the sensor is tared on the grasp's load alone."""
HAND_OFF_TILT_ALLOWANCE_DEG = 5.0
"""The gap also allows for a male tilted this much in the grasp (the environment's largest tilt), so that its
low edge clears the top."""
HAND_OFF_SETTLE_S = 0.05
"""Time the male settles at the hand-off pose before the sensor is tared (5 F/T samples)."""


def hand_off_gap_m(footprint_radius_m: float) -> float:
    """Height of the male's bottom above the female's top at the policy's hand-off, for a male whose footprint
    reaches ``footprint_radius_m`` from its axis. The environment starts every episode here and the hybrid
    insert skill hands over here, so the policy's first observations mean the same in both."""
    return HAND_OFF_GAP_M + footprint_radius_m * math.sin(math.radians(HAND_OFF_TILT_ALLOWANCE_DEG))


MAX_FUSION_SAMPLES = 20
"""The paper fuses up to 20 control cycles' F/T samples per decision."""
OBS_FORCE_SCALE_N = 60.0
"""Force normalisation: the cell's F/T safety threshold (``runtime.SAFETY_FORCE_N``; a test checks)."""
OBS_TORQUE_SCALE_NM = 4.0
"""Torque normalisation: the cell's safety threshold (``runtime.SAFETY_TORQUE_NM``)."""
FT_FORCE_RANGE_N = 300.0
"""The FT 300's force range: samples are clipped to it (``runtime.FT_FORCE_RANGE_N``)."""
FT_TORQUE_RANGE_NM = 30.0
"""The FT 300's torque range (``runtime.FT_TORQUE_RANGE_NM``)."""
WRENCH_SCALE = np.array([OBS_FORCE_SCALE_N] * 3 + [OBS_TORQUE_SCALE_NM] * 3)
"""Per-axis divisor of the 6-D wrench in the observation."""


# ---------------------------------------------------------------------------------------------- action mapping
@dataclass(frozen=True)
class PoseIncrement:
    """One decision's (or a fraction of one decision's) change of the commanded TCP pose."""

    dxy_m: tuple[float, float]
    """Planar displacement in the table frame."""
    ddepth_m: float
    """Change of the depth target along the insertion axis (world -Z): positive goes deeper."""
    rotvec_tool: tuple[float, float, float]
    """Rotation vector ``theta u`` (rad) in the tool frame."""

    def scaled(self, fraction: float) -> PoseIncrement:
        """The same increment times ``fraction`` (a rotation by ``fraction`` of the angle about the same axis)."""
        return PoseIncrement((self.dxy_m[0] * fraction, self.dxy_m[1] * fraction), self.ddepth_m * fraction,
                             (self.rotvec_tool[0] * fraction, self.rotvec_tool[1] * fraction,
                              self.rotvec_tool[2] * fraction))


def rotation_vector(angle_action: float, axis: Sequence[float] | np.ndarray,
                    step_deg: float = ROT_STEP_DEG) -> np.ndarray:
    """``theta u``: ``theta = step_deg * angle_action`` (degrees to radians) about the normalised ``axis``.

    An axis shorter than :data:`AXIS_EPS` has no direction and gives the zero vector.
    """
    u = np.asarray(axis, dtype=float)
    if u.shape != (3,):
        raise ValueError(f"rotation axis must have 3 components, got shape {u.shape}")
    norm = float(np.linalg.norm(u))
    if norm < AXIS_EPS:
        return np.zeros(3)
    return math.radians(step_deg * float(angle_action)) * (u / norm)


def compose(rot: Rotation, rotvec_tool: Sequence[float] | np.ndarray) -> Rotation:
    """``R exp(omega)``: rotate ``rot`` by the tool-frame rotation vector ``omega`` (exponential map on SO(3))."""
    return rot * Rotation.from_rotvec(np.asarray(rotvec_tool, dtype=float))


@dataclass(frozen=True)
class ActionMapping:
    """The 7-D action to a :class:`PoseIncrement` (module docstring); the scales are fields so a test or a
    later policy version can name them, the defaults are the paper's."""

    xy_step_m: float = XY_STEP_M
    depth_step_m: float = DEPTH_STEP_M
    rot_step_deg: float = ROT_STEP_DEG

    def increment(self, action: Sequence[float] | np.ndarray) -> PoseIncrement:
        """Map one action. Components outside [-1, 1] are clipped to it (a policy's Gaussian samples
        overshoot); a wrong shape or a non-finite component raises ``ValueError``."""
        a = np.asarray(action, dtype=float)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action has non-finite components: {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        w = rotation_vector(a[3], a[4:7], self.rot_step_deg)
        return PoseIncrement((self.xy_step_m * float(a[0]), self.xy_step_m * float(a[1])),
                             self.depth_step_m * float(a[2]), (float(w[0]), float(w[1]), float(w[2])))


def quat_wxyz(rot: Rotation) -> np.ndarray:
    """Unit quaternion (w, x, y, z), MuJoCo's order, of a rotation (scipy's order is x, y, z, w)."""
    q = rot.as_quat()
    return np.array([q[3], q[0], q[1], q[2]])


def rotation_from_wxyz(q: Sequence[float] | np.ndarray) -> Rotation:
    """The rotation of a MuJoCo-order quaternion (w, x, y, z)."""
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def _clamp_disc(p: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    d = p - centre
    n = float(np.linalg.norm(d))
    return p if n <= radius else centre + d * (radius / n)


def _clamp_rotation(rot: Rotation, about: Rotation, max_rad: float) -> Rotation:
    """``rot`` if within ``max_rad`` of ``about``, else the rotation that far along the geodesic towards it."""
    dev = (about.inv() * rot).as_rotvec()
    n = float(np.linalg.norm(dev))
    return rot if n <= max_rad else about * Rotation.from_rotvec(dev * (max_rad / n))


@dataclass(frozen=True)
class Envelope:
    """Bounds on the commanded pose (module docstring): leads over the measured pose, and an envelope around
    the hand-off pose."""

    xy_lead_m: float = XY_LEAD_MAX_M
    depth_lead_m: float = DEPTH_LEAD_MAX_M
    rot_lead_deg: float = ROT_LEAD_MAX_DEG
    xy_envelope_m: float = XY_ENVELOPE_M
    lift_envelope_m: float = LIFT_ENVELOPE_M
    rot_envelope_deg: float = ROT_ENVELOPE_DEG


class ToolTarget:
    """The commanded TCP pose the policy's increments accumulate on, kept inside an :class:`Envelope`.

    ``origin`` and ``nominal`` are the hand-off pose: where the robot believes the opening is (position at the
    hand-off height) and the insertion orientation (tool pointing down at the insertion yaw). Both are
    robot-side beliefs, never the simulator's truth.
    """

    def __init__(self, origin: np.ndarray, nominal: Rotation, envelope: Envelope | None = None) -> None:
        self.origin = np.asarray(origin, dtype=float).copy()
        self.nominal = nominal
        self.envelope = envelope or Envelope()
        self.pos = self.origin.copy()
        """Commanded TCP position (table frame)."""
        self.rot = nominal
        """Commanded TCP orientation."""

    def apply(self, inc: PoseIncrement, measured_pos: np.ndarray, measured_rot: Rotation) -> None:
        """Add ``inc`` to the commanded pose, then cap its lead over the measured pose and keep it inside the
        envelope (the envelope wins where the two disagree)."""
        env = self.envelope
        mp = np.asarray(measured_pos, dtype=float)
        xy = self.pos[:2] + np.asarray(inc.dxy_m)
        xy = _clamp_disc(xy, mp[:2], env.xy_lead_m)
        xy = _clamp_disc(xy, self.origin[:2], env.xy_envelope_m)
        z = self.pos[2] - inc.ddepth_m
        z = min(max(z, mp[2] - env.depth_lead_m), mp[2] + env.depth_lead_m)
        z = min(z, self.origin[2] + env.lift_envelope_m)
        rot = compose(self.rot, inc.rotvec_tool)
        rot = _clamp_rotation(rot, measured_rot, math.radians(env.rot_lead_deg))
        rot = _clamp_rotation(rot, self.nominal, math.radians(env.rot_envelope_deg))
        self.pos = np.array([xy[0], xy[1], z])
        self.rot = rot

    @property
    def quat(self) -> np.ndarray:
        """Commanded orientation as a MuJoCo-order quaternion (w, x, y, z)."""
        return quat_wxyz(self.rot)


# ---------------------------------------------------------------------------------------------- observation
class WrenchSample(Protocol):
    """One F/T reading as the robot side gets it (``FTSample``): force (N) and torque (N m), table frame."""

    @property
    def force(self) -> tuple[float, float, float]:
        """Force on the tool (N)."""
        ...

    @property
    def torque(self) -> tuple[float, float, float]:
        """Torque on the tool (N m)."""
        ...


def wrench_array(samples: Sequence[WrenchSample]) -> np.ndarray:
    """(N, 6) array ``[fx, fy, fz, tx, ty, tz]`` of F/T samples."""
    return np.array([[*s.force, *s.torque] for s in samples], dtype=float).reshape(len(samples), 6)


def fuse_wrenches(wrenches: np.ndarray | Sequence[WrenchSample]) -> np.ndarray:
    """The 12-D observation ``[mean; absolute peak per axis]`` of 1 to :data:`MAX_FUSION_SAMPLES` wrenches,
    each axis divided by :data:`WRENCH_SCALE` (float32)."""
    w = np.asarray(wrenches, dtype=float) if isinstance(wrenches, np.ndarray) else wrench_array(wrenches)
    if w.ndim != 2 or w.shape[1] != 6:
        raise ValueError(f"wrenches must be an (N, 6) array, got shape {w.shape}")
    if not 1 <= w.shape[0] <= MAX_FUSION_SAMPLES:
        raise ValueError(f"fusion takes 1 to {MAX_FUSION_SAMPLES} samples, got {w.shape[0]}")
    scaled = w / WRENCH_SCALE
    return np.concatenate([scaled.mean(axis=0), np.abs(scaled).max(axis=0)]).astype(np.float32)


def observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the fused observation: the sensor's clipping range in units of :data:`WRENCH_SCALE`."""
    rng = np.array([FT_FORCE_RANGE_N] * 3 + [FT_TORQUE_RANGE_NM] * 3) / WRENCH_SCALE
    low = np.concatenate([-rng, np.zeros(6)]).astype(np.float32)
    high = np.concatenate([rng, rng]).astype(np.float32)
    return low, high


def unscale_wrench(obs_part: np.ndarray) -> np.ndarray:
    """A 6-D slice of the observation back in N and N m."""
    return np.asarray(obs_part, dtype=float) * WRENCH_SCALE
