"""Words for the scene graph: one sentence per structure, and a whole-head description.

Every qualitative word comes from the shared bucket table
(:mod:`endonav.scene.buckets`), so what the language model reads is what the
command interpreter maps back to regions.

Sentence pattern (paper's example)::

    The left middle turbinate lies considerably toward the roof and slightly
    toward the lateral wall relative to the left nasal-cavity center, faces
    the septum, and extends from slightly toward the entry side to
    considerably toward the nasopharynx.

Location axes whose bucket is ``center`` are left out, the others are named
in order of decreasing magnitude.
"""

from __future__ import annotations

from endonav.anatomy.ontology import Side, structure_info
from endonav.scene.buckets import DIRECTION_NOUNS, MAGNITUDES, bucket_of, phrase


def structure_name(structure: str, side: Side | None) -> str:
    """``"left middle turbinate"``, or ``"nasal septum"`` for a shared structure."""
    info = structure_info(structure)
    return f"{side} {info.display}" if info.sided and side else info.display


def _join(parts: list[str]) -> str:
    if len(parts) <= 1:
        return "".join(parts)
    return ", ".join(parts[:-1]) + " and " + parts[-1]


def location_phrase(location: dict[str, float]) -> str | None:
    """``"considerably toward the roof and slightly toward the lateral wall"`` (None when all central)."""
    axes = [k for k, v in location.items() if bucket_of(k, v) != "center"]
    axes.sort(key=lambda k: -abs(location[k]))
    if not axes:
        return None
    return _join([phrase(k, location[k]) for k in axes])


def span_phrase(span: tuple[float, float]) -> str:
    """``"extends from slightly toward the entry side to considerably toward the nasopharynx"``."""
    lo, hi = span
    a, b = phrase("EN", lo), phrase("EN", hi)
    if bucket_of("EN", lo) == bucket_of("EN", hi):
        return f"stays {a} along the entry–nasopharynx axis"
    return f"extends from {a} to {b}"


def structure_sentence(structure: str, side: Side | None, cavity_side: Side, location: dict[str, float],
                       facing: str, span: tuple[float, float]) -> str:
    """The paper-style sentence describing one structure in one cavity frame."""
    name = structure_name(structure, side)
    center = f"the {cavity_side} nasal-cavity center"
    where = location_phrase(location)
    lies = f"lies {where} relative to {center}" if where else f"lies near {center}"
    return f"The {name} {lies}, faces the {DIRECTION_NOUNS[facing]}, and {span_phrase(span)}."


def cavity_sentence(frame) -> str:
    """Size of one cavity's fitted ellipsoid in words and mm."""
    en, ls, rf = (2 * frame.radius_mm(k) for k in ("EN", "LS", "RF"))
    return (f"The {frame.side} nasal cavity's fitted ellipsoid spans about {en:.0f} mm from entry to nasopharynx, "
            f"{rf:.0f} mm from roof to floor and {ls:.0f} mm from the lateral wall to the septum.")


def _vocabulary() -> str:
    mags = [(name, lo, hi) for name, (lo, hi) in MAGNITUDES.items()]
    words = ", ".join(
        f"'near the center' (below {hi:.2f})" if name == "center"
        else f"'{name}' ({lo:.2f}–{hi:.2f})" if i < len(mags) - 1 else f"'{name}' ({lo:.2f} and beyond)"
        for i, (name, lo, hi) in enumerate(mags)
    )
    return (
        "Each nasal cavity has its own frame centered on the cavity: the entry–nasopharynx axis runs from the "
        "nostril (entry side) back to the nasopharynx, the lateral–septal axis from the lateral wall to the septum, "
        "and the roof–floor axis from the roof down to the floor. Positions are measured from the cavity center "
        "in units of the cavity's half-length along each axis: " + words + ". "
        "Shared structures (septum, nasopharynx) are described in each cavity."
    )


def describe_scene(graph) -> str:
    """Whole-head description, as carried in a language-model prompt.

    Parameters
    ----------
    graph : SceneGraph

    Returns
    -------
    str
        A vocabulary paragraph, then per cavity its size and one sentence per structure.
    """
    lines = ["Patient-specific nasal scene.", _vocabulary(), ""]
    for side, frame in graph.cavities.items():
        lines.append(f"{side.capitalize()} nasal cavity:")
        lines.append(cavity_sentence(frame))
        for node in graph.in_cavity(side):
            if node.structure != "nasal_cavity":  # the cavity sentence describes it
                lines.append("- " + node.text)
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
