"""CLI commands of the anatomy stage: ``phantom``, ``info``, ``measure``, ``render-anatomy``, ``load``.

Every command that takes anatomy accepts ``--head HEAD`` (see
:func:`endonav.anatomy.head.resolve_head`) and ``--labelmap MAP`` for a
label-volume head. Warnings about the anatomy (missing structures, ids
re-assigned by geometry) go to stderr as ``warning: ...`` lines.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from endonav.anatomy.ontology import check_side
from endonav.errors import EndoNavError

HEAD_OPTION_HELP = (
    "Anatomy: demo, phantom:SEED, a saved head directory, a mesh directory, or a label volume "
    "(.nii/.nii.gz/.nrrd/.nhdr)."
)
LABELMAP_OPTION_HELP = ("Label map of a label-volume head: a JSON file, 'nasalseg', 'totalseg' or 'airway' "
                        "(one airway label; a volume with a single label is taken as one).")


@contextmanager
def working(message: str):
    """A rich spinner on stderr; yields ``progress(msg)`` to update it."""
    from rich.console import Console

    console = Console(stderr=True)
    with console.status(message) as status:
        yield lambda msg: status.update(msg)


def print_warnings(anatomy) -> None:
    """The anatomy's warnings (``source["warnings"]``) as ``warning:`` lines on stderr."""
    for w in anatomy.source.get("warnings", []) or []:
        print(f"warning: {w}", file=sys.stderr)


def load_head_for_cli(head: str, labelmap: Optional[str] = None):
    """Resolve ``--head`` with a spinner and print its warnings."""
    from endonav.anatomy.head import resolve_head

    with working(f"loading head {head}") as progress:
        anatomy = resolve_head(head, labelmap, progress=progress)
    print_warnings(anatomy)
    return anatomy


def structure_rows(anatomy) -> list[dict]:
    """Per-structure summary: id, key, kind, voxels, surface area and bounding box (mm).

    Returns
    -------
    list of dict
        ``{"id", "key", "kind", "voxels", "volume_mm3", "surface_mm2", "bbox_min_mm", "bbox_max_mm"}``.
    """
    from scipy import ndimage

    counts = np.bincount(anatomy.labels.ravel().clip(0))
    voxel_mm3 = float(abs(np.linalg.det(anatomy.affine[:3, :3])))
    boxes = ndimage.find_objects(anatomy.labels)  # ids <= 0 have no box
    rows = []
    for e in anatomy.label_table:
        n = int(counts[e.id]) if e.id < len(counts) else 0
        mesh = anatomy.meshes.get(e.key)
        if mesh is not None:
            lo, hi = mesh.bounds
        elif e.id <= len(boxes) and boxes[e.id - 1] is not None:
            sl = boxes[e.id - 1]
            ijk = np.array(np.meshgrid(*[[s.start - 0.5, s.stop - 0.5] for s in sl], indexing="ij")).reshape(3, -1).T
            w = anatomy.voxel_to_world(ijk)
            lo, hi = w.min(0), w.max(0)
        else:
            lo = hi = np.full(3, np.nan)
        rows.append({
            "id": e.id, "key": e.key, "kind": e.kind, "voxels": n,
            "volume_mm3": round(n * voxel_mm3, 1),
            "surface_mm2": round(float(mesh.area), 1) if mesh is not None else None,
            "bbox_min_mm": [round(float(v), 1) for v in lo],
            "bbox_max_mm": [round(float(v), 1) for v in hi],
        })
    return rows


def nostril_rows(anatomy) -> dict[str, dict]:
    """Per nostril: centre, outward normal, width × height in its plane and area (mm, mm²)."""
    out = {}
    for side, n in sorted(anatomy.nostrils.items()):
        u, v = n.plane_basis()
        rel = n.outline_mm - n.center_mm
        q = np.stack([rel @ u, rel @ v], 1)
        x, y = q[:, 0], q[:, 1]
        area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)))
        ext = q.max(0) - q.min(0)
        out[side] = {
            "center_mm": [round(float(c), 2) for c in n.center_mm],
            "normal": [round(float(c), 3) for c in n.normal],
            "size_mm": [round(float(max(ext)), 1), round(float(min(ext)), 1)],
            "area_mm2": round(area, 1),
        }
    return out


def head_summary(anatomy, head: str) -> dict:
    """Everything ``endonav info`` shows, as JSON-serializable data."""
    return {
        "head": head,
        "shape": [int(s) for s in anatomy.labels.shape],
        "spacing_mm": [round(float(s), 4) for s in anatomy.spacing_mm],
        "bounds_mm": [[round(float(v), 1) for v in r] for r in anatomy.bounds_mm()],
        "structures": structure_rows(anatomy),
        "nostrils": nostril_rows(anatomy),
        "missing": list(anatomy.source.get("missing", [])),
        "source": {k: v for k, v in anatomy.source.items() if k not in ("warnings", "input_label_table")},
    }


