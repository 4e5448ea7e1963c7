"""Measurements to compare the model with: a tidy CSV, one row per measured value.

Columns (any order, all present): ``observable,stress_MPa,diameter_mm,value,sigma,source``.
``diameter_mm`` is set only on ``psd_percent_finer`` rows (the sieve size) and empty elsewhere;
``sigma`` is the one-standard-deviation uncertainty of ``value`` (> 0), in its units;
``source`` names the lab, sample or paper the row comes from (free text).

Observables and their units are in ``OBSERVABLES``. Errors name the file, the line and the
column: ``lab.csv:7: sigma: must be > 0, got -0.2``.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

COLUMNS = ("observable", "stress_MPa", "diameter_mm", "value", "sigma", "source")

# observable -> unit of value and sigma
OBSERVABLES = {
    "porosity": "%",
    "void_ratio": "-",
    "axial_strain": "-",
    "particle_count": "-",
    "broken_fraction": "-",
    "psd_percent_finer": "% by mass",
    "relative_breakage": "-",
    "bottom_to_platen_stress_ratio": "-",  # load cells under the sample and on the piston
    "pore_count": "-",
    "throat_count": "-",
    "mean_pore_radius_mm": "mm",
    "mean_throat_radius_mm": "mm",
    "coordination_number": "-",  # throats a pore, from the network
    "permeability_m2": "m^2",
}
BOUNDED_PERCENT = ("porosity", "psd_percent_finer")
# counts, sizes and ratios: no negative value is a measurement of them (every observable is
# one of these or bounded, BOUNDED_PERCENT and FRACTIONS)
NON_NEGATIVE = ("void_ratio", "particle_count", "bottom_to_platen_stress_ratio", "pore_count", "throat_count",
                "mean_pore_radius_mm", "mean_throat_radius_mm", "coordination_number", "permeability_m2")
FRACTIONS = ("broken_fraction", "relative_breakage", "axial_strain")
MILLIDARCY_M2 = 9.869233e-16
# a clean gravel's is about 1e-7 m^2 (1e5 darcy): far above, a value in mD or darcy
MAX_PERMEABILITY_M2 = 1e-5


class MeasurementError(ValueError):
    """A measurement file that cannot be used; the message names file, line and column."""


@dataclass
class Measurements:
    """Measured values as numpy columns (one entry per CSV row), and where they came from."""

    path: str
    observable: np.ndarray  # str
    stress_MPa: np.ndarray
    diameter_mm: np.ndarray  # nan except on psd rows
    value: np.ndarray
    sigma: np.ndarray
    source: np.ndarray  # str
    line: np.ndarray  # CSV line of each row, for reports

    def __len__(self) -> int:
        return len(self.value)

    def select(self, keep: np.ndarray) -> Measurements:
        return Measurements(self.path, *(getattr(self, f)[keep] for f in _ARRAYS))


_ARRAYS = ("observable", "stress_MPa", "diameter_mm", "value", "sigma", "source", "line")


def load_measurements(path) -> Measurements:
    """Read and check a measurement CSV: UTF-8, with or without the byte-order mark that
    Excel's "CSV UTF-8" puts first."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeasurementError(f"{path}: cannot read measurements: {exc.strerror}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise MeasurementError(f"{path}:{line}: not UTF-8 text (byte 0x{data[exc.start]:02x}); "
                               "save it as CSV UTF-8") from None
    return parse_measurements(text, str(path))


# units a header may carry after a column's stem (stress_kPa, stress (MPa), diameter_um)
UNIT_WORDS = ("pa", "kpa", "mpa", "gpa", "psi", "bar", "m", "mm", "um", "µm", "micron", "microns", "cm")


