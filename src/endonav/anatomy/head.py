"""``--head HEAD``: turn a head specification into an :class:`~endonav.anatomy.model.Anatomy`.

HEAD is one of

* ``demo`` — the built-in phantom, seed 0;
* ``phantom:SEED`` — the phantom with another seed (integer >= 0);
* a saved head directory (has ``anatomy.json``, see :mod:`endonav.anatomy.headdir`);
* a directory of STL/PLY/OBJ structure meshes (:mod:`endonav.anatomy.loaders_mesh`);
* a label volume ``.nii``, ``.nii.gz``, ``.nrrd`` or ``.nhdr``
  (:mod:`endonav.anatomy.loaders_volume`), with an optional label map.

Phantom heads are cached on disk (``~/.cache/endonav/heads/phantom-<seed>-<hash>``,
or ``$ENDONAV_CACHE_DIR``), keyed by a hash of the anatomy source code and the
package version, so repeated CLI calls load in well under a second instead of
regenerating. ``ENDONAV_NO_CACHE=1`` turns the cache off. A cached head is the
saved form of exactly what :func:`endonav.anatomy.phantom.generate_phantom`
returns (saving round-trips exactly).

Within one process, asking again for a cached phantom whose files have not changed
gives the same :class:`Anatomy` object (the last :data:`LOADED_HEADS` are kept), with
what was computed on it: its SDF, tissue fields and each scope's free space, which a
side's preparation takes seconds to build. The web viewer, a script examining one head
with several scopes, and the test suite ask for the demo head many times.
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from pathlib import Path

from endonav.anatomy.model import Anatomy
from endonav.errors import EndoNavError

HEAD_HELP = (
    "demo, phantom:SEED, a saved head directory, a mesh directory, "
    "or a label volume (.nii, .nii.gz, .nrrd, .nhdr)"
)


def cache_dir() -> Path:
    """Where phantom heads are cached."""
    env = os.environ.get("ENDONAV_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "endonav" / "heads"


def phantom_code_hash() -> str:
    """Short hash of the anatomy package's source and the endonav version (cache key)."""
    from endonav import __version__

    h = hashlib.sha256(__version__.encode())
    for p in sorted(Path(__file__).parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


#: How many loaded phantom heads a process keeps (each a few hundred MB with its fields).
LOADED_HEADS = 4
_loaded: OrderedDict = OrderedDict()


def _entry_key(path: Path) -> tuple | None:
    """A cache entry as its files are now (name, size, modification time): a rewritten or damaged entry is
    another key. None when the entry cannot be read."""
    try:
        files = sorted(p for p in path.rglob("*") if p.is_file())
        return (str(path),) + tuple((str(p.relative_to(path)), st.st_size, st.st_mtime_ns)
                                    for p in files for st in (p.stat(),))
    except OSError:
        return None


def _remember(key: tuple | None, anatomy: Anatomy) -> None:
    if key is not None:
        _loaded[key] = anatomy
        _loaded.move_to_end(key)
        while len(_loaded) > LOADED_HEADS:
            _loaded.popitem(last=False)


def parse_phantom_seed(spec: str) -> int | None:
    """Seed of ``demo`` (0) or ``phantom:SEED``; None when ``spec`` names no phantom."""
    s = spec.strip()
    if s.lower() == "demo":
        return 0
    if not s.lower().startswith("phantom:"):
        return None
    tail = s.split(":", 1)[1]
    try:
        seed = int(tail)
    except ValueError:
        raise EndoNavError(f"bad --head {spec!r}: phantom seed {tail!r} is not an integer (e.g. phantom:3)") from None
    if seed < 0:
        raise EndoNavError(f"bad --head {spec!r}: phantom seed must be >= 0")
    return seed


def _prune_stale(entry: Path) -> None:
    """Remove cached heads of the same seed made by other versions of the code."""
    import shutil

    prefix = entry.name.rsplit("-", 1)[0] + "-"
    for p in entry.parent.glob(prefix + "*"):
        if p != entry and p.is_dir() and p.name.count("-") == entry.name.count("-"):
            shutil.rmtree(p, ignore_errors=True)


def phantom_head(seed: int, *, cache: bool = True, progress=None, congestion: float = 0.0,
                 nasal_cycle: str | None = None) -> Anatomy:
    """The seeded phantom, from the disk cache when possible.

    Parameters
    ----------
    seed : int
    cache : bool
        Use (read and fill) the disk cache; ``ENDONAV_NO_CACHE=1`` also disables it.
    progress : callable, optional
        ``progress(message)`` before generating.
    congestion, nasal_cycle
        See :func:`endonav.anatomy.phantom.generate_phantom` (default: decongested).
    """
    from endonav.anatomy.headdir import is_head_dir, load_head, save_head
    from endonav.anatomy.layers import check_congestion, congestion_by_side

    levels = congestion_by_side(check_congestion(congestion), nasal_cycle)
    state = "" if not any(levels.values()) else f"-c{levels['left']:g}-{levels['right']:g}"
    use_cache = cache and os.environ.get("ENDONAV_NO_CACHE", "") in ("", "0")
    path = cache_dir() / f"phantom-{seed}{state}-{phantom_code_hash()}" if use_cache else None
    if path is not None and is_head_dir(path):
        key = _entry_key(path)
        if key in _loaded:
            _loaded.move_to_end(key)
            return _loaded[key]
        try:
            anatomy = load_head(path)
            _remember(key, anatomy)
            return anatomy
        except EndoNavError:
            pass  # a damaged cache entry is regenerated below
    try:
        from endonav.anatomy.phantom import generate_phantom
    except ImportError as exc:
        raise EndoNavError(f"the built-in phantom is not available in this installation ({exc})") from None
    if progress:
        progress(f"generating phantom head (seed {seed})")
    anatomy = generate_phantom(seed, congestion=congestion, nasal_cycle=nasal_cycle)
    if path is not None:
        try:
            if path.exists() and not is_head_dir(path):
                import shutil

                shutil.rmtree(path, ignore_errors=True)  # a damaged entry of our own cache
            save_head(anatomy, path)
            _prune_stale(path)
            _remember(_entry_key(path), anatomy)
        except (EndoNavError, OSError):
            pass  # the cache is an optimisation only (read-only home, concurrent writer)
    return anatomy


def resolve_head(spec: str | Path, labelmap: str | Path | None = None, *, cache: bool = True,
                 voxel_mm: float = 0.5, progress=None) -> Anatomy:
    """Resolve a ``--head`` specification.

    Parameters
    ----------
    spec : str or Path
        ``demo``, ``phantom:SEED``, a saved head directory (or its ``anatomy.json``),
        a mesh directory, or a label volume.
    labelmap : str or Path, optional
        For a label volume: a JSON label map, ``"nasalseg"`` or ``"totalseg"``
        (see :func:`endonav.anatomy.loaders_volume.load_label_volume` for the default).
    cache : bool
        Use the phantom disk cache.
    voxel_mm : float
        Grid spacing when voxelizing a mesh directory.
    progress : callable, optional
        ``progress(message)`` before slow steps.

    Raises
    ------
    EndoNavError
        Bad spec, missing path, or any loader error.
    """
    from endonav.anatomy.headdir import JSON_FILE, load_head
    from endonav.anatomy.loaders_mesh import is_mesh_dir, load_mesh_dir
    from endonav.anatomy.loaders_volume import is_volume_path
    from endonav.anatomy.segmentation import load_segmentation

    if isinstance(spec, str):
        if not spec.strip():
            raise EndoNavError(f"--head is empty; expected {HEAD_HELP}")
        seed = parse_phantom_seed(spec)
        if seed is not None:
            if labelmap is not None:
                raise EndoNavError("--labelmap applies to a label volume, not to a phantom head")
            return phantom_head(seed, cache=cache, progress=progress)
    path = Path(spec).expanduser()
    if not path.exists():
        raise EndoNavError(f"bad --head {str(spec)!r}: no such file or directory; expected {HEAD_HELP}")
    if path.is_file() and path.name == JSON_FILE:
        path = path.parent
    if path.is_dir():
        if labelmap is not None:
            raise EndoNavError("--labelmap applies to a label volume, not to a directory")
        if (path / JSON_FILE).is_file():  # meant as a saved head: load_head says what is wrong with it
            return load_head(path)
        if is_mesh_dir(path):
            return load_mesh_dir(path, voxel_mm=voxel_mm, progress=progress)
        if (path / "labels.nii.gz").exists():
            raise EndoNavError(f"{path} is not a saved head directory: anatomy.json is missing")
        raise EndoNavError(f"bad --head {str(spec)!r}: the directory has no anatomy.json and no STL/PLY/OBJ meshes")
    if is_volume_path(path):
        return load_segmentation(path, labelmap, progress=progress)
    raise EndoNavError(f"bad --head {str(spec)!r}: not a known kind of head; expected {HEAD_HELP}")
