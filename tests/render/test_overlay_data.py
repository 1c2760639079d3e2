"""What the overlays draw, checked against brute force and geometry (no OpenGL needed)."""

import math

import numpy as np
import pytest

from systems.debug_cells import occupied_cells
from systems.debug_grid import grid_segments, nice_spacing
from systems.render_terrain import sky_visibility

INCLINE = """
[scene]
name = "contacts"
[systems.integrate]
[[entities]]
name = "ground"
[entities.terrain]
function = "incline"
size = [20.0, 20.0]
cell = 1.0
angle = 30.0
[[entities]]
name = "balls"
[entities.particles]
position = [[0.0, 0.0, 0.0]]
radius = 0.5
capacity = 8
"""


def test_occupied_cells_equal_brute_force():
    rng = np.random.default_rng(5)
    x = rng.uniform(-3, 7, (400, 3))
    lo, h = x.min(axis=0), 0.7
    cells = occupied_cells(x, lo, h)
    brute = {tuple(math.floor((p[d] - lo[d]) / h) for d in range(3)) for p in x}
    assert {tuple(c) for c in cells} == brute and len(cells) == len(brute)


def test_grid_lines_cover_the_box_at_nice_spacing():
    assert [nice_spacing(e) for e in (20.0, 33.0, 90.0, 0.5)] == [1.0, 2.0, 5.0, 0.05]
    seg = grid_segments(np.array([-3.2, 0, -1.0]), np.array([4.1, 0, 2.5]), -1.0, 1.0)
    xs = sorted({float(s[0]) for s in seg if s[0] == s[3]})
    assert xs[0] <= -3.2 and xs[-1] >= 4.1 and np.allclose(np.diff(xs), 1.0)
    assert np.all(seg[:, 1] == -1.0) and np.all(seg[:, 4] == -1.0)


def test_sky_visibility_darkens_valleys_and_leaves_planes_open():
    flat = sky_visibility(np.zeros((20, 20)), 1.0)
    assert np.allclose(flat, 1.0)
    tilted = np.add.outer(np.zeros(20), np.arange(20) * 0.5)  # a plane: as open as flat ground, away from edges
    assert np.allclose(sky_visibility(tilted, 1.0).reshape(20, 20)[:, 17:-17], 1.0)
    v = np.abs(np.arange(41) - 20.0)[None, :].repeat(5, 0)  # a V valley along z
    vis = sky_visibility(v, 1.0).reshape(5, 41)
    assert vis[2, 20] < vis[2, 10] < 1.0 + 1e-12 and vis[2, 20] < 0.9


def test_terrain_contacts_follow_the_collision_gap(make_scene):
    from systems.debug_contacts import terrain_contacts

    scene = make_scene(INCLINE)
    t = scene.resources["terrain"]
    block = scene.blocks()[0]
    block.kill(np.ones(block.count, bool))
    # Points on the incline, and particles placed r (touching), r + 1 mm (touching within 5 % of r)
    # and 2 r (not touching) away along the plane's normal.
    foot = np.array([[1.3, 0.0, -2.2], [-4.0, 0.0, 3.5], [2.0, 0.0, 6.0]])
    foot[:, 1] = t.height_at(foot[:, 0], foot[:, 2])
    n = t.normal_at(foot[:, 0], foot[:, 2])
    r = 0.5
    centres = foot + n * np.array([[r], [r + 0.001], [2 * r]])
    block.spawn(position=centres, radius=np.full(3, r))
    points, normals = terrain_contacts(scene)
    assert points.shape == (2, 3)
    assert points == pytest.approx(foot[:2], abs=1e-9)
    # The incline falls towards +x at 30 degrees: its normal is (sin 30, cos 30, 0).
    assert normals == pytest.approx(np.array([[0.5, math.sqrt(3) / 2, 0.0]] * 2))


def test_emitter_boxes_come_from_the_emitter():
    from systems.debug_emitters import emitter_box

    class Region:
        def box(self):
            return [0, 1, 2], [3, 4, 5]

    lo, hi = emitter_box(Region())
    assert lo.tolist() == [0, 1, 2] and hi.tolist() == [3, 4, 5]

    class Sphere:
        center = (1.0, 2.0, 3.0)
        radius = 2.0

    lo, hi = emitter_box(Sphere())
    assert lo.tolist() == [-1.0, 0.0, 1.0] and hi.tolist() == [3.0, 4.0, 5.0]
    assert emitter_box(object()) is None


