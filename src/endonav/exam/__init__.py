"""Examination stage: the structured three-pass examination per side, run as data."""

from endonav._exports import lazy_exports

__all__ = [
    "ExamConfig", "Examination", "Protocol", "camera_frames", "load_protocol", "make_report", "read_exam",
    "run_exam",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.exam.run": ("ExamConfig", "Examination", "camera_frames", "run_exam"),
    "endonav.exam.protocol": ("Protocol", "load_protocol"),
    "endonav.exam.reporting": ("make_report", "read_exam"),
})
