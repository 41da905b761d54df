"""Task-space impedance control of the TCP and minimum-jerk reference trajectories.

The controller is the classic Cartesian impedance law with model-based gravity and Coriolis compensation::

    tau = J^T (K e - D v + w_ff) + c(q, qdot)

with ``e`` the 6-D pose error (position; rotation as the axis-angle of ``R_d R^T``), ``v = J qdot`` the TCP twist,
``K`` a per-axis stiffness, ``D = 2 zeta sqrt(K Lambda_ii)`` critically damped against the task-space inertia
``Lambda = (J M^-1 J^T)^-1`` (its diagonal approximated by the inverse diagonal of ``J M^-1 J^T``) and ``w_ff`` a
feed-forward wrench (constant-force pushing). The UR3 has six joints for a six-dimensional task, so there is no
null space to control. Torques are clipped to the UR3's limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np

from pegboard.execution.robot import UR3_TORQUE_LIMIT_NM, tool_down_quat

FREE_STIFFNESS = (1500.0, 1500.0, 1500.0, 60.0, 60.0, 60.0)
"""Stiffness (N/m x3, N m/rad x3) for transit and positioning."""
COMPLIANT_STIFFNESS = (1000.0, 1000.0, 300.0, 40.0, 40.0, 40.0)
"""Stiffness during contact: softer along the insertion axis so a constant push dominates."""
DAMPING_RATIO = 1.0
MAX_POSITION_ERROR_M = 0.03
"""Pose error is saturated so a far target cannot command a violent force."""
MAX_ROTATION_ERROR_RAD = 0.35


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def rotation_error(r_des: np.ndarray, r_cur: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) rotating ``r_cur`` onto ``r_des``."""
    r_err = r_des @ r_cur.T
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, r_err.reshape(-1))
    if q[0] < 0:
        q = -q
    vec = np.empty(3)
    mujoco.mju_quat2Vel(vec, q, 1.0)
    return vec


@dataclass
class ImpedanceController:
    """Cartesian impedance controller for the cell's arm (see module docstring)."""

    model: mujoco.MjModel
    site: int
    dof: np.ndarray
    act: np.ndarray
    stiffness: np.ndarray = field(default_factory=lambda: np.array(FREE_STIFFNESS))
    target_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_quat: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0, 0.0]))
    wrench_ff: np.ndarray = field(default_factory=lambda: np.zeros(6))
    _jacp: np.ndarray = field(init=False, repr=False)
    _jacr: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

    def set_target(self, pos: np.ndarray, yaw_rad: float) -> None:
        """Pose target with the tool pointing down at ``yaw_rad``."""
        self.target_pos = np.asarray(pos, dtype=float).copy()
        self.target_quat = tool_down_quat(yaw_rad)

    def hold_current(self, data: mujoco.MjData) -> None:
        """Freeze the target at the current TCP pose and drop any feed-forward push (safety stop)."""
        self.target_pos = data.site_xpos[self.site].copy()
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, data.site_xmat[self.site])
        self.target_quat = q
        self.wrench_ff = np.zeros(6)

    def compute(self, data: mujoco.MjData) -> np.ndarray:
        """Joint torques for the current state (does not write ``data.ctrl``)."""
        m, d = self.model, data
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
        jac = np.vstack([self._jacp[:, self.dof], self._jacr[:, self.dof]])
        e_pos = self.target_pos - d.site_xpos[self.site]
        n = np.linalg.norm(e_pos)
        if n > MAX_POSITION_ERROR_M:
            e_pos *= MAX_POSITION_ERROR_M / n
        e_rot = rotation_error(quat_to_mat(self.target_quat), d.site_xmat[self.site].reshape(3, 3))
        n = np.linalg.norm(e_rot)
        if n > MAX_ROTATION_ERROR_RAD:
            e_rot *= MAX_ROTATION_ERROR_RAD / n
        qd = d.qvel[self.dof]
        twist = jac @ qd
        # Task-space inertia from M^-1 J^T (sparse solve on the full tree, restricted to the arm's columns).
        jac_full = np.vstack([self._jacp, self._jacr])
        minv_jt = np.empty((6, m.nv))
        mujoco.mj_solveM(m, d, minv_jt, jac_full)
        lam_inv = jac_full @ minv_jt.T
        lam_diag = 1.0 / np.clip(np.diag(lam_inv), 1e-9, None)
        damping = 2.0 * DAMPING_RATIO * np.sqrt(self.stiffness * lam_diag)
        wrench = self.stiffness * np.concatenate([e_pos, e_rot]) - damping * twist + self.wrench_ff
        tau = jac.T @ wrench + d.qfrc_bias[self.dof]
        return np.clip(tau, -np.array(UR3_TORQUE_LIMIT_NM), np.array(UR3_TORQUE_LIMIT_NM))


