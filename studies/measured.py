"""Measured data: the bulk measures a user hands in, in one small documented format.

A measured-data set is a table of observations plus the material facts known:

=================  ===========================================================
column             meaning
=================  ===========================================================
``instrument``     ``drum``, ``flow`` or ``heap`` (the twin that simulates it)
``measure``        a measure of that twin (:data:`MEASURES`), e.g.
                   ``dynamic_angle_deg``
``condition``      its operating condition: ``rpm`` (drum), ``orifice_mm``
                   (flow), optionally ``lift_mm_s`` (heap: the tube's lift
                   speed; absent, the preset's)
``rpm`` or         the condition's value (a column of its own in CSV and
``orifice_mm``     TOML; ``condition_value`` in netCDF)
``value``          the measured value, in ``units``
``uncertainty``    one standard deviation (the spread of repeats), > 0
``units``          checked against the measure's; a few are converted
                   (kg/s to g/s, rad to deg)
``series``         optional label of a measurement series (two series that
                   disagree are reported, never averaged silently)
``notes``          optional free text (any other key is refused)
=================  ===========================================================

Values must be plausible for their unit (:data:`PLAUSIBLE`: an angle in 0-90 deg, so a
wrong unit is caught), uncertainties between 1e-6 and 1 of that range, and one row per
measure, condition and series (a repeated or conflicting row is refused, naming both).
A ``psd_csv`` must lie in the data file's folder unless reading allows otherwise
(``allow_outside``; ``--allow-psd-anywhere``); file contents are never echoed.

Material facts (all optional): ``density_kg_m3``; the size distribution, either as
``psd_csv``, a particle-size file (one diameter per row, column ``xFmax`` in micrometres as
the Solidsizer writes it, or ``diameter_um``/``diameter_mm``) read relative to the data
file, or as classes ``psd_um`` (diameters) with number fractions ``psd_fractions``;
``d43_mm``; ``name``; ``source`` (where the numbers come from).

Forms:

* CSV, one observation per row, header
  ``instrument,measure,rpm,orifice_mm,lift_mm_s,value,uncertainty,units[,series]`` (unused
  condition columns may be left empty or omitted); material facts as comment lines
  before it, ``# density_kg_m3 = 1580``.
* TOML: a ``[material]`` table and ``[[observation]]`` tables with the same keys.
* netCDF (:func:`write_measured`): dimension ``obs``; variables ``value`` and
  ``uncertainty`` (with ``units`` per observation in the variable ``units``),
  ``instrument``, ``measure``, ``condition``, ``condition_value``, ``series``; the
  material facts as attributes ``material_*``.

Public API: :class:`Measured`, :func:`read_measured`, :func:`write_measured`,
:data:`MEASURES`.  Every bad file gets a ``ValueError`` naming the row (or variable) and
the bad value.
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twins import TWINS

# instrument -> measure -> (canonical units, condition name or None), from the twins
MEASURES = {name: {m: (unit, twin.condition_name)
                   for m, unit in twin.measures.items()}
            for name, twin in sorted(TWINS.items())}
OPTIONAL_CONDITIONS = {t.condition.name for t in TWINS.values()
                       if t.condition is not None and t.condition.optional}
_ALIASES = {"kg/m3": "kg m-3", "kg/m^3": "kg m-3", "kg.m-3": "kg m-3", "degree": "deg", "degrees": "deg", "\u00b0": "deg", "g/s": "g s-1",
            "g.s-1": "g s-1", "kg/s": "kg s-1", "px (800 px drum diameter)": "px800", "radian": "rad", "radians": "rad"}
_CONVERT = {("kg s-1", "g s-1"): 1000.0, ("rad", "deg"): 180.0 / math.pi, ("m", "mm"): 1e3}
PLAUSIBLE = {"deg": (0.0, 90.0), "mm": (0.0, 1000.0), "g": (0.0, 1.0e5), "g s-1": (0.0, 1.0e5),
             "kg m-3": (1.0, 2.0e4), "px800": (0.0, 800.0), "1": (0.0, 1.0)}
"""Range a measured value must lie in, by canonical unit (an angle above 90 deg, or one
that a wrong unit turned into thousands of degrees, is refused).  The uncertainty must
lie between 1e-6 and 1 of the range's width."""
ROW_KEYS = {"instrument", "measure", "value", "uncertainty", "units", "series", "notes"}
"""The keys of an observation beside the condition columns; ``notes`` is free text."""
CONDITION_COLUMNS = tuple(TWINS[n].condition_name for n in sorted(TWINS) if TWINS[n].condition)


