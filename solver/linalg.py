"""Small vectorized helpers: cross products, skew matrices, rotations and their Jacobians."""

import numpy as np


def cross(a, b):
    """Row-wise cross product of (..., 3) arrays (faster than np.cross for small last axes)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def skew(v):
    """[v]x such that [v]x w = v x w, shape (..., 3, 3)."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def _rotation_coefficients(theta):
    """sin φ/φ, (1-cos φ)/φ², (φ-sin φ)/φ³ with series below φ = 1e-4 (no 0/0)."""
    phi2 = (theta * theta).sum(-1)
    phi = np.sqrt(phi2)
    small = phi < 1e-4
    safe = np.where(small, 1.0, phi)
    c0 = np.where(small, 1 - phi2 / 6 + phi2 ** 2 / 120, np.sin(safe) / safe)
    c1 = np.where(small, 0.5 - phi2 / 24 + phi2 ** 2 / 720, (1 - np.cos(safe)) / safe ** 2)
    c2 = np.where(small, 1 / 6 - phi2 / 120 + phi2 ** 2 / 5040, (safe - np.sin(safe)) / safe ** 3)
    return c0[..., None, None], c1[..., None, None], c2[..., None, None]


def rodrigues(theta):
    """Rotation matrices exp([θ]x), shape (..., 3, 3)."""
    K = skew(theta)
    c0, c1, _ = _rotation_coefficients(theta)
    return np.eye(3) + c0 * K + c1 * (K @ K)


def left_jacobian(theta):
    """J_l(θ) with exp(θ + dθ) ≈ exp([J_l dθ]x) exp(θ); so d(R v)/dθ = -[R v]x J_l."""
    K = skew(theta)
    _, c1, c2 = _rotation_coefficients(theta)
    return np.eye(3) + c1 * K + c2 * (K @ K)


def rotation_log(R):
    """Axis-angle vector of a single rotation matrix (angles up to π)."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    phi = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if phi < 1e-8:
        return w / 2
    if np.pi - phi < 1e-6:
        # Near π: axis from the symmetric part.
        S = (R + np.eye(3)) / 2
        axis = S[np.argmax(np.diag(S))]
        return phi * axis / np.linalg.norm(axis)
    return phi * w / (2 * np.sin(phi))


def sym2_inverse(A):
    """Inverse and determinant of (..., 2, 2) matrices."""
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    inv = np.empty_like(A)
    inv[..., 0, 0], inv[..., 1, 1] = A[..., 1, 1], A[..., 0, 0]
    inv[..., 0, 1], inv[..., 1, 0] = -A[..., 0, 1], -A[..., 1, 0]
    return inv / det[..., None, None], det
