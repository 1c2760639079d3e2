"""Reading an OBJ file's lines for pywavefront, checked one by one.

pywavefront's parser is lenient where a terrain must not be, and strict where it cannot say
where: it indexes the values of a line without checking how many there are, takes every word
of a statement as a value (so ``f 1 2 3 # top`` fails on ``int('#')``), reads a ``.mtl`` file
named by ``mtllib`` and fails on its faults as if they were the OBJ's, and fails on a bad face
corner with a bare ``IndexError`` or ``ValueError`` that names neither the line nor the corner.
So lawine reads the file itself, the way pywavefront would (text mode: any of ``\\n``, ``\\r\\n``,
``\\r`` ends a line; words split on any whitespace; gzip when the name ends in ``.gz``), and
:func:`check_obj_lines` refuses, naming the line:

* ``v``, ``vn``, ``f`` with fewer than three values, ``vt`` with fewer than two, and values that
  are not numbers (a decimal comma, ``1,5``);
* a face corner whose vertex, texture coordinate or normal is not a number, or not one of those
  defined before the line (``1 .. n`` or ``-n .. -1``, n defined so far: pywavefront reads
  streaming, and an index past ``-n`` would silently wrap round to another vertex);
* a face corner without the texture coordinate or normal that the first corner of its run of
  ``f`` lines has (pywavefront takes a run's corner form from its first corner);
* a run of faces whose vertex format (texture coordinates, normals, coloured vertices) differs
  from the one its material's faces had before (pywavefront cannot merge them; materials keyed
  as pywavefront keys them, faces before any ``usemtl`` under its ``default0``).

pywavefront then reads :func:`obj_statements`: the same lines with comments cut off and
``mtllib`` lines left out (a terrain uses no material, so a ``.mtl`` is not read at all). The
text encoding is UTF-8 (a byte-order mark dropped), or Latin-1 where the file is not UTF-8 (a
comment in another encoding; the statements themselves are ASCII).
"""

from __future__ import annotations

import codecs
import gzip
import io
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from engine.errors import LawineError

__all__ = ["check_obj_lines", "obj_statements"]

#: the fewest values pywavefront reads on each kind of line (it indexes them without a check)
_FEWEST = {"v": (3, "a vertex needs x y z"), "vn": (3, "a normal needs x y z"),
           "vt": (2, "a texture coordinate needs u v (pywavefront, which reads the file, takes no 'vt u')"),
           "f": (3, "a face needs at least 3 corners")}
#: what each value pywavefront reads as a number is called in an error
_VALUE_NAMES = {"v": ("x", "y", "z", "red", "green", "blue"), "vn": ("x", "y", "z"), "vt": ("u", "v")}

#: (texture coordinate, coloured vertex, normal): the vertex format of a run of faces
Form = tuple[bool, bool, bool]


def _open_binary(path: Path) -> IO[bytes]:
    return gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")


def _encoding(path: Path) -> str:
    """UTF-8 (``utf-8-sig`` when the file starts with a byte-order mark), or Latin-1 where a byte
    sequence is not UTF-8."""
    with _open_binary(path) as f:
        head = f.read(len(codecs.BOM_UTF8))
        encoding = "utf-8-sig" if head == codecs.BOM_UTF8 else "utf-8"
        decoder = codecs.getincrementaldecoder("utf-8")()
        try:
            decoder.decode(b"" if encoding == "utf-8-sig" else head)
            for chunk in iter(lambda: f.read(1 << 20), b""):
                decoder.decode(chunk)
            decoder.decode(b"", final=True)
        except UnicodeDecodeError:
            return "latin-1"
    return encoding


def _lines(path: Path, encoding: str) -> Iterator[str]:
    """The file's lines as pywavefront reads them (text mode, universal newlines)."""
    with _open_binary(path) as raw, io.TextIOWrapper(raw, encoding=encoding, newline=None) as text:
        yield from text


def _form(corner: str, coloured: bool) -> Form:
    """The vertex format of a run of faces from its first corner, as pywavefront reads it:
    ``v/vt`` has a texture coordinate, ``v/vt/vn`` both, ``v//vn`` a normal only."""
    parts = corner.split("/")
    return (len(parts) == 2 or (len(parts) == 3 and parts[1] != ""), coloured, len(parts) == 3)


def _names(form: Form) -> str:
    has_vt, coloured, has_vn = form
    kinds = [k for k, on in (("texture coordinates", has_vt), ("coloured vertices", coloured),
                             ("normals", has_vn)) if on]
    return " and ".join(kinds) if kinds else "plain vertices"


