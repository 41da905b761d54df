"""File input/output with clear errors, bounded resources and atomic writes.

Reading: :func:`read_json` is the one way to read a JSON file. It refuses a file over a byte-size limit before
reading any of it, decodes strict UTF-8, bounds the nesting depth, the number of values and of backslash escapes
in one constant-memory pre-scan (so neither the parser's recursion nor the memory of the parsed value or of a
schema error report can blow up), and rejects NaN, Infinity and numbers that overflow to infinity. Every problem
is an :class:`InputError` whose one-line message names the file and what was wrong. :func:`loads_json` does the
same for bytes or text from elsewhere (an HTTP body, a cache entry), and :func:`load_model` adds schema validation.

Writing: :func:`check_writable` checks an output path up front (so a long computation never ends in an unwritable
path); :func:`atomic_output`, :func:`atomic_write_text` and :func:`atomic_write_bytes` write a temp file in the
target directory, fsync it and rename it over the target, so an interrupted or failed write never leaves a partial
file; :func:`atomic_write_dir` does the same for a whole directory. Write problems are an :class:`OutputError`
(an :class:`InputError`, so the CLI reports them the same way).
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)

PathArg = str | os.PathLike[str]
"""What the functions here accept as a path."""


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


class OutputError(InputError):
    """An output path that cannot or must not be written (a directory, a device, an input file, ...)."""


# --------------------------------------------------------------------------------------------------- limits

MAX_INPUT_BYTES = 16 * 1024 * 1024
"""Largest JSON input read, in bytes (16 MiB; the largest committed file, the bench100 suite, is 0.7 MB)."""

MAX_JSON_DEPTH = 64
"""Deepest container nesting accepted in a JSON input, in levels (the committed suites nest 6 deep)."""

MAX_JSON_VALUES = 100_000
"""Most JSON values (scalars and containers) accepted in one input (the bench100 suite has about 30,000).

Bounds the memory of the parsed value and, above all, of a schema error report: pydantic keeps one error per bad
list item (about 0.9 KB each once reported), so a 2 MB list of ints given as a plan used to take 1.6 GB; at this
limit the worst report costs about 90 MB."""

MAX_JSON_ESCAPES = 200_000
"""Most backslashes (string escapes) accepted in one input: Python's parser keeps a separate chunk (about 180 bytes)
for each escape while it decodes a string, so 16 MiB of ``\\"`` would otherwise cost 1.4 GB."""

MAX_INT_DIGITS = 308
"""Most digits accepted in a JSON integer (a longer one is past any finite float, about 1.8e308)."""

_READ_CHUNK_BYTES = 1024 * 1024
"""Read size in bytes when reading an input file (so a short file never allocates a full-limit buffer)."""

_UTF8_BOM = b"\xef\xbb\xbf"

_JSON_TOKEN = re.compile(
    r'(")[^"\\]*(?:\\.?[^"\\]*)*(?:"|\Z)'  # 1: a string literal, or an unterminated one up to the end
    r"|([\[{])"  # 2: an opening bracket
    r"|([\]}])"  # 3: a closing bracket
    r"|(,)"  # 4: a separator
    r'|[^\[\]{},":\s]+',  # a number, literal or junk (lastindex None)
    re.DOTALL,
)
"""One JSON token for the pre-scan. The string branch is an unrolled loop whose greedy path always matches, so the
search never backtracks or restarts inside a string: linear time even on ``"\\"\\"\\"...`` with no closing quote."""

_TOKENS_PER_VALUE = 5
"""Most pre-scan tokens per JSON value in a valid document (a key and a value string, a comma, two brackets)."""

_LONE_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")
"""A ``\\uD800``-``\\uDFFF`` escape: possibly half a surrogate pair, which is no character at all."""


def _shown(path: PathArg) -> str:
    """A path as it appears in a message: as is, or escaped if it holds control or undecodable characters."""
    text = os.fspath(path)
    return text if text.isprintable() else ascii(text)


# --------------------------------------------------------------------------------------------------- reading


