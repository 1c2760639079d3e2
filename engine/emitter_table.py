"""The ``emitter`` entity table: a region that releases particles, all at once or at a rate.

::

    [[entities]]
    name = "release"
    [entities.emitter]
    count = 20000                  # particles in total (the block's capacity)
    rate = 500.0                   # per second; leave out to release all at once when the scene is built
    box = { min = [-10.0, 0.0, -10.0], max = [10.0, 2.0, 10.0] }   # m, axis-aligned region ...
    # polygon = [[x, z], ...]      # ... or a polygon in x-z (at least 3 corners) with
    # y = [0.0, 2.0]               #     a height range, m
    on_terrain = true              # y values are heights above the terrain surface (needs a terrain
                                   # entity listed earlier); particles rest on it at y = 0
    layout = "lattice"             # "random" (uniform, may overlap) or "lattice" (cubic, no overlap)
    # spacing = 0.25               # m, lattice spacing (default: 2 * largest radius * 1.02)
    radius = { uniform = [0.08, 0.12] }   # m: a number, or uniform = [lo, hi],
                                          # normal = [mean, sd], lognormal = [median, sigma]
    density = 400.0                # kg/m^3, a number or a distribution (or mass = ... in kg, not both)
    velocity = [0.0, 0.0, 0.0]     # m/s, initial velocity of every particle
    velocity_jitter = 0.0          # m/s, plus uniform noise in [-j, j] per component
    restitution = 0.2              # e in [0, 1]
    friction = 0.6                 # Coulomb mu >= 0
    drag = 1.0                     # factor >= 0 on the drag system's coefficients (the flakes' shape)
    collide = true                 # give the block a Collider
    followers = 0                  # render-only flakes drawn around each particle
    follower_jitter = 0.3          # m, how far followers scatter (default 3 mean radii)

Distributions are truncated so every value is bounded: ``normal`` and
``lognormal`` are clipped at 4 standard deviations (of the underlying normal
for lognormal: ``r = median * exp(sigma * N(0, 1))``). A distribution that can
reach zero or below for a positive quantity is an error.

Placement. ``random``: centres uniform in the region (rejection sampling for a
polygon); with ``on_terrain`` the height above the surface is uniform in the
y range. ``lattice``: a cubic lattice of the given spacing with every centre
inside the region (edges included): centred in x and z, its bottom layer at
the region's lowest y; filled bottom layer first; too few lattice sites for
``count`` is an error. On the terrain a particle
of radius ``r`` at height ``t`` above the surface sits at
``y = s(x, z) + r / n_y + t`` (s the surface height, n_y the normal's y
part): at ``t = 0`` it rests on the plane of the surface triangle under its
centre, which is the plane the terrain contact resolves against, whatever its
radius. A lattice's upper layers sit at ``y = s + r_max / n_y + t`` (``r_max``
the radius distribution's bound), so the spheres of a column keep at least the
spacing between their centres, and the lattice columns never overlap each other
(their horizontal separation is already the spacing). In a concave cell a
neighbouring triangle can cut into a sphere by a few per cent of its radius;
the terrain contact, which looks only at the triangle under the centre, does
not see it, so nothing moves at the start.
With several terrains (listed before the emitter) it rests on the highest of
those under it.

Random draws are made when the scene is built. Each emitter draws from a
generator of its own, seeded by ``[scene] seed`` and the entity's place in
``[[entities]]`` (numpy's ``SeedSequence(seed, spawn_key=(EMITTER_STREAMS, index))``): the
same scene gives the same particles, and changing one emitter (its count,
a distribution, its region) leaves every other emitter's particles as they
were. (``scene.rng`` is left to plugins.)
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np

from components.emitter import Emitter
from components.particles import Collider, ParticleBlock
from components.terrain import Terrain
from engine.entities import EntityBuild, entity_table
from engine.particles_table import DEFAULT_DENSITY, MAX_MASS, MIN_MASS, add_block_components, check_mass, sphere_mass
from engine.schema import (
    COORDINATE,
    INVALID,
    MAX_VELOCITY,
    VELOCITY,
    Array,
    Bool,
    Choice,
    Context,
    Custom,
    Field,
    Float,
    Int,
    Table,
    Vec,
    _as_float,
)

if TYPE_CHECKING:
    from engine.scene import Scene

#: most particles one emitter may release
MAX_COUNT = 50_000_000
#: normal and lognormal draws are clipped at this many standard deviations
CLIP_SD = 4.0


# -- distributions ------------------------------------------------------------------------------
def _dist_kind(what: str, upper: float = math.inf, zero: bool = False) -> Custom:
    """A positive quantity: a number, or {uniform = [lo, hi]}, {normal = [mean, sd]}, {lognormal = [median, sigma]}.
    ``zero``: the distribution may reach 0 (a coefficient: uniform from 0, a normal clipped at 0)."""

    def convert(value: Any, ctx: Context, key: str) -> Any:
        expects = f"a number > 0 or a table with one of uniform, normal, lognormal ({what})"
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = _as_float(value)  # (an integer past the float range: inf, refused below)
            if not (math.isfinite(value) and 0 < value <= upper):
                return ctx.expected(key, f"a number > 0 and <= {upper:g} ({what})", value)
            return ("const", value, 0.0)
        if not isinstance(value, dict) or len(value) != 1:
            return ctx.expected(key, expects, value)
        (name, pair), = value.items()
        if name not in ("uniform", "normal", "lognormal"):
            return ctx.expected(key, expects, value)
        ok = (
            isinstance(pair, list) and len(pair) == 2
            and all(isinstance(p, (int, float)) and not isinstance(p, bool) and math.isfinite(_as_float(p))
                    for p in pair)
        )
        if not ok:
            return ctx.expected(f"{key}.{name}", "a list of two finite numbers", pair)
        a, b = float(pair[0]), float(pair[1])
        low = "<=" if zero else "<"
        if name == "uniform" and not ((0 <= a if zero else 0 < a) and a <= b):
            return ctx.problem(f"{key}.uniform", f"expected [lo, hi] with 0 {low} lo <= hi, found {pair}")
        if name == "normal" and not (b >= 0 and (a - CLIP_SD * b >= 0 if zero else a - CLIP_SD * b > 0)):
            return ctx.problem(
                f"{key}.normal", f"[mean, sd] must have sd >= 0 and mean - {CLIP_SD:g} sd {'>=' if zero else '>'} 0 "
                f"(the clipped distribution must stay {'>= 0' if zero else 'positive'}), found {pair}",
            )
        if name == "lognormal" and not (a > 0 and b >= 0):
            return ctx.problem(f"{key}.lognormal", f"expected [median > 0, sigma >= 0], found {pair}")
        dist = (name, a, b)
        if not math.isfinite(dist_max(dist)):
            return ctx.problem(f"{key}.{name}", f"{pair}: its largest values (at {CLIP_SD:g} standard deviations) "
                               "are beyond the float range")
        if dist_max(dist) > upper:
            return ctx.problem(key, f"values reach {dist_max(dist):g}, above the limit {upper:g} ({what})")
        return dist

    return Custom(func=convert, expects=f"a number or a distribution ({what})")


def _coefficient_kind(what: str, upper: float = math.inf) -> Custom:
    """A coefficient >= 0 (restitution, friction, drag): a number in [0, upper], or a distribution as above
    that may reach 0 (``{uniform = [0.0, 0.5]}``)."""
    positive = _dist_kind(what, upper, zero=True)

    def convert(value: Any, ctx: Context, key: str) -> Any:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = _as_float(value)
            if not (math.isfinite(value) and 0 <= value <= upper):
                bound = f" and <= {upper:g}" if math.isfinite(upper) else ""
                return ctx.expected(key, f"a number >= 0{bound} ({what})", value)
            return ("const", value, 0.0)
        if not isinstance(value, dict):
            return ctx.expected(key, f"a number >= 0 or a table with one of uniform, normal, lognormal ({what})",
                                value)
        return positive.func(value, ctx, key)

    return Custom(func=convert, expects=f"a number or a distribution ({what})")


def _terrain_collides(scene: Scene) -> bool:
    """Whether the scene lists a terrain collision system (then particles under a surface are pushed out)."""
    from systems.terrain import TerrainCollision

    return any(issubclass(spec.cls, TerrainCollision) for spec in scene.spec.systems)


def _terrains(scene: Scene, build: EntityBuild) -> list[Terrain]:
    """The terrains an emitter's particles meet: those of the entities listed before, then one on the
    emitter's own entity (built before it, not yet in the world)."""
    return [t for _, (t,) in scene.components(Terrain)] + [c for c in build.components if isinstance(c, Terrain)]


