"""Force-aware skills with their own self-checks (paper section V-A), as generators over simulated ticks.

Each skill is a generator that sets references on the :class:`~pegboard.execution.runtime.CellRuntime` and
yields once per tick; the caller (the behaviour tree, or :func:`~pegboard.execution.runtime.drive`) advances the
physics between yields. A skill returns a :class:`SkillResult`. Skills act on what the robot *believes*
(:class:`Belief`: localized poses, the held part and its yaw in the fingers); success of ``insert`` is judged
on the simulator's true state, never on the skill's belief.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Generator
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from pegboard.execution.cell import OBSERVATION_TCP_M, SAFE_Z_M, Cell, PartHandle
from pegboard.execution.control import COMPLIANT_STIFFNESS, FREE_STIFFNESS
from pegboard.execution.geometry import MM
from pegboard.execution.robot import FINGER_HALF_STROKE_M
from pegboard.execution.runtime import CellRuntime
from pegboard.execution.vision import WristCamera
from pegboard.model import PartKind
from pegboard.world.state import SYMMETRY_DEG, yaw_offset_deg

logger = logging.getLogger(__name__)

# localize
SERVO_TOLERANCE_M = 0.0005
"""Visual servoing stops once the TCP axis is within this of the target's centre."""
SERVO_MAX_ITERS = 6
LOCALIZE_HEIGHT_M = 0.09
"""Height of the TCP above the target's top while servoing (the camera sees a ~14 cm wide field)."""
SEARCH_VIEWS_M = ((0.28, 0.0), (0.25, -0.22), (0.25, 0.22), (0.4, -0.15), (0.4, 0.15))
"""TCP positions (at the observation height) from which a part that is not where it was believed is searched."""
# pick
PICK_RETRIES = 3
GRASP_CLOSE_TIMEOUT_S = 0.8
PICK_APPROACH_M = 0.03
PICK_SPEED_M_S = 0.05
PREGRASP_MARGIN_M = 0.016
"""The fingers open to the part's width plus this before descending (2F-85: commanded width)."""
FINGER_CLEARANCE_M = 0.012
"""Distance from a pad's inner face to the outside of its finger plate."""
FINGER_CLEAR_ENOUGH_M = 0.02
"""Finger clearances beyond this are all equally good; then the smallest wrist rotation wins."""
DESCENT_CONTACT_N = 15.0
"""An upward force above this while descending to grasp means the fingers hit something: abort the descent."""
# insert
APPROACH_CLEARANCE_M = 0.004
"""Gap between the male's bottom and the female's top where the slow approach starts."""
APPROACH_SPEED_M_S = 0.01
CONTACT_FORCE_N = 3.0
"""Rigid contact is declared when the upward force on the tool exceeds this."""
PUSH_FORCE_N = 10.0
SPIRAL_MAX_RADIUS_M = 0.010
SPIRAL_PITCH_M = 0.0004
"""Radial advance per turn; under twice the 0.25 mm radial clearance, so the path passes every capture zone."""
SPIRAL_SPEED_M_S = 0.012
SPIRAL_GROWTH_M_PER_RAD = SPIRAL_PITCH_M / (2 * math.pi)
"""b of the Archimedean spiral r = b theta."""
SPIRAL_MAX_DURATION_S = math.pi * SPIRAL_MAX_RADIUS_M**2 / (SPIRAL_PITCH_M * SPIRAL_SPEED_M_S)
"""Time a full spiral to the maximum radius takes (path length pi R^2 / pitch at constant speed), ~65 s."""
CAPTURE_DROP_M = 0.0015
"""Depth drop below the contact plane that means the male entered the opening."""
CAPTURE_CONFIRM_M = 0.004
"""A capture is confirmed once the male sinks this far below the contact plane."""
CAPTURE_CONFIRM_S = 0.5
SEATED_FRACTION = 0.6
"""The male counts as inserted once this fraction of the way from the female's top to its seat (true state)."""
PUSH_TIMEOUT_S = 4.0
SPIRAL_STIFFNESS = (3000.0, 3000.0, 300.0, 60.0, 60.0, 60.0)
# release
PLACE_GAP_M = 0.03
"""Free gap around a placed part, so open fingers can later descend around it and its neighbours."""
PLACE_RING_M = (0.2, 0.38)
PLACE_HALF_ANGLE_DEG = 60.0
RELEASE_REST_Z_M = 0.005
"""A released upright part's bottom must end this close to the table."""
# align
ALIGN_TOLERANCE_DEG = 2.0
# recovery
RECOVERY_SETTLE_S = 1.0
"""How long recovery holds still waiting for the F/T wrench to fall back inside the safety limits."""


