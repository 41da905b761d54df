"""Convex-collision settings (issue 12): MuJoCo's default CCD against pegboard's, on the same insert cases.

pegboard runs MuJoCo's native CCD to convergence (:data:`pegboard.execution.geometry.CCD_ITERATIONS`,
:data:`~pegboard.execution.geometry.CCD_TOLERANCE`). This benchmark runs spiral-only insert cases of
``bench_insertion`` once with MuJoCo's defaults (35 iterations, tolerance 1e-6) and once with pegboard's,
alternating per case so both see the same machine load, and reports per case the outcome, the peak F/T force
and the wall time, and overall the wall-time ratio (pegboard / default). Run::

    python benchmarks/bench_ccd.py --out benchmarks/results/ccd.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import mujoco

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_insertion  # noqa: E402

from pegboard.execution import geometry  # noqa: E402
from pegboard.execution.insertion.env import PairShape  # noqa: E402
from pegboard.io import atomic_write_text  # noqa: E402
from pegboard.model import SizeClass  # noqa: E402
from pegboard.provenance import manifest  # noqa: E402

MUJOCO_DEFAULT = {"ccd_iterations": int(mujoco.MjOption().ccd_iterations),
                  "ccd_tolerance": float(mujoco.MjOption().ccd_tolerance)}
PEGBOARD = {"ccd_iterations": geometry.CCD_ITERATIONS, "ccd_tolerance": geometry.CCD_TOLERANCE}
CASES = [(PairShape.CIRCLE, 0.5, e, 0.0) for e in (0.0, 2.0, 4.0, 5.0, 6.0, 8.0)] + [
    (PairShape.CIRCLE, 0.5, 8.0, 1.0), (PairShape.HEXAGON, 0.5, 4.0, 0.0), (PairShape.SQUARE, 0.5, 4.0, 0.0),
    (PairShape.CIRCLE, 1.0, 4.0, 1.0)]


def run(settings: dict[str, Any], shape: PairShape, clearance: float, error: float, tilt: float) -> dict[str, Any]:
    """One spiral-only case under ``settings`` (the module constants configure_physics reads are swapped)."""
    saved = geometry.CCD_ITERATIONS, geometry.CCD_TOLERANCE
    geometry.CCD_ITERATIONS, geometry.CCD_TOLERANCE = settings["ccd_iterations"], settings["ccd_tolerance"]
    try:
        t0 = time.perf_counter()
        row = bench_insertion.run_case(shape, SizeClass.M, clearance, error, tilt, 0, None)
        row["wall_s"] = round(time.perf_counter() - t0, 2)
        return row
    finally:
        geometry.CCD_ITERATIONS, geometry.CCD_TOLERANCE = saved


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = []
    for shape, clearance, error, tilt in CASES:
        case = {"shape": shape.value, "clearance_mm": clearance, "xy_error_mm": error, "tilt_deg": tilt}
        for name, settings in (("mujoco_default", MUJOCO_DEFAULT), ("pegboard", PEGBOARD)):
            r = run(settings, shape, clearance, error, tilt)
            rows.append({**case, "settings": name, "success": r["success"], "peak_force_n": r["peak_force_n"],
                         "time_s": r["time_s"], "wall_s": r["wall_s"], "failure": r["failure"]})
            print(json.dumps(rows[-1]), flush=True)  # noqa: T201 - progress of a benchmark
    by = {n: [r for r in rows if r["settings"] == n] for n in ("mujoco_default", "pegboard")}
    # Wall per simulated second, so a case that runs longer under one setting (a spiral that no longer
    # stops early on a spike) does not count as slower.
    per_sim = {n: sum(r["wall_s"] for r in rs) / max(sum(r["time_s"] for r in rs), 1e-9) for n, rs in by.items()}
    summary = {n: {"seated": sum(r["success"] for r in rs), "cases": len(rs),
                   "mean_peak_force_n": round(sum(r["peak_force_n"] for r in rs) / len(rs), 2),
                   "wall_s_per_sim_s": round(per_sim[n], 3)} for n, rs in by.items()}
    summary["wall_per_sim_ratio_pegboard_over_default"] = round(per_sim["pegboard"] / per_sim["mujoco_default"], 3)
    doc = {"summary": summary, "settings": {"mujoco_default": MUJOCO_DEFAULT, "pegboard": PEGBOARD}, "rows": rows,
           "manifest": manifest({"out": str(args.out)}, {})}
    if args.out:
        atomic_write_text(args.out, json.dumps(doc, indent=1) + "\n")
    print(json.dumps(summary, indent=1))  # noqa: T201
    return 0


if __name__ == "__main__":
    sys.exit(main())