def _terrain_failed(ctx: Context) -> bool:
    """Whether a terrain table has reported a problem (so it built no terrain)."""
    return any(re.match(r"entities\[\d+\]\.terrain\b", p.key) for p in ctx.problems)


def dist_max(dist: tuple[str, float, float]) -> float:
    """Largest value a (clipped) distribution can produce."""
    name, a, b = dist
    if name == "const":
        return a
    if name == "uniform":
        return b
    if name == "normal":
        return a + CLIP_SD * b
    try:
        return a * math.exp(CLIP_SD * b)
    except OverflowError:  # (a sigma in the hundreds: past the float range)
        return math.inf


def dist_min(dist: tuple[str, float, float]) -> float:
    """Smallest value a (clipped) distribution can produce."""
    name, a, b = dist
    if name in ("const", "uniform"):
        return a
    if name == "normal":
        return a - CLIP_SD * b
    try:
        return a * math.exp(-CLIP_SD * b)
    except OverflowError:
        return math.inf


def _mass_range_refused(values: dict[str, Any], ctx: Context, key: str, count: int) -> bool:
    """Refuse masses that can fall outside :data:`MIN_MASS` .. :data:`MAX_MASS` kg anywhere in the
    range the distributions can draw (``mass``, or ``density`` times the radii's volumes), not only in
    the draws this seed made: whether a scene is valid must not depend on its seed."""
    if values["mass"] is not None:
        low, high, where, given = dist_min(values["mass"]), dist_max(values["mass"]), f"{key}.mass", "mass"
    else:
        density = values["density"] if values["density"] is not None else ("const", DEFAULT_DENSITY, 0.0)
        low = float(sphere_mass(np.float64(dist_min(density)), np.float64(dist_min(values["radius"]))))
        high = float(sphere_mass(np.float64(dist_max(density)), np.float64(dist_max(values["radius"]))))
        where, given = f"{key}.density", "density and radius give a mass"
    if low >= MIN_MASS and high <= MAX_MASS:
        return False
    found = (f"{given}{' of' if given != 'mass' else ''} {low:g} kg for {count} particle(s)" if low == high
             else f"{given} from {low:g} to {high:g} kg (the distributions' whole range)")
    ctx.problem(where, f"{found}; expected a finite mass of at least {MIN_MASS:g} kg and at most {MAX_MASS:g} kg")
    return True


