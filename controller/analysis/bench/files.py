"""Bench files (shared FORMATS.md, "Bench data"), the parameter file a static fit writes, and the
reports. Every bad file gets one :class:`BenchFileError` line naming the file, the column or line
and the reason, never a traceback.

Static layout: ``pressure_mpa``, ``contraction``, ``force_n``. Dynamic: ``time_s``,
``pressure_mpa``, ``contraction``, ``load_kg``. Column order is free; other columns are ignored.
Units are checked where a slip is recognisable: a pressure above 1 MPa is bar or kPa (a PAM bench
stays below 1 MPa; the model's range is 0 to 0.5 MPa), a contraction of 1 or more is a percentage
(contraction (l_m - l) / l_m is below 1 by definition).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

STATIC_COLUMNS = ("pressure_mpa", "contraction", "force_n")
DYNAMIC_COLUMNS = ("time_s", "pressure_mpa", "contraction", "load_kg")
PRESSURE_LIMIT_MPA = 1.0      # above: not MPa
PRESSURE_FLOOR_MPA = -0.05    # gauge pressure: a sensor offset, not a vacuum
LOAD_LIMIT_KG = 1000.0

# Column names that betray a unit slip, and what they should be.
_WRONG_NAMES = {
    "pressure_bar": "pressure_mpa (1 bar = 0.1 MPa)", "pressure_kpa": "pressure_mpa (1000 kPa = 1 MPa)",
    "pressure_pa": "pressure_mpa (1e6 Pa = 1 MPa)", "pressure_psi": "pressure_mpa (1 psi = 0.006895 MPa)",
    "pressure": "pressure_mpa", "contraction_percent": "contraction (a fraction: 30 % = 0.30)",
    "contraction_pct": "contraction (a fraction: 30 % = 0.30)", "force": "force_n", "force_kn": "force_n",
    "time": "time_s", "time_ms": "time_s", "load": "load_kg", "mass_kg": "load_kg",
}


class BenchFileError(ValueError):
    """A bench file that cannot be used; the message is one line."""


@dataclass(frozen=True)
class BenchData:
    """Columns of a bench file as float arrays (``columns`` in the layout's order)."""

    source: str
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(next(iter(self.columns.values())))


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    from controller.runtime.files import open_csv

    with open_csv(path, "bench file", BenchFileError) as reader:
        rows = list(reader)
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise BenchFileError(f"bench file {path.name} is empty")
    return [c.strip() for c in rows[0]], rows[1:]


def parse_bench(header: list[str], rows: list[list[str]], columns: tuple[str, ...], name: str,
                layout: str) -> BenchData:
    """Columns by name from CSV rows; one-line errors for anything missing or not a finite number."""
    lowered = [h.lower() for h in header]
    missing = [c for c in columns if c not in header]
    if missing:
        hints = []
        for c in missing:
            for h in header:
                target = _WRONG_NAMES.get(h.lower())
                if target is not None and target.split(" ")[0] == c:
                    hints.append(f"'{h}' should be {target}")
        hint = f" ({'; '.join(hints)})" if hints else ""
        raise BenchFileError(
            f"bench file {name} lacks column{'s' if len(missing) > 1 else ''} {', '.join(missing)} of the {layout} "
            f"layout ({', '.join(columns)}); it has {', '.join(header) or 'no header'}{hint}")
    del lowered
    index = {c: header.index(c) for c in columns}
    data = {c: np.empty(len(rows)) for c in columns}
    for k, row in enumerate(rows):
        line = k + 2
        for c, i in index.items():
            text = row[i].strip() if i < len(row) else ""
            if not text:
                raise BenchFileError(f"bench file {name} line {line}: {c} is empty")
            try:
                value = float(text)
            except ValueError:
                raise BenchFileError(f"bench file {name} line {line}: {c} '{text}' is not a number") from None
            if not math.isfinite(value):
                raise BenchFileError(f"bench file {name} line {line}: {c} is {text} (NaN or infinite)")
            data[c][k] = value
    if not rows:
        raise BenchFileError(f"bench file {name} has a header but no data rows")
    _check_units(data, name)
    return BenchData(source=name, columns=data)


def _check_units(data: dict[str, np.ndarray], name: str) -> None:
    p = data["pressure_mpa"]
    top = float(p.max())
    if top > PRESSURE_LIMIT_MPA:
        unit = "bar (1 bar = 0.1 MPa)" if top <= 12.0 else "kPa (1000 kPa = 1 MPa)" if top <= 1.2e4 else "Pa"
        raise BenchFileError(f"bench file {name}: pressure_mpa reaches {top:g}, above {PRESSURE_LIMIT_MPA:g} MPa: "
                             f"it looks like {unit}; convert to MPa")
    low = float(p.min())
    if low < PRESSURE_FLOOR_MPA:
        raise BenchFileError(f"bench file {name}: pressure_mpa goes down to {low:g} MPa; a gauge pressure below "
                             f"{PRESSURE_FLOOR_MPA:g} MPa is not a PAM bench reading")
    y = data["contraction"]
    top = float(y.max())
    if top >= 1.0:
        raise BenchFileError(f"bench file {name}: contraction reaches {top:g}; contraction (l_m - l) / l_m is a "
                             f"fraction below 1: it looks like percent (30 % = 0.30)")
    if float(y.min()) <= -1.0:
        raise BenchFileError(f"bench file {name}: contraction goes down to {float(y.min()):g}; a muscle stretched "
                             "to twice its rest length is not a bench reading (percent?)")
    if "time_s" in data:
        t = data["time_s"]
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            k = int(bad[0]) + 1
            raise BenchFileError(f"bench file {name} line {k + 2}: time_s {t[k]:g} does not increase "
                                 f"(previous {t[k - 1]:g})")
    if "load_kg" in data:
        m = data["load_kg"]
        if float(m.min()) < 0.0 or float(m.max()) > LOAD_LIMIT_KG:
            raise BenchFileError(f"bench file {name}: load_kg must be 0 (free end) to {LOAD_LIMIT_KG:g} kg; "
                                 f"it ranges {float(m.min()):g} to {float(m.max()):g}")


def read_static(path: str | Path) -> BenchData:
    path = Path(path)
    header, rows = _read_rows(path)
    return parse_bench(header, rows, STATIC_COLUMNS, path.name, "static")


def read_dynamic(path: str | Path) -> BenchData:
    path = Path(path)
    header, rows = _read_rows(path)
    data = parse_bench(header, rows, DYNAMIC_COLUMNS, path.name, "dynamic")
    if len(data) < 20:
        raise BenchFileError(f"bench file {path.name} has {len(data)} rows: too few for a hysteresis cycle")
    return data


def write_bench(path: str | Path, columns: dict[str, np.ndarray], fmt: dict[str, str]) -> Path:
    """Write a bench CSV (header row, `.` decimals), flushing as a whole file."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    arrays = [np.asarray(columns[c]) for c in names]
    for row in zip(*arrays):
        writer.writerow([format(float(v), fmt.get(c, ".6g")) for c, v in zip(names, row)])
    path.write_text(buffer.getvalue(), encoding="utf-8")
    return path


# ------------------------------------------------------------------ parameter file
_SECTION = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")


def params_text_with_pam(base_text: str, coefficients, pressure_max_mpa: float, contraction_max: float,
                         comment: str) -> str:
    """The parameter file ``base_text`` with its ``[pam]`` section's coefficients and characterized
    ranges replaced (everything else, comments included, kept as it is)."""
    lines = base_text.splitlines()
    start = next((k for k, l in enumerate(lines) if (s := _SECTION.match(l)) and s.group(1).strip() == "pam"), None)
    if start is None:
        raise BenchFileError("the base parameter file has no [pam] section")
    end = next((k for k in range(start + 1, len(lines)) if lines[k].lstrip().startswith("[")), len(lines))
    body = lines[start + 1:end]
    keep: list[str] = []
    skipping = False
    for line in body:
        key = line.split("=", 1)[0].strip()
        if skipping:
            if "]" in line.split("#", 1)[0]:
                skipping = False
            continue
        if key == "coefficients":
            value = line.split("=", 1)[1].split("#", 1)[0]
            skipping = value.count("[") > value.count("]")
            continue
        if key in ("characterized_pressure_max_mpa", "characterized_contraction_max"):
            continue
        keep.append(line)
    coeffs = ", ".join(repr(float(c)) for c in coefficients)
    new = [f"# {comment}", f"coefficients = [{coeffs}]",
           f"characterized_pressure_max_mpa = {pressure_max_mpa!r}",
           f"characterized_contraction_max = {contraction_max!r}"]
    while keep and not keep[-1].strip():
        keep.pop()
    out = lines[:start + 1] + new + keep + [""] + lines[end:]
    return "\n".join(out).rstrip("\n") + "\n"


def write_text(path: str | Path, text: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def write_json(path: str | Path, data) -> Path:
    return write_text(path, json.dumps(data, indent=2) + "\n")