def _fmt3(v) -> str:
    return "(" + ", ".join(f"{x:.1f}" for x in v) + ")"


def print_summary(summary: dict, *, title: str) -> None:
    """Rich tables of a head summary on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 112))  # pipes default to 80 columns
    shape = "×".join(map(str, summary["shape"]))
    spacing = "×".join(f"{s:g}" for s in summary["spacing_mm"])
    t = Table(title=f"{title}: {shape} voxels of {spacing} mm")
    for col, just in (("id", "right"), ("structure", "left"), ("kind", "left"), ("voxels", "right"),
                      ("surface mm²", "right"), ("x range mm", "right"), ("y range mm", "right"),
                      ("z range mm", "right")):
        t.add_column(col, justify=just, no_wrap=True)
    for r in summary["structures"]:
        ranges = [f"{a:.1f} … {b:.1f}" for a, b in zip(r["bbox_min_mm"], r["bbox_max_mm"])]
        t.add_row(str(r["id"]), r["key"], r["kind"], f"{r['voxels']:,}",
                  "-" if r["surface_mm2"] is None else f"{r['surface_mm2']:,.0f}", *ranges)
    console.print(t)
    n = Table(title="nostrils")
    for col in ("side", "centre (mm)", "outward normal", "size (mm)", "area mm²"):
        n.add_column(col)
    for side, r in summary["nostrils"].items():
        n.add_row(side, _fmt3(r["center_mm"]), "(" + ", ".join(f"{x:.2f}" for x in r["normal"]) + ")",
                  f"{r['size_mm'][0]:.1f} × {r['size_mm'][1]:.1f}", f"{r['area_mm2']:.0f}")
    console.print(n)
    src = summary["source"]
    what = [f"{k} {src[k]}" for k in ("kind", "type", "seed", "path", "labelmap", "units") if k in src]
    if what:
        console.print("source: " + ", ".join(what))
    if summary["missing"]:
        console.print("missing structures: " + ", ".join(summary["missing"]))


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

    @app.command("phantom")
    def phantom_cmd(
        seed: int = typer.Option(0, "--seed", help="Phantom seed (0 is the demo head)."),
        out: Path = typer.Option(..., "--out", help="Directory to write the saved head to."),
        congestion: float = typer.Option(0.0, "--congestion", help="Mucosa from 0 (decongested, as before "
                                         "endoscopy) to 1 (resting): turbinates and septum swell."),
        nasal_cycle: Optional[str] = typer.Option(None, "--nasal-cycle", help="left|right: that side fully "
                                                  "congested, the other at --congestion."),
    ) -> None:
        """Generate the seeded sinonasal phantom and write it as a saved head directory."""
        from endonav.anatomy.head import phantom_head
        from endonav.anatomy.headdir import check_head_out, save_head
        from endonav.anatomy.layers import check_congestion, congestion_by_side

        if seed < 0:
            raise EndoNavError(f"--seed must be >= 0, got {seed}")
        congestion_by_side(check_congestion(congestion), nasal_cycle)  # bad values before any work
        check_head_out(out, "--out")  # before generating: a folder that is not a head is refused
        with working(f"generating phantom seed {seed}") as progress:
            anatomy = phantom_head(seed, progress=progress, congestion=congestion, nasal_cycle=nasal_cycle)
            progress(f"writing {out}")
            save_head(anatomy, out)
        summary = head_summary(anatomy, f"phantom:{seed}")
        print_summary(summary, title=f"phantom seed {seed} -> {out}")
        dims = _dimensions(anatomy)
        if dims:
            from rich.console import Console
            from rich.table import Table

            t = Table(title="measured dimensions")
            t.add_column("dimension")
            sides = list(dims)
            for side in sides:
                t.add_column(side, justify="right")
            for key in dims[sides[0]]:
                vals = [dims[s].get(key) for s in sides]
                t.add_row(key, *[f"{v:.1f}" if isinstance(v, float) else str(v) for v in vals])
            Console(width=max(Console().width, 112)).print(t)

    @app.command("info")
    def info_cmd(
        head: str = typer.Option("demo", "--head", help=HEAD_OPTION_HELP),
        labelmap: Optional[str] = typer.Option(None, "--labelmap", help=LABELMAP_OPTION_HELP),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of tables."),
    ) -> None:
        """Per structure: label id, kind, voxels, surface area and bounding box; plus the nostrils."""
        anatomy = load_head_for_cli(head, labelmap)
        summary = head_summary(anatomy, head)
        if as_json:
            print(json.dumps(summary, indent=1))
        else:
            print_summary(summary, title=head)

    @app.command("measure")
    def measure_cmd(
        head: str = typer.Option("demo", "--head", help=HEAD_OPTION_HELP),
        labelmap: Optional[str] = typer.Option(None, "--labelmap", help=LABELMAP_OPTION_HELP),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Airway lumen per side, nostril to choana: volume, wall area, cross-sections, valve, widths, scope fit."""
        from endonav.anatomy.lumen import lumen_table_rows, measure_lumen

        anatomy = load_head_for_cli(head, labelmap)
        with working("measuring the airway lumen"):
            lumen = measure_lumen(anatomy)
        if as_json:
            print(json.dumps({"head": head, **lumen.to_json()}, indent=1))
            return
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"{head}: airway lumen, nostril to choana")
        for col, just in (("figure", "left"), *[(s, "right") for s in lumen.sides], ("reference", "right"),
                          ("range", "left")):
            t.add_column(col, justify=just, no_wrap=True)
        for row in lumen_table_rows(lumen.sides):
            t.add_row(*row, style="red" if row[-1] not in ("", "in") else None)
        Console(width=max(Console().width, 112)).print(t)

    @app.command("render-anatomy")
    def render_cmd(
        head: str = typer.Option("demo", "--head", help=HEAD_OPTION_HELP),
        out: Path = typer.Option(..., "--out", help="PNG file to write."),
        side: str = typer.Option("left", "--side", help="Cavity shown in the sagittal cut-away: left or right."),
        labelmap: Optional[str] = typer.Option(None, "--labelmap", help=LABELMAP_OPTION_HELP),
    ) -> None:
        """Draw the anatomy (sagittal cut-away of one cavity, coronal slice through both) to a PNG."""
        from endonav.outputs import check_output_file

        check_side(side, "--side")
        check_output_file(out, "--out", (".png",))
        try:
            from endonav.anatomy.render import render_anatomy
        except ImportError as exc:
            raise EndoNavError(f"anatomy rendering is not available in this installation ({exc})") from None
        anatomy = load_head_for_cli(head, labelmap)
        out.parent.mkdir(parents=True, exist_ok=True)
        with working(f"rendering {out}"):
            render_anatomy(anatomy, out, side=side)
        print(f"wrote {out}")

    @app.command("load")
    def load_cmd(
        labels: Optional[Path] = typer.Option(None, "--labels", help="Label volume (.nii/.nii.gz/.nrrd/.nhdr), "
                                              "3D Slicer .seg.nrrd, or mesh directory."),
        labelmap: Optional[str] = typer.Option(None, "--labelmap", help=LABELMAP_OPTION_HELP),
        out: Path = typer.Option(..., "--out", help="Directory to write the saved head to."),
        voxel_mm: float = typer.Option(0.5, "--voxel-mm", help="Grid spacing for a mesh directory."),
        units: Optional[str] = typer.Option(None, "--units", help="Units of a mesh directory (default: detect) or of "
                                            "a label volume's voxel sizes (default: mm): m, cm or mm."),
        ct: Optional[Path] = typer.Option(None, "--ct", help="CT volume (.nii/.nii.gz/.nrrd/.nhdr) or a folder "
                                          "holding a DICOM series (instead of --labels)."),
        air_hu: Optional[float] = typer.Option(None, "--air-hu", help="CT: air below this, HU (default -460)."),
        bone_hu: Optional[float] = typer.Option(None, "--bone-hu", help="CT: bone at or above this, HU (default 200)."),
        series: Optional[str] = typer.Option(None, "--series", help="CT: SeriesInstanceUID or SeriesNumber of the "
                                             "DICOM series to read from a folder holding several."),
        scan_congestion: float = typer.Option(0.0, "--scan-congestion", help="Congestion of the mucosa in the scan, "
                                              "0 (taken decongested) to 1 (at rest, no decongestant): the head is "
                                              "saved decongested, turbinate and septal mucosa shrunk back."),
    ) -> None:
        """Convert a user segmentation (label volume, Slicer segmentation, mesh directory) or a CT into a saved head."""
        from endonav.anatomy.headdir import check_head_out, is_head_dir
        from endonav.anatomy.layers import check_congestion
        from endonav.anatomy.loaders_mesh import load_mesh_dir
        from endonav.anatomy.segmentation import load_segmentation

        scan_congestion = check_congestion(scan_congestion, "--scan-congestion")  # before any work
        if ct is not None or labels is None:
            return _load_ct_cmd(labels, ct, out, labelmap=labelmap, air_hu=air_hu, bone_hu=bone_hu, series=series,
                                units=units, scan_congestion=scan_congestion)
        if air_hu is not None or bone_hu is not None or series is not None:
            raise EndoNavError("--air-hu, --bone-hu and --series apply to --ct, not to --labels")
        if not labels.exists():
            raise EndoNavError(f"--labels {labels} not found")
        if voxel_mm <= 0:
            raise EndoNavError(f"--voxel-mm must be > 0, got {voxel_mm}")
        check_head_out(out, "--out")  # before the loading and meshing
        with working(f"loading {labels}") as progress:
            if labels.is_dir():
                if is_head_dir(labels):
                    raise EndoNavError(f"{labels} is already a saved head directory")
                if labelmap is not None:
                    raise EndoNavError("--labelmap applies to a label volume, not to a mesh directory")
                anatomy = load_mesh_dir(labels, voxel_mm=voxel_mm, units=units, progress=progress)
            else:
                anatomy = load_segmentation(labels, labelmap, progress=progress, units=units)
            anatomy, report = _save_loaded(anatomy, scan_congestion, out, progress)
        _print_loaded(anatomy, labels, out, report)


