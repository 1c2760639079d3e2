"""ESRI ASCII grids (``.asc``): digital elevation models read into a heightfield.

The format is a short header of ``key value`` lines followed by ``nrows`` lines
of ``ncols`` heights, the first line being the *northern* edge::

    ncols         4
    nrows         3
    xllcorner     600000.0      # or xllcenter: easting of the lower-left cell's corner (centre), m
    yllcorner     5200000.0     # or yllcenter: northing, m
    cellsize      2.0           # m, square cells
    NODATA_value  -9999         # optional: -9999 when the header has no such line
    1510.2 1509.8 1509.1 1508.0
    ...

Each value is the height of a cell centre; lawine uses the centres as the
heightfield's nodes. Rows may wrap over several lines as long as the total is
``nrows * ncols``; otherwise the first line that does not fit is named. (Not in ``ncols``
lines of ``nrows`` values each: that is what a header with the two swapped looks like, and it
is refused.)
Header keys are case-insensitive; ``dx``/``dy`` (non-square cells) are not
supported.

Mapping to the world (y up, x east, **north = -z**, a right-handed frame):
row ``r`` of the file, column ``c``, becomes node ``(i, j) = (c, r)`` of
:class:`components.terrain.Terrain`, so ``heights[j, i]`` is file row ``j``
unchanged. The easting of column ``c`` is ``E0 + c * cellsize`` and the
northing of row ``r`` is ``N0 - r * cellsize`` with ``E0, N0`` the centre of
the north-west cell; world ``x = easting - E_ref``, ``z = -(northing - N_ref)``
for a reference chosen by the terrain table's ``anchor``.

A cell is NODATA when it holds the header's ``NODATA_value`` or is not finite (``nan``,
``inf``). Without a ``NODATA_value`` line the value is -9999, the default of ESRI's
ASCII raster format (:data:`DEFAULT_NODATA`): a -9999 in such a file is a hole, not a
pit 10 km deep.

NODATA cells are filled from their valid neighbours (repeated 4-neighbour
means, so a hole is closed from its rim inwards, one pass over the cells); a grid
with no valid cell is an error. The filling gives the physics a continuous surface,
not real terrain: a clipped-away edge becomes a gentle shelf continuing the last
valid cells, where particles can run on. ``Dem.nodata`` keeps which cells they were,
and the flow maps write NODATA there. Every error is a :class:`DemError` naming the
file and, where there is one, the line; a byte-order mark before the header is skipped.
"""

from __future__ import annotations

import codecs
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from engine.errors import LawineError
from engine.jit import njit
from engine.output import atomic_write
from engine.paths import unreadable

# the largest height, corner coordinate or offset of a DEM, m: the bound of every coordinate in a scene
# (an OBJ terrain's vertices too: beyond is not a terrain, and areas and volumes near the float range overflow)
from engine.schema import MAX_COORDINATE

__all__ = ["DEFAULT_NODATA", "Dem", "DemError", "dem_bytes", "fill_nodata", "read_dem", "write_dem"]

#: the most cells a DEM may have (a 10k x 10k grid: 0.8 GB of float64 heights; reading it needs about 1 GB,
#: the heights, two masks and a chunk of text at a time: :func:`_read_values`)
MAX_CELLS = 100_000_000
#: the largest cellsize, m (a terrain table's ``cell`` has the same bound)
MAX_CELLSIZE = 1e5
#: the smallest cellsize, m (a micrometre; a terrain table's ``cell`` has the same bound): a cell's area
#: must stay far from the float range's bottom, as the flow maps divide by it
MIN_CELLSIZE = 1e-6

#: the NODATA value of a file whose header has no ``NODATA_value`` line (ESRI's ASCII raster default)
DEFAULT_NODATA = -9999.0

_HEADER_KEYS = ("ncols", "nrows", "xllcorner", "xllcenter", "yllcorner", "yllcenter", "cellsize", "nodata_value")


class DemError(LawineError):
    """A DEM file that cannot be used; the message names the file (and line)."""


