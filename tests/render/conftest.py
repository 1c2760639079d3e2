"""Render tests run headless (EGL on Mesa llvmpipe): set pyglet up for that before anything imports it."""

import pyglet

pyglet.options["headless"] = True
