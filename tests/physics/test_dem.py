"""Loading terrain files: ESRI ASCII DEMs and OBJ meshes, good and bad.

Independent answers: node coordinates worked out by hand from the ESRI header definitions (cell
centres, row 0 = north, north = -z); an OBJ generated from a known function reproduces it at its
vertices; a tilted-plane OBJ resampled anywhere is that plane; the shipped resources are exactly what
their generator writes.
"""

from __future__ import annotations

import math
import re
import sys

import numpy as np
import pytest
from conftest import ROOT, run_lawine

from components.terrain import Terrain
from engine import SceneError
from engine.dem import DemError, read_dem

GRID = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], [9.0, 10.0, 11.5, 12.0]])


def _write(path, header: str, rows=GRID):
    body = "\n".join(" ".join(f"{v:g}" for v in row) for row in rows)
    path.write_text(header.strip() + "\n" + body + "\n")
    return path


HEADER = """
ncols 4
nrows 3
xllcorner 100.0
yllcorner 200.0
cellsize 10.0
NODATA_value -9999
"""


def _terrain(make_scene, path, extra=""):
    s = make_scene(f"[[entities]]\nname = 'g'\n[entities.terrain]\nfile = '{path}'\n{extra}\n")
    return s.component("g", Terrain)


def test_dem_nodes_are_cell_centres_with_north_to_minus_z(make_scene, tmp_path):
    t = _terrain(make_scene, _write(tmp_path / "a.asc", HEADER), 'anchor = "file"')
    # column c: easting 100 + 5 + 10 c; row r (0 = north): northing 200 + 5 + 10 (2 - r); z = -northing
    for r in range(3):
        for c in range(4):
            x, z = 105.0 + 10 * c, -(205.0 + 10 * (2 - r))
            assert t.height_at(x, z) == pytest.approx(GRID[r, c], abs=1e-12)
    assert t.extent == (105.0, 135.0, -225.0, -205.0)


def test_xllcenter_and_center_anchor_and_offset(make_scene, tmp_path):
    header = HEADER.replace("xllcorner 100.0", "xllcenter 105.0").replace("yllcorner", "yllcenter")
    t = _terrain(make_scene, _write(tmp_path / "b.asc", header), 'anchor = "file"')
    assert (t.x0, t.z0) == (105.0, -(200.0 + 20.0))
    t2 = _terrain(make_scene, _write(tmp_path / "c.asc", HEADER), "offset = [1.0, -5.0, 2.0]")
    assert t2.extent == (-15.0 + 1, 15.0 + 1, -10.0 + 2, 10.0 + 2)
    np.testing.assert_allclose(t2.heights, GRID - 5.0)


def test_nodata_holes_are_filled_from_neighbours(tmp_path):
    plane = 3.0 + 0.5 * np.arange(6)[None, :] - 0.25 * np.arange(5)[:, None]
    holey = plane.copy()
    holey[2, 3] = -9999
    holey[0, 0] = -9999  # a corner
    header = "ncols 6\nnrows 5\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999"
    dem = read_dem(_write(tmp_path / "h.asc", header, holey))
    assert dem.filled == 2
    # the mean of the 4 neighbours of an interior node of a plane is the plane itself
    assert dem.heights[2, 3] == pytest.approx(plane[2, 3], abs=1e-12)
    assert dem.heights[0, 0] == pytest.approx(0.5 * (plane[0, 1] + plane[1, 0]), abs=1e-12)


def _fill_by_rounds(heights, valid):
    """Reference for fill_nodata: round after round over the whole grid, every invalid cell with a
    valid 4-neighbour takes the mean of those neighbours (valid as the round began)."""
    h = np.where(valid, heights, 0.0)
    ok = valid.copy()
    while not ok.all():
        new_h, new_ok = h.copy(), ok.copy()
        for i, j in zip(*np.nonzero(~ok), strict=True):
            near = [(a, b) for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
                    if 0 <= a < h.shape[0] and 0 <= b < h.shape[1] and ok[a, b]]
            if near:
                total = 0.0
                for a, b in near:
                    total += h[a, b]
                new_h[i, j], new_ok[i, j] = total / len(near), True
        h, ok = new_h, new_ok
    return h


@pytest.mark.parametrize("seed", range(6))
def test_nodata_filling_equals_the_round_by_round_reference(seed):
    from engine.dem import fill_nodata

    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(2, 30, size=2))
    heights = rng.normal(size=shape) * 100.0
    valid = rng.uniform(size=shape) < rng.uniform(0.05, 0.9)
    if seed == 0:  # a wide rim of NODATA around a small island, as a DEM clipped to a polygon
        valid[:] = False
        valid[shape[0] // 2, shape[1] // 2] = True
    valid[0, 0] |= not valid.any()
    np.testing.assert_array_equal(fill_nodata(heights, valid), _fill_by_rounds(heights, valid))


def test_nodata_cells_are_remembered_and_mapped_as_nodata(make_scene, tmp_path):
    holey = np.full((5, 6), 100.0)
    holey[:, 0] = -9999  # an edge column clipped away
    header = "ncols 6\nnrows 5\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999"
    dem = read_dem(_write(tmp_path / "h.asc", header, holey))
    assert dem.filled == 5 and dem.nodata is not None and dem.nodata[:, 0].all() and dem.nodata.sum() == 5
    s = make_scene(f"""
[systems.flow_maps]
[[entities]]
name = "ground"
terrain = {{ file = "{tmp_path / 'h.asc'}" }}
""")
    maps = s.schedule.by_name["flow_maps"].system
    written = maps.write(tmp_path / "maps")
    out = read_dem(next(p for p in written if p.name == "deposit_depth.asc"))
    assert out.filled == 5 and out.nodata[:, 0].all()  # NODATA where the input had none


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        (HEADER, np.full((3, 4), -9999.0), r"every cell is NODATA"),
        (HEADER.replace("cellsize 10.0\n", ""), GRID, r"header: missing cellsize"),
        (HEADER.replace("cellsize 10.0", "cellsize ten"), GRID, r"line 5: cellsize value 'ten' is not a number"),
        (HEADER.replace("nrows 3", "nrows 3\nxllcenter 5"), GRID, r"give exactly one of xllcorner and xllcenter"),
        (HEADER.replace("nrows 3", "nrows 3\ndx 5"), GRID, r"line 3: unknown header key 'dx'"),
        (HEADER, GRID[:, :3], r"line 7: expected 4 values \(ncols\), found 3"),
        (HEADER, GRID[:2], r"expected 3 data rows \(nrows\), found 2"),
        (HEADER.replace("nrows 3", "nrows 1"), GRID[:1], r"ncols and nrows must be integers >= 2"),
        (HEADER.replace("cellsize 10.0", "cellsize -1"), GRID, r"cellsize must be > 0"),
        (HEADER.replace("nrows 3", "nrows 3\nnrows 4"), GRID, r"line 3: header key 'nrows' is given twice"),
        (HEADER.replace("cellsize 10.0", "cellsize 1e307"), GRID, r"cellsize 1e\+307 m is more than 100000 m"),
        (HEADER.replace("cellsize 10.0", "cellsize 1e-200"), GRID, r"cellsize 1e-200 m is less than 1e-06 m"),
        (HEADER, GRID * 1e300, r"a height is 1\.2e\+301 m, beyond 1e\+09 m"),
    ],
)
def test_bad_dem_is_reported_with_file_and_key(make_scene, tmp_path, header, rows, message):
    path = tmp_path / "bad.asc"
    _write(path, header, rows)
    with pytest.raises(DemError, match=message):
        read_dem(path)
    with pytest.raises(SceneError, match=rf"entities\[0\]\.terrain\.file: {tmp_path}/bad\.asc: .*{message}"):
        _terrain(make_scene, path)


