"""The hardened input and output layers: hostile files give one-line InputErrors, writers are checked and atomic."""

from __future__ import annotations

import builtins
import io
import json
import logging
import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pegboard.io as pio
from pegboard.evaluation.cache import StageCache, cache_key
from pegboard.io import (
    DEFAULT_DIR_MODE,
    DEFAULT_FILE_MODE,
    MAX_INPUT_BYTES,
    MAX_JSON_DEPTH,
    MAX_JSON_ESCAPES,
    MAX_JSON_VALUES,
    InputError,
    OutputError,
    atomic_output,
    atomic_write_dir,
    atomic_write_text,
    check_writable,
    load_model,
    loads_json,
    read_json,
)
from pegboard.llm import Completion, ResponseCache
from pegboard.model import GlobalPlan, Scene

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False
FUZZ_EXAMPLES = 200
"""Examples per hypothesis test (bounded so the suite stays quick)."""

# ------------------------------------------------------------------------------------------ hostile inputs


def _write(name: str, data: bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        path.write_bytes(data)
        return path

    return make


def _too_big(tmp: Path) -> Path:
    path = tmp / "big.json"
    with open(path, "wb") as fh:
        fh.truncate(MAX_INPUT_BYTES + 1)  # sparse: no disk, no time
    return path


def _directory(tmp: Path) -> Path:
    path = tmp / "adir.json"
    path.mkdir()
    return path


def _under_a_file(tmp: Path) -> Path:
    (tmp / "afile.json").write_text("{}")
    return tmp / "afile.json" / "inner.json"


HOSTILE: dict[str, tuple[Callable[[Path], Path], str]] = {
    "too big": (_too_big, "too large"),
    "non-UTF-8": (_write("latin1.json", b'{"id": "caf\xe9"}'), "byte offset 11"),
    "deeply nested": (_write("deep.json", b"[" * 100_000 + b"]" * 100_000), "nested deeper"),
    "deep but unbalanced": (_write("deep2.json", b"[" * 100_000), "nested deeper"),
    "nested one too deep": (_write("deep3.json", b"[" * (MAX_JSON_DEPTH + 1) + b"]" * (MAX_JSON_DEPTH + 1)), "deeper"),
    "NaN": (_write("nan.json", b'{"x": NaN}'), "NaN"),
    "Infinity": (_write("inf.json", b'{"x": Infinity}'), "Infinity"),
    "-Infinity": (_write("ninf.json", b"[-Infinity]"), "Infinity"),
    "float overflow": (_write("huge.json", b"[1e999]"), "overflows"),
    "huge integer": (_write("bigint.json", b"[" + b"9" * 5000 + b"]"), "too large"),
    "truncated": (_write("trunc.json", b'{"parts": [{"id": "peg'), "not valid JSON"),
    "unterminated escapes": (_write("esc.json", b'"' + b'\\"' * 100_000), "not valid JSON"),
    "too many escapes": (_write("escapes.json", b'["' + b'\\"' * (MAX_JSON_ESCAPES + 1) + b'"]'), "backslash escapes"),
    "empty": (_write("empty.json", b""), "empty"),
    "whitespace only": (_write("blank.json", b" \n\t\n"), "empty"),
    "trailing garbage": (_write("extra.json", b"{} {}"), "Extra data"),
    "too many values": (_write("many.json", b"[" + b"0," * MAX_JSON_VALUES + b"0]"), "too many JSON values"),
    "lone surrogate": (_write("surrogate.json", b'{"id": "\\ud800"}'), "surrogate"),
    "a directory": (_directory, "is a directory"),
    "a missing file": (lambda tmp: tmp / "missing.json", "no such file"),
    "a path under a file": (_under_a_file, "no such file"),
}


@pytest.mark.parametrize("case", list(HOSTILE), ids=list(HOSTILE))
def test_hostile_input_is_one_line_input_error_naming_the_file(case: str, tmp_path: Path) -> None:
    make, expected = HOSTILE[case]
    path = make(tmp_path)
    for load in (read_json, lambda p: load_model(p, Scene)):
        with pytest.raises(InputError) as info:
            load(path)
        message = str(info.value)
        assert message.startswith(f"{path}: "), message
        assert expected in message and "\n" not in message, message


def test_a_file_name_with_control_characters_is_escaped_in_the_one_line_message(tmp_path: Path) -> None:
    path = tmp_path / "bad\nname.json"
    path.write_bytes(b"[NaN]")
    with pytest.raises(InputError) as info:
        read_json(path)
    assert "\n" not in str(info.value) and "bad\\nname.json" in str(info.value)


def test_valid_input_reads_as_plain_json_does(tmp_path: Path) -> None:
    doc = {"a": [1, 2.5, -3e-7, None, True, "\u00e9\U0001f600"], "b": {"c": []}, "d": {}}
    path = tmp_path / "ok.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    assert read_json(path) == doc
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(doc).encode())  # a byte-order mark is tolerated
    assert read_json(path) == doc
    assert loads_json('"\\ud83d\\ude00"', source="s") == "\U0001f600"  # a surrogate pair is one character


