"""The robot arm holding the endoscope: a pinocchio model plus the scope mount.

Units and frames
----------------
pinocchio works in **metres** in the robot's ``base`` frame; the anatomy works
in **millimetres** in the patient's RAS ``world`` frame. The conversion happens
in exactly one place, :func:`world_poses_to_base_m` (and its one-pose form
:func:`world_pose_to_base_m`) / :func:`base_m_to_world_pose`,
and variable names carry the unit (``p_tip_mm``, ``p_m``).

* ``world_T_base_mm``: where the robot base sits in the world (rotation and a
  translation in mm).
* ``flange_T_tip_m``: the rigid endoscope mount: the scope's tip frame
  (:mod:`endonav.endoscope.scope`: z = shaft axis, distal) relative to the
  flange, translation in metres. By default the shaft runs along the flange z
  axis, the tip ``holder_offset + working_length`` in front of the flange.
* The model gets an extra operational frame ``scope_tip`` at the tip, so IK
  and FK act on the tip directly.

Arms
----
:data:`ARMS` names what :func:`load_arm` offers: the bare Panda (7 joints) and
the Panda with a motorized scope-roll adapter (``load_robot(roll_adapter=True)``,
:func:`roll_adapter_urdf`): an 8th revolute joint ``scope_roll`` on the flange,
coaxial with the shaft, so the image can turn without winding the Panda's
joint 7 against its limit. The scope is then mounted on ``scope_roll_link``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError

MM_PER_M = 1000.0
TIP_FRAME = "scope_tip"
PANDA_FLANGE = "panda_link8"

#: Franka Emika Panda joint acceleration limits (rad/s^2) from Franka's
#: "Robot and interface specifications" (FCI documentation); the URDF only
#: carries velocity limits.
PANDA_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
#: The Panda's usual "ready" configuration, a good IK seed.
PANDA_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
#: Acceleration limit used for URDFs other than the Panda (rad/s^2 or m/s^2), conservative.
DEFAULT_ACCELERATION_LIMIT = 5.0
#: Default distance between the flange and where the scope's working length begins (holder + camera head).
DEFAULT_HOLDER_OFFSET_MM = 50.0

# ----------------------------------------------------------- scope-roll adapter
#: Link and revolute joint the scope-roll adapter adds at the flange (:func:`roll_adapter_urdf`).
ROLL_LINK = "scope_roll_link"
ROLL_JOINT = "scope_roll"
#: Design values of the motorized scope-roll adapter. ASSUMPTIONS, not a datasheet: endoscope holders
#: commonly turn the scope about its own axis with a motor of their own, and these are plausible
#: values for such a unit, chosen here, not measured on a product.
#:
#: * position limits ±180°: a full turn of travel, so any image rotation is reachable from mid-range
#:   (0) without winding the camera cable more than half a turn either way;
#: * velocity 1.5 rad/s (~86°/s): a small geared motor turning a light scope, about the Panda's
#:   wrist speed (2.61 rad/s) derated;
#: * acceleration 5 rad/s^2: conservative, the same as ``DEFAULT_ACCELERATION_LIMIT`` for unknown joints;
#: * effort 2 N·m: plenty for the scope and camera head plus the friction of a seal or the nostril;
#: * the adapter's moving part: 0.3 kg, a 30 mm radius disc on the shaft axis (inertia only
#:   matters for dynamics; the kinematics, and so IK, ignore it).
ROLL_ADAPTER_LIMITS = {
    "lower_deg": -180.0,
    "upper_deg": 180.0,
    "velocity_rad_s": 1.5,
    "acceleration_rad_s2": 5.0,
    "effort_nm": 2.0,
    "mass_kg": 0.3,
    "radius_m": 0.03,
}
#: Arms :func:`load_arm` offers: the bare Panda and the Panda with the scope-roll adapter.
ARMS = ("panda", "panda+roll")


def panda_urdf_path() -> Path:
    """Path of the Franka Panda URDF shipped by the ``example-robot-data`` package."""
    import importlib.metadata as md

    try:
        dist = md.distribution("example-robot-data")
    except md.PackageNotFoundError:  # pragma: no cover - it is a dependency
        raise EndoNavError("example-robot-data is not installed; install it or pass --urdf") from None
    for f in dist.files or ():
        if str(f).endswith("panda_description/urdf/panda.urdf"):
            return Path(f.locate())
    raise EndoNavError("example-robot-data does not ship panda_description/urdf/panda.urdf; pass a URDF")


def roll_adapter_urdf(base_urdf_text: str, parent_link: str = PANDA_FLANGE,
                      lower_deg: float = ROLL_ADAPTER_LIMITS["lower_deg"],
                      upper_deg: float = ROLL_ADAPTER_LIMITS["upper_deg"],
                      velocity_rad_s: float = ROLL_ADAPTER_LIMITS["velocity_rad_s"],
                      effort: float = ROLL_ADAPTER_LIMITS["effort_nm"]) -> str:
    """A URDF with a motorized scope-roll adapter added on ``parent_link``.

    Appends (before ``</robot>``) a link ``scope_roll_link`` and a revolute
    joint ``scope_roll`` from ``parent_link`` to it: axis z, origin at the
    parent's frame, i.e. coaxial with the scope shaft (which runs along the
    flange z axis). Mount the scope on ``scope_roll_link``. The limits default
    to :data:`ROLL_ADAPTER_LIMITS` (assumed design values).

    Parameters
    ----------
    base_urdf_text : str
        The arm's URDF as text.
    parent_link : str
        The link the adapter is bolted to (the flange).
    lower_deg, upper_deg : float
        Position limits of the roll joint (degrees).
    velocity_rad_s, effort : float
        Velocity (rad/s) and effort (N·m) limits of the roll joint.

    Returns
    -------
    str
        The new URDF text.
    """
    import re

    if not (np.isfinite(lower_deg) and np.isfinite(upper_deg) and lower_deg < upper_deg):
        raise EndoNavError(f"roll adapter limits must satisfy lower < upper, got {lower_deg}..{upper_deg} deg")
    if not (velocity_rad_s > 0 and effort > 0):
        raise EndoNavError(f"roll adapter velocity and effort must be positive, got {velocity_rad_s}, {effort}")
    end = base_urdf_text.rfind("</robot>")
    if end < 0:
        raise EndoNavError("URDF text has no </robot>; expected a robot description")
    if not re.search(r"<link\s+name\s*=\s*[\"']" + re.escape(parent_link) + r"[\"']", base_urdf_text):
        raise EndoNavError(f"URDF has no link {parent_link!r} to mount the roll adapter on")
    if re.search(r"name\s*=\s*[\"'](" + ROLL_LINK + "|" + ROLL_JOINT + r")[\"']", base_urdf_text):
        raise EndoNavError(f"URDF already has a {ROLL_LINK!r} or {ROLL_JOINT!r}")
    m, r = ROLL_ADAPTER_LIMITS["mass_kg"], ROLL_ADAPTER_LIMITS["radius_m"]
    izz, ixx = 0.5 * m * r * r, 0.25 * m * r * r  # thin disc about the shaft axis (an assumption)
    limit = (f'effort="{float(effort)!r}" lower="{float(np.deg2rad(lower_deg))!r}" '
             f'upper="{float(np.deg2rad(upper_deg))!r}" velocity="{float(velocity_rad_s)!r}"')
    adapter = f"""
    <!-- Motorized scope-roll adapter (endonav): turns the scope about its shaft axis, the flange z axis. -->
    <link name="{ROLL_LINK}">
        <inertial>
            <origin rpy="0 0 0" xyz="0 0 0"/>
            <mass value="{m!r}"/>
            <inertia ixx="{ixx!r}" ixy="0" ixz="0" iyy="{ixx!r}" iyz="0" izz="{izz!r}"/>
        </inertial>
    </link>
    <joint name="{ROLL_JOINT}" type="revolute">
        <parent link="{parent_link}"/>
        <child link="{ROLL_LINK}"/>
        <origin rpy="0 0 0" xyz="0 0 0"/>
        <axis xyz="0 0 1"/>
        <limit {limit}/>
    </joint>
