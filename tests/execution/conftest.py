"""Small hand-built scenes for the execution tests (positions chosen well inside the UR3's reach)."""

from __future__ import annotations

import pytest

from pegboard.model import Pair, PairType, Part, PartKind, Pose, Scene, Shape, SizeClass, Task, TaskMode
from pegboard.scenes.catalogue import CATALOGUE, SHAFT_COLLAR_MM

MALE_XY = (0.26, -0.12)
FEMALE_XY = (0.26, 0.10)
PAIR_TYPE = {
    Shape.CIRCLE: PairType.CIRCLE_PEG_IN_HOLE,
    Shape.HEXAGON: PairType.HEXAGON_PEG_IN_HOLE,
    Shape.SQUARE: PairType.SQUARE_PEG_IN_HOLE,
}


def part(pid: str, cat_id: str, x: float, y: float, yaw: float = 0.0, **kw: object) -> Part:
    """A part from its catalogue entry."""
    e = CATALOGUE[cat_id]
    return Part(id=pid, kind=e.kind, shape=e.shape, size=e.size, catalogue_id=e.id, nominal_mm=e.nominal_mm,
                stub_mm=e.stub_mm, pose=Pose(x_m=x, y_m=y, yaw_deg=yaw), **kw)  # type: ignore[arg-type]


def gripper() -> Part:
    """The gripper part every scene carries."""
    return Part(id="gripper", kind=PartKind.GRIPPER, shape=Shape.JAW, catalogue_id="gripper_2f85", nominal_mm=85.0,
                pose=Pose(x_m=0.3, z_m=0.3))


def peg_scene(shape: Shape = Shape.CIRCLE, size: SizeClass = SizeClass.M, *, hole_yaw: float = 0.0,
              peg_yaw: float = 0.0, extra: list[Part] | None = None, scene_id: str = "t_peg") -> Scene:
    """One peg-in-hole pair."""
    parts = [
        part("peg_1", f"peg_{shape.value}_{size.value}", *MALE_XY, yaw=peg_yaw),
        part("hole_1", f"hole_{shape.value}_{size.value}", *FEMALE_XY, yaw=hole_yaw),
        *(extra or []),
        gripper(),
    ]
    return Scene(id=scene_id, parts=parts, pairs=[Pair(id="p1", type=PAIR_TYPE[shape], male="peg_1", female="hole_1")],
                 task=Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=["p1"]))


def gear_scene(size: SizeClass = SizeClass.M) -> Scene:
    """One gear-on-shaft pair."""
    parts = [part("gear_1", f"gear_spur_{size.value}", *MALE_XY), part("shaft_1", f"shaft_{size.value}", *FEMALE_XY),
             gripper()]
    return Scene(id="t_gear", parts=parts,
                 pairs=[Pair(id="p1", type=PairType.GEAR_ON_SHAFT, male="gear_1", female="shaft_1")],
                 task=Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=["p1"]))


def gear_on_gear_scene() -> Scene:
    """A spur gear that goes onto the stub of a hub gear pre-mounted on its shaft."""
    shaft = part("shaft_1", "shaft_M", *FEMALE_XY)
    hub = part("gear_2", "gear_hub_M", *FEMALE_XY, mounted_on="shaft_1")
    hub = hub.model_copy(update={"pose": hub.pose.model_copy(update={"z_m": SHAFT_COLLAR_MM / 1000})})
    male = part("gear_1", "gear_spur_S", *MALE_XY)
    return Scene(id="t_gog", parts=[shaft, hub, male, gripper()],
                 pairs=[Pair(id="p1", type=PairType.GEAR_ON_GEAR, male="gear_1", female="gear_2")],
                 task=Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=["p1"]))


class SceneFactory:
    """Test scene builders, handed to tests by the ``scenes`` fixture."""

    part = staticmethod(part)
    gripper = staticmethod(gripper)
    peg = staticmethod(peg_scene)
    gear = staticmethod(gear_scene)
    gear_on_gear = staticmethod(gear_on_gear_scene)


@pytest.fixture
def scenes() -> SceneFactory:
    """Builders of small execution-test scenes."""
    return SceneFactory()