def test_limits_are_exact_and_can_be_overridden(tmp_path: Path) -> None:
    at_depth = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert loads_json(at_depth, source="s") is not None
    with pytest.raises(InputError, match="deeper than 3"):
        loads_json("[[[[]]]]", source="s", max_depth=3)
    values = json.dumps([[], {}, [1, "a,b"], {"k": [True]}])  # 1 + 4 + 2 + 1 + 1 = 9 values
    assert loads_json(values, source="s", max_values=9) is not None
    with pytest.raises(InputError, match=r"too many JSON values \(over 8, the limit\)"):
        loads_json(values, source="s", max_values=8)
    path = tmp_path / "small.json"
    path.write_text("[1, 2, 3]")
    with pytest.raises(InputError, match="too large"):
        read_json(path, max_bytes=8)
    assert read_json(path, max_bytes=9) == [1, 2, 3]


def test_a_non_regular_file_is_read_only_up_to_the_limit() -> None:
    with pytest.raises(InputError, match="too large"):
        read_json("/dev/zero", max_bytes=4096)


def _forbid_reading(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the file was opened or read")

    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(io, "open", refuse)
    monkeypatch.setattr(os, "open", refuse)
    monkeypatch.setattr(Path, "open", refuse)
    monkeypatch.setattr(Path, "read_bytes", refuse)
    monkeypatch.setattr(Path, "read_text", refuse)


def test_a_50_mb_file_is_rejected_by_its_size_without_being_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "hostile.json"
    with open(path, "wb") as fh:
        fh.truncate(50 * 1000 * 1000)
    _forbid_reading(monkeypatch)
    for load in (read_json, lambda p: load_model(p, GlobalPlan)):
        with pytest.raises(InputError, match=r"too large \(50,000,000 bytes; the limit is 16,777,216\)"):
            load(path)


# ------------------------------------------------------------------------------------------ fuzzing

JSON_ALPHABET = '[]{}",:0123456789.eE+-\\ ntruefalsNIiyu\x00\xe9'
JSON_SCALARS = (
    st.none() | st.booleans() | st.integers(-(10**300), 10**300) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
)
JSON_VALUES = st.recursive(
    JSON_SCALARS,
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=40,
)
SCENE_LIKE = st.fixed_dictionaries(
    {"schema_version": st.integers(0, 2) | st.text(max_size=3), "id": st.text(max_size=5) | st.integers()},
    optional={"parts": st.lists(JSON_VALUES, max_size=3), "task": JSON_VALUES, "pairs": JSON_VALUES},
)


def _load_all_ways(path: Path) -> None:
    """Every loader either succeeds or raises InputError; anything else fails the test."""
    for load in (read_json, lambda p: load_model(p, Scene), lambda p: load_model(p, GlobalPlan)):
        try:
            load(path)
        except InputError as err:
            assert "\n" not in str(err) and str(path) in str(err)


FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.binary(max_size=300))
def test_fuzz_random_bytes_only_ever_raise_input_error(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "fuzz.json"
    path.write_bytes(data)
    _load_all_ways(path)


@FUZZ
@given(text=st.text(alphabet=JSON_ALPHABET, max_size=200))
def test_fuzz_json_like_text_only_ever_raises_input_error(tmp_path: Path, text: str) -> None:
    path = tmp_path / "fuzz.json"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    _load_all_ways(path)


@FUZZ
@given(value=JSON_VALUES | SCENE_LIKE)
def test_fuzz_random_json_only_ever_raises_input_error_and_round_trips_when_finite(
    tmp_path: Path, value: Any
) -> None:
    path = tmp_path / "fuzz.json"
    text = json.dumps(value)  # writes NaN / Infinity for non-finite floats
    path.write_text(text, encoding="utf-8")
    _load_all_ways(path)
    if not any(token in text for token in ("NaN", "Infinity")):
        assert read_json(path) == json.loads(text)
    else:
        try:
            json.loads(text, parse_constant=lambda token: 1 / 0)
        except ZeroDivisionError:  # the constant is a token, not text inside a string
            with pytest.raises(InputError, match="finite numbers only"):
                read_json(path)


# ------------------------------------------------------------------------------------------ output checks


def test_check_writable_accepts_an_ordinary_new_or_existing_file(tmp_path: Path) -> None:
    assert check_writable(tmp_path / "new.json") == tmp_path / "new.json"
    (tmp_path / "old.json").write_text("x")
    assert check_writable(tmp_path / "old.json", inputs=[tmp_path / "other.json"]) == tmp_path / "old.json"
    assert check_writable(tmp_path / "a" / "b" / "c.json", parents=True) == tmp_path / "a" / "b" / "c.json"


def _refusal_cases(tmp: Path) -> dict[str, tuple[str | Path, list[Path], str]]:
    (tmp / "afile").write_text("x")
    (tmp / "adir").mkdir()
    (tmp / "input.json").write_text("{}")
    os.link(tmp / "input.json", tmp / "hardlink.json")
    return {
        "a directory": (tmp / "adir", [], "is a directory"),
        "a device": (os.devnull, [], "not a regular file"),
        "a parent missing": (tmp / "nosuch" / "out.json", [], "does not exist"),
        "a path under a file": (tmp / "afile" / "out.json", [], "afile is not a directory"),
        "deep under a file": (tmp / "afile" / "x" / "out.json", [], "afile is not a directory"),
        "an empty path": ("", [], "empty output path"),
        "the input": (tmp / "input.json", [tmp / "input.json"], "is an input"),
        "the input, spelt differently": (tmp / "." / "adir" / ".." / "input.json", [tmp / "input.json"], "is an input"),
        "a hard link to the input": (tmp / "hardlink.json", [tmp / "input.json"], "is an input"),
    }


REFUSALS = [
    "a directory", "a device", "a parent missing", "a path under a file", "deep under a file", "an empty path",
    "the input", "the input, spelt differently", "a hard link to the input",
]


@pytest.mark.parametrize("case", REFUSALS, ids=REFUSALS)
def test_output_refusals_are_one_line_output_errors_and_write_nothing(case: str, tmp_path: Path) -> None:
    target, inputs, expected = _refusal_cases(tmp_path)[case]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(OutputError) as info:
        check_writable(target, inputs=inputs)
    assert expected in str(info.value) and "\n" not in str(info.value), str(info.value)
    if case not in ("a parent missing",):  # atomic_write_text creates missing parents by default
        with pytest.raises(OutputError, match=expected):
            atomic_write_text(target, "new\n", inputs=inputs)
    with pytest.raises(OutputError):
        atomic_write_text(target, "new\n", inputs=inputs, parents=False)
    assert isinstance(info.value, InputError)  # the CLI reports it like any bad input (exit 2)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    assert (tmp_path / "input.json").read_text() == "{}"
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)  # the device node is never replaced