def test_bad_number_in_data_names_the_line(tmp_path):
    path = tmp_path / "n.asc"
    path.write_text(HEADER.strip() + "\n1 2 3 4\n5 6 x 8\n9 10 11 12\n")
    with pytest.raises(DemError, match=r"n\.asc: line 8: 'x' is not a number"):
        read_dem(path)


@pytest.mark.parametrize(("text", "message"), [
    (HEADER.strip() + "\n1 2 3 4\n5 6 1_0 8\n9 10 11 12\n", r"line 8: '1_0' is not a number"),
    (HEADER.replace("cellsize 10.0", "cellsize 1_0").strip() + "\n1 2 3 4\n5 6 7 8\n9 10 11 12\n",
     r"cellsize value '1_0' is not a number"),
])
def test_a_number_with_an_underscore_is_not_a_number(tmp_path, text, message):
    """Python's float() reads "1_0" as 10; no DEM writes it, so it is a broken file, not a ten."""
    path = tmp_path / "n.asc"
    path.write_text(text)
    with pytest.raises(DemError, match=message):
        read_dem(path)


def test_missing_files_name_the_file(make_scene, tmp_path):
    for name in ("nope.asc", "nope.obj"):
        with pytest.raises(SceneError, match=rf"terrain\.file: .*{name}: (DEM|OBJ) file not found"):
            _terrain(make_scene, tmp_path / name)
    with pytest.raises(SceneError, match=r"unknown terrain file type '\.png'"):
        _terrain(make_scene, tmp_path / "map.png")


def test_validate_command_reports_a_bad_dem(tmp_path):
    _write(tmp_path / "flat.asc", HEADER, np.full((3, 4), -9999.0))
    scene = tmp_path / "s.toml"
    scene.write_text("[[entities]]\nname = 'g'\nterrain = { file = 'flat.asc' }\n")
    r = run_lawine("validate", str(scene))
    assert r.returncode == 2
    assert "entities[0].terrain.file" in r.stderr + r.stdout and "every cell is NODATA" in r.stderr + r.stdout
    assert "Traceback" not in r.stderr


# -- OBJ ---------------------------------------------------------------------------------------------
def test_shipped_obj_terrain_reproduces_its_function(make_scene):
    t = _terrain(make_scene, ROOT / "resources" / "terrain.obj")
    assert (t.nx, t.nz, t.cell) == (25, 25, 1.0)
    xs = t.x0 + np.arange(t.nx)
    zs = t.z0 + np.arange(t.nz)
    x, z = np.meshgrid(xs, zs)
    expected = 6.0 - 0.3 * x + 1.5 * np.exp(-((x + 3.0) ** 2 + (z - 2.0) ** 2) / 18.0)
    np.testing.assert_allclose(t.heights, expected, atol=1e-4)  # the file has 4 decimals


def test_obj_plane_resampled_at_any_cell_is_the_plane(make_scene, tmp_path):
    path = tmp_path / "plane.obj"
    # y = 1 + 0.2 x - 0.1 z over [0, 4] x [0, 3], as two triangles
    corners = [(0, 0), (4, 0), (4, 3), (0, 3)]
    path.write_text("\n".join(f"v {x} {1 + 0.2 * x - 0.1 * z} {z}" for x, z in corners) + "\nf 1 4 3\nf 1 3 2\n")
    t = _terrain(make_scene, path, "cell = 0.25")
    x, z = np.meshgrid(t.x0 + 0.25 * np.arange(t.nx), t.z0 + 0.25 * np.arange(t.nz))
    np.testing.assert_allclose(t.heights, 1 + 0.2 * x - 0.1 * z, atol=1e-12)
    assert (t.nx, t.nz) == (17, 13)


def test_obj_grid_reaches_the_far_edges_when_the_cell_does_not_divide_the_mesh(make_scene, tmp_path):
    # a 10 m x 7 m plane at cell 3: nodes up to x = 12, z = 9 (the last ones beyond the mesh), so
    # every point of the mesh lies on the terrain; the nodes under the mesh carry the plane's height
    path = tmp_path / "plane.obj"
    corners = [(0, 0), (10, 0), (10, 7), (0, 7)]
    path.write_text("\n".join(f"v {x} {2 + 0.1 * x + 0.05 * z} {z}" for x, z in corners) + "\nf 1 4 3\nf 1 3 2\n")
    t = _terrain(make_scene, path, "cell = 3.0")
    assert (t.nx, t.nz) == (5, 4)
    assert t.x0 + 3.0 * (t.nx - 1) >= 10.0 and t.z0 + 3.0 * (t.nz - 1) >= 7.0
    x, z = np.meshgrid(3.0 * np.arange(5), 3.0 * np.arange(4))  # every node: beyond the mesh the plane goes on
    np.testing.assert_allclose(t.heights, 2 + 0.1 * x + 0.05 * z, atol=1e-12)
    # and so the surface is the mesh's plane up to its far edges
    xs, zs = np.array([10.0, 10.0, 5.0, 9.99]), np.array([3.0, 7.0, 7.0, 6.99])
    np.testing.assert_allclose(t.height_at(xs, zs), 2 + 0.1 * xs + 0.05 * zs, atol=1e-12)


