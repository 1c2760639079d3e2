"""Camera matrices with numpy: look-at, perspective and orthographic projections.

Conventions (the same as OpenGL's fixed pipeline used to have):

* column vectors, ``clip = P @ V @ M @ [x, y, z, 1]``;
* right-handed world, y up; the camera looks down its own -z axis;
* clip space z in [-w, w] (NDC depth in [-1, 1]).

The arrays are row-major numpy (``m[row, col]``); GL wants column-major, so
:func:`gl_matrix` hands it ``m.T`` as contiguous float32 (or pass
``transpose=GL_TRUE``).

>>> import numpy as np
>>> V = look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
>>> (V @ [0.0, 0.0, 0.0, 1.0])[:3].round(6).tolist()   # the target sits 5 m in front (-z)
[0.0, 0.0, -5.0]
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["gl_matrix", "look_at", "normalize", "orthographic", "perspective", "transform_points"]


def normalize(v: np.ndarray) -> np.ndarray:
    """v / |v| (a zero vector stays zero)."""
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World -> view matrix of a camera at ``eye`` looking at ``target``.

    The rows of the rotation are the camera's right (s), up (u) and backward (-f)
    axes; the translation moves the eye to the origin: ``V = R @ T(-eye)``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    f = normalize(np.asarray(target, dtype=np.float64) - eye)  # forward
    s = np.cross(f, up)
    if np.linalg.norm(s) < 1e-9:  # looking straight along up: pick any perpendicular
        s = np.cross(f, [1.0, 0.0, 0.0] if abs(f[0]) < 0.9 else [0.0, 0.0, 1.0])
    s = normalize(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fovy_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """Perspective projection: vertical field of view in degrees, aspect = width/height, near/far in m > 0.

    Maps view z = -near to NDC -1 and z = -far to +1; x and y scale by
    ``f = cot(fovy/2)`` (divided by the aspect for x).
    """
    f = 1.0 / math.tan(math.radians(fovy_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def orthographic(left: float, right: float, bottom: float, top: float, near: float, far: float) -> np.ndarray:
    """Orthographic projection of the view-space box [l, r] x [b, t] x [-near, -far] onto NDC [-1, 1]^3."""
    m = np.eye(4)
    m[0, 0] = 2.0 / (right - left)
    m[1, 1] = 2.0 / (top - bottom)
    m[2, 2] = -2.0 / (far - near)
    m[0, 3] = -(right + left) / (right - left)
    m[1, 3] = -(top + bottom) / (top - bottom)
    m[2, 3] = -(far + near) / (far - near)
    return m


def transform_points(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 matrix to (n, 3) points with the perspective divide; returns (n, 3)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h = np.hstack([p, np.ones((p.shape[0], 1))]) @ m.T
    return h[:, :3] / h[:, 3:4]


def gl_matrix(m: np.ndarray) -> np.ndarray:
    """The column-major float32 copy OpenGL's ``glUniformMatrix4fv(transpose=False)`` expects."""
    return np.ascontiguousarray(np.asarray(m, dtype=np.float32).T)