@dataclass
class Measured:
    """Observations (numpy arrays of equal length) and material facts.

    ``instrument``, ``measure``, ``condition`` (condition name, "" for none), ``series``:
    string arrays; ``condition_value`` (NaN for none), ``value``, ``uncertainty``: float
    arrays, in the measure's canonical units (``units``).  ``material``: dict of facts;
    ``source``: where the data came from."""

    instrument: np.ndarray
    measure: np.ndarray
    condition: np.ndarray
    condition_value: np.ndarray
    value: np.ndarray
    uncertainty: np.ndarray
    units: np.ndarray
    series: np.ndarray
    material: dict = field(default_factory=dict)
    source: str = ""

    def __len__(self) -> int:
        return int(self.value.size)

    def select(self, mask) -> "Measured":
        """The observations where ``mask`` is True (a new object)."""
        m = np.asarray(mask, bool)
        return Measured(*(getattr(self, k)[m] for k in _ARRAYS), material=dict(self.material),
                        source=self.source)

    def __add__(self, other: "Measured") -> "Measured":
        """Both sets of observations (this one's first); material facts merged, this
        one's winning where both give one."""
        return Measured(*(np.concatenate([getattr(self, k), getattr(other, k)]) for k in _ARRAYS),
                        material={**other.material, **self.material},
                        source=" + ".join(x for x in (self.source, other.source) if x))

    def labels(self) -> list[str]:
        """A short label per observation, e.g. ``drum dynamic_angle_deg rpm=30``."""
        out = []
        for i in range(len(self)):
            c = f" {self.condition[i]}={self.condition_value[i]:g}" if self.condition[i] else ""
            s = f" [{self.series[i]}]" if self.series[i] else ""
            out.append(f"{self.instrument[i]} {self.measure[i]}{c}{s}")
        return out

    def groups(self) -> list[tuple[str, str]]:
        """The (instrument, measure) pairs, in first-seen order."""
        seen = []
        for key in zip(self.instrument.tolist(), self.measure.tolist()):
            if key not in seen:
                seen.append(key)
        return seen

    def condition_values(self, instrument: str) -> list[float]:
        """Sorted distinct condition values of an instrument's observations."""
        m = self.instrument == instrument
        v = self.condition_value[m]
        return sorted(set(float(x) for x in v[np.isfinite(v)]))

    def series_names(self) -> list[str]:
        return sorted(set(self.series.tolist()))

    def to_dataset(self):
        import xarray as xr

        ds = xr.Dataset(
            {"value": ("obs", self.value), "uncertainty": ("obs", self.uncertainty),
             "units": ("obs", self.units.astype(str)),
             "instrument": ("obs", self.instrument.astype(str)),
             "measure": ("obs", self.measure.astype(str)),
             "condition": ("obs", self.condition.astype(str)),
             "condition_value": ("obs", self.condition_value),
             "series": ("obs", self.series.astype(str))},
            attrs={"title": "demwarp measured data", "source": self.source})
        for k, v in self.material.items():
            if k != "psd_diameters_m":
                ds.attrs[f"material_{k}"] = np.asarray(v) if isinstance(v, list) else v
        return ds


_ARRAYS = ("instrument", "measure", "condition", "condition_value", "value", "uncertainty",
           "units", "series")


def _check_row(where: str, row: dict) -> dict:
    """One observation from a mapping of strings/numbers, checked and in canonical units."""
    inst = str(row.get("instrument", "")).strip().lower()
    if inst not in MEASURES:
        raise ValueError(f"{where}: instrument {row.get('instrument')!r} is not one of "
                         f"{', '.join(MEASURES)}")
    meas = str(row.get("measure", "")).strip()
    if meas not in MEASURES[inst]:
        raise ValueError(f"{where}: measure {meas!r} is not a {inst} measure "
                         f"({', '.join(MEASURES[inst])})")
    unit, cond = MEASURES[inst][meas]
    cval = math.nan
    if cond is not None:
        raw = row.get(cond)
        if raw is None or str(raw).strip() == "" or (isinstance(raw, float) and math.isnan(raw)):
            if cond not in OPTIONAL_CONDITIONS:
                raise ValueError(f"{where}: {inst} measure {meas!r} needs its condition "
                                 f"{cond!r}")
        else:
            cval = _num(where, cond, raw)
            if not cval > 0:
                raise ValueError(f"{where}: {cond} must be > 0, got {raw!r}")
    value = _num(where, "value", row.get("value"))
    sigma = _num(where, "uncertainty", row.get("uncertainty"))
    if not sigma > 0:
        raise ValueError(f"{where}: uncertainty must be > 0, got {row.get('uncertainty')!r}")
    given = str(row.get("units", "")).strip()
    u = _ALIASES.get(given.lower(), given)
    if u != unit:
        factor = _CONVERT.get((u, unit))
        if factor is None:
            raise ValueError(f"{where}: units {given!r} do not fit {meas!r} (expected "
                             f"{unit!r})")
        value, sigma = value * factor, sigma * factor
    lo, hi = PLAUSIBLE[unit]
    if not lo <= value <= hi:
        raise ValueError(f"{where}: {meas} = {value:g} {unit} is outside the plausible "
                         f"range {lo:g}-{hi:g} {unit}" + (f" (given in {given!r})" if u != unit
                                                          else ""))
    if not 1e-6 * (hi - lo) <= sigma <= hi - lo:
        raise ValueError(f"{where}: uncertainty {sigma:g} {unit} of {meas} is implausible: "
                         f"it must lie between {1e-6 * (hi - lo):g} and {hi - lo:g} {unit}")
    return dict(instrument=inst, measure=meas, condition=cond if math.isfinite(cval) else "",
                condition_value=cval,
                value=value, uncertainty=sigma, units=unit,
                series=str(row.get("series", "") or "").strip())