@pytest.mark.skipif(ROOT, reason="root may write anywhere")
def test_read_only_targets_are_refused(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    readonly = tmp_path / "ro.json"
    readonly.write_text("keep")
    readonly.chmod(0o444)
    try:
        with pytest.raises(OutputError, match="permission denied"):
            atomic_write_text(locked / "out.json", "x")
        with pytest.raises(OutputError, match="read-only"):
            atomic_write_text(readonly, "x")
        assert readonly.read_text() == "keep"
    finally:
        locked.chmod(0o755)


def test_a_write_keeps_an_existing_mode_and_gives_a_new_file_0644(tmp_path: Path) -> None:
    path = tmp_path / "out.json"
    atomic_write_text(path, "1\n")
    assert stat.S_IMODE(path.stat().st_mode) == DEFAULT_FILE_MODE
    for mode in (0o600, 0o640, 0o755):
        path.chmod(mode)
        atomic_write_text(path, f"{mode}\n")
        assert stat.S_IMODE(path.stat().st_mode) == mode and path.read_text() == f"{mode}\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_a_write_through_a_symlink_replaces_the_target_and_keeps_the_link(tmp_path: Path) -> None:
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    atomic_write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    with pytest.raises(OutputError, match="is an input"):
        atomic_write_text(link, "x", inputs=[real])


def test_atomic_output_gives_writers_a_path_and_can_keep_the_suffix(tmp_path: Path) -> None:
    target = tmp_path / "video.mp4"
    with atomic_output(target, keep_suffix=True) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".tmp.mp4") and tmp != target
        tmp.write_bytes(b"frames")
        assert not target.exists()
    assert target.read_bytes() == b"frames" and [p.name for p in tmp_path.iterdir()] == ["video.mp4"]
    with atomic_output(tmp_path / "a.json") as tmp:
        assert tmp.name.endswith(".tmp")  # so a glob for *.json never sees a half-written entry