def shorter_turn(delta_rad: float) -> float:
    """``delta_rad`` wrapped to [-pi, pi): the same turn taken the shorter way round."""
    return (delta_rad + math.pi) % (2 * math.pi) - math.pi


def min_jerk(s: float) -> float:
    """Minimum-jerk time scaling of normalised time ``s`` in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


@dataclass(frozen=True)
class Segment:
    """A TCP move with minimum-jerk timing, yaw interpolated along the shorter way: a straight line, or with
    ``axis_xy`` set, an arc about the vertical axis through ``axis_xy`` (see :meth:`at`)."""

    start_pos: np.ndarray
    end_pos: np.ndarray
    start_yaw: float
    end_yaw: float
    t0: float
    duration: float
    axis_xy: tuple[float, float] | None = None
    """Vertical axis of an arc move (the arm's base joint); ``None``: a straight line."""

    def at(self, t: float) -> tuple[np.ndarray, float]:
        """Reference (position, yaw) at simulated time ``t``.

        An arc move interpolates the horizontal position in polar coordinates about ``axis_xy`` (radius and
        bearing linear in the time scaling, the bearing the shorter way round) and the height linearly. Why: a
        straight line between two far poses can pass close to the base axis, where the UR3's wrist crosses its
        shoulder singularity and the Cartesian controller folds the arm into another joint branch (measured:
        the arm then stretched into its elbow singularity and missed a grasp pose by 5.6 mm). An arc keeps the
        radius between the two ends' radii, both reachable."""
        s = min_jerk((t - self.t0) / self.duration) if self.duration > 0 else 1.0
        dyaw = shorter_turn(self.end_yaw - self.start_yaw)
        if self.axis_xy is None:
            return self.start_pos + s * (self.end_pos - self.start_pos), self.start_yaw + s * dyaw
        (r0, b0), (r1, b1) = self._polar_ends
        r = r0 + s * (r1 - r0)
        b = b0 + s * shorter_turn(b1 - b0)
        z = self.start_pos[2] + s * (self.end_pos[2] - self.start_pos[2])
        return (np.array([self.axis_xy[0] + r * math.cos(b), self.axis_xy[1] + r * math.sin(b), z]),
                self.start_yaw + s * dyaw)

    @cached_property
    def _polar_ends(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(radius, bearing) of both ends about ``axis_xy``, computed once: :meth:`at` runs every control cycle."""
        assert self.axis_xy is not None
        return _polar(self.start_pos, self.axis_xy), _polar(self.end_pos, self.axis_xy)

    def done(self, t: float) -> bool:
        """Whether the reference has reached its end."""
        return t >= self.t0 + self.duration


MAX_SPEED_M_S = 0.15
"""Peak TCP speed of free-space moves (a min-jerk profile peaks at 1.875x its mean)."""
MAX_YAW_RATE_RAD_S = 1.0
MIN_SEGMENT_S = 0.05


def _polar(pos: np.ndarray, axis_xy: tuple[float, float]) -> tuple[float, float]:
    """Radius and bearing of ``pos``'s horizontal position about the vertical axis through ``axis_xy``."""
    dx, dy = float(pos[0]) - axis_xy[0], float(pos[1]) - axis_xy[1]
    return math.hypot(dx, dy), math.atan2(dy, dx)


def path_length(start: np.ndarray, end: np.ndarray, axis_xy: tuple[float, float] | None = None) -> float:
    """Length of a :class:`Segment`'s path: the straight distance, or for an arc about ``axis_xy`` the length of
    its helix-like curve (radius, bearing and height linear in one parameter), by the mean radius."""
    if axis_xy is None:
        return float(np.linalg.norm(np.asarray(end) - np.asarray(start)))
    (r0, b0), (r1, b1) = _polar(start, axis_xy), _polar(end, axis_xy)
    db = abs(shorter_turn(b1 - b0))
    return math.sqrt((0.5 * (r0 + r1) * db) ** 2 + (r1 - r0) ** 2 + (float(end[2]) - float(start[2])) ** 2)


def segment_duration(start: np.ndarray, end: np.ndarray, yaw0: float, yaw1: float,
                     speed_m_s: float = MAX_SPEED_M_S, axis_xy: tuple[float, float] | None = None) -> float:
    """A duration that keeps peak linear speed and yaw rate under their limits (``axis_xy``: an arc move)."""
    dist = path_length(start, end, axis_xy)
    dyaw = abs(shorter_turn(yaw1 - yaw0))
    return max(MIN_SEGMENT_S, 1.875 * dist / speed_m_s, 1.875 * dyaw / MAX_YAW_RATE_RAD_S)
