"""Shared reading and writing of the text tables of CONVENTIONS §2 and §4 (int64 ns stamps, '#' headers, CRLF)."""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation, localcontext
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import DataError

INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
QUATERNION_TOLERANCE = 1e-2  # |‖q‖ − 1| above this is a broken file, not a rounded rotation
_PLAIN_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)")


def read_text(path: str | Path) -> str:
    """The whole file as text (UTF-8, BOM dropped); DataError when it is missing or unreadable (§6)."""
    p = Path(path)
    if not p.exists():
        raise DataError(path, "file not found")
    if not p.is_file():
        raise DataError(path, "not a file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise DataError(path, f"cannot read file ({exc.strerror})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(path, "not UTF-8 text", data.count(b"\n", 0, exc.start) + 1) from None


def seconds_to_ns(text: str) -> int:
    """A decimal seconds string to int nanoseconds, exactly (fraction truncated to 9 digits); ValueError if bad."""
    s = text.strip()
    if "_" in s:
        raise ValueError(text)
    if _PLAIN_DECIMAL.fullmatch(s):
        neg = s.startswith("-")
        whole, _, frac = s.lstrip("+-").partition(".")
        ns = int(whole or "0") * 1_000_000_000 + int((frac + "000000000")[:9])
        ns = -ns if neg else ns
    else:  # exponent notation: exact decimal arithmetic
        try:
            with localcontext() as ctx:
                ctx.prec = 100
                d = Decimal(s)
                if not d.is_finite() or d.adjusted() > 12:  # beyond int64 ns anyway; avoid huge ints
                    raise ValueError(text)
                ns = int(d.scaleb(9))  # int() truncates toward zero like the plain branch
        except InvalidOperation:
            raise ValueError(text) from None
    if not INT64_MIN <= ns <= INT64_MAX:
        raise ValueError(text)
    return ns


def ns_to_seconds(t_ns: int) -> str:
    """Int nanoseconds to an exact decimal seconds string ``%d.%09d`` (inverse of seconds_to_ns)."""
    t = int(t_ns)
    sign = "-" if t < 0 else ""
    whole, frac = divmod(abs(t), 1_000_000_000)
    return f"{sign}{whole}.{frac:09d}"


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _parse_int(s: str) -> int:
    if "_" in s:
        raise ValueError(s)
    v = int(s)
    if not INT64_MIN <= v <= INT64_MAX:
        raise ValueError(s)
    return v


def _parse_float(s: str) -> float:
    if "_" in s:
        raise ValueError(s)
    return float(s)


_PARSERS = {"i": (_parse_int, "an integer"), "f": (_parse_float, "a number"),
            "d": (seconds_to_ns, "decimal seconds"), "s": (str.strip, "text")}
_DTYPES = {"i": np.int64, "f": np.float64, "d": np.int64, "s": object}


@dataclass
class Table:
    """Parsed rows of a table file: ``columns[j]`` is column j, ``lines[i]`` the 1-based physical line of row i."""

    path: str
    lines: np.ndarray
    columns: list
    ncols: int

    def __len__(self) -> int:
        return len(self.lines)

    def error(self, row: int, problem: str) -> DataError:
        """A DataError pointing at the physical line of ``row``."""
        return DataError(self.path, problem, int(self.lines[row]))

    def floats(self, start: int, stop: int) -> np.ndarray:
        """Columns ``start:stop`` as one (N, stop-start) float64 array."""
        out = np.empty((len(self), max(stop - start, 0)), dtype=np.float64)
        for k, j in enumerate(range(start, stop)):
            out[:, k] = self.columns[j]
        return out


def read_table(path: str | Path, kinds: str, names: Sequence[str], *, delimiter: str | None = ",",
               ncols: Sequence[int] | None = None, extra_ok: bool = False) -> Table:
    """Read a '#'-commented table (CONVENTIONS §4): ``kinds`` has one letter per column, ``i`` int64,
    ``f`` finite float, ``d`` decimal seconds → int ns, ``s`` text. ``ncols`` lists the accepted column
    counts (a prefix of ``kinds``; default all of it); with ``extra_ok`` further columns are ignored.
    A first line without '#' whose first field is not a number is taken for a header."""
    text = read_text(path)
    raw = text.split("\n")
    idx = [i for i, line in enumerate(raw) if line.strip() and not line.lstrip().startswith("#")]
    if idx and idx[0] == 0:
        first = raw[0].split(delimiter)[0].strip()
        if not _is_number(first):
            idx = idx[1:]
    rows = [raw[i].rstrip("\r") for i in idx]
    lines = np.asarray(idx, dtype=np.int64) + 1
    if idx and idx[-1] == len(raw) - 1:  # the text does not end with a line end after its last row
        from ..errors import warn_data

        warn_data(path, "the file ends inside this line (no line end after it): it may have been cut short; "
                        "the line is used as read", int(lines[-1]))
    fields = [r.split(delimiter) for r in rows]
    n = len(rows)
    allowed = sorted(set(ncols)) if ncols is not None else [len(kinds)]
    if n == 0:
        width = max(allowed)
        empty = [[] if k == "s" else np.empty(0, dtype=_DTYPES[k]) for k in kinds[:width]]
        return Table(str(path), lines, empty, width)
    counts = np.fromiter(map(len, fields), dtype=np.int64, count=n)
    width = int(counts[0])
    if extra_ok and width >= max(allowed):
        width = max(allowed)
        bad = counts < width
    elif width in allowed:
        bad = counts != width
    else:
        want = " or ".join(str(a) for a in allowed) + (" or more" if extra_ok else "")
        raise DataError(path, f"expected {want} columns ({', '.join(names)}), found {width}", int(lines[0]))
    if bad.any():
        i = int(np.argmax(bad))
        want = f"{width} or more" if extra_ok else str(width)
        raise DataError(path, f"expected {want} columns ({', '.join(names[:width])}) like line {lines[0]}, "
                              f"found {counts[i]}", int(lines[i]))
    kinds = kinds[:width]
    columns = _convert(path, kinds, names, rows, fields, lines, delimiter)
    floats = [j for j, k in enumerate(kinds) if k == "f"]
    if floats:
        finite = np.column_stack([np.isfinite(columns[j]) for j in floats])
        if not finite.all():
            i, c = np.unravel_index(int(np.argmin(finite.ravel())), finite.shape)  # first bad line, then column
            j = floats[c]
            raise DataError(path, f"non-finite value {fields[i][j].strip()!r} in column {j + 1} ({names[j]})",
                            int(lines[i]))
    return Table(str(path), lines, columns, width)


def _convert(path, kinds, names, rows, fields, lines, delimiter) -> list:
    """Column arrays; numeric columns go through numpy's C parser, anything it rejects is located row by row."""
    columns: list = [None] * len(kinds)
    numeric = [j for j, k in enumerate(kinds) if k in "if"]
    if numeric:
        dtype = np.dtype([(f"c{j}", _DTYPES[kinds[j]]) for j in numeric])
        try:
            arr = np.loadtxt(rows, dtype=dtype, delimiter=delimiter, usecols=numeric, comments=None, ndmin=1)
        except ValueError as exc:
            _locate_bad_field(path, kinds, names, fields, lines, numeric)
            raise DataError(path, f"unparsable table ({exc})") from None
        if any("_" in r for r in rows):  # be strict about digit separators, which numpy may accept
            _locate_bad_field(path, kinds, names, fields, lines, numeric)
        for j in numeric:
            columns[j] = np.ascontiguousarray(arr[f"c{j}"])
    for j, k in enumerate(kinds):
        if k in "if":
            continue
        parse, what = _PARSERS[k]
        out = []
        for i, f in enumerate(fields):
            try:
                out.append(parse(f[j]))
            except ValueError:
                raise DataError(path, f"cannot parse {f[j].strip()!r} as {what} in column {j + 1} ({names[j]})",
                                int(lines[i])) from None
        columns[j] = np.asarray(out, dtype=_DTYPES[k]) if k != "s" else out
    return columns


def _locate_bad_field(path, kinds, names, fields, lines, cols) -> None:
    """Raise a DataError for the first field (row-major) of ``cols`` that does not parse."""
    for i, f in enumerate(fields):
        for j in cols:
            parse, what = _PARSERS[kinds[j]]
            try:
                parse(f[j])
            except (ValueError, OverflowError):
                raise DataError(path, f"cannot parse {f[j].strip()!r} as {what} in column {j + 1} ({names[j]})",
                                int(lines[i])) from None


def check_increasing(table: Table, t: np.ndarray, what: str = "timestamp", strict: bool = True) -> None:
    """DataError at the first row whose stamp is duplicated (strict) or goes back in time (§4)."""
    if len(t) < 2:
        return
    d = np.diff(t)
    bad = d <= 0 if strict else d < 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        prev = int(table.lines[i - 1])
        if t[i] == t[i - 1]:
            raise table.error(i, f"duplicated {what} {t[i]} (same as line {prev})")
        raise table.error(i, f"{what} {t[i]} is before {t[i - 1]} of line {prev}: rows must be in increasing time")


def check_max_gap(table: Table, t: np.ndarray, max_gap_ns: int, what: str = "samples") -> None:
    """DataError at the first row more than ``max_gap_ns`` after the previous one."""
    if len(t) < 2:
        return
    bad = np.diff(t) > max_gap_ns
    if bad.any():
        i = int(np.argmax(bad)) + 1
        gap = (int(t[i]) - int(t[i - 1])) * 1e-9
        raise table.error(i, f"gap of {gap:.6g} s in the {what} after line {int(table.lines[i - 1])} "
                             f"(more than {max_gap_ns * 1e-9:.6g} s)")


def check_unit_quaternions(table: Table, q: np.ndarray, first_col: int,
                           tol: float = QUATERNION_TOLERANCE) -> None:
    """DataError at the first row whose quaternion (columns ``first_col``..+3, 1-based) is far from unit norm."""
    norm = np.linalg.norm(q, axis=1) if len(q) else np.zeros(0)
    bad = np.abs(norm - 1.0) > tol
    if bad.any():
        i = int(np.argmax(bad))
        raise table.error(i, f"quaternion in columns {first_col}-{first_col + 3} has norm {norm[i]:.6g}, not 1")


def format_ints(values) -> list[str]:
    """Integers as exact decimal strings (rejects non-integer arrays, e.g. float stamps)."""
    a = np.asarray(values)
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"expected integers, got {a.dtype}")
    return [str(v) for v in a.astype(np.int64).ravel().tolist()]