def _num(where, name, raw) -> float:
    try:
        x = float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {name} {raw!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{where}: {name} must be finite, got {raw!r}")
    return x


def _material(where: str, facts: dict, base: Path | None, allow_outside: bool = False) -> dict:
    out = {}
    for k, v in facts.items():
        if k in ("density_kg_m3", "d43_mm"):
            x = _num(where, k, v)
            if not x > 0:
                raise ValueError(f"{where}: {k} must be > 0, got {v!r}")
            out[k] = x
        elif k in ("name", "source", "psd_csv"):
            out[k] = str(v)
        elif k in ("psd_um", "psd_fractions"):
            arr = np.asarray(v if not isinstance(v, str) else v.strip("[]").split(","), float)
            if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or \
                    np.any(arr < 0) or (k == "psd_um" and np.any(arr <= 0)):
                raise ValueError(f"{where}: {k} must be a list of positive numbers, got {v!r}")
            out[k] = arr.tolist()
        else:
            raise ValueError(f"{where}: unknown material fact {k!r} (known: density_kg_m3, "
                             "d43_mm, psd_csv, psd_um, psd_fractions, name, source)")
    if ("psd_um" in out) != ("psd_fractions" in out) or \
            ("psd_um" in out and len(out["psd_um"]) != len(out["psd_fractions"])):
        raise ValueError(f"{where}: psd_um and psd_fractions must be given together, with "
                         "one fraction per diameter")
    if "psd_csv" in out:
        path = Path(out["psd_csv"])
        if not path.is_absolute() and base is not None:
            path = base / path
        if base is not None and not allow_outside and \
                not path.resolve().is_relative_to(base.resolve()):
            raise ValueError(f"{where}: psd_csv {out['psd_csv']!r} lies outside the data "
                             f"file's folder; move it there (or allow it explicitly)")
        out["psd_diameters_m"] = read_psd(path)
    return out


def read_psd(path) -> np.ndarray:
    """Particle diameters [m] from a size file: column ``xFmax`` (um, the Solidsizer's),
    ``diameter_um`` or ``diameter_mm``."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"size-distribution file {str(path)!r} does not exist")
    with open(path, newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no rows")
    for col, scale in (("xFmax", 1e-6), ("diameter_um", 1e-6), ("diameter_mm", 1e-3)):
        if col in rows[0]:
            d = np.array([_num(f"{path} row {i + 2}", col, r[col]) for i, r in enumerate(rows)])
            if np.any(d <= 0):
                bad = int(np.argmax(d <= 0))
                raise ValueError(f"{path} row {bad + 2}: {col} must be > 0, got {d[bad]!r}")
            return d * scale
    raise ValueError(f"{path}: needs a column xFmax, diameter_um or diameter_mm")


def d43_of(diameters) -> float:
    """Volume-weighted mean diameter D[4,3] of a list of particle diameters."""
    d = np.asarray(diameters, float)
    return float((d**4).sum() / (d**3).sum())


def psd_classes(diameters, n: int = 8):
    """Measured particle diameters as ``n`` classes of equal log-width between their 2nd
    and 98th percentiles: (class mid diameters, number fractions), empty classes left
    out."""
    d = np.asarray(diameters, float)
    lo, hi = np.quantile(d, [0.02, 0.98])
    edges = np.geomspace(lo, hi, n + 1)
    counts = np.bincount(np.clip(np.searchsorted(edges, d) - 1, 0, n - 1), minlength=n)
    keep = counts > 0
    return np.sqrt(edges[:-1] * edges[1:])[keep], counts[keep] / counts.sum()


def _from_rows(rows: list[tuple[str, dict]], material: dict, source: str) -> Measured:
    if not rows:
        raise ValueError(f"{source}: no observations")
    allowed = ROW_KEYS | set(CONDITION_COLUMNS) | {"condition", "condition_value"}  # netCDF
    for where, r in rows:
        unknown = sorted(k for k in r if k not in allowed and r[k] not in (None, ""))
        if unknown:
            raise ValueError(f"{where}: unknown key {unknown[0]!r} (the keys are "
                             f"{', '.join(sorted(allowed))}; free text goes in 'notes')")
    checked = [_check_row(where, r) for where, r in rows]
    seen = {}
    for (where, _), c in zip(rows, checked):
        key = (c["instrument"], c["measure"], c["condition"], c["condition_value"], c["series"])
        if key in seen:
            first_where, first = seen[key]
            kind = "repeats" if first["value"] == c["value"] else "conflicts with"
            raise ValueError(f"{where} {kind} {first_where} (the same measure, condition and "
                             f"series); give one row per condition and series, the spread of "
                             f"repeats as its uncertainty")
        seen[key] = (where, c)
    arrays = {k: np.array([c[k] for c in checked]) for k in _ARRAYS}
    for k in ("condition_value", "value", "uncertainty"):
        arrays[k] = arrays[k].astype(float)
    return Measured(**arrays, material=material, source=source)


def read_measured(path, *, allow_outside: bool = False) -> Measured:
    """Read a measured-data file (``.csv``, ``.toml`` or ``.nc``; see the module doc).
    A ``psd_csv`` it names must lie in the file's folder unless ``allow_outside``."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"measured-data file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        facts, lines = {}, []
        with open(path, encoding="utf-8-sig") as fh:
            for n, line in enumerate(fh, 1):
                s = line.strip()
                if s.startswith("#"):
                    if "=" in s:
                        k, v = s[1:].split("=", 1)
                        facts[k.strip()] = v.strip()
                elif s:
                    lines.append((n, line))
        if not lines:
            raise ValueError(f"{path}: no header and no observations")
        reader = csv.DictReader([ln for _, ln in lines])
        missing = {"instrument", "measure", "value", "uncertainty", "units"} - \
            set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{path}: header lacks {', '.join(sorted(missing))}")
        rows = [(f"{path} line {lines[i + 1][0]}", r) for i, r in enumerate(reader)]
        return _from_rows(rows, _material(f"{path} material", facts, path.parent, allow_outside),
                          str(path))
    if suffix == ".toml":
        try:
            doc = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not valid TOML: {e}") from None
        unknown = set(doc) - {"material", "observation"}
        if unknown:
            raise ValueError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}")
        obs = doc.get("observation", [])
        rows = [(f"{path} observation {i + 1}", r) for i, r in enumerate(obs)]
        return _from_rows(rows, _material(f"{path} [material]", doc.get("material", {}),
                                          path.parent, allow_outside), str(path))
    if suffix in (".nc", ".netcdf"):
        import xarray as xr

        try:
            ds = xr.open_dataset(path)
        except Exception as e:  # noqa: BLE001 - any unreadable file gets one message
            raise ValueError(f"{path}: not a readable netCDF file ({type(e).__name__})") from None
        with ds:
            for var in ("value", "uncertainty", "units", "instrument", "measure"):
                if var not in ds:
                    raise ValueError(f"{path}: variable {var!r} is missing")
            n = ds.sizes.get("obs", 0)
            rows = []
            for i in range(n):
                r = {k: ds[k].values[i].item() if hasattr(ds[k].values[i], "item")
                     else ds[k].values[i] for k in ds.data_vars}
                if r.get("condition"):
                    r[r["condition"]] = r.get("condition_value")
                rows.append((f"{path} obs {i}", r))
            facts = {k[len("material_"):]: v for k, v in ds.attrs.items()
                     if k.startswith("material_") and not k.endswith("psd_diameters_m")}
        return _from_rows(rows, _material(f"{path} attributes", facts, path.parent,
                                          allow_outside), str(path))
    raise ValueError(f"{path}: unknown measured-data format {suffix!r} (use .csv, .toml "
                     "or .nc)")


def write_measured(measured: Measured, path) -> Path:
    """Write measured data as netCDF (``.nc``) or CSV (``.csv``), forms that
    :func:`read_measured` reads back."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        lines = [f"# {k} = {v}" for k, v in measured.material.items()
                 if isinstance(v, (int, float, str)) and k != "psd_csv"]
        if measured.source:
            lines.insert(0, f"# {measured.source}".replace("=", ":"))
        lines.append("instrument,measure," + ",".join(CONDITION_COLUMNS) +
                     ",value,uncertainty,units,series")
        for i in range(len(measured)):
            conds = [f"{measured.condition_value[i]:g}" if measured.condition[i] == c else ""
                     for c in CONDITION_COLUMNS]
            lines.append(",".join([measured.instrument[i], measured.measure[i], *conds,
                                   f"{measured.value[i]:.6g}", f"{measured.uncertainty[i]:.4g}",
                                   measured.units[i], measured.series[i]]))
        path.write_text("\n".join(lines) + "\n")
        return path
    measured.to_dataset().to_netcdf(path)
    return path
