"""Camera and light matrices against closed forms (no OpenGL needed)."""

import math

import numpy as np
import pytest

from components.camera import Camera
from components.light import DirectionalLight
from engine.gl.camera import look_at, orthographic, perspective, transform_points


def test_look_at_puts_target_straight_ahead_at_its_distance():
    eye = np.array([3.0, 4.0, 12.0])
    target = np.array([0.0, 0.0, 0.0])
    V = look_at(eye, target, np.array([0.0, 1.0, 0.0]))
    t = V @ np.append(target, 1.0)
    assert t[:3] == pytest.approx([0.0, 0.0, -13.0])       # |eye - target| = 13, on -z
    assert np.allclose(V[:3, :3] @ V[:3, :3].T, np.eye(3))  # a rotation
    assert (V @ np.append(eye, 1.0))[:3] == pytest.approx([0, 0, 0], abs=1e-12)


def test_perspective_maps_near_and_far_planes_to_ndc_minus_one_and_one():
    P = perspective(60.0, 2.0, 0.5, 100.0)
    near = P @ [0.0, 0.0, -0.5, 1.0]
    far = P @ [0.0, 0.0, -100.0, 1.0]
    assert near[2] / near[3] == pytest.approx(-1.0)
    assert far[2] / far[3] == pytest.approx(1.0)
    # A point at the top edge of the field of view: y = z tan(fov/2) lands on NDC y = 1.
    y = 10.0 * math.tan(math.radians(30.0))
    top = P @ [0.0, y, -10.0, 1.0]
    assert top[1] / top[3] == pytest.approx(1.0)
    right = P @ [2.0 * y, 0.0, -10.0, 1.0]  # aspect 2: x reaches twice as far
    assert right[0] / right[3] == pytest.approx(1.0)


def test_orthographic_maps_its_box_to_the_unit_cube():
    P = orthographic(-2.0, 6.0, -1.0, 3.0, 1.0, 11.0)
    pts = transform_points(P, np.array([[-2.0, -1.0, -1.0], [6.0, 3.0, -11.0]]))
    assert pts == pytest.approx(np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))


def test_orbit_eye_follows_the_spherical_formula():
    cam = Camera(target=np.array([1.0, 2.0, 3.0]), distance=10.0, yaw=math.radians(90.0), pitch=math.radians(30.0))
    # eye = target + d (cos p sin y, sin p, cos p cos y)
    expected = np.array([1.0, 2.0, 3.0]) + 10.0 * np.array([math.cos(math.radians(30)), 0.5, 0.0])
    assert cam.eye == pytest.approx(expected)


def test_smoothing_is_frame_rate_independent_and_converges():
    a, b = Camera(smoothing=0.1), Camera(smoothing=0.1)
    for cam in (a, b):
        cam.orbit(100.0, -50.0)
        cam.zoom(3)
    a.update(0.04)
    b.update(0.02)
    b.update(0.02)
    assert a.yaw == pytest.approx(b.yaw) and a.pitch == pytest.approx(b.pitch)
    assert a.distance == pytest.approx(b.distance)
    # After one time constant the remaining error is e^-1 of the start.
    c = Camera(smoothing=0.1)
    start, goal = c.yaw, c.yaw - 100.0 * c.orbit_speed
    c.orbit(100.0, 0.0)
    c.update(0.1)
    assert (c.yaw - goal) / (start - goal) == pytest.approx(math.exp(-1.0))
    for _ in range(200):
        c.update(0.05)
    assert c.yaw == pytest.approx(goal)


def test_zoom_pan_and_pitch_clamp():
    cam = Camera(distance=10.0, smoothing=0.0)
    cam.zoom(2)
    cam.update(0.016)
    assert cam.distance == pytest.approx(10.0 * cam.zoom_step**2)
    before = cam.eye - cam.target
    cam.pan(30.0, 0.0)
    cam.update(0.016)
    moved = cam.target
    # Panning slides along the view plane: the move is perpendicular to the view direction.
    assert abs(np.dot(moved, before)) < 1e-9 * np.linalg.norm(before) + 1e-9
    assert np.linalg.norm(moved) > 0
    cam.orbit(0.0, -1e6)
    cam.update(0.016)
    assert cam.pitch == pytest.approx(math.radians(89.0))


