"""Atomic writes: whole files or nothing, with an ordinary file mode."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from pegboard.io import DEFAULT_FILE_MODE, atomic_write_text


def test_atomic_write_gives_a_readable_mode_and_keeps_an_existing_one(tmp_path: Path) -> None:
    new = tmp_path / "out" / "a.json"
    atomic_write_text(new, "{}\n")
    assert new.read_text() == "{}\n"
    assert stat.S_IMODE(new.stat().st_mode) == DEFAULT_FILE_MODE  # not mkstemp's 0600
    new.chmod(0o600)
    atomic_write_text(new, "[]\n")
    assert new.read_text() == "[]\n" and stat.S_IMODE(new.stat().st_mode) == 0o600
    assert [p.name for p in new.parent.iterdir()] == ["a.json"]  # no temp file left behind


def test_a_failed_write_leaves_the_old_file_and_no_temp_file(tmp_path: Path) -> None:
    path = tmp_path / "a.json"
    atomic_write_text(path, "old\n")

    with pytest.raises(TypeError):
        atomic_write_text(path, 42)  # type: ignore[arg-type]
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]
