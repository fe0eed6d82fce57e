"""Named time laws f(t) with exact first and second derivatives.

Used for joint torques, base forces and prescribed base motion.  The unit
of f depends on where the law is used (N m, N, m or rad); t is in s.

Also holds the small value checkers shared by the scene layer.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Any, Iterable

import numpy as np

from .expressions import SceneError, join_path

__all__ = ["TimeLaw", "as_law", "LAW_KEYS", "LAW_REQUIRED", "SceneError"]

#: Keys a TOML law table may hold, per law (besides ``law``).
LAW_KEYS: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "rate": ("rate", "value"),
    "ramp": ("value", "ramp_time"),
    "sinusoid": ("amplitude", "frequency", "phase", "offset"),
    "spinup": ("rate", "ramp_time"),
}
#: Keys a TOML law table must hold, per law.
LAW_REQUIRED: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "rate": ("rate",),
    "ramp": ("value", "ramp_time"),
    "sinusoid": ("amplitude", "frequency"),
    "spinup": ("rate", "ramp_time"),
}


# --------------------------------------------------------------- checkers
def is_real(value: Any) -> bool:
    """True for int/float (numpy included), False for bools and everything else."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _fmt(x: float) -> str:
    return f"{x:g}"


def check_real(value: Any, path: str, *, gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None, unit: str = "") -> float:
    """Return ``value`` as a finite float within the bounds, else raise SceneError."""
    low = f"({_fmt(gt)}" if gt is not None else f"[{_fmt(ge)}" if ge is not None else None
    high = f"{_fmt(lt)})" if lt is not None else f"{_fmt(le)}]" if le is not None else None
    if low and high:
        what = f"a number in {low}, {high}"
    elif low:
        what = f"a number {'>' if gt is not None else '>='} {low[1:]}"
    elif high:
        what = f"a number {'<' if lt is not None else '<='} {high[:-1]}"
    else:
        what = "a number"
    ok = is_real(value) and math.isfinite(value)
    if ok:
        v = float(value)
        ok = ((gt is None or v > gt) and (ge is None or v >= ge)
              and (lt is None or v < lt) and (le is None or v <= le))
    if not ok:
        raise SceneError(path, f"must be {what}" + (f" ({unit})" if unit else ""), value)
    return float(value)


def check_int(value: Any, path: str, *, ge: int = 1, unit: str = "") -> int:
    """Return ``value`` as an int >= ``ge`` (floats and bools are rejected)."""
    if not (isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
            and value >= ge):
        raise SceneError(path, f"must be an integer >= {ge}" + (f" ({unit})" if unit else ""), value)
    return int(value)