def test_obj_vertices_may_carry_colours_on_some_lines(make_scene, tmp_path):
    path = tmp_path / "coloured.obj"
    path.write_text("v 0 1 0 1 0 0\nv 4 1 0\nv 4 1 3\nv 0 1 3 0 0 1\nf 1 4 3\nf 1 3 2\n")
    t = _terrain(make_scene, path, "cell = 1.0")
    np.testing.assert_allclose(t.heights, 1.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\n", r"no faces \('f' lines\): not a surface"),
        ("v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nf 1 2 3\nf 1 3\n", r"line 6: a face needs at least 3 corners, found 2"),
        ("v 0 0 0\nv 1 0 0\nv 1 0 1\nv 5 5\nf 1 2 3\n", r"line 4: a vertex needs x y z, found 2 value\(s\)"),
        ("v 0 0 0\nv 1 0 0\nv\nv 1 0 1\nf 1 2 4\n", r"line 3: a vertex needs x y z, found 0 value\(s\)"),
        ("v 0 0 0\nv 1 0 0\nv 1e999 0 1\nf 1 2 3\n", r"line 3: the x of this vertex is 1e999, not a finite number"),
        ("f 1 2 3\nv 0 0 0\n", r"line 1: face corner '1' refers to vertex 1, but no vertex is defined before "
                                r"this line"),
        ("# empty\n", r"no vertices"),
        ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n",
         r"every face is vertical or degenerate seen from above: not a terrain surface"),
        ("v 0 0 0\nv 1 0 0\nv 1 0 1\nf 1 2 7\n", r"line 4: face corner '7' refers to vertex 7, but the 3 vertices "
                                                 r"defined before this line are 1 \.\. 3 \(or -1 \.\. -3\)"),
        ("v 0 0 0\nv 1 0 0\nf 1 2 3\nv 1 0 1\n", r"line 3: face corner '3' refers to vertex 3, but the 2 vertices"),
        ("v 0 0 0\nv 1 0 0\nv 1 0 1\nf -1 -2 -5\n", r"line 4: face corner '-5' refers to vertex -5"),
        ("v 0 0 0\nv 1 0 0\nv 1 0 1\nf 1 2 0\n", r"line 4: face corner '0' refers to vertex 0"),
        ("v 0 0 0\nv 1 0 0\nv 1 0 1\nf 1 2 x3\n", r"line 4: face corner 'x3' does not start with a vertex number"),
        ("v 0 0 0\nv 1,5 0 0\nv 1 0 1\nf 1 2 3\n", r"line 2: the x of this vertex is not a number: '1,5'"),
        ("v 0 0 zz\n", r"line 1: the z of this vertex is not a number: 'zz'"),
        # what Python's float() reads and a C reader does not: not numbers in an OBJ
        ("v 0 0 0\nv 1_000 0 0\nv 1 0 1\nf 1 2 3\n", r"line 2: the x of this vertex is not a number: '1_000'"),
        ("v 0 0 0\nv \uff15 0 0\nv 1 0 1\nf 1 2 3\n", r"line 2: the x of this vertex is not a number: '\uff15'"),
        # a default cell (the median edge) outside the bounds a written cell has: the file's units
        ("v 0 0 0\nv 2e5 0 0\nv 2e5 0 2e5\nv 0 0 2e5\nf 1 2 3\nf 1 3 4\n",
         r"the default cell \(the median edge\) 200000 m is outside \[1e-06, 100000\] m: check the file's units"),
    ],
)
def test_obj_that_is_not_a_surface(make_scene, tmp_path, text, message):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(SceneError, match=rf"terrain\.file: {tmp_path}/bad\.obj: {message}"):
        _terrain(make_scene, path)


@pytest.mark.parametrize(("holes", "warned"), [(0, False), (3, False), (6, True)])
def test_a_terrain_mostly_filled_in_is_warned_of(make_scene, tmp_path, holes, warned):
    # a 3 x 3 DEM with `holes` NODATA nodes of 9, and an OBJ of two small triangles 300 m apart (a grid
    # of some 90,000 nodes, six under a face): filled from their neighbours, likely not the surface meant
    values = [str(float(k)) for k in range(9)]
    for k in range(holes):
        values[k] = "-9999"
    dem = tmp_path / "holes.asc"
    dem.write_text("ncols 3\nnrows 3\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999\n"
                   + "\n".join(" ".join(values[3 * r:3 * r + 3]) for r in range(3)) + "\n")
    s = make_scene(f"[[entities]]\nname = 'g'\nterrain = {{ file = '{dem}' }}\n")
    said = [w for w in s.warnings if w.key == "entities[0].terrain.file"]
    assert bool(said) == warned, said
    if warned:
        assert f"only {9 - holes} of the grid's 9 nodes have data" in said[0].message
    mesh = tmp_path / "far.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nv 300 0 300\nv 301 0 300\nv 300 0 301\nf 1 2 3\nf 4 5 6\n")
    s = make_scene(f"[[entities]]\nname = 'g'\nterrain = {{ file = '{mesh}' }}\n")
    (said,) = [w for w in s.warnings if w.key == "entities[0].terrain.file"]
    assert "nodes lie under a face of the mesh" in said.message


@pytest.mark.parametrize("encoding", ["utf-16", "utf-32", "latin-1 first"])
def test_an_obj_in_utf16_is_refused_as_such(make_scene, tmp_path, encoding):
    # (its 'v' lines were not read: "no vertices", which sent the author looking for the wrong fault;
    # and a NUL byte after a byte that is not UTF-8 was not looked for)
    path = tmp_path / "wide.obj"
    text = "v 0 0 0\nv 1 0 0\nv 1 0 1\nf 1 2 3\n"
    path.write_bytes(b"# caf\xe9\n" + b"\n" * (1 << 20) + text.encode("utf-16") if encoding == "latin-1 first"
                     else text.encode(encoding))
    with pytest.raises(SceneError, match=rf"{tmp_path}/wide\.obj: holds NUL bytes: not an OBJ text file"):
        _terrain(make_scene, path)


# -- shipped resources ---------------------------------------------------------------------------------
def test_shipped_dem_is_a_mountain_slope():
    dem = read_dem(ROOT / "resources" / "slope.asc")
    assert dem.shape == (128, 128) and dem.cellsize == 2.0 and dem.filled == 0
    profile = dem.heights[64]
    slope = np.degrees(np.arctan(-np.diff(profile) / 2.0))
    assert slope[5:30].mean() > 30, "a steep release zone at the top (west)"
    assert abs(slope[-20:].mean()) < 5, "a flat runout at the bottom (east)"