def parse_measurements(text: str, path: str = "<measurements>") -> Measurements:
    reader = csv.DictReader(text.splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    for separator, name in ((";", "semicolons"), ("\t", "tabs")):
        if len(header) == 1 and separator in header[0]:  # a spreadsheet's export in a locale with decimal commas
            raise MeasurementError(f"{path}:1: columns separated by {name}: save it as CSV with commas between columns"
                                   " (and points as decimal marks)")
    if "" in header:
        raise MeasurementError(f"{path}:1: an empty column name (column {header.index('') + 1}: a comma at the end of the line?)")
    twice = sorted({c for c in header if header.count(c) > 1})
    if twice:  # DictReader would keep the last copy's values without a word
        raise MeasurementError(f"{path}:1: column(s) {', '.join(twice)} appear more than once")
    missing = [c for c in COLUMNS if c not in header]
    unknown = [c for c in header if c not in COLUMNS]
    if missing or unknown:
        hints = [hint for c in missing if (hint := _column_hint(c, unknown))]
        raise MeasurementError(f"{path}:1: " + "; ".join(
            ([f"missing column(s) {', '.join(missing)}"] if missing else []) + ([f"unknown column(s) {', '.join(unknown)}"] if unknown else [])
            + hints) + f" (need {','.join(COLUMNS)})")
    rows = {f: [] for f in _ARRAYS}
    for raw in reader:
        line = reader.line_num  # csv skips blank lines: count the file's lines, not the rows
        where = f"{path}:{line}"
        if raw.get(None):
            raise MeasurementError(f"{where}: {len(header) + len(raw[None])} fields, the header has {len(header)}"
                                   f" (a decimal comma, or a comma in source? quote it)")
        row = {k.strip(): (v or "").strip() for k, v in raw.items() if k is not None}
        if not any(row.values()):
            continue
        name = row["observable"]
        if name not in OBSERVABLES:
            raise MeasurementError(f"{where}: observable: unknown {name!r} (known: {', '.join(OBSERVABLES)})")
        stress = _number(row, "stress_MPa", where)
        if stress < 0:
            raise MeasurementError(f"{where}: stress_MPa: must be >= 0, got {stress:g}")
        value = _number(row, "value", where)
        sigma = _number(row, "sigma", where)
        if not sigma > 0:
            raise MeasurementError(f"{where}: sigma: must be > 0, got {sigma:g}")
        if name == "psd_percent_finer":
            if not row["diameter_mm"]:
                raise MeasurementError(f"{where}: diameter_mm: a psd_percent_finer row needs the sieve size (mm)")
            diameter = _number(row, "diameter_mm", where)
            if not diameter > 0:
                raise MeasurementError(f"{where}: diameter_mm: must be > 0 on a psd_percent_finer row, got {diameter:g}")
        elif row["diameter_mm"]:
            raise MeasurementError(f"{where}: diameter_mm: only psd_percent_finer rows take a diameter")
        else:
            diameter = math.nan
        if name in BOUNDED_PERCENT and not 0.0 <= value <= 100.0:
            raise MeasurementError(f"{where}: value: {name} is a percentage, got {value:g}")
        if name in FRACTIONS and not 0.0 <= value <= 1.0:
            raise MeasurementError(f"{where}: value: {name} is a fraction in [0, 1], got {value:g}")
        if name in NON_NEGATIVE and value < 0.0:
            raise MeasurementError(f"{where}: value: {name} cannot be negative, got {value:g}")
        if name == "permeability_m2" and value > MAX_PERMEABILITY_M2:
            raise MeasurementError(f"{where}: value: permeability_m2 is in m^2, got {value:g} ({value / MILLIDARCY_M2:.3g} mD):"
                                   f" millidarcies? (1 mD = {MILLIDARCY_M2:.4g} m^2)")
        for field, v in zip(_ARRAYS, (name, stress, diameter, value, sigma, row["source"], line)):
            rows[field].append(v)
    if not rows["value"]:
        raise MeasurementError(f"{path}: no measurement rows")
    m = Measurements(
        path,
        np.array(rows["observable"]),
        np.array(rows["stress_MPa"], dtype=float),
        np.array(rows["diameter_mm"], dtype=float),
        np.array(rows["value"], dtype=float),
        np.array(rows["sigma"], dtype=float),
        np.array(rows["source"]),
        np.array(rows["line"]),
    )
    _check_repeated_points(m)
    _check_porosity_percent(m)
    _check_psd_percent(m)
    _check_psd_monotonic(m)
    return m


def _column_hint(column: str, unknown: list[str]) -> str | None:
    """What an unknown header column that stands for ``column`` does wrong: its case
    (``Stress_MPa``), else its unit (``stress_kPa``, ``stress (MPa)``; a column whose rest is no
    unit, ``stress_ratio``, stands for nothing here)."""
    for name in unknown:
        if name.lower() == column.lower():
            return f"{name} is {column} in other letters: column names are case-sensitive, write {column}"
    stem, _, unit = column.partition("_")
    for name in unknown:
        rest = name.lower().replace("(", " ").replace(")", " ").replace("_", " ").split()
        if unit and len(rest) == 2 and rest[0] == stem and rest[1] in UNIT_WORDS:
            return f"{name} stands for {column}? give it in {unit} under the name {column}"
    return None


def _check_repeated_points(m: Measurements) -> None:
    """A point (observable, stress, diameter) given twice by one source: a row copied, which the
    misfit would weigh double, or two specimens, which need a source each (or their mean)."""
    seen: dict = {}
    for i in range(len(m)):
        key = (m.observable[i], m.stress_MPa[i], -1.0 if math.isnan(m.diameter_mm[i]) else m.diameter_mm[i], m.source[i])
        if key in seen:
            first = seen[key]
            same = "the same value" if m.value[i] == m.value[first] else f"{m.value[first]:g}, here {m.value[i]:g}"
            at = f" at {m.diameter_mm[i]:g} mm" if not math.isnan(m.diameter_mm[i]) else ""
            raise MeasurementError(
                f"{m.path}:{m.line[i]}: repeats line {m.line[first]}: {m.observable[i]} at {m.stress_MPa[i]:g} MPa{at} from source"
                f" {str(m.source[i])!r} ({same}); a point given twice weighs double in the misfit: give each specimen its own"
                " source (e.g. lab-1, lab-2), or their mean with its sigma")
        seen[key] = i


def _check_porosity_percent(m: Measurements) -> None:
    """Porosity rows that read as fractions: all at most 1, or one at most 1 among others 20
    times larger (a compaction moves a sample's porosity by a few points, a tight rock's
    included, not twentyfold)."""
    rows = np.flatnonzero(m.observable == "porosity")
    if not len(rows):
        return
    values = m.value[rows]
    low = rows[(values <= 1.0) & ((values.max() <= 1.0) | (values * 20.0 <= values.max()))]
    if len(low):
        raise MeasurementError(f"{m.path}:{m.line[low[0]]}: value: porosity is in %, got {m.value[low[0]]:g}"
                               f"{'' if values.max() <= 1.0 else f' among rows up to {values.max():g}'}: a fraction?"
                               " (write 35.2 for 0.352)")


# a cumulative PSD given as fractions climbs to about 1 at its coarsest sieve: every value at
# most 1 with one at least this high reads as fractions. Not lower: a fines-only curve in %
# (0.2, 0.6, 0.8 % finer at the fine sieves of a lightly crushed sand) is taken as it is
PSD_FRACTION_TOP = 0.9


def _check_psd_percent(m: Measurements) -> None:
    """psd_percent_finer rows that read as fractions (0-1): all at most 1, the largest at least
    PSD_FRACTION_TOP. Read as percent they would sit at the bottom of the model's curve, and
    every point would be a failure of z in the thousands."""
    rows = np.flatnonzero(m.observable == "psd_percent_finer")
    if not len(rows):
        return
    values = m.value[rows]
    if values.max() <= 1.0 and values.max() >= PSD_FRACTION_TOP:
        top = rows[int(np.argmax(values))]
        raise MeasurementError(f"{m.path}:{m.line[top]}: value: psd_percent_finer is in % by mass, got {m.value[top]:g}"
                               f" and no row above 1: fractions? (write 45.2 for 0.452, and sigma in % too)")


def _number(row: dict, column: str, where: str) -> float:
    text = row[column]
    try:
        value = float(text)
    except ValueError:
        raise MeasurementError(f"{where}: {column}: must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise MeasurementError(f"{where}: {column}: must be finite, got {text}")
    return value


def _check_psd_monotonic(m: Measurements) -> None:
    """Within one source and stress, % finer may not fall as the sieve size grows."""
    psd = np.flatnonzero(m.observable == "psd_percent_finer")
    keys = {(m.source[i], m.stress_MPa[i]) for i in psd}
    for source, stress in sorted(keys):
        rows = psd[(m.source[psd] == source) & (m.stress_MPa[psd] == stress)]
        rows = rows[np.argsort(m.diameter_mm[rows], kind="stable")]
        falls = np.flatnonzero(np.diff(m.value[rows]) < 0)
        if len(falls):
            a, b = rows[falls[0]], rows[falls[0] + 1]
            raise MeasurementError(
                f"{m.path}:{m.line[b]}: value: psd_percent_finer must not fall with diameter "
                f"({m.value[a]:g} % at {m.diameter_mm[a]:g} mm on line {m.line[a]}, {m.value[b]:g} % at "
                f"{m.diameter_mm[b]:g} mm), source {str(source)!r}, {stress:g} MPa"
            )
