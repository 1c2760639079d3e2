"""Generate lawine's shipped resources, reproducibly (same output every run).

    .venv/bin/python tools/make_resources.py          # writes resources/slope.asc, terrain.obj, flake.obj

``resources/slope.asc``
    An ESRI ASCII DEM, 128 x 128 cells of 2 m (254 m square), of an
    avalanche path on a mountain side falling from west to east: a steep
    release zone (about 38 degrees) at the top, a track that eases to about
    25 degrees, and a runout that flattens out to the valley floor. A gully
    along the middle of the path (north-south centre) channels the flow,
    with gentle ridges either side, plus seeded small-scale roughness. Heights
    are metres above sea level (about 1380 to 1540 m); the grid is placed at
    Swiss LV95-like map coordinates.
``resources/terrain.obj``
    A small OBJ terrain: a 24 x 24 m square, 1 m triangles, a hill falling
    towards +x with a bump, for OBJ loading (resampled onto a heightfield).
``resources/flake.obj``
    A low-poly snow flake of unit radius in the x-z plane (six arms with side
    branches, two-sided: 132 triangles) for instanced drawing, scaled by each
    particle's radius.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from engine.dem import write_dem  # noqa: E402

SEED = 20261212


def slope_heights(n: int = 128, cell: float = 2.0) -> np.ndarray:
    """(n, n) heights, row 0 = north, column 0 = west."""
    east = (np.arange(n) + 0.5) * cell  # m from the west edge
    north = (np.arange(n)[::-1] + 0.5) * cell  # row 0 is the northern edge
    # slope angle along the path: 38 deg at the top easing to 2 deg in the runout
    angle = np.radians(2.0 + (38.0 - 2.0) * 0.5 * (1.0 - np.tanh((east - 150.0) / 40.0)))
    drop = np.concatenate([[0.0], np.cumsum(np.tan(0.5 * (angle[1:] + angle[:-1]))) * cell])
    profile = 1540.0 - drop  # m above sea level, along east
    e, nn = np.meshgrid(east, north)
    centre = 0.5 * n * cell
    lateral = nn - centre
    # gully 6 m deep, 30 m wide, fading out in the runout; ridges either side
    fade = 0.5 * (1.0 - np.tanh((e - 190.0) / 25.0))
    gully = -6.0 * np.exp(-0.5 * (lateral / 15.0) ** 2) * fade
    ridges = 2.5 * np.exp(-0.5 * ((np.abs(lateral) - 45.0) / 12.0) ** 2) * fade
    rng = np.random.default_rng(SEED)
    rough = np.zeros_like(e)
    for _ in range(8):
        k = 2.0 * math.pi / rng.uniform(15.0, 40.0)
        d = rng.uniform(0.0, 2.0 * math.pi)
        rough += np.sin(k * (math.cos(d) * e + math.sin(d) * nn) + rng.uniform(0.0, 2.0 * math.pi))
    rough *= 0.6 / 8
    return profile[None, :] + gully + ridges + rough


def write_terrain_obj(path: Path) -> None:
    size, cell = 24.0, 1.0
    k = int(size / cell) + 1
    xs = np.linspace(-size / 2, size / 2, k)
    lines = ["# lawine test terrain: a 24 m hill falling towards +x, 1 m triangles (tools/make_resources.py)"]
    for z in xs:
        for x in xs:
            y = 6.0 - 0.3 * x + 1.5 * math.exp(-((x + 3.0) ** 2 + (z - 2.0) ** 2) / 18.0)
            lines.append(f"v {x:.4f} {y:.4f} {z:.4f}")
    for j in range(k - 1):
        for i in range(k - 1):
            a = j * k + i + 1  # OBJ indices start at 1
            b, c, d = a + 1, a + k, a + k + 1
            lines.append(f"f {a} {c} {d}")  # counter-clockwise seen from above
            lines.append(f"f {a} {d} {b}")
    path.write_text("\n".join(lines) + "\n")


def write_flake_obj(path: Path) -> None:
    """Six arms with two side branches each; every strip a thin quad; both sides."""
    verts: list[tuple[float, float, float]] = []
    tris: list[tuple[int, int, int]] = []

    def strip(x0: float, z0: float, x1: float, z1: float, width: float) -> None:
        dx, dz = x1 - x0, z1 - z0
        length = math.hypot(dx, dz)
        px, pz = -dz / length * width / 2, dx / length * width / 2
        base = len(verts)
        verts.extend([
            (x0 + px, 0.0, z0 + pz), (x0 - px, 0.0, z0 - pz), (x1 - px, 0.0, z1 - pz), (x1 + px, 0.0, z1 + pz),
        ])
        tris.extend([(base, base + 1, base + 2), (base, base + 2, base + 3)])

    # hexagonal centre
    centre = len(verts)
    verts.append((0.0, 0.0, 0.0))
    for m in range(6):
        a = math.pi / 3 * m
        verts.append((0.22 * math.cos(a), 0.0, 0.22 * math.sin(a)))
    for m in range(6):
        tris.append((centre, centre + 1 + (m + 1) % 6, centre + 1 + m))
    for m in range(6):
        a = math.pi / 3 * m
        ca, sa = math.cos(a), math.sin(a)
        strip(0.15 * ca, 0.15 * sa, ca, sa, 0.12)
        for at, span in ((0.45, 0.3), (0.7, 0.22)):
            bx, bz = at * ca, at * sa
            for side in (1.0, -1.0):
                b = a + side * math.pi / 3
                strip(bx, bz, bx + span * math.cos(b), bz + span * math.sin(b), 0.08)
    lines = ["# lawine snow flake: unit radius, x-z plane, two-sided (tools/make_resources.py)"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in verts]
    lines += ["vn 0 1 0", "vn 0 -1 0"]
    for a, b, c in tris:
        # wound so (b - a) x (c - a) points up (+y) on the top side (normal 1), reversed underneath (normal 2)
        up, down = ((a, c, b), (a, b, c)) if _up(verts, a, c, b) else ((a, b, c), (a, c, b))
        lines.append("f " + " ".join(f"{k + 1}//1" for k in up))
        lines.append("f " + " ".join(f"{k + 1}//2" for k in down))
    path.write_text("\n".join(lines) + "\n")


def _up(verts: list[tuple[float, float, float]], a: int, b: int, c: int) -> bool:
    (ax, _, az), (bx, _, bz), (cx, _, cz) = verts[a], verts[b], verts[c]
    # y component of (b - a) x (c - a)
    return (bz - az) * (cx - ax) - (bx - ax) * (cz - az) > 0


def main() -> None:
    out = ROOT / "resources"
    out.mkdir(exist_ok=True)
    write_dem(out / "slope.asc", slope_heights(), 2.0, xllcorner=2_600_000.0, yllcorner=1_180_000.0, decimals=2)
    write_terrain_obj(out / "terrain.obj")
    write_flake_obj(out / "flake.obj")
    print(f"wrote {out / 'slope.asc'}, {out / 'terrain.obj'}, {out / 'flake.obj'}")


if __name__ == "__main__":
    main()
