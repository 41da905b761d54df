"""The running cell: physics, the 1 kHz impedance loop, the 100 Hz F/T sensor, the gripper and the safety reflex.

:class:`CellRuntime` is the one place that steps MuJoCo. Skills set references (a motion segment, a
feed-forward push, the finger command) and the runtime advances simulated time in ticks of
:data:`TICK_S` (one F/T sample). Every F/T sample is checked against the safety thresholds; a breach freezes
the controller at the current pose within that control cycle and raises the ``overload`` latch the force
monitor and the skills read. Non-finite or diverging state raises :class:`SimulationError`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Generator
from dataclasses import dataclass, field

import mujoco
import numpy as np

from pegboard.execution.cell import Cell
from pegboard.execution.control import (
    FREE_STIFFNESS,
    ImpedanceController,
    Segment,
    segment_duration,
)
from pegboard.execution.robot import FINGER_HALF_STROKE_M

logger = logging.getLogger(__name__)

CONTROL_DT_S = 0.001
"""Impedance loop period (1 kHz); the physics runs at DESIGN.md's 0.5 ms."""
TICK_S = 0.01
"""Behaviour-tree tick and F/T sample period (FT300: ~100 Hz)."""
FT_FORCE_RANGE_N = 300.0
FT_TORQUE_RANGE_NM = 30.0
FT_FORCE_NOISE_N = 0.1
FT_TORQUE_NOISE_NM = 0.005
SAFETY_FORCE_N = 60.0
"""Force magnitude on the tool that triggers the safety stop."""
SAFETY_TORQUE_NM = 4.0
STALL_SPEED_M_S = 0.002
"""Fingers moving slower than this are stalled."""
CLOSED_OPENING_M = 0.002
"""Fingers closer than this are fully closed (nothing between them)."""
SETTLE_TRACK_ERROR_M = 0.0015
MAX_SETTLE_S = 1.0


_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)


class SimulationError(RuntimeError):
    """The simulation became non-finite or diverged; the trial ends as a failure with this cause."""


@dataclass(frozen=True)
class FTSample:
    """One F/T reading: the wrench the environment exerts on the tool, in the table frame, tared."""

    t: float
    force: tuple[float, float, float]
    torque: tuple[float, float, float]

    @property
    def force_norm(self) -> float:
        """|F| in N."""
        return math.sqrt(sum(f * f for f in self.force))

    @property
    def torque_norm(self) -> float:
        """|T| in N m."""
        return math.sqrt(sum(t * t for t in self.torque))


