"""``--heads SPEC``: the heads of a cohort study.

SPEC is one of

* ``phantom:SEEDS`` — seeded phantoms; SEEDS is a comma-separated list of seeds
  and inclusive ranges: ``phantom:0-99``, ``phantom:1,4,7-9`` (a seed named twice
  is examined once);
* a folder of heads — every saved head directory (with ``anatomy.json``), STL/PLY/OBJ
  mesh directory and label volume (``.nii``, ``.nii.gz``, ``.nrrd``, ``.nhdr``)
  directly inside it, in name order (a folder that is itself a saved head is one head);
* a CSV manifest (``.csv``) with a ``head`` column and, optionally, ``labelmap``
  and ``sides`` (``left``, ``right`` or ``left,right``; also ``left;right`` or
  ``left right``; empty: the study's ``--sides``). A relative path is relative to
  the manifest's folder; ``phantom:SEED`` and ``demo`` are allowed too.

Everything is checked here, before any work: a malformed SPEC, an empty
folder or manifest, and a manifest row naming a head that does not exist are
one-line :class:`~endonav.errors.EndoNavError`\\ s.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

from endonav.errors import EndoNavError

__all__ = ["HeadEntry", "parse_heads", "parse_seeds", "parse_sides", "safe_name"]

SPEC_HELP = ("phantom:SEEDS (e.g. phantom:0-99 or phantom:1,4,7-9), a folder of head folders, "
             "or a CSV manifest (columns head, optional labelmap, optional sides)")

MAX_SEEDS = 100_000
"""Most phantoms one SPEC may name (a typo such as ``phantom:0-99999999`` is refused, not queued)."""

MANIFEST_COLUMNS = ("head", "labelmap", "sides")


@dataclass(frozen=True)
class HeadEntry:
    """One head of a study.

    Attributes
    ----------
    head : str
        What :func:`endonav.anatomy.head.resolve_head` is given (``phantom:7`` or an absolute path);
        also the head's name in ``exam.json`` and the table.
    name : str
        Its folder name under ``DIR/heads/`` (unique within the study, safe on any file system).
    labelmap : str or None
        For a label volume.
    sides : tuple of str or None
        The nostrils to examine (None: the study's ``--sides``).
    """

    head: str
    name: str
    labelmap: str | None = None
    sides: tuple[str, ...] | None = None


def parse_sides(text: str, where: str = "--sides") -> tuple[str, ...]:
    """``"left,right"`` (or ``;``/space separated) → ``("left", "right")``.

    Raises
    ------
    EndoNavError
        Empty, an unknown side, or a side named twice.
    """
    sides = tuple(s for s in re.split(r"[,;\s]+", str(text).strip().lower()) if s)
    bad = [s for s in sides if s not in ("left", "right")]
    if not sides or bad or len(set(sides)) != len(sides):
        raise EndoNavError(f"{where} {text!r}: expected left, right or left,right")
    return sides


def parse_seeds(text: str, spec: str) -> list[int]:
    """``"1,4,7-9"`` → ``[1, 4, 7, 8, 9]`` (in order, each once).

    Raises
    ------
    EndoNavError
        Empty, not whole numbers, a range that runs backwards, or more than :data:`MAX_SEEDS` seeds.
    """
    def bad(why: str) -> EndoNavError:
        return EndoNavError(f"--heads {spec!r}: {why}; expected {SPEC_HELP}")

    if not text.strip():
        raise bad("no seeds after 'phantom:'")
    seeds: dict[int, None] = {}
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not m:
            raise bad(f"{part!r} is not a seed (a whole number >= 0) or a range of seeds (A-B)" if part
                      else "an empty item in the list of seeds")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise bad(f"the range {part!r} runs backwards (write {hi}-{lo})")
        if hi - lo + 1 + len(seeds) > MAX_SEEDS:
            raise bad(f"more than {MAX_SEEDS} seeds")
        for s in range(lo, hi + 1):
            seeds[s] = None
    return list(seeds)


def safe_name(text: str) -> str:
    """A folder name for a head: ``phantom:7`` → ``phantom-7``; anything but letters, digits, ``._-`` → ``-``."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-.")
    return name or "head"


def _unique(entries: list[tuple[str, str, str | None, tuple[str, ...] | None]]) -> list[HeadEntry]:
    """HeadEntry per (head, base name, labelmap, sides); a repeated base name gets ``-2``, ``-3``, ..."""
    used: set[str] = set()
    out = []
    for head, base, labelmap, sides in entries:
        name, k = base, 1
        while name.lower() in used:
            k += 1
            name = f"{base}-{k}"
        used.add(name.lower())
        out.append(HeadEntry(head, name, labelmap, sides))
    return out


def _is_head(path: Path) -> bool:
    from endonav.anatomy.headdir import JSON_FILE
    from endonav.anatomy.loaders_mesh import is_mesh_dir
    from endonav.anatomy.loaders_volume import is_volume_path

    if path.name.startswith("."):
        return False
    if path.is_dir():
        return (path / JSON_FILE).is_file() or is_mesh_dir(path)
    return path.is_file() and is_volume_path(path)


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".nii.gz", ".nii", ".nrrd", ".nhdr"):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return name


