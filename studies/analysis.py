"""Analysis of a finished run: RS-HDMR indices of every bulk measure (and, for a
GranuFlow study, the Beverloo fits the twin made per sample are already in results.nc).
"""

from __future__ import annotations

import os
from pathlib import Path

import xarray as xr

from twins import TWINS

from .report import _inputs, measures_of
from .sensitivity import analyze_dataset

MIN_SAMPLES = 300
CONDITIONS = {t.condition.name for t in TWINS.values() if t.condition is not None}
"""Dataset dimensions that are operating conditions (a measure along one is analysed at
each of its values)."""


def analyze_run(run_dir, **rs_hdmr_kwargs) -> Path:
    """Read ``DIR/results.nc``, write ``DIR/sensitivity.nc`` (dims measure x term, plus
    rpm / orifice where the study has them); a plain ValueError when there are too few
    samples for RS-HDMR."""
    run = Path(run_dir)
    path = run / "results.nc"
    if not path.exists():
        raise ValueError(f"{path} not found: run the study first (demwarp study run)")
    ds = xr.open_dataset(path).load()
    usable = ds["status"].astype(str) == "ok"
    for flag in [v for v in ds.data_vars if "flag_values" in ds[v].attrs]:
        # e.g. a drum sample unsteady at one speed is still usable at the others
        usable = usable | (ds[flag].fillna(0) == 1).any([d for d in ds[flag].dims if d != "sample"])
    n_ok = int(usable.sum())
    if n_ok < MIN_SAMPLES:
        raise ValueError(f"{n_ok} usable samples in {path} (of {ds.sizes['sample']}): RS-HDMR "
                         f"(SALib) needs at least {MIN_SAMPLES}; run more samples")
    names = _inputs(ds)
    # bulk measures: per sample, or per operating condition (a twin's); the raw
    # per-view or per-image values behind a measure are not analysed on their own
    conditions = {d for d in ds.dims if d in CONDITIONS}
    measures = [m for m in measures_of(ds) if set(ds[m].dims) <= {"sample"} | conditions
                and float(ds[m].std()) > 0]
    sens = analyze_dataset(ds, names, measures, **rs_hdmr_kwargs)
    sens.attrs.update({k: v for k, v in ds.attrs.items() if isinstance(v, (str, int, float))})
    out = run / "sensitivity.nc"
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    sens.to_netcdf(tmp)
    os.replace(tmp, out)
    return out