@pytest.mark.parametrize(("clicks", "limit"), [(-1e6, "max_distance"), (1e6, "min_distance")])
def test_a_huge_zoom_stops_at_the_distance_limits(clicks, limit):
    """zoom_step ** clicks overflows a float past ~5,500 clicks out: the distance is clamped instead."""
    cam = Camera(distance=10.0, smoothing=0.0)
    cam.zoom(clicks)
    cam.update(0.016)
    assert cam.distance == pytest.approx(getattr(cam, limit), rel=1e-12)


def test_fit_shows_the_whole_box():
    cam = Camera(fov=50.0)
    lo, hi = np.array([-20.0, 0.0, -5.0]), np.array([20.0, 8.0, 5.0])
    cam.fit(lo, hi)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ndc = transform_points(cam.projection(16 / 9) @ cam.view(), corners)
    assert np.all(np.abs(ndc[:, :2]) <= 1.0) and np.all(np.abs(ndc[:, 2]) < 1.0)


@pytest.mark.parametrize("aspect", [16 / 9, 1.0, 9 / 16, 0.25])
def test_fit_shows_the_whole_box_in_a_tall_view_too(aspect):
    """Framing fits the narrower field of view: in a portrait window the horizontal one (it used to fit
    the vertical one only, and a tall window cut the scene's sides off)."""
    cam = Camera(fov=50.0)
    lo, hi = np.array([-20.0, 0.0, -5.0]), np.array([20.0, 8.0, 5.0])
    cam.fit(lo, hi, aspect)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ndc = transform_points(cam.projection(aspect) @ cam.view(), corners)
    assert np.all(np.abs(ndc[:, :2]) <= 1.0) and np.all(np.abs(ndc[:, 2]) < 1.0)


def test_fit_of_millimetre_grains_looks_from_centimetres():
    """Three grains of 0.5 mm within 4 mm: framed from a few centimetres (the framing used to stop at a
    0.5 m sphere, seen from over a metre: a two-pixel speck), and they stay in front of the near plane."""
    cam = Camera(fov=50.0)
    lo, hi = np.array([-0.002, 0.0, -0.001]), np.array([0.002, 0.002, 0.001])
    cam.fit(lo, hi)
    assert cam.goal.distance < 0.05
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ndc = transform_points(cam.projection(16 / 9) @ cam.view(), corners)
    assert np.all(np.abs(ndc[:, :2]) <= 1.0) and np.all(np.abs(ndc[:, 2]) < 1.0)


def test_fit_of_a_mountain_range_shows_it_and_stays_within_the_zoom_limits():
    cam = Camera(fov=50.0)
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([6e5, 3e3, 6e5])  # 600 km of DEM
    cam.fit(lo, hi)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ndc = transform_points(cam.projection(16 / 9) @ cam.view(), corners)
    assert np.all(np.abs(ndc[:, :2]) <= 1.0) and np.all(np.abs(ndc[:, 2]) < 1.0)
    fitted = cam.goal.distance
    cam.zoom(-1)  # one click out moves out, not back in to a limit below the framing
    assert cam.goal.distance > fitted
    cam.fit(np.full(3, -1e300), np.full(3, 1e300))  # absurd: cut at the limits, never NaN
    assert cam.goal.distance == cam.max_distance and np.isfinite(cam.view()).all()


@pytest.mark.parametrize("direction", [[0.45, 0.6, -0.65], [0.0, 1.0, 0.0], [-1.0, 0.2, 0.3]])
def test_shadow_frustum_contains_the_box_and_looks_along_the_light(direction):
    light = DirectionalLight(direction=np.array(direction))
    lo, hi = np.array([-30.0, -2.0, -10.0]), np.array([25.0, 14.0, 40.0])
    view, proj = light.matrices(lo, hi)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ndc = transform_points(proj @ view, corners)
    assert np.all(np.abs(ndc) <= 1.0)
    # Moving a point towards the sun makes it nearer to the light (smaller depth).
    p = (lo + hi) / 2
    d0 = transform_points(proj @ view, p[None])[0, 2]
    d1 = transform_points(proj @ view, (p + light.direction)[None])[0, 2]
    assert d1 < d0
