"""A vectorised reader for the common case of a clean joint-readings CSV.

:func:`read_clean` reads a file with numpy alone and returns its columns only when the file is
provably clean: UTF-8, the header on line 1, one reading per line (no blank or comment line, no
quote, no carriage return but a line's CRLF ending), every row as wide as the header, every
needed reading a finite number and every label a string, no reading past the bound given, no
field longer than the csv module takes.  Anything else returns None, and the caller's
line-by-line reader, the one authority on what is wrong and where, reads the file instead.  So
the messages naming file:line:field stay exactly those of that reader, and only clean files take
the fast path.

Every reading is the double ``float`` makes of its text.  A plain decimal (``-30.185165165933505``:
a sign, digits, a point) is read as the integer M of its digits, by numpy's integer parser, with
f digits after the point; M / 10**f is divided in extended precision (a 64-bit significand, in
which M and 10**f are exact, so the quotient is the exact one correctly rounded), and rounded to
double.  Two roundings give the correctly rounded double unless the first lands exactly halfway
between two doubles (rounding to a finer format keeps every point of the coarser format's
halfway set, and keeps each value on its side of it); those few, and zeros (whose sign the
integer lost), are read by ``float`` itself.  Any other number (an exponent, ``inf``), and a
platform without extended precision, takes ``numpy.loadtxt``'s float parser, which converts as
``float`` does and accepts a subset of what ``float`` takes.
"""

from __future__ import annotations

import csv
import functools
import sys
from typing import NamedTuple

import numpy as np

BYTE_ORDER_MARK = b"\xef\xbb\xbf"
COMMA, NEWLINE, POINT = ord(","), ord("\n"), ord(".")
DIGITS_AND_POINT = np.frombuffer(b"0123456789.", np.uint8)
MAX_FRACTION = 27  # digits after the point: 10**27 = 2**27 5**27 is exact in 64 bits
PART_BYTES = 1 << 23  # read at a time: the parsers' copies and arrays stay a few times this
LOADTXT = dict(delimiter=",", comments=None, quotechar=None, encoding="utf-8", ndmin=2)


def read_clean(path, needed: list[str], label_column: str | None, bound: float):
    """``(header, labels or None, values (m, len(needed)), lines)`` of a clean file whose stripped
    header has every name in ``needed`` (``label_column`` among them read as text) and whose
    readings are at most ``bound`` in magnitude, or None."""
    try:
        with open(path, "rb") as handle:
            raw = handle.read()
    except OSError:
        return None
    text = raw[len(BYTE_ORDER_MARK) :] if raw.startswith(BYTE_ORDER_MARK) else raw
    if b'"' in text or b"\x00" in text:  # quoting, and what the csv module refuses
        return None
    if b"\r" in text:
        text = text.replace(b"\r\n", b"\n")
        if b"\r" in text:  # a line break of its own to the csv module
            return None
    if not text.isascii():
        try:
            text.decode("utf-8")
        except UnicodeDecodeError:
            return None
    first_end = text.find(b"\n")
    if first_end < 0:  # a header and no readings
        return None
    try:
        header = [h.strip() for h in next(csv.reader([text[:first_end].decode("utf-8")]))]
    except (csv.Error, StopIteration):
        return None
    if not all(h in header for h in needed) or text[:first_end].decode().lstrip()[:1] == "#":
        return None  # (a header that is a comment: the line-by-line reader skips it)
    columns = [header.index(h) for h in needed]
    numeric = [c for h, c in zip(needed, columns) if h != label_column]
    label = header.index(label_column) if label_column else None
    parts, start = [], first_end + 1
    end = len(text) - 1 if text.endswith(b"\n") else len(text)
    while start < end or not parts:  # line by line, a part of about PART_BYTES at a time
        stop = text.find(b"\n", min(start + PART_BYTES, end))
        stop = end if stop < 0 or stop > end else stop
        part = _read_part(text[start:stop], len(header), numeric, label, bound)
        if part is None:
            return None
        parts.append(part)
        start = stop + 1
    values = np.concatenate([values for values, _ in parts])
    labels = np.concatenate([labels for _, labels in parts]) if label_column else None
    return header, labels, values, np.arange(2, len(values) + 2)


def _read_part(body: bytes, width: int, numeric: list[int], label: int | None, bound: float):
    """(values, labels or None) of whole lines of a clean file (see :func:`read_clean`), or
    None."""
    layout = _layout(body, width)
    if layout is None:
        return None
    if b"#" in body and any(  # a comment line, which the line-by-line reader skips
        line.decode("utf-8").lstrip().startswith("#") for line in body.split(b"\n")
    ):
        return None
    values = readings(body, layout, numeric)
    if values is None or not (np.abs(values) <= bound).all():  # NaN and infinities fail too
        return None
    if label is None:
        return values, None
    labels = _labels(body, layout.starts[:, label], layout.ends[:, label])
    return None if labels is None else (values, labels)


class Layout(NamedTuple):
    """Where a clean body's fields are: each field's first and one-past-last byte (rows, width),
    and the decimal points with the (flat) index of the field each is in."""

    starts: np.ndarray
    ends: np.ndarray
    points: np.ndarray
    point_fields: np.ndarray


def readings(body: bytes, layout: Layout, numeric: list[int]):
    """The ``numeric`` columns of ``body`` (rows, len(numeric)) as ``float`` reads each field;
    None where one is not a number."""
    if not numeric:
        return np.empty((len(layout.starts), 0))
    values = _plain_decimals(body, layout, numeric)
    if values is not None:
        return values
    try:
        values = np.loadtxt(body.split(b"\n"), usecols=numeric, dtype=float, **LOADTXT)
    except ValueError:  # not a number, or an empty reading
        return None
    return values if len(values) == len(layout.starts) else None  # loadtxt skips a blank line


