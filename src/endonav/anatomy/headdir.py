"""Saved head directory: the on-disk form of an :class:`~endonav.anatomy.model.Anatomy`.

Layout (other tools read it directly)::

    <dir>/labels.nii.gz           int16 label volume, affine = voxel -> RAS mm
    <dir>/anatomy.json            {"format": "endonav-head", "version": 1,
                                   "labels": [{"id", "structure", "side", "kind"}],
                                   "nostrils": {"left"|"right": {"center_mm", "normal", "outline_mm"}},
                                   "source": {...}}
    <dir>/meshes/<structure>_<side>.ply   one binary PLY per structure (world mm,
    <dir>/meshes/<structure>.ply          normals facing the airway); shared ones unsided

The directory is written to a temporary sibling and renamed into place, so a
reader never sees a half-written head and an interrupted save leaves any
previous head intact.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zlib
from pathlib import Path

import numpy as np
import trimesh

from endonav.anatomy.model import Anatomy, LabelEntry, Nostril
from endonav.errors import EndoNavError

FORMAT = "endonav-head"
VERSION = 1
LABELS_FILE = "labels.nii.gz"
JSON_FILE = "anatomy.json"
MESH_DIR = "meshes"


def is_head_dir(path: str | Path) -> bool:
    """Whether ``path`` is a saved head directory (has ``anatomy.json``)."""
    p = Path(path)
    return p.is_dir() and (p / JSON_FILE).is_file()


def _json_safe(obj):
    """Source dicts may hold numpy values; make them plain JSON."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY with double-precision vertices (trimesh writes float32).

    Parameters
    ----------
    path : str or Path
    vertices : ndarray, shape (V, 3)
    faces : ndarray of int, shape (F, 3)
    """
    v = np.ascontiguousarray(vertices, dtype="<f8")
    f = np.asarray(faces)
    packed = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    packed["n"] = 3
    packed["idx"] = f
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment endonav head mesh, world RAS mm\n"
        f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(packed.tobytes())


def _read_ply(path: Path):
    """A saved mesh as written (no processing), or a one-line error for a damaged file."""
    try:
        return trimesh.load(str(path), file_type="ply", process=False, force="mesh")
    except Exception as exc:  # trimesh raises assorted errors on bad PLY files
        raise EndoNavError(f"cannot read mesh {path}: file is truncated or corrupt ({exc})") from None


def save_head(anatomy: Anatomy, out_dir: str | Path) -> Path:
    """Write an anatomy as a saved head directory.

    Parameters
    ----------
    anatomy : Anatomy
    out_dir : str or Path
        Target directory. An existing head directory (or empty directory)
        there is replaced; any other existing path is refused.

    Returns
    -------
    Path
        ``out_dir``.
    """
    import nibabel as nib

    out = Path(out_dir)
    if out.exists() and not (is_head_dir(out) or (out.is_dir() and not any(out.iterdir()))):
        raise EndoNavError(f"{out} exists and is not a saved head directory; choose a new or empty --out")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    except OSError as exc:
        raise EndoNavError(f"cannot write head directory {out}: {exc.strerror or exc}") from None
    try:
        img = nib.Nifti1Image(np.asarray(anatomy.labels, dtype=np.int16), anatomy.affine)
        img.set_qform(anatomy.affine, code=1)  # scanner (RAS) coordinates
        img.set_sform(anatomy.affine, code=1)
        img.header.set_xyzt_units("mm")
        nib.save(img, str(tmp / LABELS_FILE))
        (tmp / MESH_DIR).mkdir()
        for key, mesh in anatomy.meshes.items():
            write_ply(tmp / MESH_DIR / f"{key}.ply", mesh.vertices, mesh.faces)
        doc = {
            "format": FORMAT,
            "version": VERSION,
            # full-precision copy: the NIfTI header stores the affine as float32
            "affine": np.asarray(anatomy.affine, dtype=float).tolist(),
            "labels": [e.to_json() for e in anatomy.label_table],
            "nostrils": {side: n.to_json() for side, n in anatomy.nostrils.items()},
            "source": _json_safe(anatomy.source),
        }
        (tmp / JSON_FILE).write_text(json.dumps(doc, indent=1))
        os.chmod(tmp, 0o755)  # mkdtemp makes it private
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise EndoNavError(f"cannot write head directory {out}: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def load_head(head_dir: str | Path) -> Anatomy:
    """Read a saved head directory (see module docstring).

    Meshes are read without processing so vertices and faces come back
    exactly as saved; a structure whose mesh file is missing is re-meshed
    from the label volume.

    Raises
    ------
    EndoNavError
        Missing directory or files, truncated/corrupt files, a label table
        naming ids not in the volume, a non-integer or non-3-D volume.
    """
    import nibabel as nib
    import nibabel.filebasedimages

    d = Path(head_dir)
    if not d.is_dir():
        raise EndoNavError(f"head directory {d} not found")
    jpath, lpath = d / JSON_FILE, d / LABELS_FILE
    for p in (jpath, lpath):
        if not p.is_file():
            raise EndoNavError(f"{d} is not a saved head directory: {p.name} is missing")
    try:
        doc = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise EndoNavError(f"{jpath} is truncated or not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("labels"), list):
        raise EndoNavError(f"{jpath} has no 'labels' list; expected a saved endonav head")
    table = tuple(LabelEntry.from_json(e) for e in doc["labels"])
    nostrils = {side: Nostril.from_json(side, n) for side, n in (doc.get("nostrils") or {}).items()}
    for side in nostrils:
        if side not in ("left", "right"):
            raise EndoNavError(f"{jpath}: nostril side {side!r} is not 'left' or 'right'")
    try:
        img = nib.load(str(lpath))
        labels = np.asanyarray(img.dataobj)
    except (OSError, EOFError, ValueError, zlib.error, nibabel.filebasedimages.ImageFileError) as exc:
        raise EndoNavError(f"cannot read {lpath}: file is truncated or corrupt ({exc})") from None
    if labels.ndim != 3 or labels.dtype.kind not in "iu":
        raise EndoNavError(f"{lpath} is not a 3-D integer volume: shape {labels.shape}, dtype {labels.dtype}")
    labels = labels.astype(np.int16, copy=False)
    affine = np.asarray(img.affine, dtype=float)
    if "affine" in doc:
        exact = np.asarray(doc["affine"], dtype=float).reshape(4, 4)
        if np.allclose(exact, affine, rtol=1e-5, atol=1e-3):
            affine = exact
    counts = np.bincount(labels.ravel().clip(0))
    absent = [e for e in table if e.id >= len(counts) or counts[e.id] == 0]
    if absent:
        raise EndoNavError(
            f"{jpath} names label ids not in {LABELS_FILE} (empty labels): "
            + ", ".join(f"{e.id} ({e.key})" for e in absent)
        )
    meshes: dict[str, trimesh.Trimesh] = {}
    need = []
    for e in table:
        mpath = d / MESH_DIR / f"{e.key}.ply"
        if not mpath.is_file():
            need.append(e)
            continue
        m = _read_ply(mpath)
        if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
            raise EndoNavError(f"mesh {mpath} is empty")
        meshes[e.key] = m
    # meshes saved for keys outside the label table (derived surfaces) come back too
    extra = sorted(p for p in (d / MESH_DIR).glob("*.ply") if p.stem not in meshes) if (d / MESH_DIR).is_dir() else []
    for mpath in extra:
        meshes[mpath.stem] = _read_ply(mpath)
    if need:
        from endonav.anatomy.meshing import label_meshes

        meshes.update(label_meshes(labels, affine, need))
    source = doc.get("source") or {}
    return Anatomy(labels, affine, table, nostrils, meshes, source)