def test_shipped_resources_are_what_the_generator_writes(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import make_resources
    finally:
        sys.path.remove(str(ROOT / "tools"))
    from engine.dem import write_dem

    write_dem(tmp_path / "slope.asc", make_resources.slope_heights(), 2.0,
              xllcorner=2_600_000.0, yllcorner=1_180_000.0, decimals=2)
    make_resources.write_terrain_obj(tmp_path / "terrain.obj")
    make_resources.write_flake_obj(tmp_path / "flake.obj")
    for name in ("slope.asc", "terrain.obj", "flake.obj"):
        assert (tmp_path / name).read_text() == (ROOT / "resources" / name).read_text(), name


def test_flake_obj_is_a_small_two_sided_mesh():
    import pywavefront

    scene = pywavefront.Wavefront(str(ROOT / "resources" / "flake.obj"), collect_faces=True, create_materials=True)
    v = np.asarray(scene.vertices)[:, :3]
    faces = [f for m in scene.mesh_list for f in m.faces]
    assert 50 <= len(faces) <= 300
    assert np.linalg.norm(v[:, [0, 2]], axis=1).max() == pytest.approx(1.0, abs=0.05), "unit radius"
    assert math.isclose(np.abs(v[:, 1]).max(), 0.0)


def test_rows_may_wrap_over_lines(tmp_path):
    path = tmp_path / "w.asc"
    wrapped = "\n".join(f"{a:g} {b:g}\n{c:g} {d:g}" for a, b, c, d in GRID)
    path.write_text(HEADER.strip() + "\n" + wrapped + "\n")
    np.testing.assert_array_equal(read_dem(path).heights, GRID)


def test_a_nan_first_value_is_data_filled_like_nodata(tmp_path):
    """'nan' opening the first data line is a (non-finite) height, not an unknown header key."""
    path = tmp_path / "n.asc"
    path.write_text("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\nnan 2\n3 4\n")
    dem = read_dem(path)
    assert dem.filled == 1 and np.isfinite(dem.heights).all()
    # the hole is filled from its valid 4-neighbours, 2 (east) and 3 (south)
    assert dem.heights[0, 0] == pytest.approx(2.5)


def test_a_byte_order_mark_before_the_header_is_skipped(tmp_path):
    path = _write(tmp_path / "bom.asc", HEADER, GRID)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())  # as Windows editors save UTF-8
    plain = _write(tmp_path / "plain.asc", HEADER, GRID)
    np.testing.assert_array_equal(read_dem(path).heights, read_dem(plain).heights)


@pytest.mark.parametrize("end", ["\n", "\r\n", "\r"])
def test_a_byte_that_is_not_utf8_is_reported_at_its_line_and_offset(tmp_path, end):
    """A Latin-1 byte (0xe9) in the second data row, line 8, whatever ends the lines: the error names
    that line and the byte's offset in the file (it once gave the decoder's position inside its read
    buffer, and no line; then a file of bare \\r line ends was all line 1)."""
    path = _write(tmp_path / "latin1.asc", HEADER, GRID)
    text = path.read_bytes().replace(b"\n", end.encode())
    at = text.index(b"5 6 7 8") + 2  # (line 8: six header lines, then rows 1 and 2)
    path.write_bytes(text[:at] + b"\xe9" + text[at:])
    with pytest.raises(DemError) as err:
        read_dem(path)
    assert str(err.value) == (f"{path}: line 8: byte 0xe9 at offset {at} is not UTF-8 text "
                              "(an ESRI ASCII grid is plain ASCII)")


def test_a_byte_that_is_not_utf8_past_the_first_megabyte_is_found_at_its_line(tmp_path):
    """The search reads the file in chunks of 1 MiB: a two-byte UTF-8 character cut by the chunk
    boundary, and the bad byte in the second chunk, 20,005 lines down, are counted exactly."""
    row = " ".join(["1.5"] * 20) + "\n"  # 80 bytes a line
    head = "ncols 20\nnrows 20000\nxllcorner 0\nyllcorner 0\ncellsize 1\n"
    data = (head + row * 20000).encode()
    cut = (1 << 20) - 1  # the boundary falls inside the character
    line_at_cut = data[:cut].count(b"\n") + 1
    data = data[:cut] + "\u00e9".encode() + data[cut:]
    at = len(data) - 5
    data = data[:at] + b"\xff" + data[at:]
    path = tmp_path / "big.asc"
    path.write_bytes(data)
    assert line_at_cut < 20005
    with pytest.raises(DemError) as err:
        read_dem(path)
    assert str(err.value) == (f"{path}: line {20005}: byte 0xff at offset {at} is not UTF-8 text "
                              "(an ESRI ASCII grid is plain ASCII)")


def test_nodata_nodes_count_for_none_of_the_runout_figures(make_scene, tmp_path):
    holey = np.full((5, 6), 100.0)
    holey[:, 0] = -9999
    header = "ncols 6\nnrows 5\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999"
    _write(tmp_path / "h.asc", header, holey)
    s = make_scene(f"""
[systems.flow_maps]
every = 1
min_depth = 0.001
[[entities]]
name = "ground"
terrain = {{ file = "{tmp_path / 'h.asc'}" }}
[[entities]]
name = "snow"
[entities.particles]
position = [[0.0, 100.2, 0.0], [0.0, 100.2, 0.0]]
velocity = [[5.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
radius = 0.2
""")
    t = s.resources["terrain"]
    assert t.nodata[:, 0].all()  # node column 0 is the NODATA one: put the fast particle over it
    s.blocks()[0].position[:2, 0] = [t.x0, t.x0 + 3.0]
    s.blocks()[0].position[:2, 2] = t.z0 + 2.0
    s.step(1)
    r = s.schedule.by_name["flow_maps"].system.runout()
    assert r["max_speed_m_s"] == 1.0  # the 5 m/s over the NODATA node does not count
    assert r["affected_area_m2"] == 1.0


@pytest.mark.parametrize("terrain", ['function = "flat", size = [4.0, 4.0], cell = 1.0', "OBJ"])
def test_anchor_is_refused_where_it_would_do_nothing(make_scene, tmp_path, terrain):
    if terrain == "OBJ":
        path = tmp_path / "plane.obj"
        path.write_text("v 0 0 0\nv 4 0 0\nv 4 0 3\nv 0 0 3\nf 1 4 3\nf 1 3 2\n")
        terrain = f'file = "{path}"'
    with pytest.raises(SceneError, match=r"entities\[0\]\.terrain\.anchor: anchor is for DEMs \(\.asc\)"):
        make_scene(f"""
[[entities]]
name = "ground"
terrain = {{ {terrain}, anchor = "center" }}
""")


def test_write_dem_takes_numpy_numbers(tmp_path):
    from engine.dem import write_dem

    path = tmp_path / "np.asc"
    write_dem(path, np.ones((2, 2)), np.float64(2.0), xllcorner=np.float64(10.0), yllcorner=np.float32(4.5))
    dem = read_dem(path)
    assert (dem.cellsize, dem.east0, dem.north0) == (2.0, 11.0, 4.5 + 1.0 + 2.0)


@pytest.mark.parametrize("chunk", [1, 3, 7, 64])
def test_the_data_is_read_a_chunk_at_a_time_with_numbers_cut_between_chunks(tmp_path, monkeypatch, chunk):
    # the fast path parses a chunk of text at a time (so a big DEM costs its heights, not its tokens):
    # a number cut in two by a chunk boundary, CRLF and bare-CR line ends, tabs, a wrapped row, all
    # read as the grid written by hand
    import engine.dem

    monkeypatch.setattr(engine.dem, "CHUNK_CHARS", chunk)
    body = "1 2 3 4\r\n5\t6 7 8\r9 10\n11.5 12\n"
    path = tmp_path / "g.asc"
    path.write_text(HEADER.strip() + "\n" + body, newline="")
    np.testing.assert_array_equal(read_dem(path).heights, GRID)