def _plain_decimals(body: bytes, layout: Layout, numeric: list[int]):
    """:func:`readings` where every field of the ``numeric`` columns is a plain decimal (see the
    module docstring) whose digits make an int64, with at most :data:`MAX_FRACTION` after its
    point, and x87 extended precision is at hand; else None."""
    powers = _powers_of_ten()
    starts, ends = layout.starts, layout.ends
    codes = np.frombuffer(body, np.uint8)
    if powers is None or not np.isin(codes[ends[:, numeric] - 1], DIGITS_AND_POINT).all():
        return None  # a field ending in a space, a letter, or empty
    try:  # each field without its point, as an integer (a sign, digits, spaces before)
        mantissas = np.loadtxt(
            body.replace(b".", b"").split(b"\n"), usecols=numeric, dtype=np.int64, **LOADTXT
        )
    except (ValueError, OverflowError):
        return None
    if len(mantissas) != len(starts):
        return None
    row, column = np.divmod(layout.point_fields, starts.shape[1])
    index = np.full(starts.shape[1], -1)
    index[numeric] = np.arange(len(numeric))
    column = index[column]
    kept = column >= 0  # points in the readings, not in a label or another column
    if not kept.all():
        row, column = row[kept], column[kept]
    fields, points = layout.point_fields[kept], layout.points[kept]
    if (np.diff(fields) == 0).any():  # two points in one field
        return None
    fraction = np.zeros(mantissas.shape, np.intp)
    fraction[row, column] = ends.ravel()[fields] - points - 1
    if fraction.max() > MAX_FRACTION:
        return None
    exact = mantissas.astype(np.longdouble) / powers[fraction]
    values = exact.astype(np.float64)
    # halfway between two doubles: the 64-bit significand's low 11 bits are 10000000000
    low = exact.view(np.uint64)[..., ::2] & 0x7FF
    unsure = (low == 0x400) | (mantissas == 0)
    if unsure.any():
        row, column = np.nonzero(unsure)
        column = np.asarray(numeric)[column]
        spans = zip(starts[row, column].tolist(), ends[row, column].tolist())
        values[unsure] = [float(body[s:e]) for s, e in spans]
    return values


@functools.cache
def _powers_of_ten() -> np.ndarray | None:
    """10**0 .. 10**MAX_FRACTION in x87 extended precision, exact; None where numpy's long double
    is not that format (a 64-bit significand first in 16 little-endian bytes) or rounds as a
    double (the x87 set to double precision), or where numpy's integer parser reads a float
    (numpy before 2)."""
    third = np.longdouble(1) / np.longdouble(3)
    if (
        np.finfo(np.longdouble).nmant != 63
        or np.dtype(np.longdouble).itemsize != 16
        or sys.byteorder != "little"
        or third == np.longdouble(float(third))
        or int(np.array([1.5], np.longdouble).view(np.uint64)[0]) != 3 << 62  # the leading bit
    ):
        return None
    try:
        np.loadtxt([b"1e3"], dtype=np.int64, **LOADTXT)
        return None
    except ValueError:  # what numpy 2 says
        pass
    except Warning:  # numpy 1's deprecation of reading an integer via a float, as an error
        return None
    powers = [np.longdouble(1)]
    for _ in range(MAX_FRACTION):
        powers.append(powers[-1] * 10)  # exact: 5**27 < 2**63
    return np.array(powers, dtype=np.longdouble)


def _layout(body: bytes, width: int) -> Layout | None:
    """Where the fields of ``body`` are, where every line has ``width`` fields and none is longer
    than the csv module takes; else None."""
    if not body:
        return None
    codes = np.frombuffer(body, np.uint8)
    special = np.flatnonzero((codes == COMMA) | (codes == NEWLINE) | (codes == POINT))
    kinds = codes[special]
    separator = kinds != POINT
    separators, breaks = special[separator], kinds[separator] == NEWLINE
    rows = int(np.count_nonzero(breaks)) + 1
    # every line as wide as the header: the line breaks are exactly every width-th separator
    if len(separators) != rows * width - 1 or not breaks[width - 1 :: width].all():
        return None
    bounds = np.concatenate([[-1], separators, [len(codes)]])
    starts, ends = bounds[:-1] + 1, bounds[1:]
    if (ends - starts).max() > csv.field_size_limit():  # in bytes: at least the characters
        return None
    point_fields = np.cumsum(separator)[~separator]  # the separators before each point
    return Layout(
        starts.reshape(rows, width), ends.reshape(rows, width), special[~separator], point_fields
    )


def _labels(body: bytes, starts: np.ndarray, ends: np.ndarray) -> np.ndarray | None:
    """The stripped text of the fields ``body[starts:ends]``, or None where one is empty.  Fields
    of up to 64 bytes are compared as fixed-width byte strings, padded with NUL (which a clean
    file has none of)."""
    lengths = ends - starts
    width = int(lengths.max())
    if width == 0:
        return None
    if width <= 64:
        codes = np.frombuffer(body, np.uint8)
        offsets = np.arange(width)
        inside = offsets < lengths[:, None]
        cells = np.where(inside, codes[np.where(inside, starts[:, None] + offsets, 0)], 0)
        text = cells.astype(np.uint8).view(f"S{width}").ravel()
        names, index = np.unique(text, return_inverse=True)
    else:
        found: dict[bytes, int] = {}
        spans = zip(starts.tolist(), ends.tolist())
        index = np.fromiter(
            (found.setdefault(body[s:e], len(found)) for s, e in spans),
            dtype=np.intp,
            count=len(starts),
        )
        names = list(found)
    names = np.array([name.decode("utf-8").strip() for name in names], dtype=str)
    if (names == "").any():
        return None
    return names[index]