@dataclass
class Dem:
    """A DEM as read: heights of cell centres, row 0 = north, and where the grid lies on the map."""

    #: (nrows, ncols) heights, m; row 0 is the northern edge
    heights: np.ndarray
    #: m
    cellsize: float
    #: easting and northing of the centre of the north-west cell (row 0, column 0), m
    east0: float
    north0: float
    #: how many NODATA cells were filled
    filled: int = 0
    #: (nrows, ncols) bool, True where the file had NODATA (the heights there are filled in); None: none
    nodata: np.ndarray | None = None
    #: the header's two origin lines as the file has them (``("xllcenter 123456.789", "yllcorner
    #: 1200000.3")``, key in lower case): written back as they are into grids on the same cells
    #: (:func:`dem_bytes`), so the maps' georeference is the DEM's to the byte, not recomputed
    origin_lines: tuple[str, ...] = ()
    #: the coordinate system: the text of the ``.prj`` file beside the DEM (same name), None without one
    projection: bytes | None = None
    #: the ``.prj`` file it was read from, None without one
    projection_file: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape  # type: ignore[return-value]


def read_dem(path: str | Path) -> Dem:
    """Read an ESRI ASCII grid; raise :class:`DemError` naming the file and line on any problem."""
    path = Path(path)
    problem = unreadable(path, "a DEM file")
    if problem:
        raise DemError(f"{path}: {problem}")
    try:
        # (text mode: a byte-order mark is skipped, and \r\n and a bare \r end lines as \n does)
        with path.open(encoding="utf-8-sig", errors="strict") as fh:
            return _read(path, fh)
    except UnicodeDecodeError:
        raise DemError(f"{path}: {_not_utf8(path)}") from None
    except OSError as err:
        raise DemError(f"{path}: cannot read: {err}") from None


