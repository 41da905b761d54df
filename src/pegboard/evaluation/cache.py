"""Stage cache for the paper's cache-replay protocol (section VI-B).

Every stage output is stored under a key that hashes the stage name, the stage's configuration and its inputs,
together with the artifact schema version. Replaying an ablation swaps one stage's configuration: its key
changes and it recomputes, while every other stage finds its cached output and replays it byte for byte.

Entries are written atomically (temp file + rename), so an interrupted run never leaves a corrupt entry; an
entry that fails to parse is reported and treated as a miss, never silently trusted.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from pegboard.io import InputError, atomic_write_text, describe_validation_error, read_json
from pegboard.model import SCHEMA_VERSION

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BaseModel)

CacheInput = BaseModel | str | int | float | bool | None | Sequence[Any] | Mapping[str, Any]


def _canonical(value: CacheInput) -> Any:
    if isinstance(value, BaseModel):
        return json.loads(value.model_dump_json())
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    return value


def cache_key(stage: str, config: Mapping[str, Any], inputs: Sequence[CacheInput]) -> str:
    """Hex SHA-256 over (schema version, stage, canonical config, canonical inputs)."""
    payload = {
        "schema_version": SCHEMA_VERSION,
        "stage": stage,
        "config": _canonical(config),
        "inputs": [_canonical(i) for i in inputs],
    }
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(blob.encode()).hexdigest()


PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The ``pegboard`` package directory whose files make up a stage's code version."""

STAGE_PACKAGES = {"P": "perception", "D": "planning/decompose", "S": "planning/augment", "T": "planning/topo"}
"""Each pipeline stage's own package; stages never import each other, so a stage's code is every module of the
package except the other stages' packages (and the CLI and execution, which no stage imports)."""

NEVER_STAGE_CODE = ("cli.py", "execution", "baselines", "evaluation/bench.py", "evaluation/figures.py",
                    "evaluation/morphology.py")
"""Modules no stage runs: the command line, the simulated cell, the baselines (planners beside the pipeline)
and the evaluation's reports, so editing them keeps every cached stage output."""

STAGE_EXTRA_CODE = {"P": ("execution/render.py", "execution/cell.py", "execution/geometry.py", "execution/robot.py")}
"""Modules outside a stage's package that its output depends on: learned P renders the scene with the cell."""

STAGE_DATA = {"D": ("data/prompts",),
              "S": ("data/models/jstrans", "data/models/jstrans_logits", "data/models/jstrans_embedding"),
              "P": ("data/models/perception",)}
"""Package data a stage reads: D's few-shot prompt file, S's shipped JS-Trans checkpoint (weights and config),
P's shipped perception weights and size calibration."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def code_version(stage: str, root: Path = PACKAGE_ROOT) -> dict[str, Any]:
    """What identifies a stage's code and shipped data in its cache key.

    ``package``: the installed pegboard version. ``source``: SHA-256 over the relative path and bytes of each of
    the stage's ``.py`` files (see :data:`STAGE_PACKAGES`), which is the same in every clone of a commit and in an
    installed wheel, and also changes with uncommitted edits (a git sha would not). ``data``: SHA-256 of each
    data file the stage reads (:data:`STAGE_DATA`), e.g. ``data/models/jstrans/weights.pt`` for S.
    """
    excluded = [root / p for s, p in STAGE_PACKAGES.items() if s != stage] + [root / p for p in NEVER_STAGE_CODE]
    extra = {root / p for p in STAGE_EXTRA_CODE.get(stage, ())}
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if path not in extra and any(path == e or e in path.parents for e in excluded):
            continue
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    data = {
        path.relative_to(root).as_posix(): _sha256(path)
        for folder in STAGE_DATA.get(stage, ())
        for path in sorted((root / folder).rglob("*"))
        if path.is_file()
    }
    try:
        version: str | None = metadata.version("pegboard")
    except metadata.PackageNotFoundError:
        version = None
    return {"package": version, "source": digest.hexdigest(), "data": data}


class StageCache:
    """A directory of cached stage artifacts: ``ROOT/STAGE/KEY.json``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def path(self, stage: str, key: str) -> Path:
        """Where the entry for (stage, key) lives."""
        return self.root / stage / f"{key}.json"

    def get(self, stage: str, key: str, model: type[M]) -> M | None:
        """The cached artifact, or None on a miss (absent, unreadable or schema-incompatible entry).

        An entry that exists but is corrupt (unreadable, not UTF-8, not JSON, over the input limits of
        :func:`pegboard.io.read_json`, not an object, or not a valid artifact) is logged as a warning and is a miss.
        """
        path = self.path(stage, key)
        if not path.exists():
            return None
        try:
            entry = read_json(path)
        except InputError as err:
            log.warning("cache entry is unreadable (%s); recomputing", err)
            return None
        if not isinstance(entry, dict):
            log.warning("cache entry %s is not a JSON object; recomputing", path)
            return None
        if entry.get("schema_version") != SCHEMA_VERSION or entry.get("stage") != stage:
            log.warning("cache entry %s is for another schema/stage; recomputing", path)
            return None
        if "artifact" not in entry:
            log.warning("cache entry %s has no artifact; recomputing", path)
            return None
        try:
            return model.model_validate(entry["artifact"])
        except ValidationError as err:
            log.warning("cache entry %s is invalid (%s); recomputing", path, describe_validation_error(err))
            return None

    def put(self, stage: str, key: str, artifact: BaseModel) -> Path:
        """Store an artifact atomically; returns its path."""
        path = self.path(stage, key)
        entry = {
            "schema_version": SCHEMA_VERSION,
            "stage": stage,
            "key": key,
            "artifact": json.loads(artifact.model_dump_json()),
        }
        atomic_write_text(path, json.dumps(entry, separators=(",", ":")) + "\n")
        return path

    def entries(self, stage: str) -> list[Path]:
        """All entry files of a stage, sorted."""
        directory = self.root / stage
        return sorted(directory.glob("*.json")) if directory.exists() else []