class _NonFiniteNumberError(ValueError):
    """Raised from inside the JSON parser for NaN, Infinity or a number that overflows a float."""


def _reject_constant(token: str) -> float:
    raise _NonFiniteNumberError(f"{token} is not allowed (finite numbers only)")


def _finite_float(token: str) -> float:
    value = float(token)
    if not math.isfinite(value):
        raise _NonFiniteNumberError(f"number {token[:40]} overflows a float (finite numbers only)")
    return value


def _bounded_int(token: str) -> int:
    if len(token) - token.startswith("-") > MAX_INT_DIGITS:
        raise _NonFiniteNumberError(f"integer of {len(token):,} digits is too large (at most {MAX_INT_DIGITS})")
    return int(token)


def _prescan(text: str, max_depth: int, max_values: int) -> str | None:
    """Why ``text`` is nested too deeply or has too many values, or None; one pass in constant memory.

    A document has ``1 + commas + non-empty containers`` values. The scan stops at the first level past
    ``max_depth``, the first value past ``max_values``, or after ``_TOKENS_PER_VALUE * max_values`` tokens (more than
    any valid document within the limit has), so hostile input costs at most a few hundred thousand steps. Invalid
    JSON may pass; the parser then reports it.
    """
    depth = 0
    values = 1
    after_open = False
    for count, match in enumerate(_JSON_TOKEN.finditer(text)):
        kind = match.lastindex
        if kind == 2:
            values += after_open
            depth += 1
            if depth > max_depth:
                return f"JSON nested deeper than {max_depth} levels"
            after_open = True
            continue
        if kind == 3:
            depth -= 1
        else:
            values += after_open + (kind == 4)
        after_open = False
        if values > max_values or count > _TOKENS_PER_VALUE * max_values:
            return f"too many JSON values (over {max_values:,}, the limit)"
    return None