# ------------------------------------------------------------------------------------------ interrupted writers


@pytest.mark.parametrize("where", ["write", "fsync", "chmod", "replace"])
@pytest.mark.parametrize("existing", [True, False], ids=["over an old file", "new file"])
def test_an_interrupted_write_leaves_the_old_file_or_nothing(
    where: str, existing: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "out.json"
    if existing:
        atomic_write_text(path, "old\n")

    def interrupt(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    if where == "write":
        real_open = builtins.open

        class HalfWriter:
            """A file whose write gets half the text to disk, then Ctrl-C."""

            def __init__(self, *args: Any, **kwargs: Any) -> None:
                self.fh = real_open(*args, **kwargs)

            def __enter__(self) -> HalfWriter:
                return self

            def __exit__(self, *exc: object) -> None:
                self.fh.close()

            def write(self, text: str) -> int:
                self.fh.write(text[: len(text) // 2])
                self.fh.flush()
                raise KeyboardInterrupt

        monkeypatch.setattr(pio, "open", HalfWriter, raising=False)
    else:
        monkeypatch.setattr(pio.os, where, interrupt)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(path, "new content that is long enough to be cut in half\n")
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == (["out.json"] if existing else [])
    if existing:
        assert path.read_text() == "old\n"


def test_a_failing_writer_body_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with atomic_output(tmp_path / "video.mp4", keep_suffix=True) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("encoder died")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------ directories


def test_atomic_write_dir_appears_whole(tmp_path: Path) -> None:
    target = tmp_path / "export"
    with atomic_write_dir(target) as tmp:
        assert tmp.parent == tmp_path and tmp != target
        for i in range(3):
            atomic_write_text(tmp / f"s{i}.json", "{}\n")
        assert not target.exists()
    assert sorted(p.name for p in target.iterdir()) == ["s0.json", "s1.json", "s2.json"]
    assert stat.S_IMODE(target.stat().st_mode) == DEFAULT_DIR_MODE
    assert [p.name for p in tmp_path.iterdir()] == ["export"]


@pytest.mark.parametrize("error", [ValueError, KeyboardInterrupt])
@pytest.mark.parametrize("existing", [False, True], ids=["new", "replacing"])
def test_atomic_write_dir_leaves_nothing_behind_when_the_body_raises(
    error: type[BaseException], existing: bool, tmp_path: Path
) -> None:
    target = tmp_path / "export"
    if existing:
        target.mkdir()
        (target / "old.json").write_text("old")
    with pytest.raises(error):
        with atomic_write_dir(target, replace=True) as tmp:
            for i in range(39):
                (tmp / f"s{i}.json").write_text("{}")
            raise error()
    assert [p.name for p in tmp_path.iterdir()] == (["export"] if existing else [])
    if existing:
        assert [p.name for p in target.iterdir()] == ["old.json"]


def test_atomic_write_dir_replaces_only_when_asked_and_never_over_an_input(tmp_path: Path) -> None:
    target = tmp_path / "export"
    target.mkdir()
    (target / "old.json").write_text("old")
    with pytest.raises(OutputError, match="not empty"):
        with atomic_write_dir(target):
            raise AssertionError("the body must not run")
    with pytest.raises(OutputError, match="holds the input"):
        with atomic_write_dir(target, replace=True, inputs=[target / "old.json"]):
            raise AssertionError("the body must not run")
    target.chmod(0o750)
    with atomic_write_dir(target, replace=True) as tmp:
        (tmp / "new.json").write_text("new")
    assert [p.name for p in target.iterdir()] == ["new.json"]
    assert stat.S_IMODE(target.stat().st_mode) == 0o750
    assert [p.name for p in tmp_path.iterdir()] == ["export"]  # the swapped-out old directory is gone
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_write_dir(empty) as tmp:  # an empty directory is simply replaced
        (tmp / "a").write_text("a")
    assert [p.name for p in empty.iterdir()] == ["a"]
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match="not a directory"):
        with atomic_write_dir(tmp_path / "afile"):
            pass
    with pytest.raises(OutputError, match="does not exist"):
        with atomic_write_dir(tmp_path / "no" / "dir", parents=False):
            pass


# ------------------------------------------------------------------------------------------ caches

COMMITTED_ENTRY = (
    '{"backend":"embedded","completion_tokens":29,"finish_reason":"stop","latency_s":5.2145,'
    '"model":"gemma-3-270m-q4_k_m","prompt_tokens":882,"text":"{\\"steps\\":[[\\"localize\\",\\"hole_4\\"],'
    '[\\"pick\\",\\"peg_5\\"],[\\"insert\\",\\"peg_5\\",\\"hole_4\\"]]}","v":1}\n'
)
"""A committed bench100 cache entry, byte for byte."""

KEY = "ab" + "0" * 62
CORRUPT_ENTRIES = {
    "non-UTF-8": b'{"v":1,"text":"\xff"}',
    "NaN": COMMITTED_ENTRY.replace("5.2145", "NaN").encode(),
    "truncated": COMMITTED_ENTRY.encode()[:50],
    "empty": b"",
    "a list": b"[1, 2]",
    "deep": b"[" * 10_000 + b"]" * 10_000,
    "bad field": COMMITTED_ENTRY.replace("882", "-1").encode(),
    "another version": COMMITTED_ENTRY.replace('"v":1', '"v":99').encode(),
}


def test_a_committed_llm_cache_entry_reads_as_before(tmp_path: Path) -> None:
    (tmp_path / "ab").mkdir()
    (tmp_path / "ab" / f"{KEY}.json").write_text(COMMITTED_ENTRY)
    hit = ResponseCache(None, [tmp_path]).get(KEY)
    assert hit == Completion(
        text='{"steps":[["localize","hole_4"],["pick","peg_5"],["insert","peg_5","hole_4"]]}',
        backend="embedded", model="gemma-3-270m-q4_k_m", prompt_tokens=882, completion_tokens=29,
        latency_s=5.2145, finish_reason="stop", cached=True,
    )


@pytest.mark.parametrize("case", list(CORRUPT_ENTRIES), ids=list(CORRUPT_ENTRIES))
def test_a_corrupt_llm_cache_entry_is_a_logged_miss_and_later_directories_still_answer(
    case: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    first, second = tmp_path / "user", tmp_path / "committed"
    for directory in (first, second):
        (directory / "ab").mkdir(parents=True)
    (first / "ab" / f"{KEY}.json").write_bytes(CORRUPT_ENTRIES[case])
    with caplog.at_level(logging.WARNING, logger="pegboard.llm.cache"):
        assert ResponseCache(first).get(KEY) is None
    assert any("ignoring" in r.getMessage() and KEY in r.getMessage() for r in caplog.records)
    (second / "ab" / f"{KEY}.json").write_text(COMMITTED_ENTRY)
    hit = ResponseCache(first, [second]).get(KEY)
    assert hit is not None and hit.cached and hit.prompt_tokens == 882


@pytest.mark.parametrize(
    "data",
    [b"\xfe\xff", b'{"schema_version": NaN}', b"[]", b'{"stage": "T"', b"[" * 10_000, b'{"schema_version": 1}'],
    ids=["non-UTF-8", "NaN", "a list", "truncated", "deep", "no artifact"],
)
def test_a_corrupt_stage_cache_entry_is_a_logged_miss(
    data: bytes, tmp_path: Path, s0_ref_scene: Scene, caplog: pytest.LogCaptureFixture
) -> None:
    from pegboard.model import SCHEMA_VERSION
    from pegboard.world import global_plan

    cache = StageCache(tmp_path)
    key = cache_key("T", {}, [s0_ref_scene])
    path = cache.put("T", key, global_plan(s0_ref_scene))
    assert cache.get("T", key, GlobalPlan) is not None
    path.write_bytes(data.replace(b'"schema_version": 1', f'"schema_version": {SCHEMA_VERSION}, "stage": "T"'.encode()))
    with caplog.at_level(logging.WARNING, logger="pegboard.evaluation.cache"):
        assert cache.get("T", key, GlobalPlan) is None
    assert any("recomputing" in r.getMessage() and key in r.getMessage() for r in caplog.records)
