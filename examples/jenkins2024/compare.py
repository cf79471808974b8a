"""demwarp's first-order indices of the jenkins2024 study against the reference's.

    python examples/jenkins2024/compare.py DIR [--heap-results RESULTS.nc]
                                               [--flow-results RESULTS.nc|CSV]
                                               [--write-beverloo CSV]

``DIR`` holds ``heap-sensitivity.nc``, ``drum-sensitivity.nc`` and ``flow-sensitivity.nc``
(``demwarp study analyze`` of each twin's run of the Table 2 grid, copied under those
names; a missing twin is skipped). Prints one row per (figure, measure, speed,
parameter): the paper's index as
read from its text (Jenkins et al., Powder Technology 2024, Section 5), demwarp's S with
its 95 % bootstrap interval (S +- S_conf), the difference, and whether the paper's value
lies outside the interval. ``compare(DIR)`` returns the rows as dicts.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from studies.sensitivity import measure_dims

# (figure, twin, measure, rpm or None, term, paper's first-order index); "about" values
# of the text are taken as given (e.g. "about 0" as 0.0)
PAPER = [
    ("Fig. 7", "heap", "angle_of_repose_deg", None, "mu_r", 0.44),
    ("Fig. 7", "heap", "angle_of_repose_deg", None, "ced", 0.44),
    ("Fig. 7", "heap", "angle_of_repose_deg", None, "mu_s", 0.07),
    ("Fig. 7", "heap", "angle_of_repose_deg", None, "restitution", 0.0),
    ("Fig. 7", "drum", "dynamic_angle_deg", 30.0, "mu_r", 0.47),
    ("Fig. 7", "drum", "dynamic_angle_deg", 30.0, "ced", 0.19),
    ("Fig. 7", "drum", "dynamic_angle_deg", 30.0, "mu_s", 0.14),
    ("Fig. 7", "drum", "dynamic_angle_deg", 30.0, "restitution", 0.02),
    ("Fig. 7", "drum", "cohesive_index", 30.0, "ced", 0.47),
    ("Fig. 7", "drum", "cohesive_index", 30.0, "mu_r", 0.26),
    ("Fig. 7", "drum", "cohesive_index", 30.0, "restitution", 0.02),
    ("Fig. 7", "drum", "cohesive_index", 30.0, "mu_s", 0.0),
    ("Fig. 7", "drum", "cubic_a", 30.0, "restitution", 0.05),
    ("Fig. 7", "flow", "beverloo_C", None, "ced", 0.41),
    ("Fig. 7", "flow", "beverloo_C", None, "mu_r", 0.31),
    ("Fig. 7", "flow", "beverloo_C", None, "mu_s", 0.025),
    ("Fig. 7", "flow", "beverloo_C", None, "restitution", 0.04),
    ("Fig. 8", "drum", "cohesive_index", 10.0, "mu_r", 0.23),
    ("Fig. 8", "drum", "cohesive_index", 50.0, "mu_r", 0.34),
    ("Fig. 8", "drum", "cohesive_index", 50.0, "restitution", 0.04),
    ("Fig. 9", "drum", "dynamic_angle_deg", 10.0, "mu_s", 0.12),
    ("Fig. 9", "drum", "dynamic_angle_deg", 50.0, "mu_s", 0.26),
    ("Fig. 9", "drum", "dynamic_angle_deg", 10.0, "mu_r", 0.51),
    ("Fig. 9", "drum", "dynamic_angle_deg", 50.0, "mu_r", 0.30),
    ("Sec. 5.6.6", "drum", "cubic_a", 10.0, "restitution", 0.11),
]
# (mu_s, mu_r) -> heap angle [deg] at CoR 0.5, CED 2e4 (Fig. 12, as read from the text);
# the text's low-friction curve is "mu_s < 0.3", and the grid has two levels below 0.3
# (0.15 and 0.2): its values are set against both
FIG12 = {(1.0, 0.01): 18.8, (1.0, 0.2): 35.9, (0.2, 0.01): 6.5, (0.2, 0.2): 18.8,
         (0.15, 0.01): 6.5, (0.15, 0.2): 18.8}
# Beverloo's c over the grid (Section 5.6.5, as read from the text): with the flowing
# density 0.54-0.68, with the bulk density 0.35-0.65
BEVERLOO_RANGE = {"beverloo_c_flowing": (0.54, 0.68), "beverloo_c": (0.35, 0.65)}
FILES = {"heap": "heap-sensitivity.nc", "drum": "drum-sensitivity.nc",
         "flow": "flow-sensitivity.nc"}


def _index(sens: xr.Dataset, measure: str, term: str, rpm):
    sel = dict(measure=measure, term=term)
    if rpm is not None:
        sel["rpm"] = rpm
    # a measure without one of the file's extra dims (Beverloo C has no orifice) is
    # repeated along it: take its first copy
    own = measure_dims(sens, measure)
    s, c = sens["S"].sel(sel), sens["S_conf"].sel(sel)
    repeated = {d: 0 for d in s.dims if d not in own}
    return float(s.isel(repeated)), float(c.isel(repeated))


def compare(directory) -> list[dict]:
    """The rows of the comparison (see the module docstring) for the twins found."""
    d = Path(directory)
    rows = []
    opened = {t: xr.load_dataset(d / f) for t, f in FILES.items() if (d / f).exists()}
    if not opened:
        raise ValueError(f"none of {sorted(FILES.values())} is in {d}")
    for fig, twin, measure, rpm, term, paper in PAPER:
        sens = opened.get(twin)
        if sens is None:
            continue
        if measure not in sens["measure"].values:
            rows.append(dict(figure=fig, twin=twin, measure=measure, rpm=rpm, term=term,
                             paper=paper, S=math.nan, conf=math.nan, diff=math.nan,
                             outside=None))
            continue
        s, c = _index(sens, measure, term, rpm)
        rows.append(dict(figure=fig, twin=twin, measure=measure, rpm=rpm, term=term,
                         paper=paper, S=s, conf=c, diff=s - paper,
                         outside=bool(abs(s - paper) > c)))
    return rows


def fig12_table(results_nc) -> list[dict]:
    """The heap angles of the grid at the Fig. 12 conditions (CoR 0.5, CED 2e4) against
    mu_r, at mu_s 1.0, 0.2 and 0.15: both angle definitions beside the paper's values."""
    ds = xr.load_dataset(results_nc)
    ok = ds["status"].astype(str) == "ok"
    rows = []
    for mu_s in (1.0, 0.2, 0.15):
        for mu_r in sorted(set(ds["mu_r"].values.tolist())):
            if mu_r > 0.2:
                continue
            sel = (ok & (ds["restitution"] == 0.5) & (ds["ced"] == 2.0e4)
                   & (ds["mu_s"] == mu_s) & (ds["mu_r"] == mu_r)).values
            row = dict(mu_s=mu_s, mu_r=mu_r, paper=FIG12.get((mu_s, mu_r)))
            for key in ("angle_of_repose_deg", "angle_of_repose_flank_deg"):
                v = ds[key].values[sel] if key in ds else []
                row[key] = float(v[0]) if len(v) else math.nan
            rows.append(row)
    return rows


