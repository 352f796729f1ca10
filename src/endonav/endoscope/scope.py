"""Rigid endoscope and its pose: the frame conventions, defined once.

Frames
------
``tip`` frame (origin at the distal tip):
    * ``z_tip`` = shaft axis, pointing distally (from the nostril toward the
      tip, the direction the scope advances);
    * ``y_tip`` = minus the *roll reference* ``roll_up`` (the side of the shaft
      the image's up points to; for a 30° scope the side the optics look to);
    * ``x_tip`` = ``y_tip × z_tip``.
``camera`` frame (OpenCV convention, origin at the tip):
    * ``z_cam`` = optical forward: the shaft axis tilted by the optics angle
      toward ``roll_up`` (0° scope: forward = shaft axis);
    * ``y_cam`` = image down, ``x_cam`` = image right; image up = ``-y_cam``.

So a 0° scope's camera frame equals its tip frame, and rolling the scope
about its shaft (changing ``roll_up``) turns a 30° scope's view direction on
a cone of half-angle 30° around the shaft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.frames import optics_forward, optics_up, rotate_about
from endonav.errors import EndoNavError

#: Optics angles (degrees) the examination, planner, viewpoint and camera all support.
#: Nothing downstream is specific to one angle: the camera frame tilts by the angle
#: (:func:`~endonav.endoscope.frames.optics_forward`) and every angled scope gets the same
#: roll candidates, so 45° and 70° go through viewpoint, planning, execution and the
#: examination like 30° (checked on the demo head).
SUPPORTED_OPTICS_DEG: tuple[float, ...] = (0.0, 30.0, 45.0, 70.0)

#: Field of view of :class:`Endoscope` unless told (the 4 mm scope's, as :meth:`CameraIntrinsics.default`).
DEFAULT_FOV_DEG = 80.0


def check_optics_deg(optics_deg, option: str = "--scope") -> float:
    """The optics angle a command was given, checked once for every command.

    Parameters
    ----------
    optics_deg : float or int or str
        The value the user gave.
    option : str
        The option that carried it, for the message (``"--scope"``, ``"--optics"``).

    Returns
    -------
    float
        The angle in degrees, one of :data:`SUPPORTED_OPTICS_DEG`.

    Raises
    ------
    EndoNavError
        The value is not a number or not a supported angle.
    """
    *rest, last = [f"{a:g}" for a in SUPPORTED_OPTICS_DEG]
    expected = f"{', '.join(rest)} or {last}"
    try:
        value = float(optics_deg)
    except (TypeError, ValueError):
        raise EndoNavError(f"{option} {optics_deg!r}: expected {expected} (degrees)") from None
    if value not in SUPPORTED_OPTICS_DEG:
        raise EndoNavError(f"{option} {value:g}: expected {expected} (degrees)")
    return value


@dataclass(frozen=True)
class Endoscope:
    """A rigid, straight endoscope.

    The scopes a command can name (``--scope 2.7/30``) are in
    :mod:`endonav.endoscope.catalogue`; :func:`~endonav.endoscope.catalogue.scope_from_spec`
    makes one.

    Attributes
    ----------
    diameter_mm : float
        Shaft diameter (default 4 mm, a common sinus scope).
    working_length_mm : float
        Length of shaft that can enter the patient.
    optics_deg : float
        Angle between optical forward and the shaft axis (see :data:`SUPPORTED_OPTICS_DEG`).
    fov_deg : float
        Full field of view across the image circle, degrees (default 80°, the 4 mm scope's).
    model : str
        The catalogue entry it is (``"4.0/30"``), or ``""`` for a scope described only by its numbers.
    """

    diameter_mm: float = 4.0
    working_length_mm: float = 175.0
    optics_deg: float = 0.0
    fov_deg: float = DEFAULT_FOV_DEG
    model: str = ""

    def __post_init__(self) -> None:
        if not (0 < self.diameter_mm < 20):
            raise EndoNavError(f"scope diameter {self.diameter_mm} mm is out of range; expected 0-20 mm")
        if not (0 <= self.optics_deg < 90):
            raise EndoNavError(f"optics angle {self.optics_deg}° is out of range; expected 0 (or 30, 45, 70)")
        if not (0 < self.fov_deg < 179):
            raise EndoNavError(f"scope field of view {self.fov_deg}° is out of range; expected 0-179°")
        if not (0 < self.working_length_mm < 1000):
            raise EndoNavError(f"scope working length {self.working_length_mm} mm is out of range; "
                               "expected 0-1000 mm")

    @property
    def radius_mm(self) -> float:
        return 0.5 * self.diameter_mm

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The simulated camera behind this scope (:meth:`CameraIntrinsics.of_scope` of :attr:`fov_deg`)."""
        return CameraIntrinsics.of_scope(self.fov_deg)

    def to_json(self) -> dict:
        return {"model": self.model, "diameter_mm": self.diameter_mm, "working_length_mm": self.working_length_mm,
                "optics_deg": self.optics_deg, "fov_deg": self.fov_deg}

    @staticmethod
    def from_json(source) -> "Endoscope":
        """Scope from a dict or a JSON file (top level or under ``"scope"``); missing keys take defaults."""
        from endonav.jsonfile import read_json

        d = source if isinstance(source, dict) else read_json(source, "scope file")
        if isinstance(d, dict) and isinstance(d.get("scope"), dict):
            d = d["scope"]
        if not isinstance(d, dict):
            raise EndoNavError("scope must be a JSON object with diameter_mm, working_length_mm, optics_deg")
        known = {"diameter_mm", "working_length_mm", "optics_deg", "fov_deg"}
        unknown = sorted(set(d) - known - {"camera", "model"})
        if unknown:
            raise EndoNavError(f"unknown scope keys {unknown}; expected {sorted(known | {'model'})}")
        if not isinstance(d.get("model", ""), str):
            raise EndoNavError(f"scope model must be a string (e.g. '4.0/30'), got {d['model']!r}")
        try:
            return Endoscope(**{k: float(v) for k, v in d.items() if k in known}, model=d.get("model", ""))
        except (TypeError, ValueError):
            raise EndoNavError(f"scope values must be numbers, got {d}") from None

    def pose(self, position_mm, shaft_axis, up_hint=(0.0, 0.0, 1.0)) -> "ScopePose":
        """A pose of this scope (its optics angle) at a tip position and shaft direction."""
        return ScopePose.from_axis(position_mm, shaft_axis, up_hint, self.optics_deg)


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-12:
        raise EndoNavError(f"{what} must be a non-zero 3-vector, got {v.tolist()}")
    return v / n


def _frame(y: np.ndarray, z: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Right-handed 4×4 frame with the given y and z axes (x = y × z) and origin."""
    T = np.eye(4)
    # x = y × z written out: np.cross costs ~20 µs on 3-vectors, and frames are built per pose along every path
    T[0, 0] = y[1] * z[2] - y[2] * z[1]
    T[1, 0] = y[2] * z[0] - y[0] * z[2]
    T[2, 0] = y[0] * z[1] - y[1] * z[0]
    T[:3, 1], T[:3, 2], T[:3, 3] = y, z, origin
    return T


@dataclass(frozen=True)
class ScopePose:
    """Pose of the endoscope tip, in world mm.

    Attributes
    ----------
    position_mm : ndarray, shape (3,)
        Tip position.
    shaft_axis : ndarray, shape (3,)
        Unit shaft direction, pointing distally (nostril → tip).
    roll_up : ndarray, shape (3,)
        Unit vector perpendicular to the shaft fixing the roll (see module doc).
    optics_deg : float
        Optics angle of the scope.
    """

    position_mm: np.ndarray
    shaft_axis: np.ndarray
    roll_up: np.ndarray
    optics_deg: float = 0.0

    @staticmethod
    def from_axis(position_mm, shaft_axis, up_hint=(0.0, 0.0, 1.0), optics_deg: float = 0.0) -> "ScopePose":
        """Pose from a tip position, a shaft direction and a roll hint.

        The hint is projected onto the plane perpendicular to the shaft; when
        it is (nearly) parallel to the shaft, another axis is used.
        """
        z = _unit(shaft_axis, "shaft axis")
        hint = np.asarray(up_hint, dtype=float).reshape(3)
        up = hint - (hint @ z) * z
        if np.linalg.norm(up) < 1e-6:
            for alt in (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])):
                up = alt - (alt @ z) * z
                if np.linalg.norm(up) > 1e-3:
                    break
        return ScopePose(np.asarray(position_mm, dtype=float).reshape(3).copy(), z, up / np.linalg.norm(up),
                         float(optics_deg))

    @staticmethod
    def looking_at(position_mm, look_at_mm, roll_deg: float = 0.0, optics_deg: float = 0.0,
                   up_hint=(0.0, 0.0, 1.0)) -> "ScopePose":
        """Pose with the shaft pointing from the tip toward ``look_at_mm``.

        Roll 0 puts ``roll_up`` toward ``up_hint`` (superior by default), so
        image up is superior for a 0° scope; ``roll_deg`` then rolls the scope
        about its shaft (see :meth:`rolled`). For an angled scope the view is
        tilted from the shaft toward ``roll_up``.
        """
        p = np.asarray(position_mm, dtype=float).reshape(3)
        axis = np.asarray(look_at_mm, dtype=float).reshape(3) - p
        if np.linalg.norm(axis) < 1e-9:
            raise EndoNavError("the look-at point coincides with the tip; expected a point the shaft points at")
        return ScopePose.from_axis(p, axis, up_hint, optics_deg).rolled(roll_deg)

    @staticmethod
    def from_matrix(world_T_tip: np.ndarray, optics_deg: float = 0.0) -> "ScopePose":
        """Pose from a 4×4 tip frame (see module doc for axes)."""
        T = np.asarray(world_T_tip, dtype=float)
        return ScopePose.from_axis(T[:3, 3], T[:3, 2], -T[:3, 1], optics_deg)

    def rolled(self, roll_deg: float) -> "ScopePose":
        """The same tip and shaft, rolled about the shaft by ``roll_deg``.

        Positive roll turns ``roll_up`` counter-clockwise about the distal
        shaft axis (right-hand rule), so a 30° scope's view direction moves
        by the same angle around its cone.
        """
        z = self.shaft_axis
        return ScopePose(self.position_mm.copy(), z.copy(), rotate_about(self.roll_up, z, math.radians(roll_deg)),
                         self.optics_deg)

    @property
    def forward(self) -> np.ndarray:
        """Optical forward direction, shape (3,)."""
        return optics_forward(self.shaft_axis, self.roll_up, self.optics_deg)

    @property
    def up(self) -> np.ndarray:
        """Image-up direction, perpendicular to forward, shape (3,)."""
        return optics_up(self.shaft_axis, self.roll_up, self.optics_deg)

    @property
    def world_T_tip(self) -> np.ndarray:
        """Tip frame as a 4×4 homogeneous transform."""
        return _frame(-self.roll_up, self.shaft_axis, self.position_mm)

    @property
    def world_T_camera(self) -> np.ndarray:
        """Camera frame (OpenCV: x right, y down, z forward) as a 4×4 transform."""
        return _frame(-self.up, self.forward, self.position_mm)

    def shaft_points(self, length_mm: float, step_mm: float = 0.5) -> np.ndarray:
        """Points on the shaft axis from the tip back ``length_mm``, shape (N, 3)."""
        s = np.arange(0.0, length_mm + 1e-9, step_mm)
        return self.position_mm[None] - s[:, None] * self.shaft_axis[None]

    def to_json(self) -> dict:
        return {
            "position_mm": [float(v) for v in self.position_mm],
            "forward": [float(v) for v in self.forward],
            "up": [float(v) for v in self.up],
            "shaft_axis": [float(v) for v in self.shaft_axis],
            "roll_up": [float(v) for v in self.roll_up],
            "optics_deg": self.optics_deg,
        }

    @staticmethod
    def from_json(d: dict) -> "ScopePose":
        try:
            return ScopePose.from_axis(d["position_mm"], d["shaft_axis"], d.get("roll_up", d.get("up")),
                                       float(d.get("optics_deg", 0.0)))
        except KeyError as exc:
            raise EndoNavError(f"pose lacks {exc.args[0]!r}; expected position_mm, shaft_axis, roll_up") from None


def as_pose(pose) -> ScopePose:
    """A :class:`ScopePose` as it is, or the 0° scope pose of a 4×4 ``world_T_camera`` (tip frame = camera frame)."""
    if isinstance(pose, ScopePose):
        return pose
    T = np.asarray(pose, dtype=float)
    if T.shape != (4, 4):
        raise EndoNavError(f"pose must be a ScopePose or a 4×4 world_T_camera, got shape {T.shape}")
    return ScopePose.from_matrix(T)


def world_T_cameras(poses) -> np.ndarray:
    """Camera frames of many poses at once (as :attr:`ScopePose.world_T_camera`), shape (K, 4, 4)."""
    poses = list(poses)
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    if not poses:
        return T
    shaft = np.stack([p.shaft_axis for p in poses])
    roll = np.stack([p.roll_up for p in poses])
    optics = np.array([p.optics_deg for p in poses])
    z = optics_forward(shaft, roll, optics)
    y = -optics_up(shaft, roll, optics)
    T[:, :3, 0] = np.cross(y, z)
    T[:, :3, 1] = y
    T[:, :3, 2] = z
    T[:, :3, 3] = np.stack([p.position_mm for p in poses])
    return T
