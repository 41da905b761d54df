"""Provenance of a result file: the manifest every results JSON carries.

A number in the README must be traceable to the code, the configuration and the seeds that produced it.
:func:`manifest` records the git commit (and whether the work tree had uncommitted changes), the package
versions that shape the numbers, the platform, the command line, and the caller's configuration and seeds.
"""

from __future__ import annotations

import platform
import subprocess
import sys
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

MANIFEST_VERSION = 1
TRACKED_PACKAGES = (
    "pegboard", "pydantic", "numpy", "scipy", "networkx", "torch", "mujoco", "py_trees", "llama_cpp_python",
    "unified_planning", "up_fast_downward", "open_clip_torch", "stable_baselines3", "gymnasium",
)
"""Distributions whose versions are recorded when installed (absent ones are listed as None)."""
GIT_TIMEOUT_S = 5.0


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=GIT_TIMEOUT_S,
                              check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def package_versions(names: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution, None when it is not installed."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_state(cwd: Path | None = None) -> dict[str, Any]:
    """The commit of the source tree this package runs from, and whether tracked files were modified."""
    where = cwd or Path(__file__).resolve().parent
    sha = _git(["rev-parse", "HEAD"], where)
    status = _git(["status", "--porcelain", "--untracked-files=no"], where) if sha else None
    return {"sha": sha, "dirty": bool(status) if status is not None else None}


def cpu_info() -> dict[str, str | None]:
    """The processor a result was computed on: architecture, model name, and the SIMD level torch's CPU kernels
    dispatch to (when the process has imported torch).

    Recorded because learned weights are bit-reproducible from their seed only on the same kernels: the same
    run gives different floats on an AVX2 and an AVX-512 machine."""
    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    capability = None
    torch = sys.modules.get("torch")  # only where the result used torch: importing it here costs seconds
    if torch is not None:
        try:
            capability = str(torch.backends.cpu.get_cpu_capability())
        except (AttributeError, RuntimeError):
            pass
    return {"machine": platform.machine(), "model": model or platform.processor() or None,
            "torch_cpu_capability": capability}


def manifest(config: Mapping[str, Any], seeds: Mapping[str, Any]) -> dict[str, Any]:
    """The manifest of a result: code version, packages, platform, command, ``config`` and ``seeds``."""
    return {
        "manifest_version": MANIFEST_VERSION,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "git": git_state(),
        "packages": package_versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu_info(),
        "command": sys.argv,
        "config": dict(config),
        "seeds": dict(seeds),
    }
