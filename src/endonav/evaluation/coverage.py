"""Coverage of structures by an examination: hard, soft, and against the visibility upper bound.

``CoverageMap`` accumulates, per surface sample, whether it was observed and
the summed observation weight (the paper's heatmap). Coverage of a structure
is the percentage of its samples observed. Soft coverage is the paper's

    C_k = 100 / |X_k| · Σ_{x ∈ X_k} exp(−½ (min_{p ∈ P} ‖x − p‖ / σ)²),

with ``P`` the accumulated observed point cloud (here, the observed samples
of every structure, so neighbouring observations count too) and
σ = ``SOFT_SIGMA_MM`` = 1.5 mm by default: about the sample spacing plus the
registration error of a tracked examination.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from endonav.evaluation.samples import SurfaceSamples
from endonav.evaluation.visibility import observation_weight, observed_batch

SOFT_SIGMA_MM = 1.5


@dataclass
class CoverageMap:
    """Per-sample observation state over an examination.

    Attributes
    ----------
    samples : SurfaceSamples
    observed : ndarray of bool, shape (N,)
    weight : ndarray, shape (N,)
        Accumulated observation weight (heatmap intensity).
    n_views : int
        Number of camera poses accumulated.
    """

    samples: SurfaceSamples
    observed: np.ndarray = field(default=None)
    weight: np.ndarray = field(default=None)
    n_views: int = 0

    def __post_init__(self) -> None:
        n = len(self.samples)
        if self.observed is None:
            self.observed = np.zeros(n, dtype=bool)
        if self.weight is None:
            self.weight = np.zeros(n)

    def add_views(self, caster, world_T_cameras, intrinsics) -> None:
        """Accumulate the observations of camera poses.

        Parameters
        ----------
        caster : RayCaster
            Over the occluding surface (the airway wall).
        world_T_cameras : iterable of ndarray, shape (4, 4)
        intrinsics
            Camera intrinsics with a circular aperture.
        """
        s = self.samples
        T_all = np.asarray(list(world_T_cameras), dtype=float).reshape(-1, 4, 4)
        # Batches of poses: one ray cast each, bounded memory (batch × samples × 3 floats).
        batch = max(1, int(2_000_000 // max(len(s), 1)))
        for i in range(0, len(T_all), batch):
            obs, p_cam = observed_batch(caster, s.points_mm, s.normals, T_all[i:i + batch], intrinsics)
            self.observed |= obs.any(0)
            w, _ = observation_weight(p_cam, intrinsics)
            self.weight += np.where(obs, w, 0.0).sum(0)
            self.n_views += len(obs)

    def merged(self, other: "CoverageMap") -> "CoverageMap":
        """Union of two maps on the same samples."""
        if other.samples is not self.samples and len(other.samples) != len(self.samples):
            raise ValueError("coverage maps on different samples cannot be merged")
        return CoverageMap(self.samples, self.observed | other.observed, self.weight + other.weight,
                           self.n_views + other.n_views)

    def coverage(self, keys=None) -> dict[str, float]:
        """Percentage of each structure's samples observed."""
        out = {}
        for key in keys or self.samples.keys:
            idx = self.samples.of(key)
            if len(idx):
                out[key] = 100.0 * float(self.observed[idx].mean())
        return out

    def soft_coverage(self, keys=None, sigma_mm: float = SOFT_SIGMA_MM) -> dict[str, float]:
        """The paper's soft coverage C_k per structure (percent)."""
        return soft_coverage(self.samples, self.samples.points_mm[self.observed], keys, sigma_mm)

    def to_json(self) -> dict:
        return {"keys": list(self.samples.keys), "n_samples": len(self.samples), "n_views": self.n_views,
                "coverage": self.coverage(), "soft_coverage": self.soft_coverage()}

    def save(self, path) -> None:
        """Save samples and per-sample state (npz) for later comparison."""
        s = self.samples
        np.savez_compressed(path, points_mm=s.points_mm, normals=s.normals, structure=s.structure,
                            keys=np.array(s.keys), spacing_mm=s.spacing_mm, observed=self.observed,
                            weight=self.weight, n_views=self.n_views)

    @staticmethod
    def load(path) -> "CoverageMap":
        from endonav.errors import EndoNavError

        try:
            d = np.load(path, allow_pickle=False)
            s = SurfaceSamples(d["points_mm"], d["normals"], d["structure"], tuple(str(k) for k in d["keys"]),
                               float(d["spacing_mm"]))
            return CoverageMap(s, d["observed"].astype(bool), d["weight"], int(d["n_views"]))
        except (OSError, KeyError, ValueError) as exc:
            raise EndoNavError(f"cannot read coverage map {path}: {exc}; expected an endonav coverage .npz") from None


def soft_coverage(samples: SurfaceSamples, observed_points_mm: np.ndarray, keys=None,
                  sigma_mm: float = SOFT_SIGMA_MM) -> dict[str, float]:
    """Soft coverage C_k of each structure against an observed point cloud.

    Parameters
    ----------
    samples : SurfaceSamples
        The structure samples X_k.
    observed_points_mm : ndarray, shape (M, 3)
        The (registered) observed point cloud P.
    """
    out = {}
    keys = keys or samples.keys
    if len(observed_points_mm) == 0:
        return {k: 0.0 for k in keys if len(samples.of(k))}
    tree = cKDTree(observed_points_mm)
    for key in keys:
        idx = samples.of(key)
        if not len(idx):
            continue
        d, _ = tree.query(samples.points_mm[idx], k=1)
        out[key] = float(100.0 * np.mean(np.exp(-0.5 * (d / sigma_mm) ** 2)))
    return out