def _not_utf8(path: Path) -> str:
    """Where the file stops being UTF-8 text: its line (counted as the reader counts them: \\n, \\r\\n,
    a bare \\r and what str.splitlines takes for line ends) and byte offset (the decoder's own position
    is one inside its read buffer, not the file's). Read in chunks: a DEM may be a gigabyte."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    fed = 0  # bytes given to the decoder so far
    breaks = 0  # line ends before the text decoded so far ended
    last = ""  # the last character decoded (a \\r there and a \\n next are one line end)
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            held = len(decoder.getstate()[0])  # (bytes of a character the last chunk cut, decoded with this one)
            try:
                text = decoder.decode(chunk)
                bad, byte = -1, 0
            except UnicodeDecodeError as err:
                bad, byte = fed - held + err.start, err.object[err.start]
                text = err.object[: err.start].decode("utf-8")
            if last == "\r" and text.startswith("\n"):
                text = text[1:]
            pieces = text.splitlines(keepends=True)
            breaks += sum(1 for piece in pieces if piece.splitlines()[0] != piece)
            last = text[-1:] or last
            if bad >= 0:
                return (f"line {breaks + 1}: byte {byte:#04x} at offset {bad} is not UTF-8 text "
                        "(an ESRI ASCII grid is plain ASCII)")
            fed += len(chunk)
    return "not UTF-8 text (an ESRI ASCII grid is plain ASCII)"  # (a character cut at the end of the file)


def _read(path: Path, fh: TextIO) -> Dem:
    """:func:`read_dem` on the open file: the header line by line, then the data block."""
    header: dict[str, float] = {}
    written: dict[str, str] = {}  # each header value as the file writes it
    line_no = 0  # lines read so far (the next line's number is line_no + 1)
    first_data = ""  # the first data line (and the rest of its file line), read with the header
    # lines as str.splitlines counts them everywhere (\f, \v and the Unicode separators end one too)
    pending: list[str] = []  # the rest of the file line last read
    while True:
        if not pending:
            raw = fh.readline()
            if not raw:
                break
            pending = raw.splitlines() or [""]
        line = pending.pop(0)
        parts = line.split()
        if not parts:
            line_no += 1
            continue
        key = parts[0].lower()
        if not key[0].isalpha() or key in ("nan", "inf", "infinity"):
            first_data = "\n".join([line, *pending]) + "\n"
            break  # first data line (a number, or a non-finite value the NODATA filling handles)
        if key not in _HEADER_KEYS:
            known = ", ".join(_HEADER_KEYS)
            raise DemError(f"{path}: line {line_no + 1}: unknown header key {parts[0]!r} (known: {known})")
        if len(parts) != 2:
            raise DemError(f"{path}: line {line_no + 1}: header line {parts[0]!r} needs exactly one value")
        if key in header:
            raise DemError(f"{path}: line {line_no + 1}: header key {parts[0]!r} is given twice")
        try:
            if not _is_float(parts[1]):
                raise ValueError
            header[key] = float(parts[1])
            written[key] = parts[1]
        except ValueError:
            raise DemError(f"{path}: line {line_no + 1}: {parts[0]} value {parts[1]!r} is not a number") from None
        line_no += 1

    for needed in ("ncols", "nrows", "cellsize"):
        if needed not in header:
            raise DemError(f"{path}: header: missing {needed}")
    for axis in ("x", "y"):
        corner, centre = f"{axis}llcorner", f"{axis}llcenter"
        if (corner in header) == (centre in header):
            raise DemError(f"{path}: header: give exactly one of {corner} and {centre}")
    for key, value in header.items():
        if key != "nodata_value" and not np.isfinite(value):
            raise DemError(f"{path}: header: {key} must be a finite number, found {value:g}")
    ncols, nrows, cell = header["ncols"], header["nrows"], header["cellsize"]
    if ncols != int(ncols) or nrows != int(nrows) or ncols < 2 or nrows < 2:
        raise DemError(f"{path}: header: ncols and nrows must be integers >= 2, found {ncols:g} and {nrows:g}")
    if not (cell > 0 and np.isfinite(cell)):
        raise DemError(f"{path}: header: cellsize must be > 0, found {cell:g}")
    if cell < MIN_CELLSIZE:
        raise DemError(f"{path}: header: cellsize {cell:g} m is less than {MIN_CELLSIZE:g} m (check the file's units)")
    if cell > MAX_CELLSIZE:
        raise DemError(f"{path}: header: cellsize {cell:g} m is more than {MAX_CELLSIZE:g} m: not a terrain "
                       "(check the file's units)")
    for key in ("xllcorner", "yllcorner", "xllcenter", "yllcenter"):
        if key in header and abs(header[key]) > MAX_COORDINATE:
            raise DemError(f"{path}: header: {key} {header[key]:g} m is beyond {MAX_COORDINATE:g} m: not a terrain "
                           "(check the file's units)")
    ncols, nrows = int(ncols), int(nrows)
    if ncols * nrows > MAX_CELLS:
        raise DemError(f"{path}: header: {float(ncols):.6g} x {float(nrows):.6g} cells is more than {MAX_CELLS:,}; "
                       "resample the DEM")

    heights = _read_values(path, fh, first_data, line_no, nrows, ncols)

    # (no NODATA_value line: ESRI's default, -9999, is NODATA all the same)
    valid = np.isfinite(heights) & (heights != header.get("nodata_value", DEFAULT_NODATA))
    if not valid.any():
        raise DemError(f"{path}: every cell is NODATA (or not finite): there is no terrain")
    # (no copy of the valid heights: a DEM of 1e8 cells would need another 0.8 GB for it, and its abs)
    highest = max(-float(np.min(heights, where=valid, initial=np.inf)),
                  float(np.max(heights, where=valid, initial=-np.inf)))
    if highest > MAX_COORDINATE:
        raise DemError(f"{path}: a height is {highest:.3g} m, beyond {MAX_COORDINATE:g} m: not a terrain "
                       "(check the file's units and NODATA_value)")
    filled = int((~valid).sum())
    if filled:
        heights = fill_nodata(heights, valid)

    half = 0.5 * cell
    east_ll = header["xllcenter"] if "xllcenter" in header else header["xllcorner"] + half
    north_ll = header["yllcenter"] if "yllcenter" in header else header["yllcorner"] + half
    # The lower-left centre is the south-west cell (last row); row 0 lies (nrows-1) cells further north.
    origin_lines = tuple(f"{k} {written[k]}" for k in ("xllcorner", "xllcenter", "yllcorner", "yllcenter")
                         if k in written)
    projection, projection_file = _projection(path)
    return Dem(heights=heights, cellsize=cell, east0=east_ll, north0=north_ll + (nrows - 1) * cell, filled=filled,
               nodata=~valid if filled else None, origin_lines=origin_lines, projection=projection,
               projection_file=projection_file)


def _projection(path: Path) -> tuple[bytes | None, Path | None]:
    """The ``.prj`` file beside a DEM (``slope.prj`` for ``slope.asc``, any case of the suffix): its
    bytes and its path, or (None, None) when there is none or it cannot be read (the coordinate system
    is metadata the maps carry on; the heights do not need it)."""
    for suffix in (".prj", ".PRJ", ".Prj"):
        prj = path.with_suffix(suffix)
        try:
            if prj.is_file():
                return prj.read_bytes(), prj
        except OSError:
            return None, None
    return None, None


#: characters of the data block parsed at a time (the text of one chunk lives at once, beside the heights)
CHUNK_CHARS = 1 << 22
#: ASCII characters str.split() takes for spaces and numpy's parser does not
_ODD_SPACE = re.compile("[\x1c-\x1f]")


def _read_values(path: Path, fh: TextIO, first_data: str, first: int, nrows: int, ncols: int) -> np.ndarray:
    """The (nrows, ncols) data block: ``first_data`` (line ``first + 1``) and the rest of ``fh``.

    Fast path: the text parsed to float64 a chunk at a time, straight into the heights (8 bytes per
    cell, plus one chunk of text: a DEM of 1e8 cells needs its 0.8 GB of heights, not gigabytes of
    tokens); rows may wrap over lines. On any mismatch, the file is read again line by line to name
    the line that is wrong."""
    total = nrows * ncols
    out = np.empty(total)
    filled = 0
    carry = first_data
    ok = bool(first_data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # (a token that is no number ends a parse: the slow way)
        while ok:
            chunk = fh.read(CHUNK_CHARS)
            text = carry + chunk
            cut = len(text)
            if chunk:  # keep a token cut in two for the next chunk
                cut = max(text.rfind(" "), text.rfind("\n"), text.rfind("\t")) + 1
            head, carry = text[:cut], text[cut:]
            # (Python's float() reads "1_0" as 10, C's strtod "nan(1)" as NaN: a DEM's number has neither
            # underscores nor brackets, so those go the slow way, which names them)
            try:
                if not head.strip() or "_" in head or "(" in head:
                    values = None
                elif not head.isascii() or _ODD_SPACE.search(head):
                    # Unicode (and \x1c-\x1f) spaces and digits: read as str.split() and float() read them
                    values = np.array(head.split(), dtype=np.float64)
                else:
                    values = np.fromstring(head, dtype=np.float64, sep=" ")
            except (ValueError, DeprecationWarning):
                values = None
            if values is None and head.strip():
                ok = False
            elif values is not None:
                if filled + values.size > total:
                    ok = False
                else:
                    out[filled:filled + values.size] = values
                    filled += values.size
            if not chunk:
                break
    if ok and filled == total:
        _check_wrapping(path, first_data, first, nrows, ncols)
        return out.reshape(nrows, ncols)
    return _read_rows(path, first, nrows, ncols)


def _file_lines(fh: TextIO) -> Iterator[str]:
    """The lines of an open text file as str.splitlines counts them (\f, \v and the Unicode
    separators end a line too), one file line at a time: what every line number here counts."""
    for raw in fh:
        yield from raw.splitlines()


def _check_wrapping(path: Path, first_data: str, first: int, nrows: int, ncols: int) -> None:
    """Refuse the signature of a header with ncols and nrows swapped: the right number of values, but
    in ``ncols`` data lines of ``nrows`` values each (nrows != ncols). Rows may wrap over lines in
    any other way (a wrap at exactly nrows values a line looks the same, and is refused with it).
    (Only a first line of ``nrows`` values makes it read the file's lines again.)"""
    if nrows == ncols or len(first_data.splitlines()[0].split()) != nrows:
        return
    lines = 0
    with path.open(encoding="utf-8-sig", errors="strict") as again:
        for k, line in enumerate(_file_lines(again)):
            if k < first or not line.split():
                continue
            if len(line.split()) != nrows:
                return
            lines += 1
    if lines == ncols:
        raise DemError(f"{path}: line {first + 1}: every data line holds {nrows} values (nrows), in {ncols} "
                       f"lines (ncols): ncols and nrows look swapped in the header (a file wrapping its rows "
                       f"at exactly nrows values a line reads the same: write one row a line)")


def _read_rows(path: Path, first: int, nrows: int, ncols: int) -> np.ndarray:
    """The data block read line by line (a row per line), naming the first line that is wrong."""
    rows: list[np.ndarray] = []
    with path.open(encoding="utf-8-sig", errors="strict") as fh:
        for k, line in enumerate(_file_lines(fh)):
            if k < first:
                continue  # the header
            text = line.split()
            if not text:
                continue
            try:
                if "_" in line:
                    raise ValueError
                row = np.array(text, dtype=np.float64)
            except ValueError:
                bad = next(t for t in text if not _is_float(t))
                raise DemError(f"{path}: line {k + 1}: {bad!r} is not a number") from None
            if row.size != ncols:
                raise DemError(f"{path}: line {k + 1}: expected {ncols} values (ncols), found {row.size}")
            rows.append(row)
            if len(rows) > nrows:
                raise DemError(f"{path}: line {k + 1}: more data rows than nrows = {nrows}")
    if len(rows) != nrows:
        raise DemError(f"{path}: expected {nrows} data rows (nrows), found {len(rows)}")
    return np.vstack(rows)


def _is_float(token: str) -> bool:
    if "_" in token:
        return False
    try:
        float(token)
        return True
    except ValueError:
        return False


def fill_nodata(heights: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid cells with the mean of their valid 4-neighbours, layer by layer inwards from the
    valid cells: each layer is the invalid cells with a valid neighbour, filled from the cells valid
    before it (neighbours summed in the order north, south, west, east). One pass over the cells
    and then over each layer (:func:`_fill_layers`): a DEM clipped to a polygon, with a wide NODATA
    rim, costs about as much as its cell count."""
    h = np.where(valid, heights, 0.0).astype(np.float64)
    _fill_layers(h, valid.copy())
    return h


@njit
def _fill_layers(h, ok):  # pragma: no cover - compiled
    """:func:`fill_nodata` in place: ``h`` (heights, 0 where not ``ok``), ``ok`` (valid cells, updated)."""
    nr, nc = h.shape
    front = np.empty(nr * nc, dtype=np.int64)  # this layer's cells
    nxt = np.empty(nr * nc, dtype=np.int64)
    mark = np.zeros((nr, nc), dtype=np.bool_)  # queued for a layer
    k = 0
    for i in range(nr):  # the first layer: invalid cells next to a valid one
        for j in range(nc):
            if not ok[i, j] and ((i > 0 and ok[i - 1, j]) or (i < nr - 1 and ok[i + 1, j])
                                 or (j > 0 and ok[i, j - 1]) or (j < nc - 1 and ok[i, j + 1])):
                front[k] = i * nc + j
                mark[i, j] = True
                k += 1
    value = np.empty(nr * nc)
    while k > 0:
        for q in range(k):  # every value of the layer from the cells valid before it
            i, j = divmod(front[q], nc)
            total = 0.0
            count = 0
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                a = i + di
                b = j + dj
                if 0 <= a < nr and 0 <= b < nc and ok[a, b]:
                    total += h[a, b]
                    count += 1
            value[q] = total / count
        for q in range(k):
            i, j = divmod(front[q], nc)
            h[i, j] = value[q]
            ok[i, j] = True
        m = 0
        for q in range(k):  # the next layer: unmarked invalid neighbours of this one
            i, j = divmod(front[q], nc)
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                a = i + di
                b = j + dj
                if 0 <= a < nr and 0 <= b < nc and not ok[a, b] and not mark[a, b]:
                    mark[a, b] = True
                    nxt[m] = a * nc + b
                    m += 1
        front, nxt = nxt, front
        k = m


def dem_bytes(
    heights: np.ndarray,
    cellsize: float,
    xllcorner: float = 0.0,
    yllcorner: float = 0.0,
    nodata: float = -9999.0,
    decimals: int = 3,
    origin_lines: tuple[str, ...] = (),
) -> bytes:
    """``heights`` (row 0 = north) as the text of an ESRI ASCII grid, UTF-8 encoded. ``origin_lines``: the
    two origin lines to write instead of ``xllcorner``/``yllcorner`` (a DEM's own, :attr:`Dem.origin_lines`)."""
    heights = np.asarray(heights, dtype=np.float64)
    nrows, ncols = heights.shape
    out = [
        f"ncols {ncols}",
        f"nrows {nrows}",
        # (float: a numpy number's repr is not a number)
        *(origin_lines or (f"xllcorner {float(xllcorner)!r}", f"yllcorner {float(yllcorner)!r}")),
        f"cellsize {float(cellsize)!r}",
        f"NODATA_value {nodata:g}",
    ]
    row_format = " ".join([f"%.{decimals}f"] * ncols)  # (one % per row: a third of a format call per value)
    out += [row_format % tuple(row.tolist()) for row in heights]
    return ("\n".join(out) + "\n").encode("utf-8")


def write_dem(
    path: str | Path,
    heights: np.ndarray,
    cellsize: float,
    xllcorner: float = 0.0,
    yllcorner: float = 0.0,
    nodata: float = -9999.0,
    decimals: int = 3,
) -> None:
    """Write ``heights`` (row 0 = north) as an ESRI ASCII grid, atomically (a temporary file beside
    ``path``, renamed when complete: :func:`engine.output.atomic_write`, whose errors say the path)."""
    text = dem_bytes(heights, cellsize, xllcorner, yllcorner, nodata, decimals)
    atomic_write(path, lambda f: f.write(text))
