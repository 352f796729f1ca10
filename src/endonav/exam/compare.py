"""Agreement between two examination directories of the same head (paper, Table I).

Reads each examination's ``exam.json`` and coverage maps and hands them to
:func:`endonav.evaluation.agreement.agreement`; the evaluation stage itself
knows nothing of examination directories.
"""

from __future__ import annotations

from pathlib import Path

from endonav.errors import EndoNavError

__all__ = ["compare_exams"]


def compare_exams(dir_a: Path, dir_b: Path) -> dict:
    """Agreement of examination B against reference A, per side (``{side: Agreement.to_json()}``).

    Both must be evaluated on the same surface samples (the same head and
    sampling), which is checked.
    """
    import numpy as np

    from endonav.anatomy.ontology import parse_structure_key
    from endonav.evaluation.agreement import agreement
    from endonav.exam.reporting import coverage_maps, read_exam

    ea, eb = read_exam(dir_a), read_exam(dir_b)
    ma, mb = coverage_maps(dir_a, ea), coverage_maps(dir_b, eb)
    sides = [s for s in ma if s in mb]
    if not sides:
        raise EndoNavError(f"{dir_a} and {dir_b} share no examined side with coverage maps")
    out = {}
    for side in sides:
        a, b = ma[side], mb[side]
        same = (len(a.samples) == len(b.samples) and a.samples.keys == b.samples.keys
                and np.allclose(a.samples.points_mm, b.samples.points_mm, atol=1e-4))
        if not same:
            raise EndoNavError(f"{side} side: the two examinations were evaluated on different surface samples; "
                               "expected examinations of the same head with the same sample spacing")
        ag = agreement(a.samples, a.observed, b.observed).to_json()
        ag["iou"] = {parse_structure_key(k)[0]: v for k, v in ag["iou"].items()}
        ag["recall"] = {parse_structure_key(k)[0]: v for k, v in ag["recall"].items()}
        out[side] = ag
    return out