BEVERLOO_COLUMNS = ["restitution", "mu_s", "mu_r", "ced", "status", "beverloo_n_flowing",
                    "beverloo_C", "beverloo_Dmin_mm", "beverloo_c", "beverloo_k",
                    "beverloo_c_flowing", "beverloo_k_flowing"]


def _beverloo_samples(path) -> xr.Dataset:
    """The per-sample Beverloo fits of a flow study: its results.nc, or the CSV that
    ``write_beverloo_csv`` made of it (``flow-beverloo-tiny.csv`` here)."""
    path = Path(path)
    if path.suffix == ".csv":
        import pandas as pd

        return xr.Dataset.from_dataframe(pd.read_csv(path, keep_default_na=False,
                                                     na_values=["nan"]))
    ds = xr.load_dataset(path)
    return ds[[c for c in BEVERLOO_COLUMNS if c in ds.data_vars]].reset_coords(
        [c for c in BEVERLOO_COLUMNS if c in ds.coords])


def write_beverloo_csv(results_nc, out) -> Path:
    """The per-sample Beverloo fits of a flow study's results.nc as a small CSV."""
    ds = _beverloo_samples(results_nc)
    ds[BEVERLOO_COLUMNS].to_dataframe().to_csv(out, index=False, float_format="%.6g",
                                               na_rep="nan")
    return Path(out)


