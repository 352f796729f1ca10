"""Rigid endoscope model and tip/camera frame conventions."""

from endonav._exports import lazy_exports

__all__ = [
    "CameraIntrinsics", "Endoscope", "ScopePose", "check_optics_deg", "optics_forward", "optics_up",
    "roll_for", "rotate_about",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.endoscope.scope": ("Endoscope", "ScopePose", "check_optics_deg"),
    "endonav.endoscope.calibration": ("CameraIntrinsics",),
    "endonav.endoscope.frames": ("optics_forward", "optics_up", "roll_for", "rotate_about"),
})
