"""Opening an OpenGL 3.3+ context (a window, or headless EGL) and the state render systems share.

pyglet decides between a real window and headless EGL when ``pyglet.window``
is first imported (``pyglet.options['headless']``), and importing
``pyglet.gl`` imports ``pyglet.window``. So :func:`open_window` sets the option
*before* importing anything GL, and no lawine module imports pyglet at module
level except the GL helpers that only this path reaches.

:class:`RenderContext` is what the frame-stage systems share through
``scene.resources["render"]``: the window, the camera and light, the
interpolated flake instances, the shadow map's matrices, a cache of GL objects
that survives :meth:`Scene.reset` (systems are rebuilt, shaders are not), and
per-pass timings for the HUD and the render benchmark.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from components.camera import Camera
from components.light import DirectionalLight
from engine.errors import LawineError

__all__ = ["EGL_PACKAGES", "MIN_GL", "GLContextError", "RenderContext", "has_display", "open_window"]

#: Oldest OpenGL this renderer runs on (core profile features: VAOs, instancing, GLSL 330).
MIN_GL = (3, 3)
#: Debian packages that give pyglet a headless EGL context on Mesa (software llvmpipe works).
EGL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"


class GLContextError(LawineError):
    """No usable OpenGL context: no display and no EGL, or a version older than 3.3."""


def _local_socket(display: str) -> str | None:
    """The socket a local X display named ``display`` listens on, or None when it cannot be told (a
    remote display, ``host:0``)."""
    host, _, number = display.rpartition(":")
    number = number.split(".", 1)[0]
    if host not in ("", "unix"):
        return None
    return f"/tmp/.X11-unix/X{number}"  # (":abc" names no display: nothing answers there)


def _reachable(display: str) -> bool:
    """Whether a local X display answers: a connect to its socket (an X server may listen on the abstract
    one only, as in containers without /tmp/.X11-unix, and a crashed one may leave a dead file behind)."""
    import socket

    path = _local_socket(display)
    if path is None:
        return True  # (remote: cannot be told from here; pyglet will say)
    for address in ("\0" + path, path):  # (Linux's abstract namespace first)
        if address.startswith("\0") and not sys.platform.startswith("linux"):
            continue
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
            probe.settimeout(0.5)
            try:
                probe.connect(address)
                return True
            except OSError:
                continue
    return False


def has_display() -> bool:
    """True when a window can be opened: on Linux/BSD an X11 display must be named (pyglet opens its
    windows through Xlib; a Wayland session has XWayland's ``DISPLAY``), and a local one must have
    its socket (a stale ``DISPLAY=:77`` of a display that is gone is no display: pyglet, once it has
    tried one, cannot fall back to headless in the same process)."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        x11 = os.environ.get("DISPLAY")
        return bool(x11 and _reachable(x11))
    return True


def display_status() -> str:
    """Why :func:`has_display` says no, in a few words (for the one line ``lawine play`` prints)."""
    x11 = os.environ.get("DISPLAY")
    if not x11:
        if os.environ.get("WAYLAND_DISPLAY"):
            return "DISPLAY is not set; pyglet draws through X11, so a Wayland session needs XWayland"
        return "DISPLAY is not set"
    return f"DISPLAY={x11}: nothing answers at {_local_socket(x11)}"


def _gl_config(gl, samples: int = 0):
    # The headless default is RGB565 without alpha; ask for 8 bits per channel and a 24-bit depth buffer,
    # and optionally multisampling (anti-aliased edges of terrain and flakes).
    multi = {"sample_buffers": 1, "samples": samples} if samples > 1 else {}
    return gl.Config(
        red_size=8, green_size=8, blue_size=8, alpha_size=8, depth_size=24, double_buffer=True,
        major_version=3, minor_version=3, forward_compatible=True, **multi,
    )


def open_window(
    width: int, height: int, *, headless: bool, title: str = "lawine", vsync: bool = True, samples: int = 0
):
    """A pyglet window (hidden and offscreen when ``headless``) with an OpenGL >= 3.3 context.

    ``samples`` > 1 asks for multisample anti-aliasing; without it the window opens anyway.

    Raises :class:`GLContextError` with one line saying what is missing.
    """
    import pyglet

    if headless:
        already = sys.modules.get("pyglet.window")
        if already is not None and not pyglet.options["headless"]:
            raise GLContextError("pyglet was already set up for a display; cannot switch to headless in this process")
        pyglet.options["headless"] = True
    elif not has_display():
        raise GLContextError(
            "no display (DISPLAY is not set): run with --headless to render offscreen to a PNG"
        )
    try:
        import pyglet.window
        from pyglet import gl
    except Exception as err:  # libEGL missing, no X server, ...
        raise _no_context(headless, err) from None
    try:
        window = None
        for s in (samples, 0) if samples > 1 else (0,):
            try:
                window = pyglet.window.Window(
                    width, height, caption=title, config=_gl_config(gl, s), visible=not headless, vsync=vsync,
                    resizable=not headless,
                )
                break
            except pyglet.window.NoSuchConfigException:
                continue
        if window is None:
            # Some drivers refuse an explicit version; take what they give and check it below.
            window = pyglet.window.Window(width, height, caption=title, visible=not headless, resizable=not headless)
    except GLContextError:
        raise
    except Exception as err:
        raise _no_context(headless, err) from None
    check_version(window)
    return window


def _no_context(headless: bool, err: Exception) -> GLContextError:
    what = f"{type(err).__name__}: {err}".splitlines()[0]
    if type(err).__name__ == "ContextException":
        # the libraries loaded, but no context came: pyglet asks for 3.3 (its own hidden window too,
        # when it is imported), so a driver older than that ends here, not at check_version
        return GLContextError(
            f"cannot create an OpenGL {MIN_GL[0]}.{MIN_GL[1]} context ({what}): the graphics driver gives "
            f"an older OpenGL or none" + (f" (Debian packages: {EGL_PACKAGES})" if headless else
                                          "; update it, or run with --headless to render offscreen to a PNG"))
    if headless:
        return GLContextError(
            f"cannot create a headless OpenGL context (EGL) ({what}); install the Debian packages {EGL_PACKAGES}"
        )
    return GLContextError(f"cannot open a window ({what}); run with --headless to render offscreen to a PNG")


def check_version(window: Any) -> tuple[int, int]:
    """The context's OpenGL version; :class:`GLContextError` naming it when older than 3.3."""
    from pyglet import gl

    window.switch_to()
    major, minor = gl.GLint(0), gl.GLint(0)
    gl.glGetIntegerv(gl.GL_MAJOR_VERSION, ctypes.byref(major))
    gl.glGetIntegerv(gl.GL_MINOR_VERSION, ctypes.byref(minor))
    version = (major.value, minor.value)
    require_version(version, _gl_string(gl, gl.GL_RENDERER))
    return version


def require_version(version: tuple[int, int], renderer: str = "") -> None:
    """Raise :class:`GLContextError` when ``version`` is older than :data:`MIN_GL`."""
    if tuple(version) < MIN_GL:
        on = f" ({renderer})" if renderer else ""
        raise GLContextError(
            f"OpenGL {MIN_GL[0]}.{MIN_GL[1]} or newer is needed, found {version[0]}.{version[1]}{on}; "
            "update the graphics driver, or run with --headless (Mesa's software EGL gives 4.5)"
        )


def _gl_string(gl, name: int) -> str:
    ptr = gl.glGetString(name)
    return ctypes.cast(ptr, ctypes.c_char_p).value.decode(errors="replace") if ptr else ""


class RenderContext:
    """Everything the frame-stage systems share for one window (``scene.resources["render"]``)."""

    def __init__(self, window: Any, camera: Camera | None = None, light: DirectionalLight | None = None) -> None:
        self.window = window
        self.camera = camera or Camera()
        self.light = light or DirectionalLight()
        #: interpolation factor the flakes are drawn at (1.0 = the latest state)
        self.alpha = 1.0
        #: wall seconds of the last frame and a smoothed frames-per-second
        self.frame_dt = 0.0
        self.fps = 0.0
        self.frames = 0
        self.paused = False
        self.show_help = False
        #: rebuild the HUD text this frame (it is otherwise refreshed four times a second)
        self.force_hud = False
        self.background = np.array([0.60, 0.70, 0.82])
        # Sky and fog colours (linear RGB); the render system sets the fog density from the scene's size.
        self.sky_zenith = np.array([0.10, 0.24, 0.56])
        self.fog_color = np.array([0.50, 0.62, 0.80])
        self.fog_density = 0.0
        #: linear exposure before the filmic tone curve
        self.exposure = 0.5
        # Flake instances, written by the interpolate system: (capacity, 4) float32 rows of x, y, z, radius (m).
        #: The render origin, m (float64): every vertex sent to OpenGL is ``world - origin`` in float32, and
        #: the view and light matrices map from those coordinates. float32 keeps 24 bits, so world
        #: coordinates of a georeferenced DEM (a UTM northing of 5e6 m: 0.5 m steps) drawn as they
        #: are would tear the terrain apart; relative to an origin in the scene they keep millimetres
        #: within tens of kilometres. The player sets it to the scene's centre
        #: (:func:`engine.player.render_origin`).
        self.origin = np.zeros(3)
        self.instances = np.zeros((0, 4), np.float32)
        self.instance_count = 0      # rows drawn (simulated flakes and render-only followers)
        self.particle_count = 0      # of which simulated
        self.instances_frame = -1    # the frame (``frames``) they were filled in, -1: never
        self.instance_buffer: Any = None   # engine.gl.buffers.Buffer, made on first upload
        self.instance_version = 0    # bumped on every upload
        #: per-instance orientation seeds in [0, 1) float32 (only filled when flakes are drawn as a mesh)
        self.seeds = np.zeros(0, np.float32)
        self.seed_buffer: Any = None
        #: world box (m) of everything drawn, for the shadow frustum and camera fit
        self.particle_box: tuple[np.ndarray, np.ndarray] | None = None
        self.terrain_box: tuple[np.ndarray, np.ndarray] | None = None
        #: light view-projection of this frame's shadow map; valid only if the shadow pass ran
        self.shadow_valid = False
        self.light_view_proj = np.eye(4)
        self.shadow_texture = 0
        self.shadow_texel = 1.0 / 2048     # 1 / map size
        self.shadow_texel_world = 0.05     # m per texel
        self.shadow_depth_bias = 0.0       # [0, 1] depth units
        self.shadow_pcf = 2                # PCF radius, texels
        #: flake radius multiplier for drawing (1 = the collision radius)
        self.radius_scale = 1.0
        #: when True, passes call glFinish before and after so their times are GPU-inclusive (benchmarks)
        self.sync_timing = False
        #: ms of the last frame by pass name (upload, shadow, main, overlays, hud)
        self.pass_ms: dict[str, float] = {}
        self._cache: dict[str, Any] = {}
        self._t_last: float | None = None

    # -- sizes and matrices -------------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """Framebuffer size in pixels (differs from the window size on high-DPI screens)."""
        w, h = self.window.get_framebuffer_size()
        return max(int(w), 1), max(int(h), 1)

    @property
    def aspect(self) -> float:
        w, h = self.size
        return w / h

    def view(self) -> np.ndarray:
        """World-minus-origin -> view matrix: the camera's, with eye and target taken relative to
        :attr:`origin` in float64 (so the matrix holds no large translation)."""
        return self.camera.view(self.origin)

    def eye(self) -> np.ndarray:
        """The camera position relative to :attr:`origin`, m (what the shaders' ``u_eye`` is)."""
        return self.camera.eye - self.origin

    def to_gpu(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3k) (m, float64) as float32 relative to :attr:`origin`, k points per row."""
        points = np.asarray(points, dtype=np.float64)
        return (points - np.tile(self.origin, points.shape[-1] // 3)).astype(np.float32)

    def projection(self) -> np.ndarray:
        return self.camera.projection(self.aspect)

    def scene_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Union of the terrain's and the flakes' boxes (m); a unit box around the origin if empty.
        Cut at +-:data:`components.camera.FIT_LIMIT`: the shadow camera framing a particle 1e300 m away
        would otherwise overflow into NaN."""
        from components.camera import FIT_LIMIT

        boxes = [b for b in (self.terrain_box, self.particle_box) if b is not None]
        if not boxes:
            return np.full(3, -1.0), np.full(3, 1.0)
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        return np.clip(lo, -FIT_LIMIT, FIT_LIMIT), np.clip(hi, -FIT_LIMIT, FIT_LIMIT)

    # -- GL objects that outlive a scene reset ----------------------------------------------------
    def resource(self, key: str, factory: Callable[[], Any]) -> Any:
        """The cached object under ``key``, made by ``factory()`` the first time."""
        obj = self._cache.get(key)
        if obj is None:
            obj = self._cache[key] = factory()
        return obj

    def drop(self, key: str) -> None:
        obj = self._cache.pop(key, None)
        _delete(obj)

    # -- frame --------------------------------------------------------------------------------------
    def begin_frame(self, elapsed: float, wall: float | None = None) -> None:
        """Bind the window's framebuffer, clear it, advance the camera smoothing by ``elapsed`` s.

        ``wall`` is the measured wall time of the frame (for the fps; default ``elapsed``).
        """
        from pyglet import gl

        self.frame_dt = elapsed
        wall = elapsed if wall is None else wall
        if wall > 0:
            inst = 1.0 / wall
            self.fps = inst if self.fps == 0 else 0.9 * self.fps + 0.1 * inst
        self.frames += 1
        self.camera.update(elapsed)
        self.shadow_valid = False
        self.pass_ms = {}
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, 0)
        w, h = self.size
        gl.glViewport(0, 0, w, h)
        r, g, b = (float(c) for c in self.background)
        gl.glClearColor(r, g, b, 1.0)
        gl.glDepthMask(gl.GL_TRUE)
        gl.glClear(gl.GL_COLOR_BUFFER_BIT | gl.GL_DEPTH_BUFFER_BIT)

    def timer(self, name: str) -> _PassTimer:
        """``with rc.timer("shadow"): ...`` adds the block's ms to ``pass_ms[name]``."""
        return _PassTimer(self, name)

    def read_pixels(self) -> np.ndarray:
        """The window's colour buffer as an (h, w, 3) uint8 image, row 0 at the top. Call before ``flip()``."""
        from pyglet import gl

        w, h = self.size
        gl.glBindFramebuffer(gl.GL_READ_FRAMEBUFFER, 0)
        gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
        buf = np.empty((h, w, 4), np.uint8)
        gl.glReadPixels(0, 0, w, h, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, buf.ctypes.data_as(ctypes.c_void_p))
        return np.ascontiguousarray(buf[::-1, :, :3])

    def close(self) -> None:
        for obj in self._cache.values():
            _delete(obj)
        self._cache.clear()


class _PassTimer:
    __slots__ = ("name", "rc", "t0")

    def __init__(self, rc: RenderContext, name: str) -> None:
        self.rc, self.name, self.t0 = rc, name, 0.0

    def __enter__(self) -> _PassTimer:
        if self.rc.sync_timing:
            from pyglet import gl

            gl.glFinish()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.rc.sync_timing:
            from pyglet import gl

            gl.glFinish()
        ms = (time.perf_counter() - self.t0) * 1e3
        self.rc.pass_ms[self.name] = self.rc.pass_ms.get(self.name, 0.0) + ms


def _delete(obj: Any) -> None:
    if isinstance(obj, (list, tuple)):
        for o in obj:
            _delete(o)
    elif isinstance(obj, dict):
        for o in obj.values():
            _delete(o)
    else:
        delete = getattr(obj, "delete", None)
        if callable(delete):
            delete()
