"""Sensor YAML files (CONVENTIONS §4): safe_load semantics, an optional `%YAML:1.0` line, `!!opencv-matrix`."""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import DataError
from .csv_io import read_text

_MISSING = object()


class YamlMap(dict):
    """A YAML mapping that remembers the 1-based line of each of its keys (for error messages)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.key_lines: dict = {}
        self.line: int | None = None


class _Loader(yaml.SafeLoader):
    """SafeLoader plus line-aware mappings, OpenCV matrices and YAML 1.2 floats such as ``1e-3``."""


def _construct_map(loader: _Loader, node: yaml.MappingNode):
    data = YamlMap()
    data.line = node.start_mark.line + 1
    yield data
    data.update(loader.construct_mapping(node))
    for key_node, _ in node.value:
        try:
            data.key_lines[loader.construct_object(key_node)] = key_node.start_mark.line + 1
        except TypeError:
            pass


def _construct_opencv_matrix(loader: _Loader, node: yaml.Node) -> np.ndarray:
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(None, None, "an opencv-matrix must be a mapping", node.start_mark)
    m = loader.construct_mapping(node, deep=True)
    try:
        return np.asarray(m["data"], dtype=np.float64).reshape(int(m["rows"]), int(m["cols"]))
    except (KeyError, TypeError, ValueError) as exc:
        problem = f"bad opencv-matrix (needs rows, cols and rows*cols data): {exc}"
        raise yaml.constructor.ConstructorError(None, None, problem, node.start_mark) from None


_Loader.add_constructor("tag:yaml.org,2002:map", _construct_map)
for _tag in ("tag:yaml.org,2002:opencv-matrix", "!opencv-matrix"):
    _Loader.add_constructor(_tag, _construct_opencv_matrix)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_yaml(path: str | Path) -> YamlMap:
    """Load a sensor YAML file into a :class:`YamlMap`; malformed YAML → DataError with its line (§4)."""
    lines = read_text(path).split("\n")
    if lines[0].lstrip().startswith("%YAML:"):
        lines[0] = ""  # OpenCV's directive is not YAML; blank it and keep the line numbers
    try:
        doc = yaml.load("\n".join(lines), Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        context = getattr(exc, "context", None)
        text = " ".join(f"{context + ': ' if context else ''}{problem}".split())
        raise DataError(path, f"malformed YAML: {text}", None if mark is None else mark.line + 1) from None
    if doc is None:
        raise DataError(path, "empty YAML file")
    if not isinstance(doc, YamlMap):
        raise DataError(path, f"expected a YAML mapping of keys, found {type(doc).__name__}", 1)
    return doc


def _number(value: Any) -> float:
    if isinstance(value, bool) or value is None:
        raise ValueError(value)
    out = float(value)  # ints, floats and numeric strings
    if not np.isfinite(out):
        raise ValueError(value)
    return out


class Section:
    """Typed, line-aware access to one YAML mapping of ``path``; ``prefix`` names it in messages."""

    def __init__(self, path: str | Path, data: YamlMap, prefix: str = "", line: int | None = None):
        self.path, self.data, self.prefix, self.line = path, data, prefix, line

    def has(self, key: str) -> bool:
        return key in self.data

    def error(self, key: str, problem: str) -> DataError:
        """A DataError at the line of ``key``."""
        return DataError(self.path, f"key '{self.prefix}{key}': {problem}", self.data.key_lines.get(key, self.line))

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        if key not in self.data:
            if default is _MISSING:
                raise DataError(self.path, f"missing required key '{self.prefix}{key}'", self.line)
            return default
        return self.data[key]

    def section(self, key: str) -> "Section":
        value = self.raw(key)
        if not isinstance(value, YamlMap):
            raise self.error(key, "expected a mapping")
        return Section(self.path, value, f"{self.prefix}{key}.", self.data.key_lines.get(key))

    def number(self, key: str, default: Any = _MISSING, *, minimum: float | None = None,
               positive: bool = False) -> float:
        if key not in self.data:
            return self.raw(key, default)
        value = self.data[key]
        try:
            out = _number(value)
        except (TypeError, ValueError):
            raise self.error(key, f"expected a finite number, found {value!r}") from None
        if positive and not out > 0:
            raise self.error(key, f"must be positive, found {out!r}")
        if minimum is not None and out < minimum:
            raise self.error(key, f"must be at least {minimum!r}, found {out!r}")
        return out

    def string(self, key: str, default: Any = _MISSING) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"expected text, found {value!r}")
        return value

    def vector(self, key: str, sizes: tuple[int, ...] | None = None, default: Any = _MISSING) -> np.ndarray:
        if key not in self.data:
            return self.raw(key, default)
        value = self.data[key]
        try:
            shape = np.shape(np.asarray(value, dtype=object))
            if len(shape) == 0 or sum(d > 1 for d in shape) > 1:  # a list, or an opencv 1xN / Nx1 matrix
                raise ValueError
            out = np.array([_number(v) for v in np.asarray(value, dtype=object).ravel()], dtype=np.float64)
        except (TypeError, ValueError):
            raise self.error(key, f"expected a list of finite numbers, found {value!r}") from None
        if sizes is not None and out.size not in sizes:
            want = " or ".join(map(str, sizes))
            raise self.error(key, f"expected {want} numbers, found {out.size}")
        return out

    def matrix4(self, key: str, default: Any = _MISSING) -> np.ndarray:
        """A rigid transform as {rows, cols, data}, opencv-matrix, flat 16-list or nested 4×4 list."""
        if key not in self.data:
            return self.raw(key, default)
        value = self.data[key]
        if isinstance(value, dict):
            rows, cols = value.get("rows", 4), value.get("cols", 4)
            if (rows, cols) != (4, 4) or "data" not in value:
                raise self.error(key, f"expected rows: 4, cols: 4 and data, found {dict(value)!r}")
            value = value["data"]
        try:
            flat = [_number(v) for v in np.asarray(value, dtype=object).ravel()]
            if isinstance(value, str) or len(flat) != 16 or np.shape(value) not in ((16,), (4, 4)):
                raise ValueError
        except (TypeError, ValueError):
            raise self.error(key, "expected a 4x4 matrix (16 numbers)") from None
        T = np.array(flat, dtype=np.float64).reshape(4, 4)
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
            raise self.error(key, f"last row of a rigid transform must be [0, 0, 0, 1], found {T[3].tolist()}")
        if np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() > 1e-4 or np.linalg.det(T[:3, :3]) < 0:
            raise self.error(key, "rotation part is not a rotation matrix")
        return T


def yaml_float(value: float) -> str:
    """A float as a YAML 1.1 float that every loader reads back bit-exactly (``1e-05`` → ``1.0e-05``)."""
    v = float(value)
    if not np.isfinite(v):
        raise ValueError("cannot write non-finite values")
    s = repr(v)
    if "e" in s and "." not in s.split("e")[0]:
        s = s.replace("e", ".0e")
    return s


def yaml_list(values) -> str:
    """A flow list of floats ``[a, b, c]``."""
    return "[" + ", ".join(yaml_float(v) for v in np.asarray(values, dtype=float).ravel()) + "]"


def yaml_matrix4(key: str, T: np.ndarray) -> str:
    """EuRoC block ``key: {cols: 4, rows: 4, data: [...]}`` with one row of the matrix per line."""
    T = np.asarray(T, dtype=float).reshape(4, 4)
    rows = [", ".join(yaml_float(v) for v in r) for r in T]
    data = ",\n         ".join(rows)
    return f"{key}:\n  cols: 4\n  rows: 4\n  data: [{data}]\n"
