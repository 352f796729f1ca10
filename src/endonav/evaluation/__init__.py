"""Examination evaluation: surface samples, what the camera observed, coverage, agreement, registration."""

from endonav._exports import lazy_exports

__all__ = [
    "CoverageMap", "SurfaceSamples", "import_tracked", "soft_coverage", "visibility_upper_bound",
    "wall_samples", "write_report",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.evaluation.coverage": ("CoverageMap", "soft_coverage"),
    "endonav.evaluation.samples": ("SurfaceSamples", "wall_samples"),
    "endonav.evaluation.upper_bound": ("visibility_upper_bound",),
    "endonav.evaluation.tracked": ("import_tracked",),
    "endonav.evaluation.report": ("write_report",),
})
