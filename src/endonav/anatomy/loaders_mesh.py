"""Load a directory of structure meshes (STL, PLY, OBJ) into an :class:`~endonav.anatomy.model.Anatomy`.

Each file is named by its structure key: ``nasal_cavity_left.stl``,
``middle_turbinate_right.ply``, ``septum.obj``, ``nasopharynx.stl``; the
optional ``nostril_left`` / ``nostril_right`` meshes are openings (patches)
that give the nostrils, otherwise the nostrils are detected from the cavities.
Meshes are taken to be in the patient's RAS frame (+x right, +y anterior,
+z superior).

Units are detected from the overall extent (the structures of one nose span
roughly 40–250 mm): metres, centimetres or millimetres. Every structure mesh
must be closed; small holes are repaired, otherwise loading fails. The meshes
are voxelized on a regular grid (default 0.5 mm, smaller structures painted
over the larger ones that contain them) so the rest of the pipeline (air
masks, SDF, wall) works as for a label volume; the structure meshes of the
result are re-made from that volume.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from endonav.anatomy.labelmaps import missing_structures
from endonav.anatomy.meshing import label_meshes
from endonav.anatomy.model import Anatomy, LabelEntry
from endonav.anatomy.nostril_detect import ANTERIOR, detect_nostril, opening_from_points
from endonav.anatomy.ontology import SIDES, parse_structure_key, structure_info
from endonav.errors import EndoNavError

MESH_SUFFIXES = (".stl", ".ply", ".obj")
UNIT_SCALE_TO_MM = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
PLAUSIBLE_EXTENT_MM = (40.0, 250.0)


def mesh_files(directory: str | Path) -> list[Path]:
    """STL/PLY/OBJ files of a directory, sorted by name."""
    d = Path(directory)
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)


def is_mesh_dir(path: str | Path) -> bool:
    """Whether ``path`` is a directory holding at least one STL/PLY/OBJ file."""
    p = Path(path)
    return p.is_dir() and bool(mesh_files(p))


def detect_units(extent: float) -> str:
    """Unit of a mesh set from its largest bounding-box extent (in file units).

    A nose's structures span 40–250 mm; the unit whose scale puts the extent
    in that range wins (the ranges for m, cm and mm do not overlap).

    Raises
    ------
    EndoNavError
        When no unit gives a plausible size.
    """
    lo, hi = PLAUSIBLE_EXTENT_MM
    for unit, scale in UNIT_SCALE_TO_MM.items():
        if lo <= extent * scale <= hi:
            return unit
    raise EndoNavError(
        f"cannot tell the mesh units: the meshes span {extent:g} units, which is not a plausible nose "
        f"({lo:.0f}-{hi:.0f} mm) in m, cm or mm; pass the units explicitly"
    )


def _open_edges(mesh: trimesh.Trimesh) -> int:
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))


def close_mesh(mesh: trimesh.Trimesh, name: str) -> tuple[trimesh.Trimesh, bool]:
    """Make a structure mesh watertight and outward-oriented, repairing small holes.

    Returns
    -------
    mesh : trimesh.Trimesh
    repaired : bool
        True when holes were filled.

    Raises
    ------
    EndoNavError
        "not closed and not repairable" when holes remain after repair.
    """
    mesh = mesh.copy()
    mesh.merge_vertices()
    repaired = False
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_winding(mesh)
        repaired = True
        if not mesh.is_watertight:
            raise EndoNavError(
                f"mesh {name} is not closed and not repairable ({_open_edges(mesh)} open edges remain "
                "after filling holes); export it as a closed surface"
            )
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
    if mesh.volume < 0:
        mesh.invert()
    return mesh, repaired


def inside_on_grid(mesh: trimesh.Trimesh, origin_mm: np.ndarray, pitch_mm: float,
                   shape: tuple[int, int, int]) -> tuple[tuple[slice, slice, slice], np.ndarray]:
    """Voxels of a regular grid whose centres lie inside a closed mesh.

    One ray per (x, z) column is cast along +y and the crossings are counted
    (parity), which is exact for closed meshes and far cheaper than a
    point-in-mesh test per voxel. Columns with an odd number of crossings
    (a ray grazing an edge) are re-tested point by point.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed, world mm.
    origin_mm : ndarray, shape (3,)
        World position of voxel (0, 0, 0)'s centre; the grid is axis-aligned.
    pitch_mm : float
    shape : tuple of int
        Grid shape (I, J, K).

    Returns
    -------
    box : tuple of slice
        Sub-grid covering the mesh.
    inside : ndarray of bool
        Inside mask on that sub-grid.
    """
    origin = np.asarray(origin_mm, dtype=float)
    lo = np.clip(np.floor((mesh.bounds[0] - origin) / pitch_mm).astype(int) - 1, 0, np.array(shape) - 1)
    hi = np.clip(np.ceil((mesh.bounds[1] - origin) / pitch_mm).astype(int) + 2, 1, np.array(shape))
    box = tuple(slice(a, b) for a, b in zip(lo, hi))
    ni, nj, nk = hi - lo
    ii, kk = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[2], hi[2]), indexing="ij")
    # a tiny irrational offset keeps rays off mesh vertices and edges that lie on grid lines
    eps = 1e-4 * pitch_mm * np.array([0.6180339887, 0.0, 0.4142135624])
    y_start = origin[1] + (lo[1] - 1) * pitch_mm
    ray_o = np.stack([origin[0] + ii.ravel() * pitch_mm, np.full(ii.size, y_start),
                      origin[2] + kk.ravel() * pitch_mm], axis=1) + eps
    ray_d = np.tile(ANTERIOR, (len(ray_o), 1))
    loc, ray_idx, _ = mesh.ray.intersects_location(ray_o, ray_d, multiple_hits=True)
    # first voxel (in the sub-grid) whose centre lies past each crossing
    j_after = np.ceil((loc[:, 1] - (origin[1] + lo[1] * pitch_mm)) / pitch_mm).astype(int)
    crossings = np.zeros((len(ray_o), nj + 1), np.int32)
    np.add.at(crossings, (ray_idx, np.clip(j_after, 0, nj)), 1)
    inside = (np.cumsum(crossings, axis=1)[:, :nj] % 2 == 1)
    odd = np.flatnonzero(np.bincount(ray_idx, minlength=len(ray_o)) % 2 == 1)
    if len(odd):
        jj = np.arange(lo[1], hi[1])
        pts = np.stack([np.repeat(ray_o[odd, 0], nj), np.tile(origin[1] + jj * pitch_mm, len(odd)),
                        np.repeat(ray_o[odd, 2], nj)], axis=1)
        inside[odd] = mesh.contains(pts).reshape(len(odd), nj)
    inside = inside.reshape(ni, nk, nj).transpose(0, 2, 1)
    return box, inside


def _read_mesh(path: Path) -> trimesh.Trimesh:
    if path.stat().st_size == 0:
        raise EndoNavError(f"mesh {path} is empty (a zero-byte file)")
    try:
        m = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises assorted errors on malformed files
        raise EndoNavError(f"cannot read mesh {path}: file is truncated or corrupt ({exc})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise EndoNavError(f"mesh {path} is empty (no faces): an empty label")
    return m


def load_mesh_dir(directory: str | Path, voxel_mm: float = 0.5, units: str | None = None,
                  progress=None) -> Anatomy:
    """Load a directory of structure meshes as an Anatomy.

    Parameters
    ----------
    directory : str or Path
    voxel_mm : float
        Grid spacing of the label volume made from the meshes.
    units : {"m", "cm", "mm"}, optional
        File units; detected from the extent when omitted.
    progress : callable, optional
        ``progress(message)`` before each slow step.

    Raises
    ------
    EndoNavError
        No meshes, a file named after no structure, unreadable or empty files,
        undetectable units, a mesh not closed and not repairable, a structure
        thinner than the grid, no nostril found.
    """
    d = Path(directory)
    if not d.is_dir():
        raise EndoNavError(f"mesh directory {d} not found")
    files = mesh_files(d)
    if not files:
        raise EndoNavError(f"{d} has no STL/PLY/OBJ meshes (and no anatomy.json)")
    raw: dict[str, trimesh.Trimesh] = {}
    names: dict[str, str] = {}
    for f in files:
        key = f.stem.lower()
        try:
            structure, side = parse_structure_key(key)
        except EndoNavError:
            raise EndoNavError(
                f"mesh {f.name}: unknown structure name {f.stem!r}; name files <structure>_<left|right> "
                "or <shared structure> (e.g. middle_turbinate_left.stl, septum.obj)"
            ) from None
        if key in raw:
            raise EndoNavError(f"{d} has two meshes for {key}: {names[key]} and {f.name}")
        raw[key] = _read_mesh(f)
        names[key] = f.name
    # a nostril given as an open patch is the opening itself; a closed nostril mesh is the vestibule
    patches = {}
    for k in [k for k in raw if parse_structure_key(k)[0] == "nostril"]:
        m = raw[k].copy()
        m.merge_vertices()
        if not m.is_watertight:
            patches[k] = raw[k]
    solids = {k: m for k, m in raw.items() if k not in patches}
    if not solids:
        raise EndoNavError(f"{d} has only nostril meshes; it needs at least the nasal cavities")
    bounds = np.array([m.bounds for m in solids.values()])
    extent = float((bounds[:, 1].max(0) - bounds[:, 0].min(0)).max())
    if units is None:
        units = detect_units(extent)
    elif units not in UNIT_SCALE_TO_MM:
        raise EndoNavError(f"units {units!r} unknown; expected m, cm or mm")
    scale = UNIT_SCALE_TO_MM[units]
    repaired = []
    closed = {}
    for key, m in solids.items():
        m = m.copy()
        m.apply_scale(scale)
        closed[key], fixed = close_mesh(m, names[key])
        if fixed:
            repaired.append(names[key])
    # grid: axis-aligned, covering every mesh with a 2 mm margin
    lo = np.array([m.bounds[0] for m in closed.values()]).min(0) - 2.0
    hi = np.array([m.bounds[1] for m in closed.values()]).max(0) + 2.0
    lo = np.floor(lo / voxel_mm) * voxel_mm
    shape = tuple(int(n) for n in np.ceil((hi - lo) / voxel_mm).astype(int) + 1)
    # the same limit as a label volume read from disk, checked before the grid is allocated
    from endonav.anatomy.loaders_volume import check_voxel_count

    check_voxel_count(shape, f"the {voxel_mm:g} mm grid of {d}",
                      "choose a larger --voxel-mm, check --units, or raise ENDONAV_MAX_VOXELS")
    affine = np.diag([voxel_mm, voxel_mm, voxel_mm, 1.0])
    affine[:3, 3] = lo
    table = []
    for i, key in enumerate(sorted(closed), start=1):
        s, side = parse_structure_key(key)
        table.append(LabelEntry(i, s, side, structure_info(s).kind))
    labels = np.zeros(shape, np.int16)
    if progress:
        progress("voxelizing meshes")
    # larger structures first, so a turbinate or meatus inside a cavity mesh keeps its own label
    for e in sorted(table, key=lambda e: -abs(closed[e.key].volume)):
        box, inside = inside_on_grid(closed[e.key], lo, voxel_mm, shape)
        sub = labels[box]
        sub[inside] = e.id
    counts = np.bincount(labels.ravel(), minlength=len(table) + 1)
    for e in table:
        if counts[e.id] == 0:
            raise EndoNavError(
                f"mesh {names[e.key]} is an empty label: it covers no voxel of the {voxel_mm} mm grid"
            )
    nostrils = {}
    for side in SIDES:
        key = f"nostril_{side}"
        if key in patches:
            pts = patches[key].vertices * scale
            cav = closed.get(f"nasal_cavity_{side}")
            hint = pts.mean(0) - cav.centroid if cav is not None else ANTERIOR
            nostrils[side] = opening_from_points(side, pts, hint)
        else:
            nostrils[side] = detect_nostril(labels, affine, table, side)
    if progress:
        progress("meshing structures")
    meshes = label_meshes(labels, affine, table)
    missing = missing_structures(table)
    notes = []
    if missing:
        notes.append("missing structures (no mesh given): " + ", ".join(missing))
    if repaired:
        notes.append("filled holes in: " + ", ".join(repaired))
    source = {
        "type": "mesh_dir",
        "path": str(d),
        "files": names,
        "units": units,
        "scale_to_mm": scale,
        "voxel_mm": voxel_mm,
        "repaired": repaired,
        "nostrils": {s: ("from the patch " + names[f"nostril_{s}"] if f"nostril_{s}" in patches
                         else "from the vestibule " + names[f"nostril_{s}"] if f"nostril_{s}" in raw
                         else "detected from the cavity") for s in SIDES},
        "missing": missing,
        "warnings": notes,
    }
    return Anatomy(labels, affine, tuple(table), nostrils, meshes, source)
