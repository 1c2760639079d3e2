"""The hot-path speed-ups change no bits: each fast kernel against the plain computation it replaces.

* the parallel drivers of gravity, drag and integrate (rows are independent) equal the serial
  kernels bit for bit, and gravity's kernel equals numpy's ``a + g``;
* the broadphase's skipping of out-of-reach cells and its parallel grid build lose nothing.

The narrowphase's coloured, batched sweeps are checked in ``test_contact_sweeps.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("two_threads")  # the parallel kernels really run in parallel


def _particles(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 5.0, (n, 3))
    v = rng.normal(0.0, 2.0, (n, 3))
    a = rng.normal(0.0, 3.0, (n, 3))
    k = np.where(rng.random(n) < 0.5, rng.uniform(0.0, 2.0, n), 0.0)
    asleep = rng.random(n) < 0.1
    inv_mass = np.where(rng.random(n) < 0.05, 0.0, rng.uniform(0.5, 2.0, n))
    return x, v, a, k, asleep, inv_mass


def test_gravity_kernels_equal_numpy_sum():
    from systems.gravity import add_acceleration, add_acceleration_parallel

    a = _particles(1001)[2]
    want = a + np.array([0.3, -9.81, 0.01])
    for kernel in (add_acceleration, add_acceleration_parallel):
        got = a.copy()
        kernel(got, 0.3, -9.81, 0.01)
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("scheme", ["exact", "euler", "symplectic"])
def test_parallel_integrate_is_bit_identical(scheme):
    from systems import integrate as I

    state = _particles(1003, seed=1)
    runs = []
    for parallel in (False, True):
        x, v, a, k, asleep, inv_mass = (s.copy() for s in state)
        if scheme == "exact":
            (I.integrate_exact_parallel if parallel else I.integrate_exact)(x, v, a, k, asleep, inv_mass, 0.01)
        else:
            kernel = I.integrate_euler_parallel if parallel else I.integrate_euler
            kernel(x, v, a, k, asleep, inv_mass, 0.01, scheme == "symplectic")
        runs.append(np.concatenate([x.ravel(), v.ravel(), a.ravel(), k]))
    np.testing.assert_array_equal(runs[0], runs[1])
    # and the serial kernel really integrated: free flight without drag, x' = x + v h + a h^2 / 2
    x, v, a, k, asleep, inv_mass = (s.copy() for s in state)
    free = (k == 0.0) & ~asleep & (inv_mass > 0.0)
    want = x + v * 0.01 + 0.5 * a * 0.01**2
    I.integrate_exact(x, v, a, k, asleep, inv_mass, 0.01)
    np.testing.assert_allclose(x[free], want[free], rtol=0, atol=1e-12)


@pytest.mark.parametrize("midpoint", [False, True])
@pytest.mark.parametrize("quadratic", [0.0, 0.05])
def test_parallel_drag_is_bit_identical(quadratic, midpoint):
    from systems.drag import apply_drag, apply_drag_parallel

    _, v0, a0, k0, asleep, inv_mass = _particles(1005, seed=2)
    mass = np.where(inv_mass > 0.0, 1.0 / np.where(inv_mass > 0.0, inv_mass, 1.0), np.inf)
    radius = np.random.default_rng(3).uniform(0.1, 0.5, 1005)
    factor = np.random.default_rng(4).uniform(0.0, 3.0, 1005)
    runs = []
    for kernel in (apply_drag, apply_drag_parallel):
        v, a, k = v0.copy(), a0.copy(), k0.copy()
        kernel(v, a, k, mass, radius, factor, asleep, 0.2, 1.8e-5, quadratic, 0.3, 1.0, 0.0, -0.5, 0.01, midpoint)
        runs.append(np.concatenate([v.ravel(), a.ravel(), k]))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("wake_margin", [0.0, 0.05])
def test_broadphase_cell_skipping_loses_no_pair(wake_margin):
    """Partners placed just inside and just outside the reach across every cell face (the cases the
    broadphase's out-of-reach skipping decides) give exactly the brute-force pairs."""
    from systems.broadphase import brute_force_pairs, find_pairs

    rng = np.random.default_rng(6)
    r = 0.3
    cut = 2 * r + 0.005 + wake_margin  # the reach when every radius is r (margin 0.005)
    centres = rng.uniform(-5.0, 5.0, (300, 3))
    offsets = np.eye(3)[rng.integers(0, 3, 300)] * rng.choice([-1.0, 1.0], (300, 1))
    near = cut * (1.0 - rng.uniform(0.0, 1e-9, (300, 1)))
    far = cut * (1.0 + rng.uniform(0.0, 1e-9, (300, 1)))
    x = np.concatenate([centres, centres + offsets * near, centres + offsets * far])
    radius = np.full(x.shape[0], r)
    asleep = rng.random(x.shape[0]) < (0.5 if wake_margin else 0.0)
    got = find_pairs(x, radius, asleep, 0.005, False, wake_margin)
    want = brute_force_pairs(x, radius, asleep, 0.005, wake_margin)
    want = want[np.lexsort((want[:, 1], want[:, 0]))]
    np.testing.assert_array_equal(got, want)
    assert len(want) > 100


def test_parallel_grid_build_sorts_exactly_like_the_serial_one():
    """With two threads and nobody asleep the counting sort runs in two halves; the sorted order (and
    so the pairs, their order and the two slabs handed to the narrowphase) is the serial one."""
    from systems.broadphase import Grid

    rng = np.random.default_rng(8)
    n = 2501  # odd: unequal halves
    x = rng.uniform(0.0, [12.0, 3.0, 12.0], (n, 3))
    x[:40] = x[40:80]  # some particles share a cell with a partner from the other half
    r = rng.uniform(0.1, 0.3, n)
    awake = np.zeros(n, bool)
    serial, parallel = Grid(), Grid()
    i1, j1 = (a.copy() for a in serial.find(x, r, awake, 0.005, False))
    i2, j2 = parallel.find(x, r, awake, 0.005, True)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(j1, j2)
    np.testing.assert_array_equal(serial.part, parallel.part)
    np.testing.assert_array_equal(serial._arrays["order"][:n], parallel._arrays["order"][:n])
    assert len(i1) > 1000
