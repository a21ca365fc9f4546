"""results.csv's rows formatted in compiled code, byte for byte as Python's ``"%.12g" % value``.

Formatting a row of the Cat 262C's 71 numbers with Python's ``%`` costs about 10 µs (0.14 µs a
number, David Gay's correctly rounded dtoa behind it): at a 10 ms communication step, where the
scenarios' 5 ms record interval records every step, that is as much as the plant's ten
internal steps. :func:`format_rows` writes a chunk of rows as ASCII bytes in one compiled call
(no GIL held) with the same bytes, and :class:`RowFormatter` hands the few numbers it cannot
decide exactly to Python.

How a number is rounded to :data:`DIGITS` significant digits: its magnitude ``a`` is scaled to
``s = a * 10**k`` in [1e11, 1e12) by at most two multiplications or divisions by exact powers of
ten (10**0 .. 10**22 are exact doubles), so ``s`` is within ``2.1 u s`` (u = 2**-53: one
rounding each) of the exact value, far less than 0.5; rounded to the nearest integer it gives the
digits unless the fraction of ``s`` lies within that bound of one half, where the exact value
could round either way (a tie, e.g. 1234567890125, or a value just beside one). Those, and the
magnitudes outside 1e-33 .. 1e55 (more than two scalings), are *undecided*: the row they are in
is formatted by Python (about one row in a hundred of a run's; :class:`RowFormatter`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

#: significant digits of results.csv's numbers (``"%.12g"``)
DIGITS = 12
#: bytes a number may take: sign, 12 digits, the point, "e-308" (and its comma)
_MAX_BYTES = 1 + DIGITS + 1 + 5 + 1
#: 10**0 .. 10**22: every one an exact double
_POW10 = np.array([10.0 ** k for k in range(23)])
#: the relative error bound of two roundings (with a margin): 2 u + u**2 < 2.1 u, u = 2**-53
_SCALE_ERROR = 2.1 * 2.0 ** -53
_LOG10_2 = math.log10(2.0)
_LOW, _HIGH = 10.0 ** (DIGITS - 1), 10.0 ** DIGITS
#: "00" .. "99": the digits are written two at a time (a division each, unsigned: the cheapest)
_PAIRS = np.array([[ord("0") + i // 10, ord("0") + i % 10] for i in range(100)], dtype=np.uint8)
_ZERO, _POINT, _MINUS, _PLUS, _COMMA, _NEWLINE, _E = (ord(c) for c in "0.-+,\ne")

JIT = dict(cache=True, nogil=True)  # nogil: the results writer's thread runs beside the steps


@njit(inline="always", **JIT)
def _scaled(a, k):
    """``a * 10**k`` for |k| <= 44, by at most two roundings; nan beyond."""
    if k > 44 or k < -44:
        return math.nan
    s = a
    while k > 22:
        s *= _POW10[22]
        k -= 22
    while k < -22:
        s /= _POW10[22]
        k += 22
    return s * _POW10[k] if k >= 0 else s / _POW10[-k]


@njit(inline="always", **JIT)
def _digits(a):
    """``(r, e)``: a > 0 (finite) rounded to ``r * 10**(e - 11)`` with r in [1e11, 1e12) an
    integer (the 12 significant digits), or ``(-1, 0)`` where the rounding is undecided."""
    e = int(math.floor((math.frexp(a)[1] - 1) * _LOG10_2))  # low by one at most: a >= 2**(exponent - 1)
    for _ in range(3):
        s = _scaled(a, DIGITS - 1 - e)
        if not s == s:  # nan: beyond two scalings
            return -1, 0
        if s < _LOW:
            e -= 1
        elif s >= _HIGH:
            e += 1
        else:
            break
    else:
        return -1, 0
    whole = math.floor(s)
    if abs(s - whole - 0.5) <= _SCALE_ERROR * s:  # the exact value may round either way
        return -1, 0
    r = int(whole) + (1 if s - whole > 0.5 else 0)
    if r == 10 ** DIGITS:  # rounded up to the next power of ten
        r, e = 10 ** (DIGITS - 1), e + 1
    return r, e


@njit(inline="always", **JIT)
def _kind(x):
    """``(sign, r, e)`` of a number: sign 1 for a minus (-0.0 too); ``r, e`` as :func:`_digits`
    for a finite non-zero x, else r = 0 (zero), -2 (nan), -3 (inf), -1 (undecided)."""
    if x != x:
        return 0, -2, 0  # "nan", whatever its sign (as Python)
    sign = 1 if x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0) else 0
    a = abs(x)
    if a == 0.0:
        return sign, 0, 0
    if a == math.inf:
        return sign, -3, 0
    r, e = _digits(a)
    return sign, r, e


@njit(**JIT)
def format_rows(rows, out, ends, undecided):
    """Write each row of ``rows`` (m, n) as ``"%.12g,...,%.12g\\n"`` into ``out`` (uint8, at
    least :func:`buffer_size` bytes), one after the other; ``ends[i]``: where row i ends.
    A row with an undecided number is left out (it ends where the row before it ends) and
    marked in ``undecided[i]``. Returns the bytes written.

    One function, arrays used only here: numba counts references of arrays passed to inlined
    helpers, which cost more than the formatting itself."""
    at = 0
    for i in range(rows.shape[0]):
        start = at
        undecided[i] = 0
        for j in range(rows.shape[1]):
            if j:
                out[at] = _COMMA
                at += 1
            sign, r, e = _kind(rows[i, j])
            if sign:
                out[at] = _MINUS
                at += 1
            if r <= 0:
                if r == -1:
                    undecided[i] = 1
                    break
                if r == 0:
                    out[at] = _ZERO
                    at += 1
                else:  # "nan" or "inf"
                    out[at], out[at + 1], out[at + 2] = (110, 97, 110) if r == -2 else (105, 110, 102)
                    at += 3
                continue
            # the 12 digits at out[at:at + 12], two at a time from the last (unsigned: the cheapest)
            u = uint64(r)
            for k in range(at + DIGITS - 2, at - 2, -2):
                q = u // uint64(100)
                pair = u - q * uint64(100)
                out[k], out[k + 1] = _PAIRS[pair, 0], _PAIRS[pair, 1]
                u = q
            n = DIGITS  # the significant digits left after the trailing zeros are stripped
            while n > 1 and out[at + n - 1] == _ZERO:
                n -= 1
            if 0 <= e < DIGITS:  # fixed notation: the point after e + 1 digits, if a fraction is left
                if n > e + 1:
                    for k in range(at + n, at + e + 1, -1):
                        out[k] = out[k - 1]
                    out[at + e + 1] = _POINT
                    at += n + 1
                else:
                    at += e + 1
            elif -4 <= e < 0:  # "0.", -e - 1 zeros, the digits (as %g: fixed from 1e-4 on)
                shift = 1 - e
                for k in range(at + n - 1, at - 1, -1):
                    out[k + shift] = out[k]
                out[at], out[at + 1] = _ZERO, _POINT
                for k in range(at + 2, at + shift):
                    out[k] = _ZERO
                at += n + shift
            else:  # d[.ddd]e+XX
                if n > 1:
                    for k in range(at + n, at + 1, -1):
                        out[k] = out[k - 1]
                    out[at + 1] = _POINT
                    at += n + 1
                else:
                    at += 1
                out[at], out[at + 1] = _E, _MINUS if e < 0 else _PLUS
                at += 2
                e = abs(e)
                if e >= 100:
                    out[at] = _ZERO + e // 100
                    at += 1
                out[at], out[at + 1] = _ZERO + (e // 10) % 10, _ZERO + e % 10
                at += 2
        if undecided[i]:
            at = start
        else:
            out[at] = _NEWLINE
            at += 1
        ends[i] = at
    return at


def buffer_size(n_rows: int, n_columns: int) -> int:
    """Bytes :func:`format_rows` may write for ``n_rows`` rows of ``n_columns`` numbers."""
    return n_rows * (n_columns * _MAX_BYTES + 1)


def row_format(n_columns: int) -> str:
    """The %-format of one results.csv row of ``n_columns`` numbers (what :func:`format_rows`
    reproduces): one format string, csv.writer's float formatting costs several times more."""
    return ",".join([f"%.{DIGITS}g"] * n_columns) + "\n"


