"""GLSL programs from files, with errors that name the file.

Shaders live next to this module in ``shaders/`` as ``<name>.vert`` and
``<name>.frag`` (a plugin may pass its own paths). A line
``#include "file.glsl"`` is replaced by that file's text (one level, resolved
in the same folder), so the shadow lookup is written once and shared by the
terrain and flake shaders. ``defines`` become ``#define`` lines after
``#version``.

:class:`Program` is a deliberately small wrapper over the raw GL calls: it
caches uniform locations and sets uniforms from numpy by pointer. (pyglet's own
``ShaderProgram`` is not used because its uniform table lacks shadow samplers:
``KeyError: 35682``.)

A missing, unreadable or non-compiling shader raises
:class:`~engine.errors.LawineError` with the file name and the first lines of
the driver's log.
"""

from __future__ import annotations

import ctypes
import re
from pathlib import Path

import numpy as np
from pyglet import gl

from engine.errors import LawineError

__all__ = ["SHADER_DIR", "Program", "ShaderError", "load_source"]

SHADER_DIR = Path(__file__).resolve().parent / "shaders"

_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.MULTILINE)


class ShaderError(LawineError):
    """A shader file that is missing, unreadable, or does not compile or link."""


def _read(path: Path) -> str:
    if not path.is_file():
        raise ShaderError(f"shader file not found: {path}")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ShaderError(f"cannot read shader file {path}: {err}") from None


def load_source(path: str | Path, defines: dict[str, object] | None = None) -> str:
    """The text of a shader file with includes expanded and defines inserted after ``#version``."""
    path = Path(path)
    text = _read(path)
    text = _INCLUDE.sub(lambda m: _read(path.parent / m.group(1)), text)
    if defines:
        lines = text.split("\n", 1)
        extra = "".join(f"#define {k} {v}\n" for k, v in defines.items())
        text = lines[0] + "\n" + extra + (lines[1] if len(lines) > 1 else "")
    return text


def _log(obj: int, getiv, getlog) -> str:
    length = gl.GLint(0)
    getiv(obj, gl.GL_INFO_LOG_LENGTH, ctypes.byref(length))
    buf = ctypes.create_string_buffer(max(length.value, 1))
    getlog(obj, len(buf), None, buf)
    return buf.value.decode(errors="replace").strip()


def _compile(source: str, kind: int, where: str) -> int:
    shader = gl.glCreateShader(kind)
    data = source.encode()
    src = ctypes.c_char_p(data)
    gl.glShaderSource(shader, 1, ctypes.cast(ctypes.pointer(src), ctypes.POINTER(ctypes.POINTER(ctypes.c_char))), None)
    gl.glCompileShader(shader)
    ok = gl.GLint(0)
    gl.glGetShaderiv(shader, gl.GL_COMPILE_STATUS, ctypes.byref(ok))
    if not ok.value:
        log = _log(shader, gl.glGetShaderiv, gl.glGetShaderInfoLog)
        gl.glDeleteShader(shader)
        first = "; ".join(log.splitlines()[:3]) or "no log"
        raise ShaderError(f"{where}: shader does not compile: {first}")
    return shader


class Program:
    """A linked vertex + fragment program with cached uniform locations."""

    def __init__(
        self,
        vertex: str | Path,
        fragment: str | Path,
        defines: dict[str, object] | None = None,
    ) -> None:
        vpath = Path(vertex) if Path(vertex).suffix else SHADER_DIR / f"{vertex}.vert"
        fpath = Path(fragment) if Path(fragment).suffix else SHADER_DIR / f"{fragment}.frag"
        self.name = f"{vpath.name}+{fpath.name}"
        vs = _compile(load_source(vpath, defines), gl.GL_VERTEX_SHADER, str(vpath))
        try:
            fs = _compile(load_source(fpath, defines), gl.GL_FRAGMENT_SHADER, str(fpath))
        except ShaderError:
            gl.glDeleteShader(vs)
            raise
        self.id = gl.glCreateProgram()
        gl.glAttachShader(self.id, vs)
        gl.glAttachShader(self.id, fs)
        gl.glLinkProgram(self.id)
        gl.glDeleteShader(vs)
        gl.glDeleteShader(fs)
        ok = gl.GLint(0)
        gl.glGetProgramiv(self.id, gl.GL_LINK_STATUS, ctypes.byref(ok))
        if not ok.value:
            log = _log(self.id, gl.glGetProgramiv, gl.glGetProgramInfoLog)
            gl.glDeleteProgram(self.id)
            raise ShaderError(f"{vpath} + {fpath}: shaders do not link: {'; '.join(log.splitlines()[:3])}")
        self._locations: dict[str, int] = {}

    def use(self) -> Program:
        gl.glUseProgram(self.id)
        return self

    def location(self, name: str) -> int:
        loc = self._locations.get(name)
        if loc is None:
            loc = self._locations[name] = gl.glGetUniformLocation(self.id, name.encode())
        return loc

    # Setters; the program must be in use. An unknown (or optimised-away) uniform is ignored, as GL does.
    def mat4(self, name: str, m: np.ndarray) -> None:
        a = np.ascontiguousarray(np.asarray(m, dtype=np.float32).T)  # column-major for GL
        gl.glUniformMatrix4fv(self.location(name), 1, gl.GL_FALSE, a.ctypes.data_as(ctypes.POINTER(gl.GLfloat)))

    def vec3(self, name: str, v) -> None:
        x, y, z = (float(c) for c in v)
        gl.glUniform3f(self.location(name), x, y, z)

    def vec4(self, name: str, v) -> None:
        x, y, z, w = (float(c) for c in v)
        gl.glUniform4f(self.location(name), x, y, z, w)

    def vec2(self, name: str, v) -> None:
        x, y = (float(c) for c in v)
        gl.glUniform2f(self.location(name), x, y)

    def float(self, name: str, x: float) -> None:
        gl.glUniform1f(self.location(name), float(x))

    def int(self, name: str, i: int) -> None:
        gl.glUniform1i(self.location(name), int(i))

    def delete(self) -> None:
        if self.id:
            gl.glDeleteProgram(self.id)
            self.id = 0
