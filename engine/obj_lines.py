"""Reading an OBJ file's vertices and faces for pywavefront, checked line by line.

lawine takes only positions and faces from an OBJ file (a terrain is resampled from them, a flake
mesh gets its normals recomputed), so texture coordinates, normals, materials, groups and the
rest are not read at all: faults in them cannot fail a terrain. pywavefront, which does the
reading, is lenient where a terrain must not be and strict where it cannot say where: it indexes
a line's values without checking how many there are, takes every word of a statement as a value
(so ``f 1 2 3 # top`` fails on ``int('#')``), and fails on a bad face corner with a bare
``IndexError`` that names neither the line nor the corner. So lawine reads the file itself, the
way pywavefront would (text mode: any of ``\\n``, ``\\r\\n``, ``\\r`` ends a line; words split on
any whitespace; gzip when the name ends in ``.gz``) and hands pywavefront the lines it needs,
:func:`obj_statements`, refusing as it reads them, naming the line:

* a ``v`` with fewer than three values, or an x, y or z that is not a number (a decimal comma,
  ``1,5``; an underscore or a non-ASCII digit, which Python's ``float`` would read and C's would
  not), not finite, or beyond the coordinate bound;
* an ``f`` with fewer than three corners, or a corner whose vertex is not a number or not one of
  the vertices defined before the line (``1 .. n`` or ``-n .. -1``, n defined so far:
  pywavefront reads streaming, and an index past ``-n`` would silently wrap round to another
  vertex).

A face of more than three corners is split into triangles by pywavefront as a fan from its first
corner, which covers the face only when every fan triangle turns the way the face does (a convex
face, or one its first corner sees whole). A concave one (an L-shaped plateau top) would get
triangles over ground the face does not cover, so it is handed over already split, by ear
clipping in the face's own plane (its Newell normal; :func:`split_face`): the same triangles for
a convex face as the fan, the face's own for any simple polygon.

pywavefront reads each vertex as ``v x y z``, each face as its vertex indices, nothing else, in
one pass over the file after the pass that finds its text encoding: UTF-8, or Latin-1 where the
file is not UTF-8 (a comment in another encoding; the statements themselves are ASCII); a UTF-8
byte-order mark is dropped either way.
"""

from __future__ import annotations

import codecs
import gzip
import io
import math
import zlib
from array import array
from collections.abc import Iterator
from pathlib import Path
from typing import IO, NamedTuple

from engine.errors import LawineError
from engine.schema import MAX_COORDINATE

__all__ = ["obj_statements", "split_face"]

AXES = ("x", "y", "z")


class ObjText(NamedTuple):
    """How to read an OBJ file's text: its encoding, whether it starts with a byte-order mark, and
    whether it holds a NUL byte (no text file does: binary data, or UTF-16 or UTF-32 text)."""

    encoding: str
    bom: bool
    nul: bool = False


def _open_binary(path: Path) -> IO[bytes]:
    return gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")


def _text(path: Path) -> ObjText:
    """UTF-8, or Latin-1 where a byte sequence is not UTF-8; and whether a byte-order mark leads."""
    with _open_binary(path) as f:
        bom = f.read(len(codecs.BOM_UTF8)) == codecs.BOM_UTF8
        f.seek(len(codecs.BOM_UTF8) if bom else 0)
        decoder = codecs.getincrementaldecoder("utf-8")()
        nul = False
        try:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                nul = nul or b"\x00" in chunk
                decoder.decode(chunk)
            decoder.decode(b"", final=True)
        except UnicodeDecodeError:  # (Latin-1 then; the rest is still looked through for a NUL byte)
            nul = nul or b"\x00" in chunk or any(b"\x00" in rest for rest in iter(lambda: f.read(1 << 20), b""))
            return ObjText("latin-1", bom, nul)
    return ObjText("utf-8", bom, nul)


def _lines(path: Path, text: ObjText) -> Iterator[str]:
    """The file's lines as pywavefront reads them (text mode, universal newlines), without a
    leading byte-order mark."""
    with _open_binary(path) as raw:
        if text.bom:
            raw.read(len(codecs.BOM_UTF8))
        with io.TextIOWrapper(raw, encoding=text.encoding, newline=None) as lines:
            yield from lines


