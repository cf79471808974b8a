"""Figures and a Markdown report beside a study's results.

* first-order RS-HDMR indices with 95% intervals, per bulk measure and parameter (the
  reference study's Fig. 7), and the same by drum speed where the study has ``rpm``
  (or orifice), also drawn against it (the reference's Fig. 8 and 9);
* response curves: each measure against each parameter, the others held at their middle
  level, for grid designs; for space-filling designs every sample as a scatter (no
  curve: nothing else is held fixed); axes with units;
* Beverloo fits with their data points (GranuFlow studies).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from .sensitivity import measure_dims  # noqa: E402


def _inputs(ds: xr.Dataset) -> list[str]:
    return [c for c in ds.coords if c not in ds.dims and ds[c].dims == ("sample",)
            and c != "seed"]


def measures_of(ds: xr.Dataset) -> list[str]:
    """Data variables that are bulk measures (numeric, along ``sample``; not a flag such
    as the drum's ``steady``)."""
    skip = {"status", "message", "n_particles"}
    return [v for v in ds.data_vars if v not in skip and "sample" in ds[v].dims
            and np.issubdtype(ds[v].dtype, np.number) and "flag_values" not in ds[v].attrs]


def index_bars(sens: xr.Dataset, path: Path, extra: str | None = None) -> Path:
    """Bar chart of first-order indices S with 95% intervals, one group per measure."""
    terms = [t for t in sens["term"].values.tolist() if "/" not in t]
    measures = sens["measure"].values.tolist()
    slices = [None] if extra is None else sens[extra].values.tolist()
    fig, axes = plt.subplots(len(slices), 1, figsize=(max(6, 1.6 * len(measures)), 3.2 * len(slices)),
                             squeeze=False)
    width = 0.8 / len(terms)
    for ax, val in zip(axes[:, 0], slices):
        sub = sens if val is None else sens.sel({extra: val})
        for k, term in enumerate(terms):
            s = sub["S"].sel(term=term).values
            c = sub["S_conf"].sel(term=term).values
            ax.bar(np.arange(len(measures)) + k * width, s, width, yerr=c, capsize=2, label=term)
        ax.set_xticks(np.arange(len(measures)) + 0.4 - width / 2)
        ax.set_xticklabels(measures, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel("first-order index S")
        ax.set_ylim(bottom=min(0.0, float(np.nanmin(sub["S"].values)) - 0.05))
        if val is not None:
            ax.set_title(f"{extra} = {val:g}")
        ax.legend(fontsize=7, ncol=len(terms))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def indices_against(sens: xr.Dataset, extra: str, path: Path) -> Path | None:
    """First-order indices with 95% intervals against an operating condition (the drum's
    speed: the reference's Fig. 8 and 9), one panel per measure that varies along it;
    None if no measure does or the condition has a single value."""
    values = np.asarray(sens[extra].values, dtype=float)
    measures = [m for m in sens["measure"].values.tolist() if extra in measure_dims(sens, m)]
    if len(values) < 2 or not measures:
        return None
    terms = [t for t in sens["term"].values.tolist() if "/" not in t]
    ncol = min(3, len(measures))
    nrow = -(-len(measures) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    for ax, m in zip(axes.ravel(), measures):
        for term in terms:
            sub = sens.sel(measure=m, term=term)
            ax.errorbar(values, sub["S"].values, yerr=sub["S_conf"].values, marker="o",
                        capsize=2, label=term)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel(extra)
        ax.set_ylabel("first-order index S")
    for ax in axes.ravel()[len(measures):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _label(ds: xr.Dataset, name: str) -> str:
    """An axis label: the variable's long name (or name) and its units."""
    attrs = ds[name].attrs
    unit = attrs.get("units", "")
    text = attrs.get("long_name", name)
    return f"{text} [{unit}]" if unit and unit != "1" else text


def is_grid(ds: xr.Dataset) -> bool:
    """Whether the samples lie on a full grid of the inputs (a full factorial), so that
    a response curve can hold the other inputs fixed."""
    names = _inputs(ds)
    if ds.attrs.get("design") not in (None, "full_factorial") or not names:
        return False
    rows = {tuple(float(ds[n].values[i]) for n in names) for i in range(ds.sizes["sample"])}
    return len(rows) == int(np.prod([len(np.unique(ds[n].values)) for n in names]))


def response_curves(ds: xr.Dataset, measure: str, path: Path) -> Path:
    """The measure against each input.  On a grid (a full factorial): a curve with the
    other inputs at their middle levels.  Otherwise (a space-filling or response-surface
    design holds nothing fixed): the samples as a scatter, no curve."""
    names = _inputs(ds)
    grid = is_grid(ds)
    ok = ds["status"] == "ok" if "status" in ds else xr.ones_like(ds["sample"], bool)
    y = ds[measure].where(ok)
    other = [d for d in y.dims if d != "sample"]
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.0), squeeze=False)
    for ax, name in zip(axes[0], names):
        x = ds[name].values
        levels = np.unique(x)
        series = [y.isel({d: i for d, i in zip(other, idx)})
                  for idx in np.ndindex(*[y.sizes[d] for d in other])] if other else [y]
        labels = ([", ".join(f"{d}={ds[d].values[i]:g}" for d, i in zip(other, idx))
                   for idx in np.ndindex(*[y.sizes[d] for d in other])] if other else [None])
        for ys, lab in zip(series, labels):
            v = ys.values
            if grid:
                mask = np.ones(len(x), bool)
                for o in names:
                    if o != name:
                        lv = np.unique(ds[o].values)
                        mask &= ds[o].values == lv[len(lv) // 2]
                at = [v[mask & (x == lv)] for lv in levels]
                # NaN where no sample at this level has a value (e.g. no Beverloo fit)
                mean = np.array([np.nanmean(a) if np.isfinite(a).any() else np.nan for a in at])
                ax.plot(levels, mean, "o-", ms=3, label=lab)
            else:
                ax.scatter(x, v, s=4, alpha=0.5, label=lab)
        ax.set_xlabel(_label(ds, name), fontsize=8)
        ax.set_ylabel(_label(ds, measure), fontsize=8)
        if other and len(series) <= 8:
            ax.legend(fontsize=6)
    fig.suptitle("others at their middle levels" if grid else
                 "every sample (the design fixes no other input)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def beverloo_figure(ds: xr.Dataset, path: Path, max_samples: int = 6) -> Path | None:
    """Mass flow rate against orifice with the fitted Granutools Beverloo curve."""
    if "mass_flow_g_s" not in ds or "orifice_mm" not in ds.dims or "beverloo_C" not in ds:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.6))
    D = ds["orifice_mm"].values
    good = np.flatnonzero(np.isfinite(ds["beverloo_C"].values))[:max_samples]
    for i in good:
        w = ds["mass_flow_g_s"].isel(sample=i).values
        C = float(ds["beverloo_C"].isel(sample=i))
        dmin = float(ds["beverloo_Dmin_mm"].isel(sample=i))
        line = ax.plot(D, w, "o", ms=4)[0]
        dd = np.linspace(max(dmin, 0), D.max(), 100)
        ax.plot(dd, C * np.sqrt(9.81) * (np.clip(dd - dmin, 0, None) * 1e-3) ** 2.5 * 1e3, "-",
                color=line.get_color(), lw=1, label=f"sample {int(ds['sample'][i])}: C={C:.0f}")
    ax.set_xlabel("orifice D [mm]")
    ax.set_ylabel("mass flow rate [g/s]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(run_dir) -> Path:
    """Figures and ``report.md`` for the run folder (needs results.nc; uses
    sensitivity.nc where present)."""
    run = Path(run_dir)
    res_path = run / "results.nc"
    if not res_path.exists():
        raise ValueError(f"{res_path} not found: run the study first")
    ds = xr.open_dataset(res_path).load()
    sens_path = run / "sensitivity.nc"
    sens = xr.open_dataset(sens_path).load() if sens_path.exists() else None
    fig_dir = run / "figures"
    fig_dir.mkdir(exist_ok=True)
    a = ds.attrs
    status = ds["status"].values.astype(str)
    counts = [f"{int((status == k).sum())} {k}" for k in ["ok"] + sorted(set(status) - {"ok"})]
    lines = [f"# Study {a.get('study')}: {a.get('twin')} twin, preset {a.get('preset')}", "",
             f"- samples: {ds.sizes['sample']} ({', '.join(counts)})",
             f"- design: {a.get('design')}, inputs: {', '.join(_inputs(ds))}",
             f"- device: {a.get('device')}, Warp {a.get('warp_version')}, demwarp "
             f"{a.get('demwarp_version')} ({a.get('git_commit', '')[:10]}), {a.get('date')}",
             f"- simulation wall time {float(a.get('wall_time_s', 0)):.1f} s", ""]
    if sens is not None:
        extra = next((d for d in sens["S"].dims if d not in ("measure", "term")), None)
        p = index_bars(sens, fig_dir / "first_order_indices.png", None if extra is None else extra)
        lines += ["## First-order sensitivity indices (RS-HDMR, 95% intervals)", "",
                  f"![indices](figures/{p.name})", ""]
        against = None if extra is None else indices_against(
            sens, extra, fig_dir / f"indices_against_{extra}.png")
        if against is not None:
            lines += [f"![indices against {extra}](figures/{against.name})", ""]
        lines += _index_table(sens, extra)
    else:
        lines += ["(no sensitivity.nc: run `demwarp study analyze` for the indices)", ""]
    lines += ["## Response curves" if is_grid(ds) else "## Samples against each input", ""]
    constant = []
    for m in measures_of(ds):
        if ds[m].dims == ("sample",) or m in ("mass_flow_g_s", "dynamic_angle_deg"):
            if not float(ds[m].std()) > 0:  # the same in every sample: nothing to show
                constant.append(m)
                continue
            p = response_curves(ds, m, fig_dir / f"response_{m}.png")
            lines += [f"![{m}](figures/{p.name})", ""]
    if constant:
        lines += [f"The same in every sample, not drawn: {', '.join(constant)}.", ""]
    bev = beverloo_figure(ds, fig_dir / "beverloo.png")
    if bev is not None:
        lines += ["## Beverloo fits", "", f"![beverloo](figures/{bev.name})", ""]
    path = run / "report.md"
    path.write_text("\n".join(lines))
    return path


def _index_table(sens: xr.Dataset, extra: str | None) -> list[str]:
    terms = [t for t in sens["term"].values.tolist() if "/" not in t]
    rows = ["| measure" + (f" | {extra}" if extra else "") + " | " + " | ".join(terms) + " |",
            "|---" * (len(terms) + 1 + (1 if extra else 0)) + "|"]
    for m in sens["measure"].values.tolist():
        for val in ([None] if extra is None else sens[extra].values.tolist()):
            sub = sens.sel(measure=m) if val is None else sens.sel({"measure": m, extra: val})
            cells = [f"{float(sub['S'].sel(term=t)):.3f} ± {float(sub['S_conf'].sel(term=t)):.3f}"
                     for t in terms]
            rows.append(f"| {m}" + (f" | {val:g}" if extra else "") + " | " + " | ".join(cells) + " |")
    return rows + [""]
