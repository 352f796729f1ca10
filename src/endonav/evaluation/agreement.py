"""Agreement between two examinations of the same anatomy (paper, Table I).

For each structure j, with observed sample sets A (reference, e.g. a
surgeon) and B (e.g. EndoNav):

    IoU_j = |A ∩ B| / |A ∪ B|,     Recall_j = |A ∩ B| / |A|,

reported in percent, with the macro mean and standard deviation over all
structures (and both sides).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Agreement:
    """Per-structure IoU and recall of ``candidate`` against ``reference`` (percent)."""

    iou: dict[str, float]
    recall: dict[str, float]

    @property
    def macro(self) -> dict[str, float]:
        """Macro mean and SD of IoU and recall across structures."""
        iou = np.array(list(self.iou.values()))
        rec = np.array(list(self.recall.values()))
        f = lambda a, g: float(g(a)) if len(a) else float("nan")  # noqa: E731
        return {"iou_mean": f(iou, np.mean), "iou_sd": f(iou, np.std), "recall_mean": f(rec, np.mean),
                "recall_sd": f(rec, np.std)}

    def to_json(self) -> dict:
        return {"iou": self.iou, "recall": self.recall, "macro": self.macro}


def agreement(samples, reference_observed: np.ndarray, candidate_observed: np.ndarray, keys=None) -> Agreement:
    """IoU and recall per structure between two observed-sample masks on the same samples.

    Parameters
    ----------
    samples : SurfaceSamples
    reference_observed, candidate_observed : ndarray of bool, shape (N,)

    Structures that neither examination observed are left out (IoU undefined).
    """
    ref = np.asarray(reference_observed, dtype=bool)
    cand = np.asarray(candidate_observed, dtype=bool)
    iou, recall = {}, {}
    for key in keys or samples.keys:
        idx = samples.of(key)
        a, b = ref[idx], cand[idx]
        union = np.count_nonzero(a | b)
        if union == 0:
            continue
        inter = np.count_nonzero(a & b)
        iou[key] = 100.0 * inter / union
        if a.any():
            recall[key] = 100.0 * inter / np.count_nonzero(a)
    return Agreement(iou, recall)