def test_a_header_with_ncols_and_nrows_swapped_is_refused(tmp_path):
    # four lines of three values under ncols 4, nrows 3: the grid's columns as lines, read as rows
    # they would scramble it
    path = tmp_path / "t.asc"
    path.write_text(HEADER.strip() + "\n" + "\n".join(["1 5 9", "2 6 10", "3 7 11.5", "4 8 12"]) + "\n")
    with pytest.raises(DemError, match=re.escape("line 7: every data line holds 3 values (nrows), in 4 lines "
                                                 "(ncols): ncols and nrows look swapped in the header")):
        read_dem(path)


@pytest.mark.parametrize("body", [
    "1 2\n3 4\n5 6\n7 8\n9 10\n11.5 12\n",     # lines of 2 under ncols 4: a wrap
    "1 2 3 4 5\n6 7 8 9 10\n11.5 12\n",           # lines of 5 and one of 2: a wrap across rows
    "1 2 3 4 5 6\n7 8 9 10 11.5 12\n",             # two rows a line
    "1\xa02 3 4\n5\u20036 7 8\n9 10\x1c11.5 12\n",  # Unicode and \x1c spaces, as str.split() takes them
])
def test_rows_may_wrap_in_any_way_that_is_not_a_swapped_header(tmp_path, body):
    path = tmp_path / "w.asc"
    path.write_text(HEADER.strip() + "\n" + body)
    np.testing.assert_array_equal(read_dem(path).heights, GRID)


@pytest.mark.parametrize(("body", "message"), [
    ("1 2 3 4\n5 nan(1) 7 8\n9 10 11.5 12\n", "line 8: 'nan(1)' is not a number"),
    ("1 2 3 4\f5 6 7 8\nx 10 11.5 12\n", "line 9: 'x' is not a number"),  # (\f ends a line, as splitlines has it)
])
def test_a_bad_token_is_named_at_its_line(tmp_path, body, message):
    path = tmp_path / "b.asc"
    path.write_text(HEADER.strip() + "\n" + body)
    with pytest.raises(DemError, match=re.escape(message)):
        read_dem(path)
    # a \f in the header ends a line there too: every line after it counts one more
    path.write_text(HEADER.strip().replace("yllcorner 200.0", "yllcorner 200.0\f") + "\n" + body)
    line = int(re.search(r"line (\d+)", message).group(1))
    with pytest.raises(DemError, match=re.escape(message.replace(f"line {line}", f"line {line + 1}"))):
        read_dem(path)


def test_unicode_digits_read_as_float_reads_them_in_wrapped_rows(tmp_path):
    path = tmp_path / "u.asc"
    path.write_text(HEADER.strip() + "\n" + "1 2 3\n4 5 6 7 8\n9 10 11.5 \u0661\u0662\n")  # (١٢ = 12)
    np.testing.assert_array_equal(read_dem(path).heights, GRID)


def test_rows_may_wrap_over_lines_of_several_lengths(tmp_path):
    # ncols 4 written as lines of three values, then one: a wrap, not a swapped header
    path = tmp_path / "w.asc"
    path.write_text(HEADER.strip() + "\n" + "\n".join(f"{a:g} {b:g} {c:g}\n{d:g}" for a, b, c, d in GRID) + "\n")
    np.testing.assert_array_equal(read_dem(path).heights, GRID)


def test_an_obj_cell_error_says_when_the_cell_was_the_default(make_scene, tmp_path):
    # thirty tiny faces and one 50 km one: the default cell (the median edge, 1 cm) would make 5e6 x 5e6
    # nodes; the error names it as the default, which the scene never wrote
    lines = []
    for k in range(30):
        lines += [f"v {k} 0 0", f"v {k + 0.01} 0 0", f"v {k} 0 0.01"]
    lines += ["v 0 0 0", "v 50000 0 0", "v 0 0 50000"]
    lines += [f"f {3 * k + 1} {3 * k + 2} {3 * k + 3}" for k in range(31)]
    (tmp_path / "dense.obj").write_text("\n".join(lines) + "\n")
    with pytest.raises(SceneError, match=r"dense\.obj: the default cell \(the median edge\) 0\.01 m makes 5e\+06 "
                                         r"x 5e\+06 nodes"):
        _terrain(make_scene, tmp_path / "dense.obj")


def test_without_a_nodata_line_minus_9999_is_nodata(tmp_path):
    """ESRI's ASCII raster format makes NODATA_value optional with -9999 its default: a -9999 in a file
    without the line is a hole, filled from its 4-neighbours 2 (north), 10 (south), 5 (west) and 7
    (east) to their mean 6; not a height 10 km below the rest."""
    header = HEADER.replace("NODATA_value -9999\n", "")
    assert "NODATA" not in header
    holey = GRID.copy()
    holey[1, 1] = -9999.0
    dem = read_dem(_write(tmp_path / "d.asc", header, holey))
    assert dem.filled == 1 and dem.nodata is not None and dem.nodata.sum() == 1 and dem.nodata[1, 1]
    assert dem.heights[1, 1] == pytest.approx((2.0 + 10.0 + 5.0 + 7.0) / 4)
    # a file that names another NODATA_value has -9999 as a height (the default is for files without the line)
    named = read_dem(_write(tmp_path / "e.asc", HEADER.replace("-9999", "-1"), holey))
    assert named.filled == 0 and named.heights[1, 1] == -9999.0


def test_obj_vertex_no_face_uses_does_not_stretch_the_terrain(make_scene, tmp_path):
    """The 4 m x 3 m plane with one more vertex 500 m away that no face uses: the grid is the plane's
    (17 x 13 nodes at cell 0.25, from x = z = 0), not a 500 m sheet of filled-in ground."""
    path = tmp_path / "stray.obj"
    corners = [(0, 0), (4, 0), (4, 3), (0, 3)]
    path.write_text("\n".join(f"v {x} {1 + 0.2 * x - 0.1 * z} {z}" for x, z in corners)
                    + "\nv 500 0 500\nf 1 4 3\nf 1 3 2\n")
    t = _terrain(make_scene, path, "cell = 0.25")
    assert (t.nx, t.nz) == (17, 13) and (t.x0, t.z0) == (0.0, 0.0)
    assert t.nodata is None  # (every node under a face)


def test_obj_nodes_under_no_face_are_nodata_for_the_maps(make_scene, tmp_path):
    """An L of two unit squares (x in [0, 2], z in [0, 1], and x in [0, 1], z in [1, 2]) at cell 0.5:
    the nodes strictly inside the missing square (x > 1, z > 1) are under no face: NODATA, filled."""
    path = tmp_path / "ell.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 0 1\nv 1 0 1\nv 2 0 1\nv 0 0 2\nv 1 0 2\n"
                    "f 1 2 5\nf 1 5 4\nf 2 3 6\nf 2 6 5\nf 4 5 8\nf 4 8 7\n")
    t = _terrain(make_scene, path, "cell = 0.5")
    x, z = np.meshgrid(t.x0 + 0.5 * np.arange(t.nx), t.z0 + 0.5 * np.arange(t.nz))
    np.testing.assert_array_equal(t.nodata, (x > 1.0) & (z > 1.0))
    np.testing.assert_allclose(t.heights, 0.0)


