"""OpenGL plumbing for the player and the render systems.

Nothing here imports pyglet at module import time except the modules that
talk to OpenGL itself, and those are imported only by the frame-stage systems
and the player. The pieces, one job each:

``camera``
    Matrix math with numpy (look-at, perspective, orthographic), column-vector
    convention (``clip = P @ V @ world``), y up, right-handed, OpenGL clip space.
``png``
    A tiny PNG writer (zlib + struct) and reader, and the atomic file write used
    for screenshots.
``context``
    Opening a window or a headless EGL context, checking the OpenGL version, and
    :class:`~engine.gl.context.RenderContext`, the per-window state every render
    system shares through ``scene.resources["render"]``.
``shader``
    Compiling GLSL from ``engine/gl/shaders/*.glsl`` into a small program
    wrapper; a broken or missing file is a :class:`~engine.errors.LawineError`
    naming it.
``buffers``
    Vertex arrays and buffers; per-frame uploads go by pointer
    (``glBufferSubData(..., arr.ctypes.data)``), never through Python lists.
``draw``
    Reusable instanced primitives for overlays: wire boxes, segments, points.
"""