def _save_loaded(anatomy, scan_congestion: float, out: Path, progress):
    """Decongest a loaded head from the scan's level and write it to ``out``; returns (head, report).

    At level 0 (the scan taken decongested, as before the option) the head is written unchanged and the
    report is None; else see :func:`endonav.anatomy.layers.decongest_anatomy`.
    """
    from endonav.anatomy.headdir import save_head

    report = None
    if scan_congestion > 0:
        from endonav.anatomy.layers import decongest_anatomy

        progress(f"decongesting the scan's mucosa from congestion {scan_congestion:g}")
        anatomy, report = decongest_anatomy(anatomy, scan_congestion)
    progress(f"writing {out}")
    save_head(anatomy, out)
    return anatomy, report


def _print_loaded(anatomy, source: Path, out: Path, report) -> None:
    """A written head's warnings and summary, and the per-side lines of its decongestion, if any
    (:meth:`~endonav.anatomy.layers.Decongestion.summary`)."""
    print_warnings(anatomy)
    print_summary(head_summary(anatomy, str(source)), title=f"{source} -> {out}")
    if report is None:
        return
    print("decongested (--scan-congestion, recorded in anatomy.json source.decongestion):")
    for line in report.summary():
        print("  " + line)


def _load_ct_cmd(labels, ct, out: Path, *, labelmap, air_hu, bone_hu, series, units=None,
                 scan_congestion: float = 0.0) -> None:
    """``endonav load --ct CT --out D``: the CT's airway and bone (:func:`endonav.anatomy.ct.load_ct`) to a saved head."""
    from endonav.anatomy.ct import AIR_HU, BONE_HU, load_ct
    from endonav.anatomy.headdir import check_head_out

    if labels is not None:
        raise EndoNavError("--labels and --ct are mutually exclusive: give a segmentation or a CT, not both")
    if ct is None:
        raise EndoNavError("give --labels (a segmentation or mesh directory) or --ct (a CT volume or DICOM folder)")
    if labelmap is not None:
        raise EndoNavError("--labelmap applies to --labels; a CT is segmented by its Hounsfield units")
    if units is not None:
        raise EndoNavError("--units applies to --labels; a CT's voxel sizes are read in mm from its header")
    if not ct.exists():
        raise EndoNavError(f"--ct {ct} not found")
    check_head_out(out, "--out")  # before any reading: nothing is written until the head is complete
    with working(f"loading CT {ct}") as progress:
        anatomy = load_ct(ct, air_hu=AIR_HU if air_hu is None else air_hu,
                          bone_hu=BONE_HU if bone_hu is None else bone_hu, series=series, progress=progress)
        anatomy, report = _save_loaded(anatomy, scan_congestion, out, progress)
    _print_loaded(anatomy, ct, out, report)


def _dimensions(anatomy) -> dict:
    """Measured dimensions per side from the phantom's measurement module, when available."""
    try:
        from endonav.anatomy.measure import measure_dimensions
    except ImportError:
        return {}
    out = {}
    for side in ("left", "right"):
        try:
            d = measure_dimensions(anatomy, side)
        except EndoNavError:
            continue
        d = d.to_json() if hasattr(d, "to_json") else d
        if not isinstance(d, dict):
            continue
        flat = {}
        for k, v in d.items():  # one level of nesting, scalars only (no per-slice lists)
            if isinstance(v, dict):
                flat.update({f"{k}.{kk}": vv for kk, vv in v.items() if isinstance(vv, (int, float, str))})
            elif isinstance(v, (int, float, str)) and k != "side":
                flat[k] = v
        out[side] = flat
    return out