class SkillStatus(str, Enum):
    """Outcome of a skill."""

    SUCCESS = "success"
    FAILURE = "failure"


@dataclass(frozen=True)
class SkillResult:
    """What a skill reports: status, a failure cause, and numbers worth recording."""

    status: SkillStatus
    cause: str | None = None
    detail: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True on success."""
        return self.status is SkillStatus.SUCCESS


def success(**detail: float) -> SkillResult:
    """A successful result."""
    return SkillResult(SkillStatus.SUCCESS, None, detail)


def failure(cause: str, **detail: float) -> SkillResult:
    """A failed result with its cause."""
    return SkillResult(SkillStatus.FAILURE, cause, detail)


SkillGen = Generator[None, None, SkillResult]


@dataclass
class Localized:
    """A believed part pose: footprint centre, top height, yaw (degrees, modulo the part's symmetry)."""

    x_m: float
    y_m: float
    top_z_m: float
    yaw_deg: float
    t_s: float = 0.0
    """Simulated time of the measurement."""


@dataclass
class Belief:
    """What the robot believes about the cell, updated only by its own skills."""

    localized: dict[str, Localized] = field(default_factory=dict)
    last_seen: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Coarse prior for localizing a part: where it was seen or put last (else the scene's pose)."""
    held: str | None = None
    held_offset_deg: float = 90.0
    """Held part's yaw minus the TCP's yaw."""
    insert_yaw_deg: dict[str, float] = field(default_factory=dict)
    """Per female: the yaw the held part must have to go in (set by align; default 0, the nominal pose)."""
    last_disturbance_s: float = -1.0
    """Simulated time the robot last put a part down (release, insert): poses measured before may be stale."""


@dataclass
class Skills:
    """The skill library bound to one runtime, camera and belief."""

    runtime: CellRuntime
    camera: WristCamera
    belief: Belief

    @property
    def cell(self) -> Cell:
        """The cell."""
        return self.runtime.cell

    def _handle(self, part_id: str) -> PartHandle:
        return self.cell.parts[part_id]

    def _current_yaw(self) -> float:
        return self.cell.tcp_yaw()

    def _move(self, pos: np.ndarray | tuple[float, ...], yaw: float, speed: float | None = None,
              guard: bool = True) -> Generator[None, None, str | None]:
        """Move with the drop guard armed while holding; returns a failure cause or None."""
        holding = self.belief.held is not None and guard
        gen = self.runtime.move(np.asarray(pos, dtype=float), yaw, speed_m_s=speed)
        try:
            while True:
                next(gen)
                if holding and not self._grasp_ok():
                    gen.close()
                    return f"drop guard: lost {self.belief.held} (gOBJ cleared)"
                yield
        except StopIteration as stop:
            ok = stop.value
        if not ok:
            return self.runtime.overload or "motion interrupted"
        return None

    @staticmethod
    def _opening_around(h: PartHandle) -> float:
        """Finger opening just clear of a part: its grasp width plus the pre-grasp margin, within the stroke."""
        return min(h.geometry.grasp_width_m + PREGRASP_MARGIN_M, 2 * FINGER_HALF_STROKE_M)

    def _let_go(self, held: PartHandle) -> None:
        """Open the fingers just clear of the held part, as before the grasp: opened fully (85 mm), they would
        sweep over the neighbours of a part set down low (a gear at the foot of its shaft) and knock them over."""
        self.runtime.grip(close=False, opening_m=self._opening_around(held))

    def _grasp_ok(self) -> bool:
        # gOBJ stays set while the fingers hold; a brief transient while moving is tolerated by the stall test.
        c = self.cell
        return c.finger_opening_m() > 0.002 and self.runtime.gripper_closing()

    # ------------------------------------------------------------------ localize
    def localize(self, part_id: str) -> SkillGen:
        """Move above the part's coarse position, then servo the wrist camera until its centre is on the TCP axis.

        A part the robot holds is localized from proprioception instead (the TCP pose and the grasp): the
        wrist camera cannot centre on what sits between its own fingers. A plan may localize a held part ahead
        of releasing and re-picking it; the re-pick then measures it again, since the release disturbed it.
        """
        h = self._handle(part_id)
        if self.belief.held == part_id:
            tcp = self.cell.tcp_pos()
            top = float(tcp[2]) - h.geometry.grasp_height_m + h.geometry.height_m
            yaw_deg = math.degrees(self._current_yaw()) + self.belief.held_offset_deg
            self.belief.localized[part_id] = Localized(float(tcp[0]), float(tcp[1]), top, yaw_deg, self.cell.time)
            return success(in_gripper=1.0)
        prior = self.belief.last_seen.get(part_id, (h.part.pose.x_m, h.part.pose.y_m))
        top_guess = h.part.pose.z_m + h.geometry.height_m
        yaw = self._current_yaw()
        target = np.array([prior[0], prior[1], max(SAFE_Z_M, top_guess + LOCALIZE_HEIGHT_M)])
        cause = yield from self._transit(target, yaw)
        if cause:
            return failure(cause)
        det = None
        err = math.inf
        for _ in range(SERVO_MAX_ITERS):
            det = self.camera.detect(h.body_id, h.part.shape)
            if det is None:
                # Not where it was believed to be: scan the workspace from the high observation plane.
                for vx, vy in SEARCH_VIEWS_M:
                    cause = yield from self._transit(np.array([vx, vy, OBSERVATION_TCP_M[2]]), yaw)
                    if cause:
                        return failure(cause)
                    det = self.camera.detect(h.body_id, h.part.shape)
                    if det is not None:
                        break
            if det is None:
                return failure(f"localize: {part_id} not visible from the wrist camera")
            tcp = self.cell.tcp_pos()
            err = math.hypot(det.x_m - tcp[0], det.y_m - tcp[1])
            if err < SERVO_TOLERANCE_M:
                break
            target = np.array([det.x_m, det.y_m, max(SAFE_Z_M, det.top_z_m + LOCALIZE_HEIGHT_M)])
            cause = yield from self._move(target, yaw, speed=0.1)
            if cause:
                return failure(cause)
        assert det is not None
        self.belief.localized[part_id] = Localized(det.x_m, det.y_m, det.top_z_m, det.yaw_deg, self.cell.time)
        self.belief.last_seen[part_id] = (det.x_m, det.y_m)
        true = self.cell.part_pos(part_id)
        return success(error_mm=err * 1000, true_error_mm=math.hypot(true[0] - det.x_m, true[1] - det.y_m) * 1000)

    def _transit(self, target: np.ndarray, yaw: float) -> Generator[None, None, str | None]:
        """Lift to the safe plane, travel, descend: the safe motion layer between two poses."""
        here = self.cell.tcp_pos()
        safe = max(SAFE_Z_M, float(target[2]))
        if here[2] < safe - 0.005:
            cause = yield from self._move((here[0], here[1], safe), self._current_yaw())
            if cause:
                return cause
        cause = yield from self._move((target[0], target[1], safe), yaw)
        if cause:
            return cause
        if safe > target[2] + 0.001:
            cause = yield from self._move(target, yaw)
        return cause

    # ------------------------------------------------------------------ pick
    def _grasp_yaw(self, h: PartHandle, part_yaw_deg: float, x: float, y: float, opening: float) -> float:
        """TCP yaw (rad) that puts the pads on flats and keeps the fingers clear of neighbouring parts.

        Candidates are the yaws equivalent under the part's symmetry (every 15 degrees for round parts); the
        one whose two fingers are farthest from any other part's footprint wins, ties going to the smallest
        wrist rotation.
        """
        period = SYMMETRY_DEG.get(h.part.shape)
        cur = math.degrees(self._current_yaw())
        if period is None:
            candidates = [cur + d for d in np.arange(-90.0, 90.0, 15.0)]
        else:
            base = part_yaw_deg - 90.0
            k0 = round((cur - base) / period)
            candidates = [base + (k0 + k) * period for k in range(-int(180 // period), int(180 // period) + 1)]
            candidates = [c for c in candidates if abs(c - cur) <= 180.0]
        reach = opening / 2 + FINGER_CLEARANCE_M
        # Each neighbour as a disc: round parts by their footprint's radius, square hole fixtures by the
        # circumscribed radius, so a finger cannot land on a fixture's corner.
        others = [(self.cell.part_pos(pid),
                   o.entry.footprint_mm * MM / (math.sqrt(2.0) if o.part.kind is PartKind.HOLE else 2.0))
                  for pid, o in self.cell.parts.items() if pid != h.part.id and not o.part.in_gripper
                  and pid != self.belief.held]

        def clearance(yaw_deg: float) -> float:
            a = math.radians(yaw_deg)
            # Fingers open along the tool Y axis, which points at yaw - 90 degrees.
            ux, uy = math.sin(a), -math.cos(a)
            worst = math.inf
            for side in (1.0, -1.0):
                fx, fy = x + side * reach * ux, y + side * reach * uy
                for pos, rad in others:
                    worst = min(worst, math.hypot(fx - pos[0], fy - pos[1]) - rad)
            return worst

        best = max(candidates, key=lambda c: (round(min(clearance(c), FINGER_CLEAR_ENOUGH_M), 3), -abs(c - cur)))
        return math.radians(best)

    def pick(self, part_id: str) -> SkillGen:
        """Open, descend, close, verify gOBJ; up to three local retries; lift with the drop guard armed."""
        if self.belief.held is not None:
            return failure(f"pick: gripper already holds {self.belief.held}")
        loc = self.belief.localized.get(part_id)
        if loc is None:
            return failure(f"pick: {part_id} is not localized")
        if loc.t_s < self.belief.last_disturbance_s:
            # Self-check: the pose predates a part being put down nearby (e.g. the blocker that hid it).
            refresh = yield from self.localize(part_id)
            if not refresh.ok:
                return refresh
            loc = self.belief.localized[part_id]
        h = self._handle(part_id)
        bottom = loc.top_z_m - h.geometry.height_m
        grasp_z = bottom + h.geometry.grasp_height_m
        width = h.geometry.grasp_width_m
        if width > 2 * FINGER_HALF_STROKE_M - 0.004:
            return failure(f"pick: {part_id} is {width * 1000:.0f} mm wide, beyond the gripper's stroke")
        pregrasp = self._opening_around(h)
        yaw = self._grasp_yaw(h, loc.yaw_deg, loc.x_m, loc.y_m, pregrasp)
        for attempt in range(1, PICK_RETRIES + 1):
            self.runtime.grip(close=False, opening_m=pregrasp)
            cause = yield from self._transit(np.array([loc.x_m, loc.y_m, grasp_z + PICK_APPROACH_M]), yaw)
            if cause:
                return failure(cause)
            yield from self.runtime.wait(0.3)
            self.runtime.tare()
            cause = yield from self._descend((loc.x_m, loc.y_m, grasp_z), yaw)
            if cause:
                return failure(cause)
            self.runtime.grip(close=True)
            t_end = self.cell.time + GRASP_CLOSE_TIMEOUT_S
            yield from self.runtime.wait(0.1)
            while self.cell.time < t_end and not self.runtime.object_detected():
                yield
            if self.runtime.object_detected():
                self.belief.held = part_id
                self.belief.held_offset_deg = loc.yaw_deg - math.degrees(yaw)
                cause = yield from self._move((loc.x_m, loc.y_m, SAFE_Z_M), yaw)
                if cause or not self.runtime.object_detected():
                    # The part left the fingers: it is no longer where it was localized.
                    self.belief.held = None
                    self.belief.localized.pop(part_id, None)
                    return failure(cause or f"pick: {part_id} slipped out while lifting", attempts=attempt)
                self.belief.localized.pop(part_id, None)
                return success(attempts=attempt)
            logger.info("pick %s: no object detected (attempt %d)", part_id, attempt)
            self.runtime.grip(close=False, opening_m=pregrasp)
            cause = yield from self._move((loc.x_m, loc.y_m, grasp_z + PICK_APPROACH_M), yaw)
            if cause:
                return failure(cause)
        return failure(f"pick: no object detected after {PICK_RETRIES} attempts", attempts=PICK_RETRIES)

    def _descend(self, pos: tuple[float, float, float], yaw: float) -> Generator[None, None, str | None]:
        """Slow descent that stops early on contact (the pads landed on something); None unless interrupted."""
        gen = self.runtime.move(np.asarray(pos, dtype=float), yaw, speed_m_s=PICK_SPEED_M_S)
        try:
            while True:
                next(gen)
                if self.runtime.ft().force[2] > DESCENT_CONTACT_N:
                    gen.close()
                    self.runtime.controller.hold_current(self.cell.data)
                    logger.info("descent stopped by contact at z=%.3f", self.cell.tcp_pos()[2])
                    return None
                yield
        except StopIteration as stop:
            ok = stop.value
        return None if ok else (self.runtime.overload or "motion interrupted")

    # ------------------------------------------------------------------ insert
    def _insert_yaw(self, male: PartHandle, female_id: str) -> float:
        """TCP yaw (rad) that gives the held part its insertion yaw, nearest the current TCP yaw."""
        part_goal = self.belief.insert_yaw_deg.get(female_id, 0.0)
        base = part_goal - self.belief.held_offset_deg
        period = SYMMETRY_DEG.get(male.part.shape)
        cur = math.degrees(self._current_yaw())
        if period is None:
            return math.radians(cur)
        k = round((cur - base) / period)
        return math.radians(base + k * period)

    def insert(self, male_id: str, female_id: str) -> SkillGen:
        """Approach, detect contact on F/T, spiral-search for the opening, push compliantly, release, retreat."""
        if self.belief.held != male_id:
            return failure(f"insert: not holding {male_id}")
        loc = self.belief.localized.get(female_id)
        if loc is None:
            return failure(f"insert: {female_id} is not localized")
        m, f = self._handle(male_id), self._handle(female_id)
        yaw = self._insert_yaw(m, female_id)
        grasp_h = m.geometry.grasp_height_m
        top = loc.top_z_m
        start = np.array([loc.x_m, loc.y_m, top + APPROACH_CLEARANCE_M + grasp_h])
        cause = yield from self._transit(start, yaw)
        if cause:
            return failure(cause)
        yield from self.runtime.wait(0.2)
        self.runtime.tare()
        self.runtime.set_stiffness(COMPLIANT_STIFFNESS)
        try:
            result = yield from self._insert_contact(m, f, start, yaw, top)
        finally:
            # Hold where the push ended before stiffening: the push target lies below the seat, and a stiff
            # spring towards it would drive the opening fingers down onto the female once the male is let go.
            self.runtime.segment = None
            self.runtime.controller.hold_current(self.cell.data)
            self.runtime.set_stiffness(FREE_STIFFNESS)
        if not result.ok:
            return result
        # Release and retreat; the verdict is the true state after the fingers let go.
        self._let_go(m)
        yield from self.runtime.wait(0.4)
        self.belief.held = None
        self.belief.last_disturbance_s = self.cell.time
        # The male now sits on the female: that is where to look for it next (a mounted gear is a female later).
        self.belief.last_seen[male_id] = (loc.x_m, loc.y_m)
        here = self.cell.tcp_pos()
        cause = yield from self._move((here[0], here[1], SAFE_Z_M), self._current_yaw(), guard=False)
        depth = self.true_insert_fraction(male_id, female_id)
        if depth < SEATED_FRACTION:
            return failure(f"insert: {male_id} not seated after release ({depth:.0%} of full depth)",
                           **result.detail)
        if cause:
            return failure(cause, **result.detail)
        return success(seated_fraction=depth, **result.detail)

    def _insert_contact(self, m: PartHandle, f: PartHandle, start: np.ndarray, yaw: float,
                        top: float) -> SkillGen:
        rt = self.runtime
        full_depth = f.geometry.height_m - f.geometry.seat_m
        bottom_target = start[2] - APPROACH_CLEARANCE_M - full_depth - 0.003
        t0 = self.cell.time
        seg = rt.move(np.array([start[0], start[1], bottom_target]), yaw, speed_m_s=APPROACH_SPEED_M_S, settle=False)
        contact_z: float | None = None
        try:
            while True:
                next(seg)
                if rt.ft().force[2] > CONTACT_FORCE_N:
                    contact_z = float(self.cell.tcp_pos()[2])
                    seg.close()
                    break
                if not self._grasp_ok():
                    seg.close()
                    return failure(f"drop guard: lost {m.part.id} during approach")
                yield
        except StopIteration:
            pass
        if rt.overload:
            return failure(rt.overload)
        if contact_z is None:
            contact_z = float(self.cell.tcp_pos()[2])
        # TCP height at which the male's bottom touches the female's top, from the localized pose.
        rim_z = start[2] - APPROACH_CLEARANCE_M
        depth_in = rim_z - contact_z
        detail: dict[str, float] = {"contact_depth_mm": depth_in * 1000}
        need = SEATED_FRACTION * full_depth
        if depth_in >= CAPTURE_DROP_M:
            # Went straight in: push to full depth.
            reached = yield from self._push(bottom_target)
            if rt.overload:
                return failure(rt.overload, **detail)
        else:
            # On the rim: spiral at constant push until the depth drops, then push. A push that stalls short of
            # the seat was a false capture (the male tipped into the edge of the opening): back out to the
            # contact plane and resume the spiral where it stopped.
            theta = 0.0
            false_captures = 0
            while True:
                captured, theta = yield from self._spiral(start[:2], contact_z, yaw, theta)
                detail["spiral_radius_mm"] = SPIRAL_GROWTH_M_PER_RAD * theta * 1000
                if rt.overload:
                    return failure(rt.overload, **detail)
                if not captured:
                    here = self.cell.tcp_pos()
                    yield from self._move((here[0], here[1], top + 0.03 + m.geometry.grasp_height_m), yaw)
                    return failure("insert: spiral search found no opening within 10 mm", **detail)
                reached = yield from self._push(bottom_target)
                if rt.overload:
                    return failure(rt.overload, **detail)
                if rim_z - reached >= need:
                    break
                false_captures += 1
                detail["false_captures"] = float(false_captures)
                logger.info("insert: push stalled %.1f mm deep (seat needs %.1f mm): false capture, resuming spiral",
                            (rim_z - reached) * 1000, need * 1000)
                yield from self._back_out(contact_z + 0.002, yaw)
                if rt.overload:
                    return failure(rt.overload, **detail)
        detail["depth_reached_mm"] = (rim_z - reached) * 1000
        detail["insert_time_s"] = self.cell.time - t0
        return success(**detail)

    def _push(self, bottom_target: float) -> Generator[None, None, float]:
        """Compliant push towards a target below the seat until the TCP stalls; returns the TCP height reached."""
        rt = self.runtime
        rt.segment = None
        rt.set_stiffness(COMPLIANT_STIFFNESS)
        here = self.cell.tcp_pos()
        rt.controller.target_pos = np.array([here[0], here[1], bottom_target - 0.01])
        rt.controller.wrench_ff[:] = 0.0
        t_end = self.cell.time + PUSH_TIMEOUT_S
        last = float(here[2])
        stall_since = self.cell.time
        while self.cell.time < t_end:
            yield
            if rt.overload:
                break
            z = float(self.cell.tcp_pos()[2])
            if abs(z - last) > 0.0002:
                last, stall_since = z, self.cell.time
            elif self.cell.time - stall_since > 0.3:
                break
        return float(self.cell.tcp_pos()[2])

    def _back_out(self, z: float, yaw: float) -> Generator[None, None, None]:
        """Compliantly lift the held male straight up to height ``z`` (out of a false capture)."""
        rt = self.runtime
        here = self.cell.tcp_pos()
        rt.controller.set_target(np.array([here[0], here[1], z]), yaw)
        t_end = self.cell.time + 1.0
        while self.cell.time < t_end and float(self.cell.tcp_pos()[2]) < z - 0.0005 and not rt.overload:
            yield

    def _spiral(self, centre: np.ndarray, contact_z: float, yaw: float,
                theta: float = 0.0) -> Generator[None, None, tuple[bool, float]]:
        """Archimedean spiral r = b theta at constant tangential speed and constant push, from angle ``theta``;
        capture = a depth drop that keeps sinking. Returns (captured, angle reached)."""
        rt = self.runtime
        rt.segment = None
        rt.set_stiffness(SPIRAL_STIFFNESS)
        kz = SPIRAL_STIFFNESS[2]
        z_cmd = contact_z - PUSH_FORCE_N / kz
        b = SPIRAL_GROWTH_M_PER_RAD
        dt = 0.001
        r = b * theta
        while r < SPIRAL_MAX_RADIUS_M:
            # Advance theta so the arc length per tick matches the speed (ds = sqrt(r^2 + b^2) dtheta).
            for _ in range(10):
                theta += SPIRAL_SPEED_M_S * dt / math.hypot(b * theta, b)
            r = b * theta
            x = centre[0] + r * math.cos(theta)
            y = centre[1] + r * math.sin(theta)
            rt.controller.set_target(np.array([x, y, z_cmd]), yaw)
            yield
            if rt.overload:
                return False, theta
            if float(self.cell.tcp_pos()[2]) < contact_z - CAPTURE_DROP_M:
                # Confirm: a real capture keeps sinking under the push; a male tipping over an edge does not.
                here = self.cell.tcp_pos()
                rt.controller.set_target(np.array([here[0], here[1], z_cmd]), yaw)
                t_end = self.cell.time + CAPTURE_CONFIRM_S
                while self.cell.time < t_end and float(self.cell.tcp_pos()[2]) > contact_z - CAPTURE_CONFIRM_M:
                    yield
                if float(self.cell.tcp_pos()[2]) <= contact_z - CAPTURE_CONFIRM_M:
                    rt.set_stiffness(COMPLIANT_STIFFNESS)
                    return True, theta
                logger.info("spiral: false capture at r=%.1f mm, resuming", r * 1000)
                # The male tipped over an edge or wedged: measure the next drop from where it now rests.
                contact_z = float(self.cell.tcp_pos()[2])
                z_cmd = contact_z - PUSH_FORCE_N / kz
        rt.set_stiffness(COMPLIANT_STIFFNESS)
        return False, theta

    def true_insert_fraction(self, male_id: str, female_id: str) -> float:
        """True state: how far the male sits from the female's top towards its seat (0 on top, 1 seated), or 0 if
        it is not over the female's opening."""
        f = self._handle(female_id)
        pm, pf = self.cell.part_pos(male_id), self.cell.part_pos(female_id)
        opening = f.geometry.opening_m or 0.0
        if math.hypot(pm[0] - pf[0], pm[1] - pf[1]) > max(opening / 2, 0.002):
            return 0.0
        full = f.geometry.height_m - f.geometry.seat_m
        depth = (pf[2] + f.geometry.height_m) - pm[2]
        return max(0.0, min(1.0, depth / full)) if full > 0 else 0.0

    # ------------------------------------------------------------------ release
    def placement_zone(self, part_id: str) -> tuple[float, float]:
        """A free table spot for ``part_id`` from the current true geometry, nearest the TCP."""
        me = self._handle(part_id)
        radius = me.entry.footprint_mm * MM / 2
        tcp = self.cell.tcp_pos()
        occupied: list[tuple[float, float, float]] = []
        for pid, h in self.cell.parts.items():
            if pid == part_id:
                continue
            p = self.cell.part_pos(pid)
            occupied.append((float(p[0]), float(p[1]), h.entry.footprint_mm * MM / 2))
        best: tuple[float, float] | None = None
        best_d = math.inf
        for r in np.arange(PLACE_RING_M[0], PLACE_RING_M[1] + 1e-9, 0.02):
            for a in np.radians(np.arange(-PLACE_HALF_ANGLE_DEG, PLACE_HALF_ANGLE_DEG + 1e-9, 5.0)):
                x, y = r * math.cos(a), r * math.sin(a)
                if all(math.hypot(x - ox, y - oy) >= radius + orad + PLACE_GAP_M for ox, oy, orad in occupied):
                    d = math.hypot(x - tcp[0], y - tcp[1])
                    if d < best_d:
                        best, best_d = (x, y), d
        if best is None:
            raise LookupError(f"release: no free spot on the table for {part_id}")
        return best

    def release(self, part_id: str) -> SkillGen:
        """Carry the held part to a free zone, set it down on the table, open and lift."""
        if self.belief.held != part_id:
            return failure(f"release: not holding {part_id}")
        h = self._handle(part_id)
        try:
            x, y = self.placement_zone(part_id)
        except LookupError as err:
            return failure(str(err))
        yaw = self._current_yaw()
        z = h.geometry.grasp_height_m + 0.002
        cause = yield from self._transit(np.array([x, y, z + 0.02]), yaw)
        if cause:
            return failure(cause)
        cause = yield from self._move((x, y, z), yaw, speed=PICK_SPEED_M_S)
        if cause:
            return failure(cause)
        self._let_go(h)
        yield from self.runtime.wait(0.4)
        self.belief.held = None
        self.belief.last_disturbance_s = self.cell.time
        self.belief.last_seen[part_id] = (x, y)
        cause = yield from self._move((x, y, SAFE_Z_M), yaw, guard=False)
        if cause:
            return failure(cause)
        p = self.cell.part_pos(part_id)
        # A blocker that had fallen over is put down lying; what matters is that it rests on the table.
        lying_centre = h.geometry.grasp_width_m * 0.75
        if p[2] > max(RELEASE_REST_Z_M, lying_centre) or self.runtime.object_detected():
            return failure(f"release: {part_id} did not come to rest on the table")
        return success(x_m=x, y_m=y, tilt_deg=self.cell.part_tilt_deg(part_id))

    # ------------------------------------------------------------------ remove
    def remove(self, target_id: str, blocker_id: str) -> SkillGen:
        """The localize -> pick -> release subtree applied to the blocker (``target_id`` is what it clears)."""
        for step in (self.localize(blocker_id), self.pick(blocker_id), self.release(blocker_id)):
            result = yield from step
            if not result.ok:
                return result
        logger.info("removed %s from %s", blocker_id, target_id)
        if target_id not in self.belief.localized:
            return success()
        # The target's pose was measured while the blocker covered part of it, which biases the mask centroid
        # (by up to ~10 mm for a gear resting off-centre on a hole): measure it again now that it is clear.
        stale = self.belief.localized[target_id]
        result = yield from self.localize(target_id)
        if not result.ok:
            return result
        fresh = self.belief.localized[target_id]
        return success(relocalized_shift_mm=math.hypot(fresh.x_m - stale.x_m, fresh.y_m - stale.y_m) * 1000)

    # ------------------------------------------------------------------ align
    def align(self, female_id: str) -> SkillGen:
        """Rotate the held part by the minimal angle that matches the female's symmetry (square 90, hexagon 60)."""
        held = self.belief.held
        if held is None:
            return failure("align: nothing held")
        loc = self.belief.localized.get(female_id)
        if loc is None:
            return failure(f"align: {female_id} is not localized")
        f = self._handle(female_id)
        current = self.belief.insert_yaw_deg.get(female_id, 0.0)
        delta = yaw_offset_deg(f.part.shape, loc.yaw_deg - current)
        goal = current + delta
        self.belief.insert_yaw_deg[female_id] = goal
        m = self._handle(held)
        yaw = self._insert_yaw(m, female_id)
        here = self.cell.tcp_pos()
        cause = yield from self._move((loc.x_m, loc.y_m, max(here[2], SAFE_Z_M)), yaw)
        if cause:
            return failure(cause)
        true_part = math.degrees(self.cell.part_yaw(held))
        true_hole = math.degrees(self.cell.part_yaw(female_id))
        residual = yaw_offset_deg(f.part.shape, true_part - true_hole) if f.part.shape in SYMMETRY_DEG else 0.0
        if abs(residual) > ALIGN_TOLERANCE_DEG * 2:
            return failure(f"align: part still {residual:.1f} deg off the hole", rotation_deg=delta)
        return success(rotation_deg=delta, residual_deg=residual)

    # ------------------------------------------------------------------ recovery
    def recover(self) -> SkillGen:
        """Lift along Z to the safe plane, retreat to the observation pose, reset the gripper."""
        rt = self.runtime
        # Re-arm the safety stop only once the wrench is back inside the limits: clearing it while a collision
        # is still pressing on the tool would trip it again on the next tick.
        t_end = self.cell.time + RECOVERY_SETTLE_S
        while not rt.within_limits() and self.cell.time < t_end:
            yield
        if not rt.within_limits():
            return failure(f"recovery: F/T still beyond the limits after {RECOVERY_SETTLE_S:.1f} s")
        rt.clear_overload()
        rt.segment = None
        rt.set_stiffness(FREE_STIFFNESS)
        rt.controller.wrench_ff[:] = 0.0
        here = self.cell.tcp_pos()
        cause = yield from self._move((here[0], here[1], max(SAFE_Z_M, here[2] + 0.02)), self._current_yaw(),
                                      guard=False)
        if cause:
            return failure(f"recovery: {cause}")
        cause = yield from self._move(OBSERVATION_TCP_M, self._current_yaw(), guard=False)
        if cause:
            return failure(f"recovery: {cause}")
        if not rt.object_detected():
            rt.grip(close=False)
            self.belief.held = None
            yield from rt.wait(0.3)
        return success()

