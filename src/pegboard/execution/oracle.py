"""The simulator's truth, for verdicts and metrics only: :class:`SimOracle`.

Only the executor's verdict code and the trial report use this module. Nothing under
:mod:`pegboard.execution.skills` or :mod:`pegboard.execution.bt` may import it (a test checks): the robot side
sees the cell through :class:`pegboard.execution.interface.RobotInterface`.

Goal pairs name true scene ids. Identical parts are interchangeable, so a goal pair counts as assembled when
its male is seated in *any* female with the goal female's catalogue id (the robot, planning on perception's
ids, may well have chosen the twin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pegboard.execution.cell import Cell
from pegboard.model import Pair, Scene
from pegboard.model.trace import PairVerdict

SEATED_FRACTION = 0.6
"""A male counts as inserted once this fraction of the way from the female's top to its seat (true state)."""


@dataclass(frozen=True)
class TruePose:
    """A part's true pose: body origin (bottom centre) and yaw/tilt in degrees."""

    x_m: float
    y_m: float
    z_m: float
    yaw_deg: float
    tilt_deg: float


class SimOracle:
    """True poses, seated fractions and per-goal-pair verdicts of one cell (see the module docstring)."""

    def __init__(self, scene: Scene, cell: Cell) -> None:
        self.scene = scene
        self.cell = cell
        self.initial: dict[str, TruePose] = {}
        """True poses recorded when :meth:`record_initial` ran (after the scene settled)."""

    def part_ids(self) -> list[str]:
        """Ids of the simulated parts (scene ids)."""
        return list(self.cell.parts)

    def pose(self, part_id: str) -> TruePose:
        """The current true pose of a part."""
        p = self.cell.part_pos(part_id)
        return TruePose(float(p[0]), float(p[1]), float(p[2]), math.degrees(self.cell.part_yaw(part_id)),
                        self.cell.part_tilt_deg(part_id))

    def record_initial(self) -> None:
        """Record every part's true pose (ground truth for later metrics)."""
        self.initial = {pid: self.pose(pid) for pid in self.cell.parts}

    def insert_fraction(self, male_id: str, female_id: str) -> float:
        """How far the male sits from the female's top towards its seat (0 on top, 1 seated), or 0 when it is
        not over the female's opening."""
        f = self.cell.parts[female_id]
        pm, pf = self.cell.part_pos(male_id), self.cell.part_pos(female_id)
        opening = f.geometry.opening_m or 0.0
        if math.hypot(pm[0] - pf[0], pm[1] - pf[1]) > max(opening / 2, 0.002):
            return 0.0
        full = f.geometry.height_m - f.geometry.seat_m
        depth = (pf[2] + f.geometry.height_m) - pm[2]
        return max(0.0, min(1.0, depth / full)) if full > 0 else 0.0

    def interchangeable_females(self, female_id: str) -> list[str]:
        """The goal female and every other part with its catalogue id (goal female first)."""
        goal = self.cell.parts[female_id]
        twins = [pid for pid, h in self.cell.parts.items()
                 if pid != female_id and h.part.catalogue_id == goal.part.catalogue_id]
        return [female_id, *twins]

    def verdict(self, pair: Pair) -> PairVerdict:
        """Whether ``pair``'s male ended seated in the goal female or an identical one."""
        best, where = 0.0, pair.female
        for fid in self.interchangeable_females(pair.female):
            frac = self.insert_fraction(pair.male, fid)
            if frac > best:
                best, where = frac, fid
        return PairVerdict(pair_id=pair.id, male=pair.male, female=pair.female, assembled=best >= SEATED_FRACTION,
                           seated_fraction=round(best, 4), seated_in=where if best > 0 else None)

    def pair_verdicts(self) -> list[PairVerdict]:
        """The verdict of every goal pair of the scene; all unassembled once the simulation diverged."""
        if not self.cell.finite():
            return [PairVerdict(pair_id=p.id, male=p.male, female=p.female, assembled=False, seated_fraction=0.0)
                    for p in self.scene.goal_pairs]
        return [self.verdict(p) for p in self.scene.goal_pairs]

    def localization_error_mm(self, part_id: str, x_m: float, y_m: float) -> float:
        """Distance (mm) between a believed footprint centre and the part's true one."""
        p = self.cell.part_pos(part_id)
        return float(np.hypot(p[0] - x_m, p[1] - y_m) * 1000)
