"""Rigid transforms as (4, 4) float64 numpy matrices ``T_a_b`` (maps points in frame b to frame a).

Hand-written: a few lines of Rodrigues' formula, where a transforms library would be a dependency for
four functions.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["check_pose", "extrapolate", "pose", "rpy_matrix", "so3_exp", "so3_log", "transform", "yaw_of"]


_EYE3 = np.eye(3)


def pose(rotation: np.ndarray, translation) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation (m)."""
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, translation
    return out


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) rotation of URDF's ``rpy``: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed axes x, y, z)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def transform(t_ab: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points (N, 3) in frame b -> frame a."""
    return points_b @ t_ab[:3, :3].T + t_ab[:3, 3]


def yaw_of(t_ab: np.ndarray) -> float:
    """Heading (rad) of frame b's x axis in frame a (z up): what the env's ``yaw_from_quat`` gives."""
    return math.atan2(t_ab[1, 0], t_ab[0, 0])


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of the rotation vector ``w`` (3,) rad (Rodrigues)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3) + _skew(w)
    k = _skew(np.asarray(w) / theta)
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def so3_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad of a rotation (3, 3), angle in [0, pi)."""
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    theta = math.acos(min(1.0, max(-1.0, (np.trace(r) - 1.0) / 2.0)))
    if theta < 1e-9:
        return 0.5 * vee
    return theta / (2.0 * math.sin(theta)) * vee


def extrapolate(t_prev: np.ndarray, t_last: np.ndarray, alpha: float) -> np.ndarray:
    """Pose ``alpha`` steps past ``t_last`` at the constant body-frame motion from ``t_prev`` to
    ``t_last`` (KISS-ICP's constant-velocity model; ``alpha = 1`` is its initial guess for the next
    frame): rotation ``R_last Exp(alpha Log(dR))``, translation ``p_last + R_last (alpha dp)``."""
    delta = np.linalg.inv(t_prev) @ t_last
    rotation = t_last[:3, :3] @ so3_exp(alpha * so3_log(delta[:3, :3]))
    return pose(rotation, t_last[:3, 3] + t_last[:3, :3] @ (alpha * delta[:3, 3]))


def check_pose(name: str, t_ab) -> np.ndarray:
    """``t_ab`` as a (4, 4) float64 rigid transform; ValueError naming ``name`` if it is another shape, not
    finite, or its rotation is not orthonormal (1e-6)."""
    t = np.asarray(t_ab, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) transform, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf: {t.tolist()}")
    r = t[:3, :3]
    err = float(np.abs(r.T @ r - _EYE3).max())
    (a, b, c), (d, e, f), (g, h, i) = r.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if err > 1e-6 or t[3].tolist() != [0.0, 0.0, 0.0, 1.0] or det < 0:
        raise ValueError(f"{name} is not a rigid transform (|R^T R - I| = {err:.2g}, last row "
                         f"{t[3].tolist()})")
    return t
