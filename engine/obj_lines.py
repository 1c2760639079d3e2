"""Checking an OBJ file line by line before pywavefront reads it.

pywavefront's parser is lenient where a terrain must not be, and strict where it cannot say
where: it indexes the values of a line without checking how many there are, takes every word
of a statement as a value (so ``f 1 2 3 # top`` fails on ``int('#')``), and fails on a bad face
corner with a bare ``IndexError`` or ``ValueError`` that names neither the line nor the corner.
:func:`check_obj_lines` reads the file once and refuses, naming the line:

* ``v``, ``vn``, ``f`` with fewer than three values, ``vt`` with fewer than two (pywavefront
  would drop such a face silently, misread such a vertex, or fail without saying where);
* a face corner whose vertex is not a number, or not one of the vertices defined before the
  line (``1 .. n`` or ``-n .. -1``, n the vertices so far: pywavefront reads streaming, and an
  index past ``-n`` would silently wrap round to another vertex);
* a face corner without the texture coordinate or normal that the first corner of its run of
  ``f`` lines has (pywavefront takes a run's corner form from its first corner);
* a run of faces whose vertex format (texture coordinates, normals, coloured vertices) differs
  from the one its material's faces had before (pywavefront cannot merge them).

It also tells the caller what pywavefront needs to read the rest: the text encoding (UTF-8, or
Latin-1 where a comment is in another encoding; the statements are ASCII), and whether some
statement carries a trailing comment, which must be cut off first (:func:`without_comments`,
byte for byte otherwise).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from engine.errors import LawineError

__all__ = ["ObjLines", "check_obj_lines", "without_comments"]

#: the fewest values pywavefront reads on each kind of line (it indexes them without a check)
_FEWEST = {b"v": (3, "a vertex needs x y z"), b"vn": (3, "a normal needs x y z"),
           b"vt": (2, "a texture coordinate needs u v (pywavefront, which reads the file, takes no 'vt u')"),
           b"f": (3, "a face needs at least 3 corners")}


class ObjLines(NamedTuple):
    """What :func:`check_obj_lines` found: the file's text encoding, and whether a statement
    carries a trailing ``#`` comment."""

    encoding: str
    trailing_comments: bool


def _form(corner: bytes, coloured: bool) -> tuple[bool, bool, bool]:
    """(texture coordinate, coloured vertex, normal) of a run's first corner, as pywavefront reads
    it: ``v/vt`` has a texture coordinate, ``v/vt/vn`` both, ``v//vn`` a normal only."""
    parts = corner.split(b"/")
    return (len(parts) == 2 or (len(parts) == 3 and parts[1] != b""), coloured, len(parts) == 3)


def _names(form: tuple[bool, bool, bool]) -> str:
    has_vt, coloured, has_vn = form
    kinds = [k for k, on in (("texture coordinates", has_vt), ("coloured vertices", coloured),
                             ("normals", has_vn)) if on]
    return " and ".join(kinds) if kinds else "plain vertices"


def check_obj_lines(path: Path, error: type[LawineError]) -> ObjLines:
    """Check every statement of the OBJ file at ``path`` (module docstring); a problem raises
    ``error`` with a message naming the file and the line."""
    encoding = "utf-8"
    trailing = False
    coloured: list[bool] = []  # per vertex so far: it has a colour (six values)
    run: tuple[bool, bool, bool] | None = None  # the corner form of the current run of faces
    material: bytes | None = None  # the usemtl in force (None: pywavefront's default material)
    formats: dict[bytes | None, tuple[tuple[bool, bool, bool], int]] = {}  # material: first format, its line
    with open(path, "rb") as f:
        for number, raw in enumerate(f, 1):
            if encoding == "utf-8":
                try:
                    raw.decode("utf-8")
                except UnicodeDecodeError:
                    encoding = "latin-1"
            statement, hash_sign, _ = raw.partition(b"#")
            words = statement.split()
            if words and hash_sign:
                trailing = True
            if not words or words[0] != b"f":
                run = None  # (any other line, a blank one too, ends pywavefront's run of faces)
            if not words:
                continue
            kind = words[0]
            if kind in _FEWEST:
                given = len(words) - 1
                fewest, what = _FEWEST[kind]
                if given < fewest:
                    raise error(f"{path}: line {number}: {what}, found {given} value(s)")
            if kind == b"v":
                coloured.append(len(words) == 7)
            elif kind == b"usemtl" or kind == b"usemat":
                material = b" ".join(words[1:])
            elif kind == b"f":
                run = _check_face(path, number, words[1:], coloured, run, error)
                first = formats.setdefault(material, (run, number))
                if first[0] != run:
                    raise error(f"{path}: line {number}: these faces have {_names(run)}, but the faces of "
                                f"their material before them (line {first[1]}) have {_names(first[0])}: "
                                "pywavefront cannot read them as one")
    return ObjLines(encoding, trailing)


def _check_face(path: Path, number: int, corners: list[bytes], coloured: list[bool],
                run: tuple[bool, bool, bool] | None, error: type[LawineError]) -> tuple[bool, bool, bool]:
    """Check one face's corners against the vertices so far and the run's corner form; returns the
    run's form (this face's own when it opens a run)."""
    count = len(coloured)
    for k, corner in enumerate(corners):
        text = corner.decode("ascii", "replace")
        head = corner.split(b"/", 1)[0]
        try:
            v = int(head)
        except ValueError:
            raise error(f"{path}: line {number}: face corner {text!r} does not start with a vertex number") from None
        if not (1 <= v <= count or -count <= v <= -1):
            raise error(f"{path}: line {number}: face corner {text!r} refers to vertex {v}, but the "
                        f"{count} vertices defined before this line are 1 .. {count} (or -1 .. -{count})")
        if run is None and k == 0:
            run = _form(corner, coloured[v - 1 if v > 0 else count + v])
        assert run is not None
        parts = corner.count(b"/") + 1
        if (run[0] and parts < 2) or (run[2] and parts < 3):
            raise error(f"{path}: line {number}: face corner {text!r} lacks the {_names((run[0], False, run[2]))} "
                        "that the first corner of its run of faces has (one corner form per run of 'f' lines)")
    assert run is not None
    return run


def without_comments(path: Path, into: Path) -> None:
    """Write the OBJ file at ``path`` to ``into`` with every ``#`` comment cut off its line."""
    with open(path, "rb") as src, open(into, "wb") as dst:
        for raw in src:
            statement, hash_sign, _ = raw.partition(b"#")
            dst.write(statement.rstrip() + b"\n" if hash_sign else raw)