def _folder(path: Path, spec: str) -> list[HeadEntry]:
    from endonav.anatomy.headdir import JSON_FILE

    if (path / JSON_FILE).is_file():  # a saved head itself: a study of one
        return _unique([(str(path.resolve()), safe_name(path.resolve().name), None, None)])
    try:
        found = sorted((p for p in path.iterdir() if _is_head(p)), key=lambda p: p.name)
    except OSError as exc:
        raise EndoNavError(f"--heads {spec!r}: cannot list the folder ({exc.strerror or exc})") from None
    if not found:
        raise EndoNavError(f"--heads {spec!r}: the folder holds no heads (saved head folders with anatomy.json, "
                           "mesh folders or label volumes)")
    return _unique([(str(p.resolve()), safe_name(_stem(p)), None, None) for p in found])


def _manifest(path: Path, spec: str) -> list[HeadEntry]:
    from endonav.anatomy.head import parse_phantom_seed

    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise EndoNavError(f"--heads {spec!r}: cannot read the manifest ({getattr(exc, 'strerror', None) or exc})") \
            from None
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise EndoNavError(f"--heads {spec!r}: the manifest is empty; expected a header row with a 'head' column")
    header = [c.strip().lower() for c in rows[0]]
    if "head" not in header:
        raise EndoNavError(f"--heads {spec!r}: the manifest has no 'head' column (its header is "
                           f"{','.join(rows[0])!r}); expected columns head, optional labelmap, optional sides")
    unknown = [c for c in header if c not in MANIFEST_COLUMNS]
    if unknown or len(set(header)) != len(header):
        what = f"unknown column {unknown[0]!r}" if unknown else "a column named twice"
        raise EndoNavError(f"--heads {spec!r}: the manifest has {what}; expected columns head, optional labelmap, "
                           "optional sides")
    if len(rows) == 1:
        raise EndoNavError(f"--heads {spec!r}: the manifest lists no heads (only its header row)")
    base = path.parent
    entries, seen = [], {}
    for n, raw in enumerate(rows[1:], start=2):
        where = f"--heads {spec!r}: row {n}"
        if len(raw) > len(header):
            raise EndoNavError(f"{where} has {len(raw)} fields but the header has {len(header)} "
                               "(quote a value with a comma, e.g. \"left,right\")")
        row = {k: (raw[i].strip() if i < len(raw) else "") for i, k in enumerate(header)}
        head = row["head"]
        if not head:
            raise EndoNavError(f"{where}: the head is empty")
        labelmap = row.get("labelmap") or None
        sides = parse_sides(row["sides"], f"{where}: sides") if row.get("sides") else None
        try:
            seed = parse_phantom_seed(head)
        except EndoNavError as exc:
            raise EndoNavError(f"{where}: {exc}") from None
        if seed is not None:
            if labelmap is not None:
                raise EndoNavError(f"{where}: a labelmap applies to a label volume, not to phantom head {head!r}")
            key, base_name = f"phantom:{seed}", f"phantom-{seed}"
        else:
            p = Path(head).expanduser()
            p = p if p.is_absolute() else base / p
            if not p.exists():
                raise EndoNavError(f"{where}: head {head!r} does not exist ({p})")
            if p.is_file() and p.name == "anatomy.json":
                p = p.parent
            if not _is_head(p):
                raise EndoNavError(f"{where}: {head!r} is not a head (a saved head folder with anatomy.json, a mesh "
                                   "folder or a label volume)")
            if labelmap is not None and not p.is_file():
                raise EndoNavError(f"{where}: a labelmap applies to a label volume, not to the folder {head!r}")
            if labelmap is not None and labelmap.lower() not in ("nasalseg", "totalseg"):
                lm = Path(labelmap).expanduser()
                lm = lm if lm.is_absolute() else base / lm
                if not lm.is_file():
                    raise EndoNavError(f"{where}: labelmap {labelmap!r} does not exist ({lm})")
                labelmap = str(lm.resolve())
            key, base_name = str(p.resolve()), safe_name(_stem(p.resolve()))
        if key in seen:
            raise EndoNavError(f"{where}: head {head!r} is listed already in row {seen[key]}")
        seen[key] = n
        entries.append((key, base_name, labelmap, sides))
    return _unique(entries)


def parse_heads(spec: str) -> list[HeadEntry]:
    """The heads a ``--heads`` SPEC names (see the module docstring), checked.

    Raises
    ------
    EndoNavError
        An empty or malformed SPEC, an empty folder or manifest, a manifest row naming
        a head that does not exist.
    """
    text = str(spec).strip()
    if not text:
        raise EndoNavError(f"--heads is empty; expected {SPEC_HELP}")
    if text.lower().startswith("phantom:"):
        seeds = parse_seeds(text.split(":", 1)[1], text)
        return [HeadEntry(f"phantom:{s}", f"phantom-{s}") for s in seeds]
    if text.lower() == "demo":
        return [HeadEntry("phantom:0", "phantom-0")]
    path = Path(text).expanduser()
    if path.is_dir():
        return _folder(path, text)
    if path.is_file() and path.suffix.lower() == ".csv":
        return _manifest(path, text)
    if path.exists():
        raise EndoNavError(f"--heads {text!r} is a file but not a CSV manifest (.csv); expected {SPEC_HELP}")
    raise EndoNavError(f"--heads {text!r}: no such folder or manifest; expected {SPEC_HELP}")