def dist_mean(dist: tuple[str, float, float]) -> float:
    name, a, b = dist
    if name == "uniform":
        return 0.5 * (a + b)
    if name == "lognormal":
        try:
            return a * math.exp(0.5 * b * b)
        except OverflowError:
            return math.inf
    return a


def sample(dist: tuple[str, float, float], n: int, rng: np.random.Generator) -> np.ndarray:
    """n draws of a distribution (clipped at CLIP_SD standard deviations)."""
    name, a, b = dist
    if name == "const":
        return np.full(n, a)
    if name == "uniform":
        return rng.uniform(a, b, n)
    z = np.clip(rng.standard_normal(n), -CLIP_SD, CLIP_SD)
    if name == "normal":
        return a + b * z
    return a * np.exp(b * z)


SCHEMA = {
    "count": Field(Int(ge=1, le=MAX_COUNT), doc="particles in total"),
    "rate": Field(Float(gt=0.0), default=None, doc="particles per second (default: all at once)", unit="1/s"),
    "box": Field(
        Table({"min": Field(Vec(3, COORDINATE), doc="corner", unit="m"),
               "max": Field(Vec(3, COORDINATE), doc="corner", unit="m")}),
        default=None, doc="axis-aligned region {min, max}",
    ),
    "polygon": Field(Array(2, COORDINATE), default=None, doc="region in x-z, [[x, z], ...]", unit="m"),
    "y": Field(Vec(2, COORDINATE), default=None, doc="height range of a polygon region", unit="m"),
    "on_terrain": Field(Bool(), default=False, doc="heights are above the terrain surface"),
    "layout": Field(Choice(("random", "lattice")), default="random", doc="random or lattice (no overlap)"),
    "spacing": Field(Float(gt=0.0), default=None, doc="lattice spacing (default 2.04 x largest radius)", unit="m"),
    "radius": Field(_dist_kind("radius, m", upper=1e4), default=("const", 0.1, 0.0), doc="radius", unit="m"),
    "density": Field(_dist_kind("density, kg/m^3"), default=None, doc=f"density (default {DEFAULT_DENSITY:g})",
                     unit="kg/m^3"),
    "mass": Field(_dist_kind("mass, kg"), default=None, doc="mass, instead of density", unit="kg"),
    "velocity": Field(Vec(3, VELOCITY), default=None, doc="initial velocity", unit="m/s"),
    "velocity_jitter": Field(Float(ge=0.0, le=1e5), default=0.0, doc="uniform noise per velocity component",
                             unit="m/s"),
    "restitution": Field(_coefficient_kind("restitution", upper=1.0), default=("const", 0.5, 0.0),
                         doc="coefficient of restitution in [0, 1], or a distribution"),
    "friction": Field(_coefficient_kind("friction"), default=("const", 0.3, 0.0),
                      doc="Coulomb friction coefficient >= 0, or a distribution"),
    "drag": Field(_coefficient_kind("drag factor", upper=1e6), default=("const", 1.0, 0.0),
                  doc="factor >= 0 on the drag system's coefficients (shape), or a distribution"),
    "collide": Field(Bool(), default=None,
                     doc="give the block a Collider (default true; with a particles table, as that says)"),
    "followers": Field(Int(ge=0, le=64), default=0, doc="render-only flakes per particle"),
    "follower_jitter": Field(Float(ge=0.0, le=1e4), default=None, doc="follower scatter (default 3 mean radii)",
                             unit="m"),
}


