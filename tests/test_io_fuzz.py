"""Fuzzing the input layer: whatever bytes or JSON arrive, a loader returns a value or raises InputError.

Random bytes and random JSON documents go through :func:`pegboard.io.loads_json`, :func:`pegboard.io.read_json`
and the CLI's scene and plan loaders; any other exception (a ``RecursionError``, a ``UnicodeDecodeError``, a
pydantic ``ValidationError`` that escaped) would reach the user as a traceback. A hostile 50 MB file is refused
from its size, before it is read, in bounded memory.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pegboard.cli import _load_plan, _load_scene
from pegboard.io import MAX_INPUT_BYTES, InputError, loads_json, read_json
from pegboard.scenes import load_suite

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=40,
)


def _scene_like() -> st.SearchStrategy[object]:
    """A real scene's JSON with one field replaced by random JSON (the interesting inputs are near-valid)."""
    scene = json.loads(load_suite("s0_ref").scenes[0].model_dump_json())
    keys = sorted(scene)
    return st.tuples(st.sampled_from(keys), json_values).map(lambda kv: {**scene, kv[0]: kv[1]})


@FUZZ
@given(st.binary(max_size=300))
def test_random_bytes_are_a_value_or_an_input_error(data: bytes) -> None:
    try:
        loads_json(data, source="fuzz.json")
    except InputError:
        pass


@FUZZ
@given(st.one_of(json_values, _scene_like()))
def test_random_json_scenes_load_or_raise_an_input_error(tmp_path: Path, doc: object) -> None:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    try:
        _load_scene(path)
    except InputError as err:
        assert str(path) in str(err)


@FUZZ
@given(json_values)
def test_random_json_plans_load_or_raise_an_input_error(tmp_path: Path, doc: object) -> None:
    scene = load_suite("s0_ref").scenes[0]
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    try:
        _load_plan(path, scene)
    except InputError as err:
        assert str(path) in str(err)


def test_deep_nesting_and_bad_utf8_are_input_errors(tmp_path: Path) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    bad = tmp_path / "bad.json"
    bad.write_bytes(b'{"id": "\xff\xfe"}')
    for path in (deep, bad):
        with pytest.raises(InputError, match=path.name):
            read_json(path)


@pytest.mark.slow
def test_a_hostile_50_mb_plan_is_refused_in_bounded_memory(tmp_path: Path) -> None:
    scene = tmp_path / "scene.json"
    scene.write_text(load_suite("s0_ref").scenes[0].model_dump_json(), encoding="utf-8")
    plan = tmp_path / "plan.json"
    with plan.open("w", encoding="utf-8") as fh:
        fh.write("[")
        fh.write("1," * (25 * 1024 * 1024))
        fh.write("1]")
    assert plan.stat().st_size > MAX_INPUT_BYTES
    # The child reports its own peak resident memory (KiB on Linux) after the CLI has exited.
    probe = (
        "import resource, sys\n"
        "from pegboard.cli import main\n"
        "try:\n"
        "    main(sys.argv[1:])\n"
        "except SystemExit as e:\n"
        "    code = e.code\n"
        "print('maxrss_kib', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stdout)\n"
        "sys.exit(code)\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe, "check", str(scene), str(plan)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "plan.json" in proc.stderr, proc.stderr
    peak_kib = int(proc.stdout.split("maxrss_kib")[-1].split()[0])
    # Well under the file's 50 MB plus the interpreter's imports: the file was refused from its size, unread.
    baseline = subprocess.run([sys.executable, "-c", probe, "actions"], capture_output=True, text=True,
                              timeout=120, check=False)
    base_kib = int(baseline.stdout.split("maxrss_kib")[-1].split()[0])
    assert peak_kib - base_kib < 20 * 1024, (peak_kib, base_kib)