class RowFormatter:
    """results.csv rows of ``n_columns`` numbers: :meth:`text` of a chunk of rows, formatted
    by :func:`format_rows`, the rows it leaves undecided by Python (:func:`row_format`)."""

    def __init__(self, n_columns: int):
        self.n_columns, self.row_format = n_columns, row_format(n_columns)
        self._size(0)
        self.text(np.empty((0, n_columns)))  # compiles format_rows (a first run) or loads it

    def _size(self, n_rows):
        self.out = np.empty(buffer_size(n_rows, self.n_columns), dtype=np.uint8)
        self.ends, self.undecided = np.empty(n_rows, dtype=np.int64), np.empty(n_rows, dtype=np.uint8)

    def text(self, rows) -> str:
        """The lines of ``rows`` (m, n_columns), each ending in a newline."""
        rows = np.ascontiguousarray(rows, dtype=float)
        if rows.shape[0] > self.ends.size:
            self._size(rows.shape[0])
        n = format_rows(rows, self.out, self.ends, self.undecided)
        text = self.out[:n].tobytes().decode("ascii")
        undecided = np.flatnonzero(self.undecided[:rows.shape[0]])
        if not undecided.size:
            return text
        # an undecided row is left out where the row before it ends (ends[i]): Python's row goes
        # there, the decided text around it stays in one piece (a split per row cost 1 µs a row)
        parts, start = [], 0
        for i in undecided.tolist():
            end = int(self.ends[i])
            parts += [text[start:end], self.row_format % tuple(rows[i].tolist())]
            start = end
        parts.append(text[start:])
        return "".join(parts)