def beverloo_table(results_nc) -> list[dict]:
    """Beverloo's c over the flow study's samples with a fit, with the flowing density and
    with the bulk density: the range, the 5-95 % range and the median, beside the paper's
    range; once over every fit, once over the fits through the most flowing orifices any
    sample had (``n_flowing``)."""
    ds = _beverloo_samples(results_nc)
    ok = (ds["status"].astype(str) == "ok").values
    n_flowing = ds["beverloo_n_flowing"].values
    most = int(np.nanmax(n_flowing))
    rows = []
    for least in (0, most):
        for key, (lo, hi) in BEVERLOO_RANGE.items():
            v = ds[key].values[ok & (n_flowing >= least)]
            v = v[np.isfinite(v)]
            q = np.quantile(v, [0.0, 0.05, 0.5, 0.95, 1.0]) if len(v) else [math.nan] * 5
            rows.append(dict(measure=key, n_flowing=least, paper_low=lo, paper_high=hi,
                             n=int(len(v)), min=float(q[0]), p05=float(q[1]),
                             median=float(q[2]), p95=float(q[3]), max=float(q[4])))
    return rows


def markdown(rows) -> str:
    out = ["| figure | measure | rpm | parameter | paper | demwarp S (95 %) | difference | "
           "paper outside the interval |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rpm = "" if r["rpm"] is None else f"{r['rpm']:g}"
        got = "not measured" if math.isnan(r["S"]) else f"{r['S']:.3f} +- {r['conf']:.3f}"
        diff = "" if math.isnan(r["diff"]) else f"{r['diff']:+.3f}"
        flag = "" if r["outside"] is None else ("yes" if r["outside"] else "no")
        out.append(f"| {r['figure']} | {r['measure']} | {rpm} | {r['term']} | {r['paper']:g} "
                   f"| {got} | {diff} | {flag} |")
    return "\n".join(out)


def fig12_markdown(rows) -> str:
    out = ["| mu_s | mu_r | paper (deg) | equal-area triangle (deg) | flank fit (deg) |",
           "|---|---|---|---|---|"]
    for r in rows:
        paper = "" if r["paper"] is None else f"{r['paper']:g}"
        out.append(f"| {r['mu_s']:g} | {r['mu_r']:g} | {paper} | "
                   f"{r['angle_of_repose_deg']:.1f} | {r['angle_of_repose_flank_deg']:.1f} |")
    return "\n".join(out)


def beverloo_markdown(rows) -> str:
    out = ["| Beverloo c | fits through | paper's range | samples | demwarp range | 5-95 % "
           "| median |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        through = "all fits" if r["n_flowing"] == 0 else f"{r['n_flowing']} orifices"
        out.append(f"| {r['measure']} | {through} | {r['paper_low']:.2f}-{r['paper_high']:.2f} "
                   f"| {r['n']} "
                   f"| {r['min']:.2f}-{r['max']:.2f} | {r['p05']:.2f}-{r['p95']:.2f} "
                   f"| {r['median']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir")
    p.add_argument("--heap-results", default=None, metavar="RESULTS.nc",
                   help="also the Fig. 12 angles from the heap study's results.nc")
    p.add_argument("--flow-results", default=None, metavar="RESULTS.nc",
                   help="also Beverloo's c over the flow study's results.nc (or the CSV "
                        "of --write-beverloo)")
    p.add_argument("--write-beverloo", default=None, metavar="CSV",
                   help="write the per-sample Beverloo fits of --flow-results to CSV")
    a = p.parse_args(argv)
    try:
        rows = compare(a.dir)
        fig12 = fig12_table(a.heap_results) if a.heap_results else None
        bev = beverloo_table(a.flow_results) if a.flow_results else None
        if a.write_beverloo and not a.flow_results:
            raise ValueError("--write-beverloo needs --flow-results")
        if a.write_beverloo:
            write_beverloo_csv(a.flow_results, a.write_beverloo)
    except (ValueError, OSError, KeyError) as e:
        print(f"compare.py: {e}", file=sys.stderr)
        return 2
    print(markdown(rows))
    if fig12 is not None:
        print()
        print(fig12_markdown(fig12))
    if bev is not None:
        print()
        print(beverloo_markdown(bev))
    return 0


if __name__ == "__main__":
    sys.exit(main())
