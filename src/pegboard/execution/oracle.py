"""The simulator's truth, for verdicts and metrics only: :class:`SimOracle`.

Only the executor's verdict code and the trial report use this module. Nothing under
:mod:`pegboard.execution.skills` or :mod:`pegboard.execution.bt` may import it (a test checks): the robot side
sees the cell through :class:`pegboard.execution.interface.RobotInterface`.

Goal pairs name true scene ids. Identical parts are interchangeable (:mod:`pegboard.world.goals`, the same
equivalence classes the checker, the oracle planner and the metrics use): a goal pair counts as assembled
when some male with the goal male's catalogue id is seated in some female with the goal female's catalogue
id, the goal pairs being met one-to-one; an assembly present at scene start meets only the goal naming it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pegboard.execution.cell import Cell
from pegboard.model import Scene
from pegboard.model.trace import PairVerdict
from pegboard.world.goals import assign_goals, goal_spec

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

    def pair_verdicts(self) -> list[PairVerdict]:
        """The verdict of every goal pair of the scene (module docstring); all unassembled once the simulation
        diverged."""
        goals = self.scene.goal_pairs
        if not self.cell.finite():
            return [PairVerdict(pair_id=p.id, male=p.male, female=p.female, assembled=False, seated_fraction=0.0)
                    for p in goals]
        spec = goal_spec(self.scene)
        fractions: dict[tuple[str, str], float] = {}
        for goal in goals:
            males = [goal.male, *(pid for pid, h in self.cell.parts.items()
                                  if pid != goal.male and h.part.catalogue_id == spec.catalogue.get(goal.male))]
            for m in males:
                for f in self.interchangeable_females(goal.female):
                    if m != f and (m, f) not in fractions:
                        fractions[(m, f)] = self.insert_fraction(m, f)
        seated = [combo for combo, frac in fractions.items() if frac >= SEATED_FRACTION]
        met = assign_goals(seated, goals, spec.catalogue, exact_only=spec.preassembled)
        out = []
        for goal in goals:
            combo = met.get(goal.id)
            if combo is None:
                frac = fractions.get((goal.male, goal.female), 0.0)
                out.append(PairVerdict(pair_id=goal.id, male=goal.male, female=goal.female, assembled=False,
                                       seated_fraction=round(frac, 4)))
            else:
                out.append(PairVerdict(pair_id=goal.id, male=goal.male, female=goal.female, assembled=True,
                                       seated_fraction=round(fractions[combo], 4), met_by_male=combo[0],
                                       seated_in=combo[1]))
        return out

    def localization_error_mm(self, part_id: str, x_m: float, y_m: float) -> float:
        """Distance (mm) between a believed footprint centre and the part's true one."""
        p = self.cell.part_pos(part_id)
        return float(np.hypot(p[0] - x_m, p[1] - y_m) * 1000)