# -- regions ------------------------------------------------------------------------------------
#: the first word of every emitter's spawn key: ``scene.rng.spawn(k)`` hands out the keys ``(i,)``, so a
#: plugin spawning streams from the scene's generator gets none an emitter uses (the bytes of "emit")
EMITTER_STREAMS = 0x656D6974


def emitter_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of the emitter on entity ``index``: one stream per entity, from the scene's seed."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(EMITTER_STREAMS, index)))


def in_polygon(px: np.ndarray, pz: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule point-in-polygon test, vectorised over points (loop over the few edges)."""
    inside = np.zeros(px.shape, dtype=bool)
    m = poly.shape[0]
    for k in range(m):
        (x1, z1), (x2, z2) = poly[k], poly[(k + 1) % m]
        crosses = (z1 > pz) != (z2 > pz)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x1 + (pz - z1) * (x2 - x1) / (z2 - z1)
        inside ^= crosses & (px < x_at)
    return inside


def on_boundary(px: np.ndarray, pz: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Points on an edge of the polygon (within 1e-9 of its size, for rounding), vectorised over points."""
    tol = 1e-9 * max(float(np.ptp(poly[:, 0])), float(np.ptp(poly[:, 1])), 1e-300)
    near = np.zeros(px.shape, dtype=bool)
    m = poly.shape[0]
    for k in range(m):
        (x1, z1), (x2, z2) = poly[k], poly[(k + 1) % m]
        ex, ez = x2 - x1, z2 - z1
        length2 = ex * ex + ez * ez
        t = np.clip(((px - x1) * ex + (pz - z1) * ez) / length2, 0.0, 1.0) if length2 > 0 else np.zeros(px.shape)
        near |= np.hypot(px - (x1 + t * ex), pz - (z1 + t * ez)) <= tol
    return near


def in_region(px: np.ndarray, pz: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Points inside the polygon (even-odd rule) or on its edges: the region, edges included."""
    return in_polygon(px, pz, poly) | on_boundary(px, pz, poly)


def _polygon_area(poly: np.ndarray) -> float:
    """The shoelace area, m^2: the enclosed area of a simple polygon (either winding)."""
    x, z = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def without_repeats(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corners without consecutive repeats (a closing corner equal to the first included, as GIS
    files write them: a zero-length edge encloses nothing and would look like two edges touching),
    and each kept corner's row in ``poly`` (the first of a run of equal corners, so a closing repeat
    is the one dropped)."""
    keep = np.any(poly != np.roll(poly, -1, axis=0), axis=1)  # (unlike the next corner)
    rows = np.flatnonzero(keep) if keep.any() else np.zeros(1, dtype=np.int64)
    return poly[rows], rows


#: the most corners a polygon region may have (a region, not a survey: simplify finer outlines)
MAX_POLYGON_CORNERS = 10_000


def crossing_edges(poly: np.ndarray) -> tuple[int, int] | None:
    """Two edges (k, l), k < l, edge k from corner k to k + 1, that are not neighbours and meet
    (cross, touch or overlap), or None for a simple polygon.

    Segments p1 p2 and q1 q2 meet when each one's ends are not strictly on the same side of the
    other (orientation signs of the 2-D cross products), or, for collinear ends, when the
    bounding boxes overlap. The signs are those of floating-point products: a corner within
    rounding of another edge's line (some 1e-13 of the coordinates) may be taken as touching it,
    and the polygon refused. Only edges whose bounding boxes overlap are tested: with the edges
    sorted by their lowest x, those an edge's box can reach in x follow it in one run (a sweep).
    """
    m = poly.shape[0]
    a, b = poly, np.roll(poly, -1, axis=0)  # edge k: a[k] -> b[k]
    lo, hi = np.minimum(a, b), np.maximum(a, b)  # each edge's bounding box
    by_x = np.argsort(lo[:, 0], kind="stable")
    lowest_x = lo[by_x, 0]

    def orient(p, q, r):  # sign of (q - p) x (r - p)
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    def between(p, q, r):  # r inside the bounding box of p q (for collinear r)
        return ((np.minimum(p[..., 0], q[..., 0]) <= r[..., 0]) & (r[..., 0] <= np.maximum(p[..., 0], q[..., 0]))
                & (np.minimum(p[..., 1], q[..., 1]) <= r[..., 1]) & (r[..., 1] <= np.maximum(p[..., 1], q[..., 1])))

    for place in range(m):
        k = int(by_x[place])
        reach = int(np.searchsorted(lowest_x, hi[k, 0], side="right"))  # later edges starting within k's x
        others = by_x[place + 1 : reach]
        others = others[(lo[others, 1] <= hi[k, 1]) & (hi[others, 1] >= lo[k, 1])]  # boxes meet in z too
        others = others[(others != (k + 1) % m) & (others != (k - 1) % m)]  # not k's neighbours
        if others.size == 0:
            continue
        p1, p2 = a[k], b[k]
        q1, q2 = a[others], b[others]
        o1, o2 = orient(p1, p2, q1), orient(p1, p2, q2)
        o3, o4 = orient(q1, q2, p1), orient(q1, q2, p2)
        meet = (o1 * o2 < 0) & (o3 * o4 < 0)
        meet |= (o1 == 0) & between(p1, p2, q1)
        meet |= (o2 == 0) & between(p1, p2, q2)
        meet |= (o3 == 0) & between(q1, q2, p1)
        meet |= (o4 == 0) & between(q1, q2, p2)
        if meet.any():
            other = int(others[np.argmax(meet)])
            return min(k, other), max(k, other)
    return None


#: a random layout samples a polygon region by rejection from its bounding box: a polygon covering
#: less than this fraction of its box (area / box area) is refused as too thin
REJECTION_FLOOR = 1e-4
#: the most points drawn at once while sampling by rejection
REJECTION_BATCH = 4_000_000


def _coverage(poly: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The share of its x-z bounding box a simple polygon covers (area / box area)."""
    return _polygon_area(poly) / float((hi[0] - lo[0]) * (hi[2] - lo[2]))


def _place_random(n, lo, hi, poly, rng, coverage=1.0):
    """n uniform points: x, z in the box (or polygon), t in [lo.y, hi.y]. A polygon is sampled by
    rejection from its bounding box, in batches sized by the share of the box it covers
    (``coverage``, :func:`_coverage`; checked >= :data:`REJECTION_FLOOR`)."""
    if poly is None:
        return rng.uniform(lo, hi, (n, 3))
    parts, found = [], 0
    while found < n:
        size = min(REJECTION_BATCH, math.ceil(1.2 * (n - found) / coverage) + 64)
        batch = rng.uniform(lo, hi, (size, 3))
        batch = batch[in_polygon(batch[:, 0], batch[:, 2], poly)]
        parts.append(batch)
        found += batch.shape[0]
    return np.concatenate(parts)[:n]


#: the most lattice sites one layer of an emitter's region may have before it is refused
MAX_LAYER_SITES = 20_000_000


def _place_lattice(lo, hi, poly, spacing, count):
    """Cubic lattice sites with centres in the region: centred in x and z, from the bottom in y.

    Ordered bottom layer first (then z, then x), so a partly used lattice fills from the ground up.
    Only the layers needed for ``count`` particles are made; ``None`` if a single layer would have
    more than :data:`MAX_LAYER_SITES` sites (spacing far too small for the region).
    """
    axes = []
    for d in range(3):
        span = hi[d] - lo[d]
        steps = float(span) / spacing  # (Python floats: inf on overflow, no warning)
        if not math.isfinite(steps):
            if d != 1:  # (a spacing so small the count overflows: far too many sites in a layer)
                return None
            steps = float(count)  # (in height: at most count layers are made)
        k = math.floor(steps + 1e-9) + 1
        start = lo[d] if d == 1 else lo[d] + 0.5 * (span - (k - 1) * spacing)
        axes.append((start, k))
    (x0, kx), (y0, ky), (z0, kz) = axes
    if kx * kz > MAX_LAYER_SITES:
        return None
    zs, xs = np.meshgrid(z0 + spacing * np.arange(kz), x0 + spacing * np.arange(kx), indexing="ij")
    layer = np.stack([xs.ravel(), zs.ravel()], axis=1)
    if poly is not None:
        layer = layer[in_region(layer[:, 0], layer[:, 1], poly)]  # (sites on an edge belong to it)
    if layer.shape[0] == 0:
        return np.zeros((0, 3))
    layers = min(ky, -(-count // layer.shape[0]))  # ceil(count / sites per layer), at most ky
    ys = y0 + spacing * np.repeat(np.arange(layers), layer.shape[0])
    tiled = np.tile(layer, (layers, 1))
    return np.stack([tiled[:, 0], ys, tiled[:, 1]], axis=1)


def _polygon_region(corners: np.ndarray, ctx: Context, key: str) -> np.ndarray | None:
    """The polygon's corners without repeats, or None when they make no region (the problem said)."""
    if corners.shape[0] > MAX_POLYGON_CORNERS:
        ctx.problem(f"{key}.polygon", f"{corners.shape[0]:,} corners, more than the "
                    f"{MAX_POLYGON_CORNERS:,} a region may have: simplify the outline")
        return None
    poly, corner_rows = without_repeats(corners)
    crossing = crossing_edges(poly) if poly.shape[0] >= 3 else None
    if crossing is not None:
        first, second = (int(corner_rows[e]) for e in crossing)
        ctx.problem(f"{key}.polygon", f"its edges from corner {first} and from corner {second} (counted from 0, "
                    "each to the next corner) cross or touch: give a simple polygon, one outline that does "
                    "not meet itself")
        return None
    if poly.shape[0] < 3 or _polygon_area(poly) <= 0.0:
        ctx.problem(f"{key}.polygon", "a polygon needs at least 3 distinct corners enclosing some area")
        return None
    return poly


@entity_table(
    "emitter", SCHEMA, "a region that releases particles (all at once or at a rate)", after=("particles", "terrain")
)
def build_emitter(values: dict[str, Any], ctx: Context, key: str, scene: Scene, build: EntityBuild) -> None:
    if "count" not in values:
        return
    count = values["count"]
    before = len(ctx.problems)
    # region: box or polygon + y
    has_box, has_poly = values.get("box") is not None, values.get("polygon") is not None
    if has_box == has_poly:
        if "box" in values and "polygon" in values:
            ctx.problem(key, "give exactly one region: box = {min, max} or polygon = [[x, z], ...] with y")
        return
    if has_box:
        lo, hi = values["box"]["min"], values["box"]["max"]
        poly = None
        if (hi < lo).any():
            ctx.problem(f"{key}.box", f"max {hi.tolist()} must be >= min {lo.tolist()} in every axis")
        if values["y"] is not None:
            ctx.problem(f"{key}.y", "y is for polygon regions; a box has its own min/max")
    else:
        yr = values["y"] if values["y"] is not None else np.zeros(2)
        if yr[1] < yr[0]:
            ctx.problem(f"{key}.y", f"expected [low, high] with low <= high, found {yr.tolist()}")
        poly = _polygon_region(values["polygon"], ctx, key)  # (None: its problem is said; the others below too)
        if poly is not None:
            lo = np.array([poly[:, 0].min(), yr[0], poly[:, 1].min()])
            hi = np.array([poly[:, 0].max(), yr[1], poly[:, 1].max()])
        else:
            lo = hi = None
    if values["mass"] is not None and values["density"] is not None:
        ctx.problem(f"{key}.mass", "give mass or density, not both")
    if values["spacing"] is not None and values["layout"] != "lattice":
        ctx.problem(f"{key}.spacing", 'spacing is for layout = "lattice"; a random layout has none')
    if values["layout"] == "lattice" and values["spacing"] is not None and "radius" in values:
        r_max = dist_max(values["radius"])
        if values["spacing"] < 2.0 * r_max:
            ctx.problem(f"{key}.spacing", f"lattice spacing {values['spacing']:g} m is less than the largest diameter "
                        f"{2 * r_max:g} m: particles would overlap")
    if lo is None:
        return
    terrain = scene.resources.get("terrain")  # (the first terrain, also one on this very entity)
    region_key = f"{key}.box" if has_box else f"{key}.y"  # (where the heights were given)
    if values["on_terrain"] and lo[1] < 0.0:
        ctx.problem(region_key, f"with on_terrain the heights are above the surface (0: resting on it); {lo[1]:g} m "
                    "would bury particles in the terrain")
    if values["on_terrain"] and terrain is None:
        if not _terrain_failed(ctx):  # (a terrain that failed to build has said so already)
            ctx.problem(f"{key}.on_terrain", "needs a terrain: on this entity, or on one listed before it in "
                        "[[entities]]")
        return
    if len(ctx.problems) > before or "radius" not in values:
        return

    rng = emitter_rng(scene.seed, build.index)
    radius_dist = values["radius"]
    r_max = dist_max(radius_dist)
    # positions: t = height above the surface when on terrain
    if values["layout"] == "lattice":
        spacing = values["spacing"] if values["spacing"] is not None else 2.0 * r_max * 1.02  # (checked above)
        sites = _place_lattice(lo, hi, poly, spacing, count)
        if sites is None:
            ctx.problem(
                f"{key}.spacing", f"lattice spacing {spacing:g} m is far too small for the region: one layer would "
                f"hold more than {MAX_LAYER_SITES:,} sites",
            )
            return
        if sites.shape[0] < count:
            ctx.problem(
                f"{key}.count", f"the region holds only {sites.shape[0]} lattice sites at spacing {spacing:g} m, "
                f"fewer than count = {count}: enlarge the region or lower count",
            )
            return
        pos = sites[:count].copy()
    else:
        coverage = 1.0 if poly is None else _coverage(poly, lo, hi)
        if coverage < REJECTION_FLOOR:
            ctx.problem(f"{key}.polygon", f"the polygon covers {coverage:.3g} of its bounding box, less than "
                        f"{REJECTION_FLOOR:g}: too thin to place particles in at random (give a wider region, "
                        'or layout = "lattice")')
            return
        pos = _place_random(count, lo, hi, poly, rng, coverage)
    radius = sample(radius_dist, count, rng)
    if values["on_terrain"]:
        # rest on the surface: each sphere at normal distance r (its own radius) from the triangle's
        # plane, plus the height t; a lattice's upper layers at r_max, so a column's spheres keep the
        # lattice spacing (>= 2 r_max) between their centres whatever their radii. Where several
        # terrains (listed before) cover the point, on the highest of them.
        terrains = _terrains(scene, build)  # (the first of them is ``terrain``)
        lift = radius if values["layout"] != "lattice" else np.where(pos[:, 1] > lo[1], r_max, radius)  # m
        rest = np.full(count, -np.inf)
        for ground_terrain in terrains:
            s, n = ground_terrain.sample(pos[:, 0], pos[:, 2])
            rest = np.fmax(rest, s + lift / n[:, 1])  # (NaN off this terrain: the others decide)
        off = ~np.isfinite(rest)
        if off.any():
            extents = "; ".join("x in [{:g}, {:g}], z in [{:g}, {:g}]".format(*t.extent) for t in terrains)
            where = "the terrain's extent" if len(terrains) == 1 else "every terrain's extent"
            ctx.problem(key, f"{int(off.sum())} particles lie outside {where} {extents}")
            return
        pos[:, 1] = rest + pos[:, 1]
    elif values["collide"] is not False and _terrain_collides(scene):
        for ground_terrain in _terrains(scene, build):  # (every terrain listed before, and one on this entity)
            ground = ground_terrain.height_at(pos[:, 0], pos[:, 2])  # (NaN off the terrain: not below it)
            buried = pos[:, 1] < ground
            if buried.any():
                ctx.problem(region_key, f"{int(buried.sum())} particles would start with their centre below the "
                            f"surface of terrain {ground_terrain.name!r}: raise the region, or use on_terrain = "
                            "true for heights above the surface")
                return
    if _mass_range_refused(values, ctx, key, count):  # (judged on the distributions' ranges: whatever the seed draws)
        return
    if values["mass"] is not None:
        mass = sample(values["mass"], count, rng)
        if check_mass(mass, ctx, f"{key}.mass", derived=False) is INVALID:
            return
    else:
        density = values["density"] if values["density"] is not None else ("const", DEFAULT_DENSITY, 0.0)
        mass = sphere_mass(sample(density, count, rng), radius)
        if check_mass(mass, ctx, f"{key}.density") is INVALID:
            return
    vel = np.zeros((count, 3)) if values["velocity"] is None else np.tile(values["velocity"], (count, 1))
    reach = float(np.abs(vel[0]).max(initial=0.0)) + values["velocity_jitter"]
    if reach > MAX_VELOCITY:  # (each alone is within the bound; together they may not be)
        ctx.problem(f"{key}.velocity_jitter", f"velocity plus velocity_jitter reach {reach:g} m/s, more than "
                    f"{MAX_VELOCITY:g} m/s")
        return
    if values["velocity_jitter"] > 0:
        j = values["velocity_jitter"]
        vel = vel + rng.uniform(-j, j, (count, 3))

    block = build.find(ParticleBlock)
    if block is None:
        block = ParticleBlock(count, name=build.name, ids=scene.ids)
        add_block_components(build, block, values["collide"] is not False)
    elif values["collide"] is not None and values["collide"] != any(isinstance(c, Collider) for c in build.components):
        ctx.problem(f"{key}.collide", f"collide = {str(values['collide']).lower()}, but the entity's particles table "
                    "(whose block the emitter fills) says otherwise: give collide once, in the particles table")
        return
    elif block.free < count:
        ctx.problem(
            f"{key}.count", f"the entity's particle block has {block.free} free rows, fewer than count = {count} "
            "(raise particles.capacity)",
        )
        return
    jitter = values["follower_jitter"]
    emitter = Emitter(
        block=block,
        position=pos,
        velocity=vel,
        radius=radius,
        mass=mass,
        # drawn last, so adding a distribution here leaves this emitter's other draws unchanged
        restitution=sample(values["restitution"], count, rng),
        friction=sample(values["friction"], count, rng),
        drag=sample(values["drag"], count, rng),
        rate=values["rate"],
        layout=values["layout"],
        followers=values["followers"],
        follower_jitter=3.0 * dist_mean(radius_dist) if jitter is None else jitter,
    )
    if emitter.rate is None:
        emitter.release(count)
    build.components.append(emitter)