@dataclass
class CellRuntime:
    """Physics plus controller plus sensors for one trial."""

    cell: Cell
    seed: int = 0
    safety_force_n: float = SAFETY_FORCE_N
    safety_torque_nm: float = SAFETY_TORQUE_NM
    controller: ImpedanceController = field(init=False)
    segment: Segment | None = field(default=None, init=False)
    overload: str | None = field(default=None, init=False)
    """Latched description of the last safety stop, cleared by :meth:`clear_overload`."""
    ft_log: list[FTSample] = field(default_factory=list, init=False)
    peak_force_n: float = field(default=0.0, init=False)
    _tare: np.ndarray = field(init=False)
    _rng: np.random.Generator = field(init=False)
    _finger_cmd: float = field(init=False)
    _last_ft: FTSample | None = field(default=None, init=False)
    _last_t: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        c = self.cell
        self.controller = ImpedanceController(c.model, c.tcp_site, c.arm_dof, c.arm_act)
        self.controller.set_target(c.tcp_pos(), c.tcp_yaw())
        # Tare with the arm held statically (the sensor reads inertial forces, so not in free fall).
        c.data.ctrl[c.arm_act] = self.controller.compute(c.data)
        mujoco.mj_forward(c.model, c.data)
        self._rng = np.random.default_rng(self.seed)
        self._finger_cmd = float(c.data.ctrl[c.finger_act[0]])
        self._tare = np.zeros(6)
        self.tare()

    # ----------------------------------------------------------------- sensors
    def _wrench_world(self) -> np.ndarray:
        c = self.cell
        raw = c.raw_wrench()
        rot = c.data.site_xmat[c.model.site("ft_site").id].reshape(3, 3)
        # MuJoCo reports the force the parent exerts on the gripper; the environment's force on the tool is the
        # change of that support, with opposite sign.
        return -np.concatenate([rot @ raw[:3], rot @ raw[3:]])

    def tare(self) -> None:
        """Zero the sensor at the current load (the gripper's and held part's weight), as a skill does."""
        self._tare = self._wrench_world()

    def ft(self) -> FTSample:
        """Latest 100 Hz sample (taken at the end of the last tick)."""
        if self._last_ft is None:
            self._sample()
        assert self._last_ft is not None
        return self._last_ft

    def _sample(self) -> FTSample:
        w = self._wrench_world() - self._tare
        w[:3] += self._rng.normal(0.0, FT_FORCE_NOISE_N, 3)
        w[3:] += self._rng.normal(0.0, FT_TORQUE_NOISE_NM, 3)
        w[:3] = np.clip(w[:3], -FT_FORCE_RANGE_N, FT_FORCE_RANGE_N)
        w[3:] = np.clip(w[3:], -FT_TORQUE_RANGE_NM, FT_TORQUE_RANGE_NM)
        s = FTSample(self.cell.time, tuple(float(x) for x in w[:3]), tuple(float(x) for x in w[3:]))  # type: ignore[arg-type]
        self._last_ft = s
        self.ft_log.append(s)
        self.peak_force_n = max(self.peak_force_n, s.force_norm)
        return s

    def clear_overload(self) -> None:
        """Re-arm the safety stop after recovery."""
        self.overload = None

    def within_limits(self, sample: FTSample | None = None) -> bool:
        """Whether a sample (default: the latest) is inside the force and torque safety thresholds."""
        sample = sample or self.ft()
        return sample.force_norm <= self.safety_force_n and sample.torque_norm <= self.safety_torque_nm

    # ----------------------------------------------------------------- gripper
    def grip(self, close: bool, opening_m: float = 2 * FINGER_HALF_STROKE_M) -> None:
        """Command the fingers closed (force-limited) or open to ``opening_m`` (default: fully)."""
        self._finger_cmd = 0.0 if close else min(FINGER_HALF_STROKE_M, opening_m / 2)
        self.cell.data.ctrl[self.cell.finger_act] = self._finger_cmd

    def gripper_closing(self) -> bool:
        """Whether the fingers are commanded closed."""
        return self._finger_cmd <= 0.0

    def object_detected(self) -> bool:
        """The gOBJ analogue: commanded closed, fingers stalled, and stopped before closing fully."""
        c = self.cell
        speed = float(np.abs(c.data.qvel[c.finger_dof]).max())
        return self.gripper_closing() and speed < STALL_SPEED_M_S and c.finger_opening_m() > CLOSED_OPENING_M

    # ----------------------------------------------------------------- stepping
    def advance(self, seconds: float = TICK_S) -> None:
        """Run the control loop and physics for ``seconds`` (rounded to whole control cycles)."""
        c = self.cell
        m, d = c.model, c.data
        steps_per_ctrl = max(1, round(CONTROL_DT_S / m.opt.timestep))
        n_ctrl = max(1, round(seconds / CONTROL_DT_S))
        for _ in range(n_ctrl):
            if self.segment is not None:
                pos, yaw = self.segment.at(d.time)
                self.controller.set_target(pos, yaw)
            d.ctrl[c.arm_act] = self.controller.compute(d)
            mujoco.mj_step(m, d, steps_per_ctrl)
            # MuJoCo silently resets the state on NaN/inf (and counts a warning): that is a divergence too.
            if any(d.warning[w].number for w in _INSTABILITY_WARNINGS):
                raise SimulationError(f"simulation diverged near t={self._last_t:.3f} s (MuJoCo reset the state: "
                                      "non-finite acceleration, position or velocity)")
            self._last_t = float(d.time)
        if not c.finite():
            raise SimulationError(f"simulation diverged at t={d.time:.3f} s (non-finite or runaway state)")
        sample = self._sample()
        if self.overload is None and not self.within_limits(sample):
            self.overload = (f"F/T limit exceeded: |F|={sample.force_norm:.1f} N, |T|={sample.torque_norm:.2f} N m "
                             f"at t={d.time:.2f} s")
            self.segment = None
            self.controller.hold_current(d)
            logger.info(self.overload)

    # ----------------------------------------------------------------- motion
    def move(self, pos: np.ndarray, yaw: float, *, speed_m_s: float | None = None,
             settle: bool = True, around_base: bool = False) -> Generator[None, None, bool]:
        """Move the TCP to ``pos``/``yaw`` in a straight line, or with ``around_base`` along an arc about the arm's
        base axis (:class:`~pegboard.execution.control.Segment`); yields once per tick.

        Returns False if a safety stop interrupted the move.
        """
        start = self.controller.target_pos.copy()
        yaw0 = _yaw_of_quat(self.controller.target_quat)
        kw = {} if speed_m_s is None else {"speed_m_s": speed_m_s}
        axis = self.cell.base_axis_xy() if around_base else None
        dur = segment_duration(start, pos, yaw0, yaw, axis_xy=axis, **kw)
        self.segment = Segment(start, np.asarray(pos, dtype=float), yaw0, yaw, self.cell.time, dur, axis)
        while not self.segment.done(self.cell.time):
            if self.overload:
                return False
            yield
            if self.segment is None:
                return False
        self.segment = None
        self.controller.set_target(np.asarray(pos, dtype=float), yaw)
        if settle:
            t_end = self.cell.time + MAX_SETTLE_S
            while np.linalg.norm(self.cell.tcp_pos() - pos) > SETTLE_TRACK_ERROR_M and self.cell.time < t_end:
                if self.overload:
                    return False
                yield
        return self.overload is None

    def wait(self, seconds: float) -> Generator[None, None, None]:
        """Hold the current references for ``seconds`` of simulated time."""
        t_end = self.cell.time + seconds
        while self.cell.time < t_end - 1e-9:
            yield

    def set_stiffness(self, stiffness: tuple[float, ...] = FREE_STIFFNESS) -> None:
        """Per-axis impedance stiffness (N/m x3, N m/rad x3)."""
        self.controller.stiffness = np.array(stiffness, dtype=float)


def _yaw_of_quat(q: np.ndarray) -> float:
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, q)
    return math.atan2(m[3], m[0])


def drive(runtime: CellRuntime, gen: Generator[None, None, object], *, timeout_s: float = 60.0) -> object:
    """Run a skill generator to completion, advancing one tick per yield; returns its value.

    Raises ``TimeoutError`` when it runs longer than ``timeout_s`` of simulated time.
    """
    t_end = runtime.cell.time + timeout_s
    try:
        while True:
            next(gen)
            runtime.advance(TICK_S)
            if runtime.cell.time > t_end:
                gen.close()
                raise TimeoutError(f"skill ran past {timeout_s:.1f} s of simulated time")
    except StopIteration as stop:
        return stop.value
