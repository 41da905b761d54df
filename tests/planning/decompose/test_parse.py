"""Malformed model output is a FAIL: line, never an exception."""

from __future__ import annotations

import pytest

from pegboard.planning.decompose.parse import FAIL_INVALID, FAIL_MALFORMED, parse_plan

KNOWN = {"peg_1", "hole_1"}


def test_compact_form() -> None:
    parsed = parse_plan('{"steps":[["localize","hole_1"],["pick","peg_1"],["insert","peg_1","hole_1"]]}', KNOWN)
    assert parsed.ok and [s.describe() for s in parsed.steps] == [
        "localize(hole_1)", "pick(peg_1)", "insert(peg_1, into=hole_1)"]
    assert [s.id for s in parsed.steps] == ["v1", "v2", "v3"] and parsed.edges == []


def test_object_form_fences_and_trailing_prose() -> None:
    text = ('Sure!\n```json\n[{"action": "Pick", "target": "peg_1"}, '
            '{"action": "insert", "target": "peg_1", "into": "hole_1"}]\n```')
    parsed = parse_plan(text, KNOWN)
    assert parsed.ok and parsed.steps[0].describe() == "pick(peg_1)"
    assert parse_plan('{"steps":[["pick","peg_1"]]} and that is my plan', KNOWN).ok


@pytest.mark.parametrize(
    ("text", "fail"),
    [
        ("", f"{FAIL_MALFORMED}: not valid JSON"),
        ("localize the hole then pick", f"{FAIL_MALFORMED}: not valid JSON"),
        ('{"steps": "pick"}', f"{FAIL_MALFORMED}: expected"),
        ('{"steps": []}', f"{FAIL_MALFORMED}: the plan has no steps"),
        ('{"steps": [["fly","peg_1"]]}', f"{FAIL_INVALID}: step v1: unknown action 'fly'"),
        ('{"steps": [["pick","peg_9"]]}', f"{FAIL_INVALID}: step v1: target 'peg_9' is not a part in this scene"),
        ('{"steps": [["insert","peg_1"]]}', f"{FAIL_INVALID}: step v1: insert takes 2 part(s) (target, into), got 1"),
        ('{"steps": [{"action":"insert","target":"peg_1"}]}', f"{FAIL_INVALID}: step v1: insert is missing into"),
        ('{"steps": [42]}', f"{FAIL_MALFORMED}: step v1 must be [action, part, ...]"),
        ('{"steps": [["pick", 3]]}', f"{FAIL_INVALID}: step v1: target 3 is not a part"),
    ],
)
def test_malformed_output_becomes_fail_lines(text: str, fail: str) -> None:
    parsed = parse_plan(text, KNOWN)
    assert not parsed.ok and parsed.fail[0].startswith(fail), parsed.fail


def test_edges_and_cycles() -> None:
    steps = '[["localize","hole_1"],["localize","peg_1"],["pick","peg_1"]]'
    dag = parse_plan(f'{{"steps":{steps},"edges":[[1,3],[2,3]]}}', KNOWN)
    assert dag.ok and dag.edges == [("v1", "v3"), ("v2", "v3")]
    cyclic = parse_plan(f'{{"steps":{steps},"edges":[[1,2],[2,3],[3,1]]}}', KNOWN)
    assert cyclic.fail == [f"{FAIL_MALFORMED}: the step graph is not a DAG: cycle v1 -> v2 -> v3 -> v1"]
    unknown = parse_plan(f'{{"steps":{steps},"edges":[[1,7]]}}', KNOWN)
    assert unknown.fail[0].startswith(f"{FAIL_INVALID}: edge [1, 7] names unknown step 7")