@pytest.mark.parametrize(("table", "message"), [
    ("file = 'FILE'\nangle = 45.0", r"terrain\.angle: angle is for function terrains; a file has its own heights"),
    ("file = 'FILE'\nseed = 3", r"terrain\.seed: seed is for function terrains"),
    ("function = 'incline'\nbumpiness = 2.0", r"terrain\.bumpiness: bumpiness is for function 'slope', not 'incline'"),
    ("function = 'flat'\nangle = 45.0", r"terrain\.angle: angle is for function 'incline' or 'slope', not 'flat'"),
    ("function = 'slope'\nbumpiness = 0.3\nwavelength = 1.0\ncell = 0.5",
     r"terrain\.wavelength: bumps of wavelength 1 m on a grid of cell 0\.5 m would be noise: give at least 2\.8 cells"),
])
def test_terrain_keys_that_mean_nothing_there_are_refused(make_scene, tmp_path, table, message):
    plane = tmp_path / "plane.asc"
    plane.write_text("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n0 0\n0 0\n")
    with pytest.raises(SceneError, match=message):
        make_scene(f"[[entities]]\nname = 'g'\n[entities.terrain]\n{table.replace('FILE', str(plane))}\n")


def test_the_function_keys_keep_their_defaults(make_scene):
    """incline without angle: 30 degrees (y = -tan 30 x); slope without bumps: the same plane."""
    for function in ("incline", "slope"):
        s = make_scene(f"[[entities]]\nname = 'g'\nterrain = {{ function = '{function}', size = [4.0, 4.0] }}\n")
        t = s.component("g", Terrain)
        x = t.x0 + t.cell * np.arange(t.nx)
        np.testing.assert_allclose(t.heights[0], -np.tan(np.radians(30.0)) * x, atol=1e-12)


def test_obj_with_a_comment_in_another_encoding_than_utf8_is_read(make_scene, tmp_path):
    """A Latin-1 comment (an exporter's German "Hoehe" with an o-umlaut) in an otherwise plain file."""
    path = tmp_path / "latin1.obj"
    path.write_bytes(b"# H\xf6he\nv 0 1 0\nv 2 1 0\nv 2 1 2\nv 0 1 2\nf 1 4 3\nf 1 3 2\n")
    t = _terrain(make_scene, path, "cell = 1.0")
    np.testing.assert_allclose(t.heights, 1.0)


def test_obj_with_trailing_comments_is_read_without_them(make_scene, tmp_path):
    """Comments after a statement (legal OBJ; pywavefront took '#' for a value and failed), also after
    a coloured vertex and in Latin-1: the plane at y = 1 as written."""
    path = tmp_path / "commented.obj"
    path.write_bytes(b"v 0 1 0 1 0 0 # red corner\nv 2 1 0  # H\xf6he 1 m\nv 2 1 2\nv 0 1 2\n"
                     b"f 1 4 3 # first half\nf 1 3 2#second\n")
    t = _terrain(make_scene, path, "cell = 1.0")
    np.testing.assert_allclose(t.heights, 1.0)
    assert path.read_bytes().count(b"#") == 4  # (the file itself is left as it is)


@pytest.mark.parametrize("lines", [
    "vt 0 0\nusemtl a\nf 1 4 3\nusemtl b\nf 1/1 3/1 2/1\n",  # two materials, two corner forms
    "vt 0 0\nf 1/1 4/1 3/1\n# the other half\nf 1 3 2\n",  # one material, two forms (pywavefront refuses it)
    "vt 0.5\nvn 0 1\nf 1/1/9 4/1/9 3/1/9\nf 1/7 3/7 2/7\n",  # a 'vt u', a short normal, references to nothing
    "usemtl a#1\nf 1 4 3\nusemtl a#2\nf 1//1 3//1 2//1\n",  # a '#' in a material's name
])
def test_obj_texture_coordinates_normals_and_materials_are_not_read(make_scene, tmp_path, lines):
    """Only vertices and faces are read: texture coordinates, normals and materials, faulty or mixed
    as they may be, leave the plane y = 1 as it is."""
    path = tmp_path / "plane.obj"
    path.write_text("v 0 1 0 1 0 0\nv 2 1 0\nv 2 1 2 1\nv 0 1 2\n" + lines)
    np.testing.assert_allclose(_terrain(make_scene, path, "cell = 1.0").heights, 1.0)


def test_a_z_up_obj_with_up_z_is_the_same_terrain_as_its_y_up_twin(make_scene, tmp_path):
    """The plane h = 1 + 0.5 x - 0.25 n over x in [0, 4], north n in [0, 4], written z-up (x, n, h)
    and y-up (x, h, -n): with up = "z" the first is the second, heights and placement. (One that
    stands on edge read y-up, every face vertical, is refused with the hint.)"""
    nodes = [(x, n) for n in range(5) for x in range(5)]
    faces = [(5 * n + x + 1, 5 * n + x + 2, 5 * (n + 1) + x + 2, 5 * (n + 1) + x + 1)
             for n in range(4) for x in range(4)]
    f_lines = "".join(f"f {a} {b} {c} {d}\n" for a, b, c, d in faces)
    z_up = "".join(f"v {x} {n} {1 + 0.5 * x - 0.25 * n}\n" for x, n in nodes) + f_lines
    y_up = "".join(f"v {x} {1 + 0.5 * x - 0.25 * n} {-n}\n" for x, n in nodes) + f_lines
    (tmp_path / "zup.obj").write_text(z_up)
    (tmp_path / "yup.obj").write_text(y_up)
    a = _terrain(make_scene, tmp_path / "zup.obj", 'cell = 1.0\nup = "z"')
    b = _terrain(make_scene, tmp_path / "yup.obj", "cell = 1.0")
    assert (a.x0, a.z0, a.cell) == (b.x0, b.z0, b.cell) == (0.0, -4.0, 1.0)
    xs, zs = np.meshgrid(a.x0 + np.arange(5), a.z0 + np.arange(5))
    np.testing.assert_allclose(a.heights, 1 + 0.5 * xs + 0.25 * zs, rtol=0, atol=1e-12)  # (n = -z)
    np.testing.assert_array_equal(a.heights, b.heights)
    flat = "".join(f"v {x} {n} {1 + 0.5 * x}\n" for x, n in nodes) + f_lines  # (read y-up: a wall)
    (tmp_path / "wall.obj").write_text(flat)
    with pytest.raises(SceneError, match=r'wall\.obj: every face is vertical .* \(a z-up mesh\? give up = "z"\)'):
        _terrain(make_scene, tmp_path / "wall.obj", "cell = 1.0")
    np.testing.assert_allclose(_terrain(make_scene, tmp_path / "wall.obj", 'cell = 1.0\nup = "z"').heights[0],
                               1 + 0.5 * np.arange(5), rtol=0, atol=1e-12)