def _has_lone_surrogate(value: Any) -> bool:
    """Whether a parsed value holds a string with an unpaired surrogate (not encodable as UTF-8)."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            try:
                item.encode("utf-8")
            except UnicodeEncodeError:
                return True
        elif isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return False


def loads_json(
    data: bytes | str,
    *,
    source: str,
    max_bytes: int = MAX_INPUT_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    max_values: int = MAX_JSON_VALUES,
) -> Any:
    """Parse JSON from bytes (strict UTF-8, a leading byte-order mark allowed) or text, within the limits.

    Args:
        data: the document; text is measured in characters against ``max_bytes``.
        source: what the document is (a file name, ``"reply from http://..."``); every message starts with it.
        max_bytes: size limit; ``max_depth``: nesting limit; ``max_values``: value-count limit.

    Raises:
        InputError: one line, ``"<source>: <what was wrong>"``, for anything but a finite, bounded JSON document.
    """
    if len(data) > max_bytes:
        raise InputError(f"{source}: too large ({len(data):,} bytes; the limit is {max_bytes:,})")
    if isinstance(data, bytes):
        offset = len(_UTF8_BOM) if data.startswith(_UTF8_BOM) else 0
        try:
            text = data[offset:].decode("utf-8")
        except UnicodeDecodeError as err:
            raise InputError(f"{source}: not valid UTF-8 (byte offset {err.start + offset}: {err.reason})") from None
    else:
        text = data
    if not text.strip():
        raise InputError(f"{source}: empty file, expected JSON")
    escapes = text.count("\\")
    if escapes > MAX_JSON_ESCAPES:
        raise InputError(f"{source}: too many backslash escapes ({escapes:,}; at most {MAX_JSON_ESCAPES:,})")
    problem = _prescan(text, max_depth, max_values)
    if problem is not None:
        raise InputError(f"{source}: {problem}")
    try:
        value = json.loads(
            text, parse_constant=_reject_constant, parse_float=_finite_float, parse_int=_bounded_int
        )
    except json.JSONDecodeError as err:
        raise InputError(f"{source}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from None
    except _NonFiniteNumberError as err:
        raise InputError(f"{source}: {err}") from None
    except RecursionError:
        raise InputError(f"{source}: JSON nested too deeply (the limit is {max_depth} levels)") from None
    except ValueError as err:  # defensive: no other ValueError is known to escape the parser
        raise InputError(f"{source}: not valid JSON ({err})") from None
    if _LONE_SURROGATE_ESCAPE.search(text) and _has_lone_surrogate(value):
        raise InputError(f"{source}: a string holds an unpaired UTF-16 surrogate escape (\\uD800-\\uDFFF)")
    return value


def read_bytes_limited(path: PathArg, *, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """Read a file of at most ``max_bytes`` bytes; raises :class:`InputError` naming the file otherwise.

    A regular file over the limit is refused from its size alone, before any of it is read; anything else
    (a pipe, a device) is read only up to the limit. A directory or missing file is an error, not a traceback.
    """
    shown = _shown(path)
    try:
        info = os.stat(path)
        if stat.S_ISDIR(info.st_mode):
            raise InputError(f"{shown}: is a directory, expected a file")
        if stat.S_ISREG(info.st_mode) and info.st_size > max_bytes:
            raise InputError(f"{shown}: too large ({info.st_size:,} bytes; the limit is {max_bytes:,})")
        chunks: list[bytes] = []
        total = 0
        with open(path, "rb", buffering=0) as fh:
            while total <= max_bytes:
                chunk = fh.read(min(_READ_CHUNK_BYTES, max_bytes + 1 - total))
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
    except InputError:
        raise
    except FileNotFoundError:
        raise InputError(f"{shown}: no such file") from None
    except NotADirectoryError:
        raise InputError(f"{shown}: no such file (a parent is not a directory)") from None
    except IsADirectoryError:
        raise InputError(f"{shown}: is a directory, expected a file") from None
    except OSError as err:
        raise InputError(f"{shown}: cannot read ({err.strerror or err})") from None
    except ValueError as err:  # e.g. an embedded NUL byte in the path
        raise InputError(f"{shown}: not a usable path ({err})") from None
    if total > max_bytes:
        raise InputError(f"{shown}: too large (over {max_bytes:,} bytes, the limit)")
    return b"".join(chunks)


def read_json(
    path: PathArg,
    *,
    max_bytes: int = MAX_INPUT_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    max_values: int = MAX_JSON_VALUES,
) -> Any:
    """Read and parse a JSON file within the size, depth and value limits (see :func:`loads_json`).

    Raises:
        InputError: one line naming the file: missing, a directory, unreadable, too large, not UTF-8, not JSON,
            too deep, too many values, or holding NaN/Infinity.
    """
    data = read_bytes_limited(path, max_bytes=max_bytes)
    return loads_json(data, source=_shown(path), max_bytes=max_bytes, max_depth=max_depth, max_values=max_values)


def _field_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def describe_validation_error(err: ValidationError) -> str:
    """First error of a pydantic ValidationError as 'field: message' (plus a count of the others)."""
    # Without inputs, contexts and URLs: a report of many errors then costs a fraction of the memory.
    errors = err.errors(include_url=False, include_context=False, include_input=False)
    first = errors[0]
    msg = first["msg"].removeprefix("Value error, ")
    # A model-level validator names its field in the message ("pairs[p1].male: ..."), with an empty location.
    text = f"{_field_path(tuple(first['loc']))}: {msg}" if first["loc"] else msg
    if len(errors) > 1:
        text += f" (and {len(errors) - 1} more)"
    return text


def load_model(
    path: PathArg,
    model: type[M],
    *,
    max_bytes: int = MAX_INPUT_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    max_values: int = MAX_JSON_VALUES,
) -> M:
    """Read ``path`` as JSON (see :func:`read_json`) and validate it as ``model``.

    Raises:
        InputError: one line naming the file and, for a schema problem, the field.
    """
    data = read_json(path, max_bytes=max_bytes, max_depth=max_depth, max_values=max_values)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{_shown(path)}: {describe_validation_error(err)}") from None


# --------------------------------------------------------------------------------------------------- writing

DEFAULT_FILE_MODE = 0o644
"""Mode of a new output file (readable by everyone, as under the usual umask 022)."""

DEFAULT_DIR_MODE = 0o755
"""Mode of a new output directory written by :func:`atomic_write_dir`."""

_TEMP_NAME_CHARS = 100
"""Characters of the target's name kept in a temp file's name (so the temp name stays under NAME_MAX)."""


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return os.path.abspath(a) == os.path.abspath(b)


def _check_parent(target: Path, parents: bool) -> None:
    """The directory that will hold ``target`` exists (or, with ``parents``, can be made) and is writable."""
    shown = _shown(target)
    parent = target.parent
    existing = parent
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if not os.path.isdir(existing):
        raise OutputError(f"{shown}: {_shown(existing)} is not a directory")
    if existing != parent and not parents:
        raise OutputError(f"{shown}: directory {_shown(parent)} does not exist")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: cannot write in directory {_shown(existing)} (permission denied)")


def _refuse_inputs(target: Path, inputs: Iterable[PathArg]) -> None:
    for item in inputs:
        if _same_file(target, Path(item)):
            raise OutputError(f"{_shown(target)}: is an input of this command; refusing to overwrite it")


def check_writable(path: PathArg, *, inputs: Iterable[PathArg] = (), parents: bool = False) -> Path:
    """Check, before any long work, that ``path`` can be written as a regular output file; return the path to write.

    Refuses an empty path, a directory, a device, pipe, socket or other non-regular file, a read-only file, a path
    whose parent is missing (unless ``parents``, when missing directories will be created) or is not a directory,
    a directory that is not writable, and a path that is one of ``inputs`` (the same file, however named). A
    symbolic link is followed: the file it points to is the one replaced, and the link stays.

    Raises:
        OutputError: one line naming the path and what was wrong.
    """
    if not os.fspath(path):
        raise OutputError("empty output path")
    target = Path(path)
    shown = _shown(target)
    try:
        if os.path.islink(target):
            target = Path(os.path.realpath(target))
        info = os.stat(target)
    except FileNotFoundError:
        info = None
    except NotADirectoryError:
        _check_parent(target, parents)  # names the ancestor that is a file
        raise OutputError(f"{shown}: a parent is not a directory") from None
    except OSError as err:
        raise OutputError(f"{shown}: cannot write ({err.strerror or err})") from None
    except ValueError as err:  # an embedded NUL byte
        raise OutputError(f"{shown}: not a usable path ({err})") from None
    if info is not None:
        if stat.S_ISDIR(info.st_mode):
            raise OutputError(f"{shown}: is a directory, expected a file path")
        if not stat.S_ISREG(info.st_mode):
            raise OutputError(f"{shown}: is not a regular file (a device, pipe or socket); refusing to replace it")
        if not os.access(target, os.W_OK):
            raise OutputError(f"{shown}: is read-only")
    _refuse_inputs(target, inputs)
    _check_parent(target, parents)
    return target


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: not every filesystem lets a directory be fsynced)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_output(
    path: PathArg, *, inputs: Iterable[PathArg] = (), parents: bool = True, keep_suffix: bool = False
) -> Iterator[Path]:
    """Yield a temp file path beside ``path``; on success fsync it and rename it over ``path``, else remove it.

    For writers that want a file name (a video encoder, ``savez``). The target is checked first
    (:func:`check_writable`; ``parents`` creates missing directories, as a plain write always has). An existing
    file's mode is kept, a new file gets :data:`DEFAULT_FILE_MODE`. ``keep_suffix`` ends the temp name with the
    target's suffix, for writers that choose a format from it (a temp name otherwise ends in ``.tmp``, so globs
    such as ``*.json`` never see it).

    Raises:
        OutputError: for a refused target or a failed create, fsync or rename (the body's own errors pass through).
    """
    target = check_writable(path, inputs=inputs, parents=parents)
    shown = _shown(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        mode = stat.S_IMODE(os.stat(target).st_mode) if target.exists() else DEFAULT_FILE_MODE
        suffix = ".tmp" + (target.suffix if keep_suffix else "")
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name[:_TEMP_NAME_CHARS]}.", suffix=suffix, dir=target.parent)
        os.close(fd)
    except OSError as err:
        raise OutputError(f"{shown}: cannot write ({err.strerror or err})") from None
    tmp = Path(tmp_name)
    try:
        yield tmp
        try:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.chmod(tmp, mode)  # mkstemp creates the file 0600
            os.replace(tmp, target)
        except OSError as err:
            raise OutputError(f"{shown}: cannot write ({err.strerror or err})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(target.parent)


def atomic_write_text(path: PathArg, text: str, *, inputs: Iterable[PathArg] = (), parents: bool = True) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically: checked target, temp file beside it, fsync, rename.

    Never leaves a partial file, even on Ctrl-C; an existing file keeps its mode, a new one is 0644. ``inputs``:
    paths that must not be overwritten. ``parents``: create missing parent directories.

    Raises:
        OutputError: the target is refused (see :func:`check_writable`) or the write failed.
    """
    with atomic_output(path, inputs=inputs, parents=parents) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)


