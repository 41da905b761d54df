"""Dev/test discipline: reporting suites are frozen, nothing is tuned on them, and library code never names
one of their scenes (the demo's choice of scene is the one exception)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import pegboard
from pegboard.evaluation.few_shot import few_shot_document, few_shot_path
from pegboard.planning.decompose.prompt import ActionSet
from pegboard.scenes import load_suite
from pegboard.scenes.suites import FROZEN_SUITES, TUNING_SUITES

SRC = Path(pegboard.__file__).resolve().parent
DEMO_SCENE_LITERAL = '"bench100/b100_d06"'
"""The one place library code may name a reporting scene: the demo's default."""


def _frozen_ids() -> set[str]:
    return {s.id for name in FROZEN_SUITES for s in load_suite(name).scenes}


def named_scenes(root: Path, ids: set[str]) -> list[str]:
    """``file:line: id`` for every reporting scene id named in a Python file under ``root``."""
    pattern = re.compile(r"\b(" + "|".join(sorted(map(re.escape, ids), key=len, reverse=True)) + r")\b")
    offenders = []
    for path in sorted(root.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if path.name == "cli.py":
            assert text.count(DEMO_SCENE_LITERAL) <= 1
            text = text.replace(DEMO_SCENE_LITERAL, '""')
        for match in pattern.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            offenders.append(f"{path.relative_to(root)}:{line}: {match.group(0)}")
    return offenders


def test_library_code_names_no_reporting_scene() -> None:
    offenders = named_scenes(SRC, _frozen_ids())
    assert not offenders, "library code names reporting scenes:\n" + "\n".join(offenders)


def test_the_scan_catches_a_named_scene(tmp_path: Path) -> None:
    ids = _frozen_ids()
    (tmp_path / "tuned.py").write_text('FIX = {"b100_d06": 3}\nOTHER = "trial_d_llm02"\n', encoding="utf-8")
    (tmp_path / "cli.py").write_text(f"DEFAULT = {DEMO_SCENE_LITERAL}\n", encoding="utf-8")
    assert named_scenes(tmp_path, ids) == ["tuned.py:1: b100_d06", "tuned.py:2: trial_d_llm02"]


@pytest.mark.parametrize("actions", list(ActionSet))
def test_few_shot_examples_come_from_the_train_split_only(actions: ActionSet) -> None:
    doc = json.loads(few_shot_path(actions).read_text(encoding="utf-8"))
    train = {s.id for s in load_suite("train").scenes}
    frozen = _frozen_ids()
    assert doc["source_suite"] == "train" and len(doc["examples"]) >= 3
    for example in doc["examples"]:
        assert example["scene_id"] in train and example["scene_id"] not in frozen
        # Perception-style ids only: the model never sees a scene's part ids in an example.
        assert not re.search(r"\b(peg|hole|gear|shaft)_\d", example["world_state"] + example["plan"])
    supportive = any(f'"{a}"' in e["plan"] for e in doc["examples"] for a in ("remove", "release", "align"))
    assert supportive is (actions is ActionSet.ALL)  # only A2's examples show supportive steps


@pytest.mark.parametrize("actions", list(ActionSet))
def test_committed_few_shot_file_matches_its_generator(actions: ActionSet) -> None:
    assert few_shot_path(actions).read_text(encoding="utf-8") == few_shot_document(actions), (
        f"{few_shot_path(actions).name} drifted; regenerate with 'python -m pegboard.evaluation.few_shot'")


def _layout(scene: object) -> tuple[object, ...]:
    parts = scene.parts  # type: ignore[attr-defined]
    return tuple(sorted((p.catalogue_id, round(p.pose.x_m, 3), round(p.pose.y_m, 3)) for p in parts))


def test_tuning_suites_share_no_scene_with_reporting_suites() -> None:
    frozen = {_layout(s) for name in FROZEN_SUITES for s in load_suite(name).scenes}
    for name in TUNING_SUITES:
        for scene in load_suite(name).scenes:
            assert _layout(scene) not in frozen, f"{name}/{scene.id} duplicates a reporting scene"
