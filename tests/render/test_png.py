"""The PNG writer, checked with an independent decoder (matplotlib's)."""

import os

import numpy as np
import pytest

from engine.gl.png import encode_png, write_png


@pytest.mark.parametrize("channels", [3, 4])
def test_png_round_trips_through_matplotlib(tmp_path, channels):
    mpl_image = pytest.importorskip("matplotlib.image")
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (37, 53, channels), dtype=np.uint8)
    path = write_png(tmp_path / "x.png", img)
    back = mpl_image.imread(path)  # float in [0, 1]
    assert back.shape == img.shape
    assert np.array_equal(np.round(back * 255).astype(np.uint8), img)


def test_png_write_is_atomic_and_leaves_no_temp_files(tmp_path):
    img = np.zeros((4, 4, 3), np.uint8)
    target = tmp_path / "shots" / "a.png"
    write_png(target, img)
    write_png(target, img + 9)  # replace in place
    assert [p.name for p in target.parent.iterdir()] == ["a.png"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # like any file, not mkstemp's private 0600
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_png_rejects_wrong_arrays():
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4, 3), np.float32))