def atomic_write_bytes(path: PathArg, data: bytes, *, inputs: Iterable[PathArg] = (), parents: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (as :func:`atomic_write_text`)."""
    with atomic_output(path, inputs=inputs, parents=parents) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def write_model(path: PathArg, model: BaseModel, *, inputs: Iterable[PathArg] = ()) -> None:
    """Atomically write a model as indented JSON."""
    atomic_write_text(path, model.model_dump_json(indent=2) + "\n", inputs=inputs)


@contextmanager
def atomic_write_dir(
    path: PathArg, *, inputs: Iterable[PathArg] = (), parents: bool = True, replace: bool = False
) -> Iterator[Path]:
    """Yield a temp directory beside ``path`` to fill; on success it is renamed to ``path``, on any error removed.

    The directory appears whole or not at all, even on Ctrl-C. An existing empty directory at ``path`` is
    replaced; a non-empty one only with ``replace=True`` (it is then swapped out and deleted after the rename), and
    never when it holds one of ``inputs``. A new directory gets :data:`DEFAULT_DIR_MODE`, a replaced one its mode.

    Raises:
        OutputError: the target is refused or the rename failed (the body's own errors pass through).
    """
    if not os.fspath(path):
        raise OutputError("empty output path")
    target = Path(os.path.abspath(path))
    shown = _shown(path)
    mode = DEFAULT_DIR_MODE
    if os.path.lexists(target):
        if os.path.islink(target) or not os.path.isdir(target):
            raise OutputError(f"{shown}: exists and is not a directory (or is a symbolic link)")
        for item in inputs:
            if Path(os.path.realpath(item)).is_relative_to(os.path.realpath(target)):
                raise OutputError(f"{shown}: holds the input {_shown(item)}; refusing to replace it")
        try:
            nonempty = any(os.scandir(target))
            mode = stat.S_IMODE(os.stat(target).st_mode)
        except OSError as err:
            raise OutputError(f"{shown}: cannot read directory ({err.strerror or err})") from None
        if nonempty and not replace:
            raise OutputError(f"{shown}: directory exists and is not empty; refusing to replace it")
    _check_parent(target, parents)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name[:_TEMP_NAME_CHARS]}.", suffix=".tmp", dir=target.parent))
    except OSError as err:
        raise OutputError(f"{shown}: cannot write ({err.strerror or err})") from None
    old: Path | None = None
    try:
        yield tmp
        try:
            os.chmod(tmp, mode)
            _fsync_dir(tmp)
            try:
                os.replace(tmp, target)  # fine when the target is absent or an empty directory
            except OSError:
                if not (replace and os.path.isdir(target)):
                    raise
                old = target.parent / f".{target.name[:_TEMP_NAME_CHARS]}.{secrets.token_hex(4)}.old"
                os.rename(target, old)
                try:
                    os.rename(tmp, target)
                except BaseException:
                    os.rename(old, target)
                    old = None
                    raise
        except OSError as err:
            raise OutputError(f"{shown}: cannot write ({err.strerror or err})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(target.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
