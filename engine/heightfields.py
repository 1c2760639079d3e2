"""Procedural heightfields: terrain from a named height function.

Each function maps world ``(x, z)`` arrays (m) to heights ``y`` (m). The
terrain table samples it at the grid nodes; the surface between nodes is the
piecewise-linear one of :mod:`components.terrain` (so a plane is reproduced
exactly, any other function up to its sampling).

``flat``
    ``y = height``.
``incline``
    A plane falling towards +x at ``angle`` degrees: ``y = height - tan(angle) x``.
    Its normal is ``(sin t, cos t, 0)``; a particle on it feels the tangential
    gravity ``g sin t`` down-slope and the normal load ``g cos t``.
``slope``
    ``incline`` plus smooth bumps: a sum of six plane waves of wavelength about
    ``wavelength`` (wavenumbers 0.7 to 1.4 times its, so wavelengths 0.71 to 1.43
    times it), random directions and phases from ``seed``, scaled so the bumps stay
    within +-``bumpiness`` metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["FUNCTIONS", "bumps", "flat", "incline", "slope"]

HeightFunction = Callable[..., np.ndarray]


def flat(x: np.ndarray, z: np.ndarray, *, height: float = 0.0, **_: object) -> np.ndarray:
    return np.full(np.broadcast(x, z).shape, float(height))


def incline(x: np.ndarray, z: np.ndarray, *, angle: float = 20.0, height: float = 0.0, **_: object) -> np.ndarray:
    return height - math.tan(math.radians(angle)) * x + 0.0 * z


def bumps(x: np.ndarray, z: np.ndarray, *, bumpiness: float, wavelength: float, seed: int = 0) -> np.ndarray:
    """Smooth random bumps within +-bumpiness metres (six plane waves)."""
    if bumpiness == 0.0:
        return np.zeros(np.broadcast(x, z).shape)
    rng = np.random.default_rng(seed)
    modes = 6
    k = 2.0 * math.pi / wavelength * rng.uniform(0.7, 1.4, modes)  # rad/m
    direction = rng.uniform(0.0, 2.0 * math.pi, modes)
    phase = rng.uniform(0.0, 2.0 * math.pi, modes)
    total = np.zeros(np.broadcast(x, z).shape)
    for m in range(modes):
        total += np.sin(k[m] * (math.cos(direction[m]) * x + math.sin(direction[m]) * z) + phase[m])
    return bumpiness * total / modes  # |sum| <= modes, so |bumps| <= bumpiness


def slope(
    x: np.ndarray,
    z: np.ndarray,
    *,
    angle: float = 30.0,
    height: float = 0.0,
    bumpiness: float = 0.0,
    wavelength: float = 8.0,
    seed: int = 0,
    **_: object,
) -> np.ndarray:
    base = incline(x, z, angle=angle, height=height)
    return base + bumps(x, z, bumpiness=bumpiness, wavelength=wavelength, seed=seed)


FUNCTIONS: dict[str, HeightFunction] = {"flat": flat, "incline": incline, "slope": slope}