"""
    return base_urdf_text[:end] + adapter + base_urdf_text[end:]


def default_flange_T_tip_m(endoscope: Endoscope = Endoscope(),
                           holder_offset_mm: float = DEFAULT_HOLDER_OFFSET_MM) -> np.ndarray:
    """Scope mount along the flange z axis: tip at ``holder_offset + working_length``, shape (4, 4), metres."""
    T = np.eye(4)
    T[2, 3] = (holder_offset_mm + endoscope.working_length_mm) / MM_PER_M
    return T


@dataclass(frozen=True, eq=False)
class RobotSetup:
    """A robot arm with an endoscope mounted at its flange, placed relative to the patient.

    Attributes
    ----------
    model : pinocchio.Model
        Reduced model (joints not driving the flange locked), with the
        ``scope_tip`` frame added.
    flange_frame : str
        Name of the flange frame in the URDF.
    flange_T_tip_m : ndarray, shape (4, 4)
        Scope mount, translation in metres.
    world_T_base_mm : ndarray, shape (4, 4)
        Robot base in the world (patient RAS), translation in mm.
    acceleration_limit : ndarray, shape (nv,)
        Joint acceleration limits (rad/s^2); velocity limits come from the URDF.
    q_home : ndarray, shape (nq,)
        A comfortable configuration used to seed IK.
    urdf : str
        Where the model came from.
    endoscope : Endoscope
        The scope that is mounted.
    kinematic_cache : dict
        Values computed from the kinematic model alone (see :func:`~endonav.robot.ik.flange_reach_m`).
    arm : str
        Name of the arm variant, one of :data:`ARMS` for the Panda (``"panda"``,
        ``"panda+roll"``), the URDF's file stem otherwise.
    """

    model: pin.Model
    flange_frame: str
    flange_T_tip_m: np.ndarray
    world_T_base_mm: np.ndarray
    acceleration_limit: np.ndarray
    q_home: np.ndarray
    urdf: str
    endoscope: Endoscope = field(default_factory=Endoscope)
    # Values that depend only on the kinematic model (the flange reach): shared by the copies
    # ``with_base`` makes, since they share the model, and gone with them.
    kinematic_cache: dict = field(default_factory=dict, repr=False)
    arm: str = "panda"

    # ------------------------------------------------------------- properties
    @property
    def tip_frame_id(self) -> int:
        return self.model.getFrameId(TIP_FRAME)

    @property
    def q_lower(self) -> np.ndarray:
        return np.asarray(self.model.lowerPositionLimit, dtype=float)

    @property
    def q_upper(self) -> np.ndarray:
        return np.asarray(self.model.upperPositionLimit, dtype=float)

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.asarray(self.model.velocityLimit, dtype=float)

    @property
    def joint_names(self) -> list[str]:
        return [self.model.names[i] for i in range(1, self.model.njoints)]

    def with_base(self, world_T_base_mm: np.ndarray) -> "RobotSetup":
        """The same robot with its base moved."""
        return dataclasses.replace(self, world_T_base_mm=_rigid(world_T_base_mm, "world_T_base"))

    def to_json(self) -> dict:
        return {
            "arm": self.arm,
            "urdf": self.urdf,
            "flange_frame": self.flange_frame,
            "flange_T_tip_m": np.round(self.flange_T_tip_m, 9).tolist(),
            "world_T_base_mm": np.round(self.world_T_base_mm, 6).tolist(),
            "joint_names": self.joint_names,
            "q_lower": self.q_lower.tolist(),
            "q_upper": self.q_upper.tolist(),
            "velocity_limit": self.velocity_limit.tolist(),
            "acceleration_limit": self.acceleration_limit.tolist(),
            "endoscope": dataclasses.asdict(self.endoscope),
        }


def _rigid(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise EndoNavError(f"{what} must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise EndoNavError(f"{what} must be a rigid transform (rotation + translation)")
    return T.copy()


def load_robot(urdf: str | Path | None = None, flange_frame: str | None = None, *,
               flange_T_tip_m: np.ndarray | None = None, world_T_base_mm: np.ndarray | None = None,
               endoscope: Endoscope = Endoscope(), holder_offset_mm: float = DEFAULT_HOLDER_OFFSET_MM,
               acceleration_limit: np.ndarray | float | None = None, roll_adapter: bool = False) -> RobotSetup:
    """Load an arm from a URDF and mount the endoscope at its flange.

    Parameters
    ----------
    urdf : str or Path, optional
        URDF file; default the Franka Panda of ``example-robot-data``.
    flange_frame : str, optional
        Frame the scope is mounted on; default ``panda_link8`` for the Panda.
    flange_T_tip_m : ndarray, shape (4, 4), optional
        Mount transform (metres); default :func:`default_flange_T_tip_m`.
    world_T_base_mm : ndarray, shape (4, 4), optional
        Base placement in world mm; default identity (see :mod:`endonav.robot.placement`).
    endoscope : Endoscope
    holder_offset_mm : float
        Used by the default mount only.
    acceleration_limit : array or float, optional
        Joint acceleration limits; default Franka's datasheet for the Panda,
        ``DEFAULT_ACCELERATION_LIMIT`` otherwise.
    roll_adapter : bool
        Add the motorized scope-roll adapter (:func:`roll_adapter_urdf`) on
        the flange: one more revolute joint ``scope_roll`` (last in ``q``,
        0 in ``q_home``), coaxial with the shaft. The flange frame becomes
        ``scope_roll_link`` and the scope is mounted on it (``flange_frame``
        then names the link the adapter is bolted to).

    Joints that do not move the flange (e.g. the Panda's fingers) are locked
    at their neutral position with ``pinocchio.buildReducedModel``.
    """
    is_panda = urdf is None
    path = panda_urdf_path() if urdf is None else Path(urdf)
    if not path.is_file():
        raise EndoNavError(f"URDF {path} does not exist; expected a robot description file")
    try:
        full = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise EndoNavError(f"cannot read URDF {path}: {str(exc).splitlines()[0]}") from None
    flange = flange_frame or (PANDA_FLANGE if is_panda or full.existFrame(PANDA_FLANGE) else None)
    if flange is None or not full.existFrame(flange):
        names = [f.name for f in full.frames][-8:]
        raise EndoNavError(f"flange frame {flange!r} is not in {path.name}; expected one of e.g. {names}")
    arm = "panda" if is_panda else path.stem
    nq_arm = None  # joints of the arm without the adapter
    if roll_adapter:
        nq_arm = _arm_joint_count(full, flange)
        try:
            full = pin.buildModelFromXML(roll_adapter_urdf(path.read_text(), flange))
        except (RuntimeError, ValueError) as exc:
            raise EndoNavError(f"cannot add the roll adapter to {path}: {str(exc).splitlines()[0]}") from None
        flange, arm = ROLL_LINK, arm + "+roll"

    # Lock every joint that is not an ancestor of the flange (grippers, fingers).
    fid = full.getFrameId(flange)
    chain, j = set(), full.frames[fid].parentJoint
    while j > 0:
        chain.add(j)
        j = full.parents[j]
    locked = [j for j in range(1, full.njoints) if j not in chain]
    q_lock = np.clip(pin.neutral(full), full.lowerPositionLimit, full.upperPositionLimit)
    model = pin.buildReducedModel(full, locked, q_lock) if locked else full

    mount = default_flange_T_tip_m(endoscope, holder_offset_mm) if flange_T_tip_m is None else \
        _rigid(flange_T_tip_m, "flange_T_tip")
    f = model.frames[model.getFrameId(flange)]
    tip_placement = f.placement * pin.SE3(mount[:3, :3].copy(), mount[:3, 3].copy())
    model.addFrame(pin.Frame(TIP_FRAME, f.parentJoint, model.getFrameId(flange), tip_placement,
                             pin.FrameType.OP_FRAME))

    if roll_adapter:
        return _with_roll_adapter(model, flange, mount, world_T_base_mm, acceleration_limit, path, endoscope,
                                  is_panda, nq_arm, arm)
    if acceleration_limit is None:
        acc = PANDA_ACCELERATION_LIMITS.copy() if (is_panda and model.nv == 7) else \
            np.full(model.nv, DEFAULT_ACCELERATION_LIMIT)
    else:
        acc = np.broadcast_to(np.asarray(acceleration_limit, dtype=float), (model.nv,)).copy()
    if (is_panda or flange == PANDA_FLANGE) and model.nq == 7:
        q_home = PANDA_READY.copy()
    else:
        lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
        q_home = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0)
    base = np.eye(4) if world_T_base_mm is None else _rigid(world_T_base_mm, "world_T_base")
    return RobotSetup(model, flange, mount, base, acc, q_home, str(path), endoscope, arm=arm)


def _arm_joint_count(model: pin.Model, frame: str) -> int:
    """Configuration size of the joints driving ``frame`` (its ancestors)."""
    nq, j = 0, model.frames[model.getFrameId(frame)].parentJoint
    while j > 0:
        nq, j = nq + model.joints[j].nq, model.parents[j]
    return nq


def _with_roll_adapter(model: pin.Model, flange: str, mount: np.ndarray, world_T_base_mm, acceleration_limit,
                       path: Path, endoscope: Endoscope, is_panda: bool, nq_arm: int, arm: str) -> RobotSetup:
    """The :class:`RobotSetup` of an arm whose reduced model ends in the ``scope_roll`` joint."""
    if model.names[model.njoints - 1] != ROLL_JOINT or model.nq != nq_arm + 1:  # pragma: no cover - guard
        raise EndoNavError(f"roll adapter joint is not the last joint of {path.name}; cannot order q")
    roll_acc = ROLL_ADAPTER_LIMITS["acceleration_rad_s2"]
    if acceleration_limit is None:
        arm_acc = PANDA_ACCELERATION_LIMITS if (is_panda and nq_arm == 7) else \
            np.full(nq_arm, DEFAULT_ACCELERATION_LIMIT)
        acc = np.append(arm_acc, roll_acc)
    else:
        acc = np.broadcast_to(np.asarray(acceleration_limit, dtype=float), (model.nv,)).copy()
    if is_panda and nq_arm == 7:
        q_home = np.append(PANDA_READY, 0.0)
    else:
        lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
        q_home = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0)
    base = np.eye(4) if world_T_base_mm is None else _rigid(world_T_base_mm, "world_T_base")
    return RobotSetup(model, flange, mount, base, acc, q_home, f"{path} + scope roll adapter", endoscope,
                      arm=arm)


def arm_for(name: str, optics_deg: float = 0.0) -> str:
    """The arm an ``--arm`` value names: ``"auto"`` is the roll adapter for angled optics
    (their view turns with the roll, which the adapter gives without winding the wrist), the
    bare arm for 0°.

    Raises
    ------
    EndoNavError
        Neither ``auto`` nor one of :data:`ARMS`.
    """
    if name == "auto":
        return "panda+roll" if optics_deg else "panda"
    if name not in ARMS:
        raise EndoNavError(f"unknown arm {name!r}; expected auto or one of {', '.join(ARMS)}")
    return name


def load_arm(name: str, **kw) -> RobotSetup:
    """One of the offered arms by name (:data:`ARMS`): ``"panda"`` or ``"panda+roll"``.

    Keyword arguments go to :func:`load_robot` (mount, base, endoscope, ...).
    """
    if name not in ARMS:
        raise EndoNavError(f"unknown arm {name!r}; expected one of {', '.join(ARMS)}")
    return load_robot(roll_adapter=(name == "panda+roll"), **kw)


# ------------------------------------------------------------- the mm/m boundary
def orthonormal(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to a 3x3 matrix (SVD projection), shape (3, 3)."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def world_pose_to_base_m(setup: RobotSetup, pose: ScopePose) -> pin.SE3:
    """A scope pose in world mm as the tip target in the robot base frame (metres)."""
    return world_poses_to_base_m(setup, [pose])[0]


def world_poses_to_base_m(setup: RobotSetup, poses) -> list[pin.SE3]:
    """:func:`world_pose_to_base_m` of many poses at once (the targets of a leg's sequential IK).

    Parameters
    ----------
    setup : RobotSetup
    poses : sequence of ScopePose, length M

    Returns
    -------
    list of pinocchio.SE3, length M
    """
    if not len(poses):
        return []
    z = np.array([p.shaft_axis for p in poses], dtype=float)  # (M, 3): the tip frame's columns, as ScopePose builds it
    y = -np.array([p.roll_up for p in poses], dtype=float)
    p_world_mm = np.array([p.position_mm for p in poses], dtype=float)
    world_R_tip = np.stack([np.cross(y, z), y, z], axis=2)  # (M, 3, 3)
    W = setup.world_T_base_mm
    base_R_tip = np.einsum("ji,mjk->mik", W[:3, :3], world_R_tip)
    p_base_m = (p_world_mm - W[:3, 3]) @ W[:3, :3] / MM_PER_M
    off = np.abs(np.einsum("mji,mjk->mik", base_R_tip, base_R_tip) - np.eye(3)).max(axis=(1, 2)) > 1e-12
    for m in np.flatnonzero(off):  # a hand-made roll_up may be slightly off
        base_R_tip[m] = orthonormal(base_R_tip[m])
    return [pin.SE3(R, t) for R, t in zip(base_R_tip, p_base_m)]


def base_m_to_world_T_tip_mm(setup: RobotSetup, base_T_tip_m: pin.SE3) -> np.ndarray:
    """A tip placement in the base frame (metres) as a world 4x4 (mm), shape (4, 4)."""
    W = setup.world_T_base_mm
    T = np.eye(4)
    T[:3, :3] = W[:3, :3] @ base_T_tip_m.rotation
    T[:3, 3] = W[:3, :3] @ (base_T_tip_m.translation * MM_PER_M) + W[:3, 3]
    return T


def base_m_to_world_pose(setup: RobotSetup, base_T_tip_m: pin.SE3, optics_deg: float = 0.0) -> ScopePose:
    """A tip placement in the base frame (metres) as a world :class:`ScopePose` (mm)."""
    return ScopePose.from_matrix(base_m_to_world_T_tip_mm(setup, base_T_tip_m), optics_deg)


# ------------------------------------------------------------ forward kinematics
def tip_placement_m(setup: RobotSetup, data: pin.Data, q: np.ndarray) -> pin.SE3:
    """Tip frame in the base frame (metres) for joint positions ``q`` (updates ``data``)."""
    pin.forwardKinematics(setup.model, data, np.asarray(q, dtype=float))
    return pin.updateFramePlacement(setup.model, data, setup.tip_frame_id)


#: From this many configurations on, :func:`forward_kinematics_mm` multiplies the chain out for all of them at
#: once (a few long vector operations per joint) instead of asking pinocchio one configuration at a time: 3x faster on
#: the 80 000 samples a timed pass is checked at, slower on a handful.
BATCH_FK_MIN = 256


def _z_chain(setup: RobotSetup):
    """The arm's kinematic chain as constants for batched forward kinematics, or None.

    Returns ``(joints, tip)``: per joint its placement in its parent as a (3, 4) ``[R | t]`` (t in mm),
    and the tip frame's in the last joint. None unless the model is a serial chain of revolute
    joints about their own z axes (the Panda's and the roll adapter's), one coordinate each, in
    order, with the tip frame on the last joint. Kept in the arm's kinematic cache.
    """
    cache = setup.kinematic_cache
    if "z_chain" not in cache:
        m = setup.model
        tip = m.frames[setup.tip_frame_id]
        serial = (m.nq == m.nv == m.njoints - 1 and tip.parentJoint == m.njoints - 1
                  and all(m.parents[j] == j - 1 and m.joints[j].idx_q == j - 1
                          and m.joints[j].shortname() == "JointModelRZ" for j in range(1, m.njoints)))

        def rt(M):
            return np.column_stack([M.rotation, M.translation * MM_PER_M])

        cache["z_chain"] = ([rt(m.jointPlacements[j]) for j in range(1, m.njoints)], rt(tip.placement)) \
            if serial else None
    return cache["z_chain"]


def _batched_fk_mm(world_T_base_mm: np.ndarray, chain, qs: np.ndarray) -> np.ndarray:
    """World tip frames (mm) of configurations ``qs`` (N, nq) along a :func:`_z_chain`, shape (N, 4, 4)."""
    joints, tip = chain
    n = len(qs)
    c, s = np.cos(qs.T), np.sin(qs.T)  # (nq, N)
    # Frames as (3, 3, N) and (3, N) arrays: each product below is a few long vector operations.
    R = np.empty((3, 3, n))
    R[:] = world_T_base_mm[:3, :3, None]
    p = np.empty((3, n))
    p[:] = world_T_base_mm[:3, 3, None]
    for k, M in enumerate(joints):
        # the joint's frame before it turns, R·[R_k | t_k], as (4 columns, 3 rows, N); then its turn about z
        A = np.tensordot(M, R, axes=([0], [1]))
        p += A[3]
        R = np.stack([c[k] * A[0] + s[k] * A[1], c[k] * A[1] - s[k] * A[0], A[2]], axis=1)
    A = np.tensordot(tip, R, axes=([0], [1]))
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = A[:3].transpose(2, 1, 0)
    out[:, :3, 3] = (A[3] + p).T
    out[:, 3, 3] = 1.0
    return out


def forward_kinematics_mm(setup: RobotSetup, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
    """World tip frames (mm) for one or many joint configurations.

    Many configurations of a serial chain of z revolutes (the Panda, with or without the roll
    adapter) are multiplied out together (:data:`BATCH_FK_MIN`); otherwise pinocchio solves each.

    Parameters
    ----------
    q : ndarray, shape (nq,) or (N, nq)

    Returns
    -------
    ndarray, shape (4, 4) or (N, 4, 4)
    """
    qs = np.atleast_2d(np.asarray(q, dtype=float))
    chain = _z_chain(setup) if len(qs) >= BATCH_FK_MIN else None
    if chain is not None:
        return _batched_fk_mm(setup.world_T_base_mm, chain, qs)
    data = data or setup.model.createData()
    model, fid = setup.model, setup.tip_frame_id
    base_T_tip = np.empty((len(qs), 4, 4))
    for i, qi in enumerate(qs):  # only pinocchio in the loop: the frame change is done for all at once
        pin.forwardKinematics(model, data, qi)  # the joints, then the tip frame alone (not all 27 frames)
        base_T_tip[i] = pin.updateFramePlacement(model, data, fid).homogeneous
    base_T_tip[:, :3, 3] *= MM_PER_M
    out = setup.world_T_base_mm @ base_T_tip
    return out[0] if np.ndim(q) == 1 else out