def _write_obj(path, verts, tris):
    path.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in verts.tolist())
                    + "".join(f"f {a} {b} {c}\n" for a, b, c in (tris + 1).tolist()))
    return path


def test_a_terrain_turned_over_is_refused_until_up_says_which_way(make_scene, tmp_path):
    """The shipped terrain written z-up, (x, y, z) -> (x, -z, y): read y-up it stands on edge (its
    faces steep on the average), refused with the hint; with up = "z" it is the shipped terrain to
    the bit; up = "y" takes its top surface whatever it looks like."""
    from engine.obj_terrain import load_obj_mesh

    shipped = ROOT / "resources" / "terrain.obj"
    verts, tris = load_obj_mesh(shipped)
    turned = _write_obj(tmp_path / "zup.obj", np.stack([verts[:, 0], -verts[:, 2], verts[:, 1]], axis=1), tris)
    with pytest.raises(SceneError, match=r'zup\.obj: the mesh does not look y-up: its faces are \d+ degrees from '
                                         r'level on the average, seen y-up: a landscape stood on edge; give up = "z"'):
        _terrain(make_scene, turned)
    a = _terrain(make_scene, turned, 'up = "z"')
    b = _terrain(make_scene, shipped)
    assert (a.x0, a.z0, a.cell) == (b.x0, b.z0, b.cell)
    np.testing.assert_array_equal(a.heights, b.heights)
    assert _terrain(make_scene, turned, 'up = "y"').heights.shape  # (said y-up: read so, unchecked)


def test_a_closed_solid_folds_and_up_y_takes_its_top(make_scene, tmp_path):
    """A terrain exported as a closed solid (the plane y = 1 over a bottom face at y = 0, seen from
    above twice): refused as folded unless up = "y" says to take the top surface, which is the plane."""
    verts = np.array([[0, 1, 0], [4, 1, 0], [4, 1, 4], [0, 1, 4], [0, 0, 0], [4, 0, 0], [4, 0, 4], [0, 0, 4]], float)
    tris = np.array([[0, 3, 2], [0, 2, 1], [4, 5, 6], [4, 6, 7]])
    path = _write_obj(tmp_path / "solid.obj", verts, tris)
    with pytest.raises(SceneError, match=r"solid\.obj: the mesh does not look y-up: it folds over itself seen "
                                         r"from above: its faces cover 32 m\^2 over .* of ground"):
        _terrain(make_scene, path, "cell = 1.0")
    np.testing.assert_array_equal(_terrain(make_scene, path, 'cell = 1.0\nup = "y"').heights, 1.0)
    # the same plane listed twice, once per side (a double-sided export), is no fold: on the same
    # vertices, or on vertices of its own per side
    path = _write_obj(tmp_path / "double.obj", verts[:4], np.array([[0, 3, 2], [0, 2, 1], [2, 3, 0], [1, 2, 0]]))
    np.testing.assert_array_equal(_terrain(make_scene, path, "cell = 1.0").heights, 1.0)
    path = _write_obj(tmp_path / "double2.obj", np.concatenate([verts[:4], verts[:4]]),
                      np.array([[0, 3, 2], [0, 2, 1], [6, 7, 4], [5, 6, 4]]))
    np.testing.assert_array_equal(_terrain(make_scene, path, "cell = 1.0").heights, 1.0)


def test_a_stepped_45_degree_terrain_is_y_up(make_scene, tmp_path):
    """A DEM exported as flat cell tops joined by vertical risers, falling 1 m per 1 m cell (45
    degrees): its faces' slopes average (by area: 32 m^2 of tops at 0, 28 m^2 of risers at 90) 42
    degrees, not stood on edge, so it is read without up; each cell's top is its height. (The
    mean cosine, 32 / 60, read as an angle is 58 degrees: refused before.)"""
    n, rise = 8, 1.0
    verts, tris = [], []
    for i in range(n):  # cell i: the top at height -i rise over x in [i, i + 1], then a riser down
        y = -i * rise
        k = len(verts)
        verts += [[i, y, 0.0], [i + 1, y, 0.0], [i + 1, y, 4.0], [i, y, 4.0]]
        tris += [[k, k + 3, k + 2], [k, k + 2, k + 1]]
        if i + 1 < n:
            verts += [[i + 1, y, 0.0], [i + 1, y - rise, 0.0], [i + 1, y - rise, 4.0], [i + 1, y, 4.0]]
            tris += [[k + 4, k + 5, k + 6], [k + 4, k + 6, k + 7]]
    path = _write_obj(tmp_path / "stepped.obj", np.array(verts), np.array(tris))
    t = _terrain(make_scene, path, "cell = 0.5")
    np.testing.assert_allclose(t.heights[:, 1], 0.0, atol=1e-12)  # (x = 0.5, in the first cell's top)
    np.testing.assert_allclose(t.heights[:, 3], -rise, atol=1e-12)  # (x = 1.5, the second's)


@pytest.mark.parametrize("form", ["byte-order mark", "byte-order mark and Latin-1", "CR line ends", "CRLF line ends",
                                  "no-break space", "gzip"])
def test_obj_read_as_pywavefront_reads_text(make_scene, tmp_path, form):
    """The plane y = 1 written with a UTF-8 byte-order mark (it shifted every face index by one),
    old Mac line ends (CR: a comment cut the rest of the file), Windows ones, a no-break space
    between corners (whitespace to pywavefront), or gzipped: each read as the plane, comments and
    all. (The gzipped one through load_obj_mesh: the terrain table takes .obj files only.)"""
    import gzip

    from engine.obj_terrain import load_obj_mesh

    text = "v 0 1 0 # corner\nv 2 1 0\nv 2 1 2\nv 0 1 2\n# a stray vertex\nv 9 50 9\nf 1 4 3 # one\nf 1 3 2\n"
    data = text.encode()
    if form == "byte-order mark":
        data = b"\xef\xbb\xbf" + data
    elif form == "byte-order mark and Latin-1":  # (the file is not UTF-8, yet the mark is one)
        data = b"\xef\xbb\xbf" + data.replace(b"# a stray vertex", b"# H\xf6he")
    elif form == "CR line ends":
        data = text.replace("\n", "\r").encode()
    elif form == "CRLF line ends":
        data = text.replace("\n", "\r\n").encode()
    elif form == "no-break space":
        data = text.replace("f 1 3 2", "f 1\u00a03 2").encode()
    if form == "gzip":
        path = tmp_path / "plane.obj.gz"
        path.write_bytes(gzip.compress(data))
        verts, tris = load_obj_mesh(path)
        assert verts.shape == (5, 3) and tris.tolist() == [[0, 3, 2], [0, 2, 1]]
        return
    path = tmp_path / "plane.obj"
    path.write_bytes(data)
    np.testing.assert_array_equal(_terrain(make_scene, path, "cell = 1.0").heights, 1.0)


