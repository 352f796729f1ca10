"""Small transform helpers shared by tests."""

import numpy as np
from scipy.spatial.transform import Rotation


def rigid(rotvec_deg, t):
    """4×4 rigid transform from a rotation vector (degrees) and a translation (mm)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T