def test_missing_or_broken_flake_mesh_is_a_scene_error_naming_file_and_key(make_scene, tmp_path):
    from engine.errors import SceneError

    base = (
        '[systems.integrate]\n[systems.render]\nflake_mesh = "{}"\n'
        "[[entities]]\nparticles = {{ position = [[0.0, 0.0, 0.0]] }}\n"
    )
    with pytest.raises(SceneError) as err:
        make_scene(base.format("nowhere/flake.obj"))
    assert "systems.render.flake_mesh" in str(err.value) and "flake.obj" in str(err.value)
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    with pytest.raises(SceneError, match=r"broken\.obj"):
        make_scene(base.format(broken), name="broken.toml")


@pytest.mark.parametrize(("text", "said"), [
    ("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "its faces have no area: a flake drawn from it is invisible"),
    ("v 0 0 0\nv 100 0 0\nv 0 100 0\nf 1 2 3\n", "its farthest vertex is 100 from its origin"),
    ("v 0 0 0\nv 0.001 0 0\nv 0 0.001 0\nf 1 2 3\n", "its farthest vertex is 0.001 from its origin"),
    # (a loose vertex, drawn by no face, neither makes it large enough nor too large)
    ("v 0 0 0\nv 0.001 0 0\nv 0 0.001 0\nv 1 0 0\nf 1 2 3\n", "its farthest vertex is 0.001 from its origin"),
    ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
     "line 2: the x of this vertex is nan, not a finite number within 1e+09 m (check the file's units)"),
])
def test_a_flake_mesh_that_cannot_stand_for_a_flake_is_refused(make_scene, tmp_path, text, said):
    """A flake mesh is drawn at each particle's radius, so it stands for a unit sphere: one without
    area (drawn invisible, once accepted), or a hundred times too large or small (a units slip), is
    refused at its key; a vertex that is not finite is said so without calling it a terrain (it was
    the terrain reader's wording)."""
    from engine.errors import SceneError

    mesh = tmp_path / "flake.obj"
    mesh.write_text(text)
    with pytest.raises(SceneError) as err:
        make_scene(f'[systems.integrate]\n[systems.render]\nflake_mesh = "{mesh}"\n'
                   "[[entities]]\nparticles = { position = [[0.0, 0.0, 0.0]] }\n")
    (problem,) = err.value.problems
    assert problem.key == "systems.render.flake_mesh" and said in problem.message
    assert "terrain" not in problem.message


def test_a_loose_vertex_far_out_does_not_refuse_a_flake_mesh(make_scene, tmp_path):
    mesh = tmp_path / "octa.obj"
    mesh.write_text("v 1 0 0\nv -1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nv 0 0 -1\nv 100 0 0\n"
                    "f 1 3 5\nf 3 2 5\nf 2 4 5\nf 4 1 5\nf 3 1 6\nf 2 3 6\nf 4 2 6\nf 1 4 6\n")
    s = make_scene(f'[systems.integrate]\n[systems.render]\nflake_mesh = "{mesh}"\n'
                   "[[entities]]\nparticles = { position = [[0.0, 0.0, 0.0]] }\n")
    s.close()


def test_a_two_sided_mesh_keeps_a_normal_per_side():
    """Each face listed once per side, the sides sharing vertices (as the shipped flake is made):
    a flat one in the x-y plane gets +z on one side and -z on the other (summed per vertex the two
    cancelled, and every normal fell back to +y); a strip bent round a cylinder gets the
    cylinder's radial normal, outwards on one side and inwards on the other, within 8 degrees."""
    import math

    from systems.render import corner_normals

    flat = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    front = np.array([[0, 1, 2], [1, 3, 2]])
    _, n, t = corner_normals(flat, np.concatenate([front, front[:, ::-1]]))
    np.testing.assert_allclose(n[:6], [[0.0, 0.0, 1.0]] * 6, atol=1e-12)
    np.testing.assert_allclose(n[6:], [[0.0, 0.0, -1.0]] * 6, atol=1e-12)
    assert t.shape == (4, 3) and sorted(t.ravel()) == list(range(12))
    ring = [a for k in range(9) for a in ([math.sin(0.15 * k), math.cos(0.15 * k), 0.0],
                                          [math.sin(0.15 * k), math.cos(0.15 * k), 1.0])]
    strip = np.array([tri for k in range(8)
                      for tri in ([2 * k, 2 * k + 2, 2 * k + 1], [2 * k + 1, 2 * k + 2, 2 * k + 3])])
    v, n, _ = corner_normals(np.array(ring), np.concatenate([strip, strip[:, ::-1]]))
    radial = v * [1.0, 1.0, 0.0]
    along = np.einsum("ij,ij->i", n, radial / np.linalg.norm(radial, axis=1, keepdims=True))
    half = along.shape[0] // 2
    assert (along[:half] < -math.cos(math.radians(8))).all() and (along[half:] > math.cos(math.radians(8))).all()
    # a cone drawn as a fan of 4000 triangles round its apex (one side), wide and narrow: every
    # corner at the apex gets the axis, by symmetry (compared pairwise, the fan cost the square of its
    # size; split along the principal axis, the narrow one came out in two halves)
    for k, height in ((4000, 1.0), (4000, 5.0)):
        ring = np.stack([np.cos(2 * np.pi * np.arange(k) / k), np.sin(2 * np.pi * np.arange(k) / k), np.zeros(k)], 1)
        cone = np.vstack([[0.0, 0.0, height], ring])
        fan = np.stack([np.zeros(k, int), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k], 1)
        v, n, _ = corner_normals(cone, fan)
        apex = np.all(v == [0.0, 0.0, height], axis=1)
        assert apex.sum() == k
        np.testing.assert_allclose(n[apex], np.tile([0.0, 0.0, 1.0], (k, 1)), atol=1e-9)
    # a closed one-sided cube: its faces meet at right angles, so every corner keeps its face's normal
    corners = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    cube = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    v, n, t = corner_normals(corners, cube)
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    np.testing.assert_allclose(n, np.repeat(face / np.linalg.norm(face, axis=1, keepdims=True), 3, axis=0),
                               atol=1e-12)