def check_bool(value: Any, path: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise SceneError(path, "must be true or false", value)
    return bool(value)


def check_choice(value: Any, path: str, options: Iterable[Any]) -> Any:
    options = tuple(options)
    if isinstance(value, bool) or value not in options:
        raise SceneError(path, "must be one of " + ", ".join(str(o) for o in options), value)
    return value


def check_str(value: Any, path: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise SceneError(path, "must be a non-empty string", value)
    return value


def check_list(value: Any, path: str, n: int | None, what: str) -> list:
    """``value`` as a list (of length ``n`` if given); ``what`` describes the items."""
    seq = value.tolist() if isinstance(value, np.ndarray) else value
    if not isinstance(seq, (list, tuple)) or (n is not None and len(seq) != n):
        count = f"{n} " if n is not None else ""
        raise SceneError(path, f"must be a list of {count}{what}", value)
    return list(seq)


def check_vector(value: Any, path: str, n: int = 3, unit: str = "") -> tuple[float, ...]:
    """A list of ``n`` finite numbers as a tuple of floats."""
    what = f"number{'s' if n != 1 else ''}" + (f" ({unit})" if unit else "")
    seq = check_list(value, path, n, what)
    if not all(is_real(v) and math.isfinite(v) for v in seq):
        raise SceneError(path, f"must be a list of {n} {what}", value)
    return tuple(float(v) for v in seq)


def check_matrix3(value: Any, path: str, unit: str = "") -> np.ndarray:
    """A 3x3 nested list of finite numbers (rows) as a float array."""
    what = "3x3 list of numbers (3 rows of 3)" + (f" ({unit})" if unit else "")
    seq = value.tolist() if isinstance(value, np.ndarray) else value
    ok = isinstance(seq, (list, tuple)) and len(seq) == 3 and all(
        isinstance(r, (list, tuple)) and len(r) == 3
        and all(is_real(v) and math.isfinite(v) for v in r) for r in seq)
    if not ok:
        raise SceneError(path, f"must be a {what}", value)
    return np.array(seq, dtype=float)


# --------------------------------------------------------------- time laws
def _out(a: np.ndarray):
    return float(a) if a.ndim == 0 else a


@dataclass(frozen=True)
class TimeLaw:
    """A named law f(t); t in s.

    - ``constant``: f = value
    - ``rate``: f = value + rate*t (a steady spin when f is an angle)
    - ``ramp``: f = value * min(t/ramp_time, 1)
    - ``sinusoid``: f = offset + amplitude*sin(frequency*t + phase)
      (frequency in rad/s, phase in rad)
    - ``spinup`` (Kane, Ryan & Banerjee 1987), ws = rate, Ts = ramp_time:
      f = (ws/Ts)(t^2/2 + (Ts/2pi)^2 (cos(2 pi t/Ts) - 1)) for t < Ts,
      f = ws (t - Ts/2) for t >= Ts; f is an angle whose rate rises smoothly
      from 0 to ws.
    """

    law: str
    value: float = 0.0
    rate: float = 0.0
    ramp_time: float = 1.0
    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        check_choice(self.law, "law", LAW_KEYS)
        for f in fields(self)[1:]:
            v = getattr(self, f.name)
            if f.name == "ramp_time":
                v = check_real(v, f.name, gt=0, unit="s")
            else:
                v = check_real(v, f.name)
            object.__setattr__(self, f.name, v)

    @classmethod
    def from_dict(cls, d: Any, path: str = "") -> "TimeLaw":
        """Build from a TOML table ``{law = "...", ...}``; a bare number means constant."""
        if isinstance(d, TimeLaw):
            return d
        if is_real(d):
            return cls("constant", value=check_real(d, path))
        if not isinstance(d, dict):
            raise SceneError(path, "must be a number or a law table {law = ..., ...} with law one of "
                             + ", ".join(LAW_KEYS), d)
        if "law" not in d:
            raise SceneError(join_path(path, "law"), "required key missing; one of " + ", ".join(LAW_KEYS))
        law = check_choice(d["law"], join_path(path, "law"), LAW_KEYS)
        allowed = ("law",) + LAW_KEYS[law]
        for key in d:
            if key not in allowed:
                raise SceneError(join_path(path, key), f"unknown key for law {law}; allowed: " + ", ".join(allowed))
        for key in LAW_REQUIRED[law]:
            if key not in d:
                raise SceneError(join_path(path, key), f"required key missing for law {law}")
        try:
            return cls(**d)
        except SceneError as exc:
            raise exc.prefixed(path) from None

    # f, f', f'' ---------------------------------------------------------
    def value_at(self, t):
        """f(t)."""
        t = np.asarray(t, dtype=float)
        if self.law == "constant":
            return _out(np.full_like(t, self.value))
        if self.law == "rate":
            return _out(self.value + self.rate * t)
        if self.law == "ramp":
            return _out(self.value * np.minimum(t / self.ramp_time, 1.0))
        if self.law == "sinusoid":
            return _out(self.offset + self.amplitude * np.sin(self.frequency * t + self.phase))
        ws, ts = self.rate, self.ramp_time
        c = ts / (2 * np.pi)
        early = (ws / ts) * (0.5 * t**2 + c**2 * (np.cos(t / c) - 1.0))
        return _out(np.where(t < ts, early, ws * (t - 0.5 * ts)))

    def rate_at(self, t):
        """df/dt at t."""
        t = np.asarray(t, dtype=float)
        if self.law == "constant":
            return _out(np.zeros_like(t))
        if self.law == "rate":
            return _out(np.full_like(t, self.rate))
        if self.law == "ramp":
            return _out(np.where(t < self.ramp_time, self.value / self.ramp_time, 0.0))
        if self.law == "sinusoid":
            return _out(self.amplitude * self.frequency * np.cos(self.frequency * t + self.phase))
        ws, ts = self.rate, self.ramp_time
        c = ts / (2 * np.pi)
        return _out(np.where(t < ts, (ws / ts) * (t - c * np.sin(t / c)), ws))

    def accel_at(self, t):
        """d2f/dt2 at t."""
        t = np.asarray(t, dtype=float)
        if self.law in ("constant", "rate", "ramp"):
            return _out(np.zeros_like(t))
        if self.law == "sinusoid":
            w = self.frequency
            return _out(-self.amplitude * w * w * np.sin(w * t + self.phase))
        ws, ts = self.rate, self.ramp_time
        c = ts / (2 * np.pi)
        return _out(np.where(t < ts, (ws / ts) * (1.0 - np.cos(t / c)), 0.0))


def as_law(value: Any, path: str) -> TimeLaw:
    """A TimeLaw from a TimeLaw, a number (constant) or a TOML law table."""
    return TimeLaw.from_dict(value, path)