def format_floats(values) -> list[str]:
    """Finite floats as shortest round-trip strings (``repr``), so that reading gives back the same bits."""
    a = np.asarray(values, dtype=np.float64).ravel()
    if not np.isfinite(a).all():
        raise ValueError("cannot write non-finite values")
    return [repr(v) for v in a.tolist()]


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` atomically (temporary file, then rename); parent folders are created."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.partial-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    os.replace(tmp, p)
    return p


def write_table(path: str | Path, header: str, columns: Sequence[Sequence[str]], delimiter: str = ",") -> Path:
    """Write a header line and rows made of the already formatted ``columns`` (§4 layout, LF endings)."""
    body = [delimiter.join(r) for r in zip(*columns)] if columns else []
    return write_text(path, "\n".join([header, *body]) + "\n")


def read_stamped(path: str | Path, names: Sequence[str], what: str) -> tuple[np.ndarray, np.ndarray]:
    """A plugin sensor's ``#timestamp [ns],value,...`` table (``names``, CRLF accepted): int64 stamps
    strictly increasing and finite values (N, len(names) − 1); DataError naming the file and line
    (``what`` names the measurements: "no height measurements", "height timestamp ...")."""
    table = read_table(path, "i" + "f" * (len(names) - 1), names)
    if len(table) == 0:
        raise DataError(path, f"no {what} measurements")
    t = table.columns[0]
    check_increasing(table, t, f"{what} timestamp")
    return t, table.floats(1, len(names))