def test_flake_mesh_loads_with_unit_normals(make_scene):
    from engine.data import data_root

    scene = make_scene(
        f'[systems.integrate]\n[systems.render]\nflake_mesh = "{data_root() / "resources" / "flake.obj"}"\n'
        "[[entities]]\nparticles = { position = [[0.0, 0.0, 0.0]] }\n"
    )
    v, n, t = scene.resources["flake_mesh"]
    assert t.max() < len(v) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.abs(v).max() == pytest.approx(1.0, abs=0.01)  # unit radius, as the file says


def _cells_scene(make_scene, systems: tuple[str, ...], particles: str):
    """A scene of the given collide systems with the F2 overlay, and that overlay."""
    from tests_support import scene_toml

    from systems.debug_cells import DebugCells

    s = make_scene(scene_toml({name: {} for name in (*systems, "debug_cells")}, f'name = "flakes"\n{particles}',
                              dt=0.01))
    return s, next(e.system for e in s.schedule.entries if isinstance(e.system, DebugCells))


def test_the_cells_overlay_shows_the_broadphase_grid_not_the_merge_systems(make_scene):
    """merge keeps a grid of its own and runs first, on the particles before they merge: two balls of
    radius 0.25 m merge into one of 0.25 * 2^(1/3) m, so merge's cells are smaller than the
    broadphase's, h = (2 r_max + margin)(1 + 1e-6). F2 must show the broadphase's."""
    from systems.broadphase import Broadphase
    from systems.merge import Merge

    s, cells = _cells_scene(make_scene, ("merge", "broadphase", "narrowphase"),
                            "particles = { position = [[0.0, 0.0, 0.0], [0.45, 0.0, 0.0], [3.0, 0.0, 0.0]], "
                            "radius = 0.25 }")
    s.step(1)
    systems = {type(e.system): e.system for e in s.schedule.entries}
    broad = systems[Broadphase]
    assert systems[Merge].grid.h != broad.grid.h  # (else the test tells nothing)
    assert cells._grid() is broad.grid
    assert broad.grid.h == pytest.approx((2 * 0.25 * 2 ** (1 / 3) + broad.margin) * (1 + 1e-6), rel=1e-12)


def test_the_cells_overlay_has_cells_to_draw_before_the_first_step(make_scene):
    """Paused at the start (or just after R) the broadphase has not run: F2 once drew nothing while
    the HUD listed it. It now shows the cells the broadphase will make of the particles as they are:
    the same cell size, origin and cells as the broadphase's grid after a step that moves nothing."""
    s, cells = _cells_scene(make_scene, ("broadphase", "narrowphase"),
                            "particles = { position = [[0.0, 0.0, 0.0], [0.45, 0.2, 0.0], [3.0, 1.0, -2.0]], "
                            "radius = [0.25, 0.2, 0.3] }")
    assert cells._grid() is None  # (not built before the broadphase runs)
    x0, lo0, h0 = cells.cells_source()
    s.step(1)  # (no integrate: nothing moves)
    x1, lo1, h1 = cells.cells_source()
    assert h0 == h1 == pytest.approx((2 * 0.3 + 0.005) * (1 + 1e-6), rel=1e-12)
    np.testing.assert_array_equal(lo0, lo1)
    np.testing.assert_array_equal(occupied_cells(x0, lo0, h0), occupied_cells(x1, lo1, h1))