def obj_statements(path: Path, error: type[LawineError]) -> Iterator[str]:
    """The vertices (``v x y z``) and faces (vertex indices only) of the OBJ file at ``path`` for
    pywavefront, every other line left out, each checked as it is read (module docstring): a
    problem raises ``error`` with a message naming the file and line (a file that cannot be read,
    a broken gzip stream, names the file)."""
    try:
        text = _text(path)
        if text.nul:
            raise error(f"{path}: holds NUL bytes: not an OBJ text file (binary data, or UTF-16 text: save it "
                        "as UTF-8 or ASCII)")
        vertices = 0
        xyz = array("d")  # every vertex so far, for splitting the faces a fan would get wrong
        for number, line in enumerate(_lines(path, text), 1):
            words = line.partition("#")[0].split()
            if not words or words[0] not in ("v", "f"):
                continue
            where = f"{path}: line {number}:"
            if words[0] == "v":
                _check_vertex(where, words, error)
                vertices += 1
                xyz.extend(float(w) for w in words[1:4])
                yield f"v {words[1]} {words[2]} {words[3]}\n"
            else:
                corners = _check_face(where, words, vertices, error)
                if len(corners) == 3:
                    yield f"f {corners[0]} {corners[1]} {corners[2]}\n"
                    continue
                rows = [k - 1 if k > 0 else vertices + k for k in corners]  # (0-based)
                points = [(xyz[3 * r], xyz[3 * r + 1], xyz[3 * r + 2]) for r in rows]
                for a, b, c in split_face(points):
                    yield f"f {corners[a]} {corners[b]} {corners[c]}\n"
    except (OSError, EOFError, zlib.error) as err:  # (a gzip stream that is not one, is broken, ends early)
        raise error(f"{path}: not readable: {err}") from None


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """The z of (a - o) x (b - o): twice the signed area of the triangle o, a, b (> 0 anticlockwise)."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def split_face(points: list[tuple[float, float, float]]) -> list[tuple[int, int, int]]:
    """Triangles (corner numbers) covering the face with these corners, in order.

    The fan from corner 0 when each of its triangles turns as the face does (seen along the face's
    Newell normal): what pywavefront would make, and right for such a face. Otherwise ear clipping
    in the face's plane (projected along the normal's largest axis): a corner whose triangle with
    its neighbours turns the face's way and holds no other corner is cut off, until three are left.
    A face with no area, or one no ear can be cut from (it crosses itself), keeps the fan."""
    n = len(points)
    fan = [(0, k, k + 1) for k in range(1, n - 1)]
    normal = [0.0, 0.0, 0.0]  # Newell's: twice the area vector of the (planar or nearly planar) face
    for k in range(n):
        (x0, y0, z0), (x1, y1, z1) = points[k], points[(k + 1) % n]
        normal[0] += (y0 - y1) * (z0 + z1)
        normal[1] += (z0 - z1) * (x0 + x1)
        normal[2] += (x0 - x1) * (y0 + y1)
    axis = max(range(3), key=lambda d: abs(normal[d]))
    if normal[axis] == 0.0:
        return fan
    u, v = ((1, 2), (2, 0), (0, 1))[axis]  # the plane's two other axes, (u, v, axis) right-handed
    sign = 1.0 if normal[axis] > 0.0 else -1.0
    flat = [(p[u], sign * p[v]) for p in points]  # the face turning anticlockwise
    if all(_cross(flat[0], flat[a], flat[b]) > 0.0 for _, a, b in fan):
        return fan
    left = list(range(n))
    out: list[tuple[int, int, int]] = []
    while len(left) > 3:
        for k in range(len(left)):
            a, b, c = left[k - 1], left[k], left[(k + 1) % len(left)]
            if _cross(flat[a], flat[b], flat[c]) <= 0.0:
                continue  # a reflex (or straight) corner: no ear
            if any(_inside(flat[q], flat[a], flat[b], flat[c]) for q in left if q not in (a, b, c)):
                continue
            out.append((a, b, c))
            del left[k]
            break
        else:
            return fan  # (no ear: the face crosses itself)
    out.append((left[0], left[1], left[2]))
    return out


def _inside(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float],
            c: tuple[float, float]) -> bool:
    """Whether p lies in the anticlockwise triangle a, b, c or on its edges."""
    return _cross(a, b, p) >= 0.0 and _cross(b, c, p) >= 0.0 and _cross(c, a, p) >= 0.0


def _check_vertex(where: str, words: list[str], error: type[LawineError]) -> None:
    if len(words) < 4:
        raise error(f"{where} a vertex needs x y z, found {len(words) - 1} value(s)")
    for axis, value in zip(AXES, words[1:4], strict=True):
        try:
            if "_" in value or not value.isascii():  # (float() reads 1_000 and full-width digits; C does not)
                raise ValueError
            c = float(value)
        except ValueError:
            raise error(f"{where} the {axis} of this vertex is not a number: {value!r}") from None
        if not (math.isfinite(c) and abs(c) <= MAX_COORDINATE):
            raise error(f"{where} the {axis} of this vertex is {value}, not a finite number within "
                        f"{MAX_COORDINATE:g} m (check the file's units)")


def _check_face(where: str, words: list[str], vertices: int, error: type[LawineError]) -> list[int]:
    """The face's vertex numbers (as the file writes them: 1-based, or negative from the last), each
    checked."""
    if len(words) < 4:
        raise error(f"{where} a face needs at least 3 corners, found {len(words) - 1}")
    corners = []
    for corner in words[1:]:
        head = corner.split("/", 1)[0]
        try:
            k = int(head)
        except ValueError:
            raise error(f"{where} face corner {corner!r} does not start with a vertex number") from None
        if not (1 <= k <= vertices or -vertices <= k <= -1):
            known = (f"the {vertices} vertices defined before this line are 1 .. {vertices} (or -1 .. -{vertices})"
                     if vertices else "no vertex is defined before this line")
            raise error(f"{where} face corner {corner!r} refers to vertex {head}, but {known}")
        corners.append(k)
    return corners
