"""File input/output with clear errors and atomic writes.

Reading: :func:`load_model` turns any JSON or schema problem into an :class:`InputError` whose message names
the file, the field and what was wrong. Writing: :func:`atomic_write_text` writes a temp file in the target
directory and renames it, so an interrupted or failed write never leaves a partial file behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


CACHE_DIR_ENV = "PEGBOARD_CACHE_DIR"
"""Overrides pegboard's per-user cache directory (default: ``$XDG_CACHE_HOME/pegboard`` or ``~/.cache/pegboard``)."""


def user_cache_dir() -> Path:
    """pegboard's per-user cache directory (assembled models, LLM responses, stage outputs)."""
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "pegboard"


class InputError(ValueError):
    """Bad user input: a malformed or schema-violating file, or a plan inconsistent with its scene."""


def _field_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def describe_validation_error(err: ValidationError) -> str:
    """First error of a pydantic ValidationError as 'field: message' (plus a count of the others)."""
    errors = err.errors()
    first = errors[0]
    msg = first["msg"].removeprefix("Value error, ")
    text = f"{_field_path(tuple(first['loc']))}: {msg}"
    if len(errors) > 1:
        text += f" (and {len(errors) - 1} more)"
    return text


def load_model(path: Path, model: type[M]) -> M:
    """Read ``path`` as JSON and validate it as ``model``; raises :class:`InputError` naming file and field."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from None
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{path}: {describe_validation_error(err)}") from None


DEFAULT_FILE_MODE = 0o644
"""Mode of a new output file (readable by everyone, as under the usual umask 022)."""


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temp file in the same directory, fsync, rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp creates the file 0600; give it the mode a plain open() would (or keep the replaced file's).
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else DEFAULT_FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_model(path: Path, model: BaseModel) -> None:
    """Atomically write a model as indented JSON."""
    atomic_write_text(path, model.model_dump_json(indent=2) + "\n")