def check_obj_lines(path: Path, error: type[LawineError]) -> str:
    """Check every statement of the OBJ file at ``path`` (module docstring) and return the text
    encoding to read it with; a problem raises ``error`` with a message naming the file and line."""
    encoding = _encoding(path)
    coloured: list[bool] = []  # per vertex so far: it has a colour (six values)
    counts = {"vt": 0, "vn": 0}
    run: Form | None = None  # the corner form of the current run of faces
    materials: set[str] = set()
    material: str | None = None  # the usemtl in force (None: none yet)
    formats: dict[str, tuple[Form, int]] = {}  # material: the first format of its faces, and its line
    for number, line in enumerate(_lines(path, encoding), 1):
        words = line.partition("#")[0].split()
        if not words or words[0] != "f":
            run = None  # (any other line, a blank one too, ends pywavefront's run of faces)
        if len(words) < 2:
            continue  # (pywavefront skips a line of one word, or none)
        kind = words[0]
        if kind in _FEWEST:
            given = len(words) - 1
            fewest, what = _FEWEST[kind]
            if given < fewest:
                raise error(f"{path}: line {number}: {what}, found {given} value(s)")
        if kind in _VALUE_NAMES:
            _check_numbers(path, number, kind, words, error)
        if kind == "v":
            coloured.append(len(words) == 7)
        elif kind in counts:
            counts[kind] += 1
        elif kind in ("usemtl", "usemat"):
            material = " ".join(words[1:])
            materials.add(material)
        elif kind == "f":
            if material is None:  # (pywavefront's own default material)
                material = f"default{len(materials)}"
                materials.add(material)
            run = _check_face(path, number, words[1:], coloured, counts, run, error)
            first = formats.setdefault(material, (run, number))
            if first[0] != run:
                raise error(f"{path}: line {number}: these faces have {_names(run)}, but the faces of "
                            f"their material before them (line {first[1]}) have {_names(first[0])}: "
                            "pywavefront cannot read them as one")
    return encoding


def _check_numbers(path: Path, number: int, kind: str, words: list[str], error: type[LawineError]) -> None:
    """The values pywavefront reads as numbers must be numbers (a coloured vertex has six)."""
    names = _VALUE_NAMES[kind]
    read = 6 if kind == "v" and len(words) == 7 else min(len(names), 3)
    for name, value in zip(names[:read], words[1 : 1 + read], strict=True):
        try:
            float(value)
        except ValueError:
            raise error(f"{path}: line {number}: the {name} of this '{kind}' is not a number: {value!r}") from None


def _index(text: str, count: int) -> int | None:
    """An OBJ index into ``count`` elements defined so far as a 0-based one, or None when it is not
    one of them (``1 .. count`` or ``-count .. -1``); ValueError when it is not a number."""
    k = int(text)
    if 1 <= k <= count:
        return k - 1
    if -count <= k <= -1:
        return count + k
    return None


def _check_face(path: Path, number: int, corners: list[str], coloured: list[bool], counts: dict[str, int],
                run: Form | None, error: type[LawineError]) -> Form:
    """Check one face's corners against the elements so far and the run's corner form; returns the
    run's form (this face's own when it opens a run)."""
    where = f"{path}: line {number}: face corner"
    for corner in corners:
        parts = corner.split("/")
        try:
            v = _index(parts[0], len(coloured))
        except ValueError:
            raise error(f"{where} {corner!r} does not start with a vertex number") from None
        if v is None:
            n = len(coloured)
            raise error(f"{where} {corner!r} refers to vertex {parts[0]}, but the {n} vertices defined "
                        f"before this line are 1 .. {n} (or -1 .. -{n})")
        if run is None:
            run = _form(corner, coloured[v])
        if (run[0] and len(parts) < 2) or (run[2] and len(parts) < 3):
            raise error(f"{where} {corner!r} lacks the {_names((run[0], False, run[2]))} that the first corner "
                        "of its run of faces has (one corner form per run of 'f' lines)")
        for slot, kind, name in ((1, "vt", "texture coordinate"), (2, "vn", "normal")):
            if not (run[0] if kind == "vt" else run[2]) or parts[slot] == "":
                continue  # (pywavefront reads no such index for this run, or takes a blank one as the first)
            try:
                known = _index(parts[slot], counts[kind]) is not None
            except ValueError:
                raise error(f"{where} {corner!r}: its {name} {parts[slot]!r} is not a number") from None
            if not known:
                raise error(f"{where} {corner!r} refers to {name} {parts[slot]}, but {counts[kind]} are defined "
                            "before this line")
    assert run is not None
    return run


def obj_statements(path: Path, encoding: str) -> Iterator[str]:
    """The file's lines for pywavefront: comments cut off, ``mtllib`` lines blank (no ``.mtl`` is read)."""
    for line in _lines(path, encoding):
        statement, hash_sign, _ = line.partition("#")
        words = statement.split()
        if words and words[0] == "mtllib":
            yield "\n"
        elif hash_sign:
            yield statement.rstrip() + "\n"
        else:
            yield line
