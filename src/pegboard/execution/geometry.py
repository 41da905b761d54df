"""Collision geometry of catalogue parts, built into a :class:`mujoco.MjSpec` body.

Every part's local frame has its origin at the centre of its footprint on its bottom face, +Z up, so a part's
:class:`~pegboard.model.Pose` ``z_m`` is the height of its bottom face. Holes and bores are built from rings of
boxes (DESIGN.md: round holes from at least 32 boxes, hexagon/square holes from 6/4): box *k* of an *N*-ring spans
radially from the inner to the outer radius with tangential half-width ``r_out * tan(pi / N)``, so the union of the
ring is exactly the region between two regular N-gons whose inscribed radii are the inner and outer radii.

Collision filtering (MuJoCo's ``contype``/``conaffinity`` bits) keeps the mating features apart from the rest:

* ``GENERAL`` bit: table, fixture walls, peg bodies, gear disks, shaft flanges, fingers.
* ``BORE``/``SHAFT``/``STUB``: gear bores collide only with shafts (and spur-gear bores with hub stubs), so a
  gear's solid disk never fights the shaft it is mounted on and the bore rings do not pile up contacts with the
  table.
* ``ARM``: arm links collide with the general geometry but not with each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from pegboard.model import PartKind, Shape
from pegboard.scenes.catalogue import (
    SHAFT_BASE_MM,
    SHAFT_COLLAR_MM,
    CatalogueEntry,
)

MM = 1e-3
"""Metres per millimetre."""

# Contact settings measured on these machines (DESIGN.md, "Tight clearance in MuJoCo").
TIMESTEP_S = 0.0005
CONTACT_SOLREF = (0.002, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.0005, 0.5, 2.0)
IMPRATIO = 10.0
NOSLIP_ITERATIONS = 3
CCD_ITERATIONS = 200
CCD_TOLERANCE = 1e-8
"""Convex collision (MuJoCo's native CCD) run to convergence. At MuJoCo's defaults (35 iterations, 1e-6) a
round peg sliding flat across the thin boxes of a hole's ring sometimes got a contact with a sideways normal
and 3.2 mm of penetration while it rested level 0.01 mm above the ring: one 10 ms F/T sample of 100-240 N and
a safety stop. Every spiral failure at 0.5 mm clearance and 4-8 mm XY error was this (issue 12); with these
settings the same cases seat with peaks of 26-38 N."""
PART_CONDIM = 3
PAD_CONDIM = 4

PART_FRICTION = (0.4, 0.005, 0.0001)
"""Sliding/torsional/rolling friction of part-part contacts (plastic on aluminium)."""
PAD_FRICTION = (1.2, 0.02, 0.001)
"""Rubber finger pads."""
PART_DENSITY_KG_M3 = 1250.0
"""PLA-like printed parts: a 16 mm x 40 mm peg weighs about 10 g."""

ROUND_RING_BOXES = 32
"""Boxes in the ring of a round hole or bore (DESIGN.md: at least 32)."""
FIXTURE_SIDES: dict[Shape, int] = {Shape.CIRCLE: ROUND_RING_BOXES, Shape.HEXAGON: 6, Shape.SQUARE: 4}
"""Ring size per hole shape: the hole's cross-section is a regular polygon with this many sides."""
RING_OVERLAP = 1.0005
"""Tangential over-size of ring boxes so neighbours overlap instead of leaving hairline gaps."""

HOLE_WALL_MM = 14.0
"""Radial wall thickness of a hole fixture (catalogue FIXTURE_MARGIN_MM)."""
SHAFT_FLANGE_COLLAR_MM = SHAFT_COLLAR_MM


class Bits:
    """Collision bits (contype/conaffinity)."""

    GENERAL = 1
    BORE = 2
    STUB = 8
    ARM = 4


@dataclass(frozen=True)
class GeomFilter:
    """contype/conaffinity pair for one family of geoms."""

    contype: int
    conaffinity: int


GENERAL_FILTER = GeomFilter(Bits.GENERAL, Bits.GENERAL | Bits.ARM)
SHAFT_FILTER = GeomFilter(0, Bits.BORE)
"""Shaft cylinders: hit only by bores."""
HUB_BORE_FILTER = GeomFilter(Bits.BORE, 0)
SPUR_BORE_FILTER = GeomFilter(Bits.BORE, Bits.STUB)
"""A spur gear's bore mates with shafts and with hub stubs."""
STUB_FILTER = GeomFilter(Bits.STUB, 0)
ARM_FILTER = GeomFilter(Bits.ARM, 0)


def yaw_quat(yaw_rad: float) -> list[float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw_rad`` about +Z."""
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]


def _style(geom: mujoco.MjsGeom, filt: GeomFilter, rgba: tuple[float, float, float, float]) -> None:
    geom.contype = filt.contype
    geom.conaffinity = filt.conaffinity
    geom.condim = PART_CONDIM
    geom.solref = list(CONTACT_SOLREF)
    geom.solimp = list(CONTACT_SOLIMP)
    geom.friction = list(PART_FRICTION)
    geom.rgba = list(rgba)


def add_ring(
    body: mujoco.MjsBody,
    name: str,
    *,
    sides: int,
    r_in_m: float,
    r_out_m: float,
    z0_m: float,
    z1_m: float,
    filt: GeomFilter,
    rgba: tuple[float, float, float, float],
    phase_rad: float = 0.0,
    density: float | None = None,
) -> list[mujoco.MjsGeom]:
    """Add a ring of ``sides`` boxes: the region between two regular polygons of inscribed radii r_in, r_out.

    Box k's inward face normal points at angle ``phase + 2 pi k / sides``; for a square or hexagon hole the
    faces are the polygon's flats, so a part whose flats face +X at yaw 0 fits a ring with phase 0.
    """
    if not 0 < r_in_m < r_out_m:
        raise ValueError(f"{name}: ring radii must satisfy 0 < r_in < r_out, got {r_in_m}, {r_out_m}")
    half_t = r_out_m * math.tan(math.pi / sides) * RING_OVERLAP
    half_r = (r_out_m - r_in_m) / 2
    half_z = (z1_m - z0_m) / 2
    rc = (r_in_m + r_out_m) / 2
    geoms = []
    for k in range(sides):
        a = phase_rad + 2 * math.pi * k / sides
        g = body.add_geom()
        g.name = f"{name}_ring{k}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [half_r, half_t, half_z]
        g.pos = [rc * math.cos(a), rc * math.sin(a), z0_m + half_z]
        g.quat = yaw_quat(a)
        if density is not None:
            g.density = density
        _style(g, filt, rgba)
        geoms.append(g)
    return geoms


def hexagon_prism_vertices(across_flats_m: float, height_m: float) -> list[float]:
    """Flat vertex list of a hexagonal prism with flats facing +/-X at yaw 0, bottom at z=0."""
    r_corner = across_flats_m / math.sqrt(3.0)
    verts: list[float] = []
    for z in (0.0, height_m):
        for k in range(6):
            # Corners at 30 + 60k degrees put the flats' normals at 0, 60, 120 ... degrees.
            a = math.radians(30 + 60 * k)
            verts.extend([r_corner * math.cos(a), r_corner * math.sin(a), z])
    return verts


@dataclass(frozen=True)
class PartGeometry:
    """Derived dimensions of a built part (metres)."""

    height_m: float
    """Top of the part above its bottom face (hub gears: top of the stub)."""
    grasp_width_m: float
    """Width the fingers close on (peg across-flats / diameter, gear tip diameter)."""
    grasp_height_m: float
    """Height above the bottom face where the finger pads' centre should be when grasping."""
    opening_m: float | None = None
    """Holes: across-flats of the opening; gears: bore; shafts: diameter."""
    seat_m: float = 0.0
    """Females: height above the female's bottom at which a fully seated male's bottom face rests."""


GEAR_DISK_H_MM = 8.0
"""Thickness of every gear's toothed disk (catalogue GEAR_THICKNESS_MM)."""
GEAR_GRASP_BELOW_TOP_M = 0.002
"""Pad centre below a gear disk's top face."""
PAD_HEIGHT_M = 0.010
"""Finger pad height; pads grasp the top of a peg so they clear the fixture at full insertion."""
GRASP_TOP_MARGIN_M = 0.0005


def part_geometry(cat: CatalogueEntry) -> PartGeometry:
    """Dimensions the skills need, derived from the catalogue entry alone."""
    h = cat.height_mm * MM
    if cat.kind is PartKind.PEG:
        return PartGeometry(h, cat.nominal_mm * MM, h - PAD_HEIGHT_M / 2 - GRASP_TOP_MARGIN_M)
    if cat.kind is PartKind.HOLE:
        depth = (cat.depth_mm or 0.0) * MM
        return PartGeometry(h, 0.0, h, opening_m=cat.nominal_mm * MM, seat_m=h - depth)
    if cat.kind is PartKind.SHAFT:
        return PartGeometry(h, 0.0, h, opening_m=cat.nominal_mm * MM, seat_m=SHAFT_FLANGE_COLLAR_MM * MM)
    if cat.kind is PartKind.GEAR:
        disk_h = GEAR_DISK_H_MM * MM
        # Pads straddle the disk's upper part; a gear mounted on a hub gear rests on the hub's disk top.
        return PartGeometry(
            h,
            (cat.outer_mm or cat.footprint_mm) * MM,
            disk_h - GEAR_GRASP_BELOW_TOP_M,
            opening_m=cat.nominal_mm * MM,
            seat_m=disk_h,
        )
    raise ValueError(f"catalogue entry {cat.id}: no geometry for kind {cat.kind.value}")


PEG_RGBA = (0.85, 0.45, 0.15, 1.0)
HOLE_RGBA = (0.35, 0.45, 0.6, 1.0)
GEAR_RGBA = (0.2, 0.65, 0.35, 1.0)
SHAFT_RGBA = (0.6, 0.6, 0.62, 1.0)


def build_part(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, cat: CatalogueEntry) -> PartGeometry:
    """Add the geoms of catalogue part ``cat`` to ``body`` (names prefixed with ``name``)."""
    geo = part_geometry(cat)
    if cat.kind is PartKind.PEG:
        _build_peg(spec, body, name, cat)
    elif cat.kind is PartKind.HOLE:
        _build_hole(body, name, cat)
    elif cat.kind is PartKind.SHAFT:
        _build_shaft(body, name, cat, geo.height_m)
    elif cat.kind is PartKind.GEAR:
        _build_gear(body, name, cat)
    else:
        raise ValueError(f"catalogue entry {cat.id}: cannot build kind {cat.kind.value}")
    return geo


def _build_peg(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, cat: CatalogueEntry) -> None:
    w = cat.nominal_mm * MM
    h = cat.height_mm * MM
    g = body.add_geom()
    g.name = f"{name}_body"
    g.density = PART_DENSITY_KG_M3
    if cat.shape is Shape.CIRCLE:
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        g.size = [w / 2, h / 2, 0.0]
        g.pos = [0.0, 0.0, h / 2]
    elif cat.shape is Shape.SQUARE:
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [w / 2, w / 2, h / 2]
        g.pos = [0.0, 0.0, h / 2]
    elif cat.shape is Shape.HEXAGON:
        mesh_name = f"{name}_hexmesh"
        mesh = spec.add_mesh()
        mesh.name = mesh_name
        mesh.uservert = hexagon_prism_vertices(w, h)
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mesh_name
    else:
        raise ValueError(f"peg {name}: unsupported shape {cat.shape.value}")
    _style(g, GENERAL_FILTER, PEG_RGBA)


def _build_hole(body: mujoco.MjsBody, name: str, cat: CatalogueEntry) -> None:
    sides = FIXTURE_SIDES[cat.shape]
    h = cat.height_mm * MM
    depth = (cat.depth_mm or 0.0) * MM
    r_in = cat.nominal_mm * MM / 2
    r_out = r_in + HOLE_WALL_MM * MM
    floor = h - depth
    base = body.add_geom()
    base.name = f"{name}_floor"
    base.type = mujoco.mjtGeom.mjGEOM_BOX
    half = r_out / math.cos(math.pi / sides) if sides > 4 else r_out
    base.size = [half, half, floor / 2]
    base.pos = [0.0, 0.0, floor / 2]
    _style(base, GENERAL_FILTER, HOLE_RGBA)
    add_ring(body, name, sides=sides, r_in_m=r_in, r_out_m=r_out, z0_m=floor, z1_m=h, filt=GENERAL_FILTER,
             rgba=HOLE_RGBA)


def _build_shaft(body: mujoco.MjsBody, name: str, cat: CatalogueEntry, h: float) -> None:
    collar = SHAFT_FLANGE_COLLAR_MM * MM
    flange = body.add_geom()
    flange.name = f"{name}_flange"
    flange.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    flange.size = [SHAFT_BASE_MM * MM / 2, collar / 2, 0.0]
    flange.pos = [0.0, 0.0, collar / 2]
    _style(flange, GENERAL_FILTER, SHAFT_RGBA)
    shaft = body.add_geom()
    shaft.name = f"{name}_shaft"
    shaft.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    shaft.size = [cat.nominal_mm * MM / 2, (h - collar) / 2, 0.0]
    shaft.pos = [0.0, 0.0, collar + (h - collar) / 2]
    _style(shaft, SHAFT_FILTER, SHAFT_RGBA)


def _build_gear(body: mujoco.MjsBody, name: str, cat: CatalogueEntry) -> None:
    disk_h = GEAR_DISK_H_MM * MM
    r_out = (cat.outer_mm or cat.footprint_mm) * MM / 2
    r_bore = cat.nominal_mm * MM / 2
    hub = cat.shape is Shape.HUB_GEAR
    # The toothed disk is one solid cylinder for contacts with the table, fingers and other parts: shafts and
    # stubs are invisible to it (collision bits), so only the bore ring below mates with them. One geom instead
    # of a ring keeps a resting gear at four table contacts.
    disk = body.add_geom()
    disk.name = f"{name}_disk"
    disk.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    disk.size = [r_out, disk_h / 2, 0.0]
    disk.pos = [0.0, 0.0, disk_h / 2]
    disk.density = PART_DENSITY_KG_M3
    _style(disk, GENERAL_FILTER, GEAR_RGBA)
    bore_wall = 1.5 * MM
    add_ring(
        body, f"{name}_bore", sides=ROUND_RING_BOXES, r_in_m=r_bore, r_out_m=r_bore + bore_wall * 1.5,
        z0_m=0.0, z1_m=disk_h, filt=HUB_BORE_FILTER if hub else SPUR_BORE_FILTER, rgba=GEAR_RGBA,
        density=PART_DENSITY_KG_M3,
    )
    if hub and cat.stub_mm is not None:
        stub_h = (cat.height_mm - GEAR_DISK_H_MM) * MM
        stub = body.add_geom()
        stub.name = f"{name}_stub"
        stub.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        stub.size = [cat.stub_mm * MM / 2, stub_h / 2, 0.0]
        stub.pos = [0.0, 0.0, disk_h + stub_h / 2]
        stub.density = PART_DENSITY_KG_M3
        _style(stub, STUB_FILTER, GEAR_RGBA)


def rotation_about_z(yaw_rad: float) -> np.ndarray:
    """3x3 rotation matrix about +Z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def configure_physics(spec: mujoco.MjSpec) -> None:
    """Apply DESIGN.md's measured contact settings to a spec's global options."""
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    # Soft friction lets a grasped part creep through the pads under a sustained push (~1 mm/s at 10 N);
    # the no-slip post-pass removes the creep without stiffening the normal contact.
    spec.option.noslip_iterations = NOSLIP_ITERATIONS
    spec.option.ccd_iterations = CCD_ITERATIONS
    spec.option.ccd_tolerance = CCD_TOLERANCE
