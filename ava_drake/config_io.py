"""Reading the YAML configurations: files, built-in names, ``base:`` inheritance, and the schema reader.

Used by the assembly (``params``), the scenarios and the MPC settings alike. Every problem raises the
caller's :class:`~ava_drake.errors.AvaInputError` subclass, naming the file, the field and the fix.
"""

from __future__ import annotations

import copy
import math
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import AssemblyError, AvaInputError

__all__ = ["Reader", "deep_merge", "parse_period", "read_yaml", "resolve_config"]


def parse_period(value: Any, where: str, error: type[AvaInputError] = AvaInputError) -> float:
    """A period in s given as a number or a fraction string such as ``"1/256"``."""
    try:
        if isinstance(value, str):
            p = float(Fraction(value.strip()))
        elif isinstance(value, bool):
            raise TypeError
        else:
            p = float(value)
    except ZeroDivisionError:
        raise error(f"{where} = {value!r}: the fraction's denominator is zero") from None
    except (ValueError, TypeError):
        raise error(f"{where} = {value!r}: a period must be a number of seconds or a fraction like '1/256'") from None
    if not math.isfinite(p) or p <= 0:
        raise error(f"{where} = {value!r}: a period must be a finite number of seconds > 0")
    return p


# --------------------------------------------------------------------------- schema helpers


class Reader:
    """Reads one mapping of the YAML tree, tracking the dotted path for error messages."""

    def __init__(self, data: Any, path: str, source: str, error: type[AvaInputError] | None = None):
        self.error = error or AssemblyError
        if not isinstance(data, dict):
            raise self.error(f"{source}: field '{path or '<top>'}' must be a mapping, got {type(data).__name__}")
        self.data = data
        self.path = path
        self.source = source
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def err(self, key: str, value: Any, what: str) -> AvaInputError:
        return self.error(f"{self.source}: field '{self._name(key)}' = {value!r}: {what}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise self.error(f"{self.source}: field '{self._name(key)}' is missing")
            return default
        return self.data[key]

    def number(
        self, key: str, default: Any = ..., *, positive: bool = False, nonneg: bool = False, unit: str = ""
    ) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, v, f"must be a number{f' ({unit})' if unit else ''}")
        v = float(v)
        if not math.isfinite(v):
            raise self.err(key, v, "must be finite (NaN and inf are not allowed)")
        if positive and v <= 0:
            raise self.err(key, v, f"must be > 0{f' ({unit})' if unit else ''}")
        if nonneg and v < 0:
            raise self.err(key, v, f"must be >= 0{f' ({unit})' if unit else ''}")
        return v

    def array(self, key: str, shape: tuple[int, ...], default: Any = ..., unit: str = "") -> np.ndarray:
        v = self.raw(key, default)
        try:
            a = np.array(v, dtype=float)
        except (ValueError, TypeError):
            raise self.err(key, v, f"must be numbers of shape {shape}") from None
        if a.shape != shape:
            raise self.err(key, v, f"must have shape {shape}{f' ({unit})' if unit else ''}, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise self.err(key, v, "must be finite (NaN and inf are not allowed)")
        return a

    def inertia(self, key: str, default: Any = ...) -> np.ndarray:
        """A 3×3 inertia (kg·m²), or 3 principal moments; symmetric positive definite."""
        v = self.raw(key, default)
        try:
            a = np.array(v, dtype=float)
        except (ValueError, TypeError):
            raise self.err(key, v, "must be a 3x3 matrix or 3 principal moments (kg m^2)") from None
        if a.shape == (3,):
            a = np.diag(a)
        if a.shape != (3, 3):
            raise self.err(key, v, f"must be a 3x3 matrix or 3 principal moments (kg m^2), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise self.err(key, v, "must be finite (NaN and inf are not allowed)")
        if not np.allclose(a, a.T, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max())):
            raise self.err(key, v, "an inertia must be symmetric")
        eig = np.linalg.eigvalsh(a)
        if eig.min() <= 0:
            raise self.err(key, v, f"an inertia must be positive definite (eigenvalues {np.round(eig, 6).tolist()})")
        # Triangle inequality of principal moments: a physical rigid body satisfies it.
        e = np.sort(eig)
        if e[0] + e[1] < e[2] * (1 - 1e-9):
            raise self.err(
                key,
                v,
                f"principal moments {np.round(e, 6).tolist()} violate the triangle inequality; no rigid body has them",
            )
        return a

    def period(self, key: str, default: Any = ...) -> float:
        return parse_period(self.raw(key, default), f"{self.source}: field '{self._name(key)}'", self.error)

    def child(self, key: str, default: Any = ...) -> Reader:
        return Reader(self.raw(key, default), self._name(key), self.source, self.error)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise self.error(
                f"{self.source}: unknown key '{self._name(unknown[0])}'; the keys allowed here are: {allowed}"
            )


# --------------------------------------------------------------------------- data classes


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``: mappings merge, everything else (lists too) replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, but a key given twice in one mapping is an error (not silently the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key '{key}' is given twice in one mapping", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep)


def read_yaml(path: Path, kind: str, error: type[AvaInputError]) -> Any:
    """A YAML file as Python data; a duplicated key, a syntax error or an unreadable file is ``error``."""
    try:
        text = path.read_text()
    except OSError as e:
        raise error(f"cannot read {kind} file '{path}': {e.strerror}") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise error(f"{kind} file '{path}' is not valid YAML{where}: {getattr(e, 'problem', e)}") from None


def resolve_config(
    spec: str | Path | dict,
    kind: str,
    directory: Path,
    error: type[AvaInputError],
    inherit_drop: tuple[str, ...] = (),
    depth: int = 0,
    relative_to: Path | None = None,
) -> tuple[dict, str]:
    """Read a config (built-in name, YAML path or mapping) and apply its ``base:`` chain.

    Used for assemblies and scenarios alike; ``inherit_drop`` lists keys not inherited.
    """
    if depth > 8:
        raise error(f"{kind} 'base:' chain is longer than 8; is it circular?")
    if isinstance(spec, dict):
        data, source = spec, "<dict>"
    else:
        s = str(spec)
        p = Path(s)
        if relative_to is not None and not p.is_absolute() and (relative_to / p).is_file():
            p = relative_to / p  # a base named relative to the file that names it
            s = str(p)
        if p.suffix in (".yaml", ".yml") or p.is_file():
            if not p.exists():
                raise error(f"{kind} file '{s}' does not exist")
            data, source = read_yaml(p, kind, error), str(p)
        elif (directory / f"{s}.yaml").exists():
            data, source = read_yaml(directory / f"{s}.yaml", kind, error), s
        else:
            names = ", ".join(sorted(q.stem for q in directory.glob("*.yaml")))
            raise error(f"unknown {kind} '{s}': give a YAML file path or one of the built-ins: {names}")
    if not isinstance(data, dict):
        raise error(f"{source}: the {kind} file must be a YAML mapping, got {type(data).__name__}")
    if "base" in data:
        here = Path(source).parent if source not in ("<dict>",) and Path(source).is_file() else None
        base, _ = resolve_config(data["base"], kind, directory, error, inherit_drop, depth + 1, here)
        base = {k: v for k, v in base.items() if k not in inherit_drop}
        data = deep_merge(base, {k: v for k, v in data.items() if k != "base"})
    return data, source