def test_an_obj_reads_no_mtl_file(make_scene, tmp_path):
    """A terrain uses no material: an .mtl file named by mtllib is not read, so its faults (a comment
    after a value, a Latin-1 name) cannot fail the terrain, with or without comments in the OBJ."""
    (tmp_path / "rock.mtl").write_bytes(b"newmtl rock\nKd 0.5 0.5 0.5 # grey\nnewmtl Fr\xf6st\n")
    path = tmp_path / "plane.obj"
    path.write_text("mtllib rock.mtl\nv 0 1 0\nv 2 1 0\nv 2 1 2\nv 0 1 2\nusemtl rock\nf 1 4 3\nf 1 3 2\n")
    np.testing.assert_array_equal(_terrain(make_scene, path, "cell = 1.0").heights, 1.0)


@pytest.mark.parametrize("terrain", ['file = "{dem}"', 'function = "flat"'])
def test_up_is_refused_where_there_is_no_mesh(make_scene, tmp_path, terrain):
    dem = _write(tmp_path / "a.asc", HEADER)
    with pytest.raises(SceneError, match=r"terrain\.up: up is for OBJ meshes"):
        make_scene(f"""
[[entities]]
name = "ground"
[entities.terrain]
{terrain.format(dem=dem)}
up = "z"
""")


@pytest.mark.parametrize("fault", ["not gzip", "ends early", "a broken block"])
def test_a_broken_gzip_mesh_is_one_error_naming_the_file(tmp_path, fault):
    """A .obj.gz that is not gzip, ends early, or has a broken compressed block: one error naming
    the file (it was a bare gzip or zlib error)."""
    import gzip

    from engine.obj_terrain import ObjTerrainError, load_obj_mesh

    text = b"".join(b"v %d 1 %d\n" % (k, k * k) for k in range(200)) + b"f 1 2 3\n"
    data = {"not gzip": text, "ends early": gzip.compress(text)[:40],
            "a broken block": (lambda z: z[:10] + b"\xff\xff" + z[12:])(gzip.compress(text))}[fault]
    path = tmp_path / "flake.obj.gz"
    path.write_bytes(data)
    with pytest.raises(ObjTerrainError, match=rf"{tmp_path}/flake\.obj\.gz: not readable: "):
        load_obj_mesh(path)


@pytest.mark.parametrize(("table", "keys"), [
    ("file = 'FILE'\nangle = 45.0\nup = 'z'\ncell = 2.0\nsize = [4.0, 4.0]", ["size", "angle", "up", "cell"]),
    ("function = 'incline'\nbumpiness = 0.3\nanchor = 'center'\nup = 'y'", ["up", "anchor", "bumpiness"]),
])
def test_every_key_that_means_nothing_in_a_terrain_table_is_said_at_once(make_scene, tmp_path, table, keys):
    # (only the first was said: fix it, rerun, meet the next)
    plane = tmp_path / "plane.asc"
    plane.write_text("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n0 0\n0 0\n")
    with pytest.raises(SceneError) as err:
        make_scene(f"[[entities]]\nname = 'g'\n[entities.terrain]\n{table.replace('FILE', str(plane))}\n")
    said = [p.key.removeprefix("entities[0].terrain.") for p in err.value.problems]
    assert set(keys) <= set(said), said


def test_a_concave_face_of_an_obj_covers_only_its_own_ground(make_scene, tmp_path):
    """An L-shaped flat top (a 6-corner face at y = 10 over [0, 4]^2 less [2, 4]^2, listed from the
    corner (4, 0)) beside a quad at y = 0 filling the notch: split as a fan from its first corner, two
    of its triangles reached over the notch and put 10 m of plateau there. The notch is at 0 at every
    node, the L at 10."""
    mesh = tmp_path / "terrace.obj"
    mesh.write_text("v 0 10 0\nv 4 10 0\nv 4 10 2\nv 2 10 2\nv 2 10 4\nv 0 10 4\n"
                    "v 2 0 2\nv 4 0 2\nv 4 0 4\nv 2 0 4\nf 2 3 4 5 6 1\nf 7 10 9 8\n")
    s = make_scene(f'[[entities]]\nname = "g"\nterrain = {{ file = "{mesh}", cell = 0.25 }}\n')
    t = s.component("g", Terrain)
    xs, zs = np.meshgrid(t.x0 + t.cell * np.arange(t.nx), t.z0 + t.cell * np.arange(t.nz))
    notch = (xs > 2.0) & (zs > 2.0)
    assert notch.sum() == 64
    np.testing.assert_array_equal(t.heights[notch], 0.0)
    assert (t.heights[(xs < 2.0) | (zs < 2.0)] == 10.0).all()


@pytest.mark.parametrize("corners", [
    [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],  # a convex quad: the fan, as pywavefront makes it
    [(4, 0, 0), (4, 0, 2), (2, 0, 2), (2, 0, 4), (0, 0, 4), (0, 0, 0)],  # the L from a concave corner's neighbour
    [(0, 0, 0), (3, 0, 0), (3, 0, 3), (2, 0, 1), (1, 0, 3), (0, 0, 3)],  # a notch from the top edge
    [(0, 0, 0), (0, 2, 0), (2, 2, 0), (2, 1, 0), (1, 1, 0), (1, 0, 0)],  # an L standing in the x-y plane
])
def test_an_obj_face_is_split_into_triangles_that_cover_it_exactly(corners):
    """split_face's triangles lie inside the face and add up to its area (shoelace), whichever plane
    it lies in and however it turns; a convex face keeps pywavefront's fan."""
    from engine.obj_lines import split_face

    pts = np.array(corners, dtype=float)
    tris = split_face([tuple(p) for p in pts])
    assert len(tris) == len(pts) - 2 and sorted({k for t in tris for k in t}) == list(range(len(pts)))
    normal = np.zeros(3)
    for k in range(len(pts)):
        normal += np.cross(pts[k], pts[(k + 1) % len(pts)])
    area = 0.5 * np.linalg.norm(normal)  # the face's own (shoelace, in its plane)
    parts = [0.5 * np.cross(pts[b] - pts[a], pts[c] - pts[a]) for a, b, c in tris]
    assert sum(float(p @ normal) for p in parts) / np.linalg.norm(normal) == pytest.approx(area, rel=1e-12)
    assert all(float(p @ normal) > 0.0 for p in parts), "every triangle turns as the face does: none overlap"
    if len(pts) == 4:
        assert tris == [(0, 1, 2), (0, 2, 3)]
