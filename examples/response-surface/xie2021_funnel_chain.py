"""The whole Xie et al. 2021 calibration chain on demwarp's funnel twin, one step a job:
Plackett-Burman screen of the seed's nine factors, steepest-ascent (or descent) path of
the significant contact factors towards the lab angle, Box-Behnken design around the
path's best step, quadratic fit with ANOVA, reduction, optimisation to 32.05 deg and five
confirmation runs.

    python examples/response-surface/xie2021_funnel_chain.py --preset paper --device cuda \\
        --out runs/xie-funnel [--seeds 2] [--until screen|path|box-behnken|confirm]
    python examples/response-surface/xie2021_funnel_chain.py --preset small --workers 2 \\
        --out runs/xie-funnel-small

Each step writes ``OUT/<step>.json`` (its design, records and analysis); a step whose
JSON exists is read back, not run again, so an interrupted chain resumes where it stopped
(a copied folder resumes on another machine).  ``OUT/summary.md`` is the chain's report.
Needs numpy, scipy, statsmodels, pyDOE3 and Warp (no xarray or netCDF), so it runs on a
GPU machine that has only those.

The factor map (Xie's letters, its Table 2 with the high levels of C-H completed
symmetrically about the printed centre, as ``funnel-plackett-burman.toml`` explains):
A poisson, B shear_modulus (Xie's 50-150 MPa at ``paper``; 0.5-1.5 x the preset's at the
soft presets, whose step would not allow 150 MPa), C restitution, D mu_s, E mu_r,
F wall_restitution, G wall_mu_s, H wall_mu_r, I surface_energy (particle-particle JKR),
and two blank columns.  As in Xie 2021, the path moves the particle-particle factors
D, E and I only, holding the others at the screen's centre; what the screen finds is
reported beside that choice.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from studies import response_surface as rs  # noqa: E402
from twins import common, funnel  # noqa: E402

TARGET_DEG = 32.05
"""Xie 2021's measured angle of repose of the organic fertiliser."""
XIE_OPTIMUM = {"mu_r": 0.056, "mu_s": 0.355, "surface_energy": 0.011}
"""Xie 2021's calibrated values (its section 3.4)."""
PATH_FACTORS = ("mu_r", "mu_s", "surface_energy")
STEPS = ("screen", "path", "box-behnken", "confirm")


def screen_factors(preset) -> dict:
    """Xie's Table 2 (completed) as name -> (low, high)."""
    p = funnel.get_preset(preset)
    g = p.youngs / (2.0 * (1.0 + p.poisson))
    shear = (5.0e7, 1.5e8) if preset == "paper" else (0.5 * g, 1.5 * g)
    return {"poisson": (0.2, 0.4), "shear_modulus": shear, "restitution": (0.35, 0.75),
            "mu_s": (0.2, 1.0), "mu_r": (0.0, 0.25), "wall_restitution": (0.4, 0.8),
            "wall_mu_s": (0.3, 0.6), "wall_mu_r": (0.0, 0.25),
            "surface_energy": (0.0, 0.04)}


def run_chunk(sets, seeds, preset, device) -> list[dict]:
    """The funnel's records of the parameter sets, one world each, in one batch; the
    particle arrays of each record are dropped."""
    recs = funnel.run_funnel_batch(sets, preset, seeds, device=device,
                                   progress=lambda m: print("   ", m, flush=True))
    return [{k: v for k, v in rec.items() if k != "final"} for rec in recs]


WORKERS = 1
"""Processes a step's worlds are split over (``--workers``; on a CPU, Warp runs each
launch on one core)."""


def run_sets(sets, seeds, preset, device) -> list[dict]:
    """The records of the parameter sets: one batch, or WORKERS batches side by side."""
    if WORKERS <= 1 or len(sets) < 2:
        return run_chunk(sets, seeds, preset, device)
    parts = [c for c in np.array_split(np.arange(len(sets)), WORKERS) if len(c)]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(len(parts), mp_context=context) as pool:
        jobs = [pool.submit(run_chunk, [sets[i] for i in c], [seeds[i] for i in c], preset,
                            device) for c in parts]
        return [rec for job in jobs for rec in job.result()]


def replicate(rows, n_seeds, first_seed=0):
    """Each design row n_seeds times, each world with a seed of its own."""
    sets, seeds, index = [], [], []
    for i, row in enumerate(rows):
        for s in range(n_seeds):
            sets.append(dict(row))
            seeds.append(first_seed + i * n_seeds + s)
            index.append(i)
    return sets, seeds, index


def responses(recs, response) -> np.ndarray:
    """Each record's angle; NaN where it has none. A tray left empty (every sphere rolled
    off it) has no heap, and its angle counts as 0 deg."""
    def one(r):
        if r["status"] == "empty":
            return 0.0
        v = r.get(response)
        return v if r["status"] == "ok" and v is not None and math.isfinite(v) else np.nan

    return np.array([one(r) for r in recs], float)


def run_means(recs, index, n_rows, response):
    """Each design row's mean response over its usable worlds (NaN where none is)."""
    y = responses(recs, response)
    ok = np.isfinite(y)
    idx = np.asarray(index)
    return np.array([np.nanmean(y[idx == i]) if np.any(ok & (idx == i)) else np.nan
                     for i in range(n_rows)])


def step_screen(a, recs=None):
    """The screen; ``recs``: its records from an earlier run (only analysed again)."""
    design = rs.plackett_burman(screen_factors(a.preset), dummies=2, center=1, seed=1)
    rows = design.runs()
    order = np.arange(len(design.coded)) if design.run_order is None else design.run_order
    sets, seeds, index = replicate(rows, a.seeds)
    if recs is None or [r["seed"] for r in recs] != seeds:
        recs = run_sets(sets, seeds, a.preset, a.device)
    y = run_means(recs, index, len(rows), a.response)
    coded = design.coded[order]
    out = {"design": {"names": design.names, "coded": coded.tolist(),
                      "low": design.low.tolist(), "high": design.high.tolist(),
                      "dummies": design.dummies, "rows": rows},
           "records": recs, "index": index, "means": y.tolist()}
    if np.all(np.isfinite(y)):
        shown = rs.Design(design.kind, design.names, coded, design.low, design.high,
                          dummies=design.dummies)
        out["effects"] = {k: {q: float(v) for q, v in e.items()}
                          for k, e in rs.screening_effects(shown, y).items()}
    return out


def path_rows(a, screen):
    """The path from the screen's centre along its first-order fit, D, E and I moving,
    the others held at the centre; it ascends when the centre lies below the target.
    The path stops before a factor would leave its physical range (below 0)."""
    d = screen["design"]
    names, coded = d["names"], np.array(d["coded"])
    y = np.array(screen["means"], dtype=float)
    ok = np.isfinite(y)
    real = [i for i, n in enumerate(names) if n not in d["dummies"]]
    fit = rs.fit_response(coded[ok][:, real], y[ok], [names[i] for i in real],
                          model="linear", low=np.array(d["low"])[real],
                          high=np.array(d["high"])[real], response=a.response)
    centre = float(y[np.all(coded == 0, axis=1)][0])
    ascend = centre < TARGET_DEG
    b = np.array([fit.coefficients[n] if n in PATH_FACTORS else 0.0 for n in fit.names])
    j = fit.names.index("mu_r")
    direction = (b if ascend else -b) / abs(b[j])
    low, high = fit.low, fit.high
    mid, half = (low + high) / 2, (high - low) / 2
    rows = []
    for k in range(a.path_steps):
        actual = mid + k * a.path_step * direction * half
        if np.any(actual[[fit.names.index(n) for n in PATH_FACTORS]] < 0):
            break
        rows.append({n: float(v) for n, v in zip(fit.names, actual)})
    return rows, fit, ascend, direction


def step_path(a, screen):
    rows, fit, ascend, direction = path_rows(a, screen)
    sets, seeds, index = replicate(rows, a.seeds, first_seed=1000)
    recs = run_sets(sets, seeds, a.preset, a.device)
    y = run_means(recs, index, len(rows), a.response)
    return {"rows": rows, "ascend": ascend, "r2": fit.stats["r2"],
            "direction": dict(zip(fit.names, direction.tolist())),
            "records": recs, "index": index, "means": y.tolist()}


def box_behnken_window(path):
    """The path step nearest the target, and the steps either side of it as the window
    (the two nearest steps where it is at an end of the path)."""
    y = np.array(path["means"], dtype=float)
    k = int(np.nanargmin(np.abs(y - TARGET_DEG)))
    lo, hi = max(0, k - 1), min(len(y) - 1, k + 1)
    if hi - lo < 2:
        lo, hi = (0, min(2, len(y) - 1)) if k == 0 else (max(0, len(y) - 3), len(y) - 1)
    window = {}
    for n in PATH_FACTORS:
        v = sorted((path["rows"][lo][n], path["rows"][hi][n]))
        window[n] = (v[0], v[1])
    return k, window


def step_box_behnken(a, path):
    k, window = box_behnken_window(path)
    held = {n: v for n, v in path["rows"][0].items() if n not in PATH_FACTORS}
    design = rs.box_behnken(window, center=3, seed=1)
    order = design.run_order
    rows = [dict(held, **r) for r in design.runs()]
    sets, seeds, index = replicate(rows, a.seeds, first_seed=2000)
    recs = run_sets(sets, seeds, a.preset, a.device)
    coded = design.coded[order]
    y = responses(recs, a.response)
    ok = np.isfinite(y)
    X, y = coded[np.asarray(index)][ok], y[ok]
    full = rs.fit_response(X, y, design.names, model="quadratic", low=design.low,
                           high=design.high, response=a.response)
    reduced = rs.reduce_model(full, a.alpha)
    best = rs.optimise({a.response: reduced}, {a.response: TARGET_DEG})[0]
    return {"nearest_step": k, "window": window, "held": held, "rows": rows,
            "coded": coded.tolist(), "records": recs, "index": index,
            "usable": int(ok.sum()), "full": full.to_json(), "reduced": reduced.to_json(),
            "optimum": {"actual": best["actual"], "predicted": best["predicted"][a.response],
                        "relative_error_percent":
                            best["relative_error_percent"][a.response]}}


def step_confirm(a, bbd):
    params = dict(bbd["held"], **bbd["optimum"]["actual"])
    seeds = list(range(3000, 3000 + a.confirm))
    recs = run_sets([params] * a.confirm, seeds, a.preset, a.device)
    y = responses(recs, a.response)
    y = y[np.isfinite(y)]
    mean = float(y.mean()) if len(y) else float("nan")
    return {"parameters": params, "seeds": seeds, "records": recs, "values": y.tolist(),
            "mean": mean, "sd": float(y.std(ddof=1)) if len(y) > 1 else float("nan"),
            "relative_error_percent": 100 * abs(mean - TARGET_DEG) / TARGET_DEG}


def _deg(value) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.2f}"


def summary(a, done) -> str:
    lines = [f"# Xie 2021 chain on the funnel twin, preset `{a.preset}`, {a.seeds} seed(s) a "
             f"run, response `{a.response}`", ""]
    for name, res in done.items():
        recs = res["records"]
        wall = max((r["wall_s"] for r in recs), default=0.0)
        bad = [f"{r['status']}" for r in recs if r["status"] != "ok"]
        lines.append(f"## {name}: {len(recs)} worlds on {recs[0]['device'] if recs else '-'}, "
                     f"{wall:.0f} s wall (the batch), not ok: {', '.join(bad) or 'none'}")
        if name == "screen" and "effects" in res:
            lines.append("| factor | effect [deg] | F | p |\n|---|---|---|---|")
            eff = sorted(((k, e) for k, e in res["effects"].items() if "effect" in e),
                         key=lambda ke: -abs(ke[1]["effect"]))
            lines += [f"| {k} | {e['effect']:+.2f} | {e['F']:.3g} | {e['p']:.2g} |"
                      for k, e in eff]
        if name == "screen":
            centre = [m for m, c in zip(res["means"], res["design"]["coded"]) if not any(c)]
            lines.append(f"centre point: {_deg(centre[0])} deg")
        if name == "path":
            lines.append(f"{'ascent' if res['ascend'] else 'descent'}, first-order R^2 "
                         f"{res['r2']:.3f}")
            lines.append("| step | mu_r | mu_s | surface_energy | angle [deg] |\n"
                         "|---|---|---|---|---|")
            lines += [f"| {k} | {r['mu_r']:.4g} | {r['mu_s']:.4g} | {r['surface_energy']:.4g} "
                      f"| {_deg(m)} |" for k, (r, m) in enumerate(zip(res["rows"], res["means"]))]
        if name == "box-behnken":
            f, r = res["full"], res["reduced"]
            lines.append(f"window {res['window']} (around path step {res['nearest_step']}); "
                         f"{res['usable']} usable worlds")
            lines.append(f"full quadratic: F {f['model']['F']:.3g}, p {f['model']['p']:.2g}, "
                         f"R^2 {f['r2']:.3f}, adj {f['adj_r2']:.3f}, pred {f['pred_r2']:.3f}, "
                         f"lack of fit p {f['lack_of_fit']['p']:.2g}")
            lines.append(f"reduced: terms {', '.join(r['terms'])}; R^2 {r['r2']:.3f}, "
                         f"pred {r['pred_r2']:.3f}, adequate precision "
                         f"{r['adeq_precision']:.3g}")
            o = res["optimum"]
            lines.append("optimum: " + ", ".join(f"{k} {v:.4g}" for k, v in o["actual"].items())
                         + f" predicts {o['predicted']:.2f} deg")
        if name == "confirm":
            lines.append(f"{len(res['values'])} confirmations: {res['mean']:.2f} +- "
                         f"{res['sd']:.2f} deg, {res['relative_error_percent']:.2f} % from "
                         f"{TARGET_DEG} deg (Xie: 0.40 %); Xie's optimum "
                         + ", ".join(f"{k} {v}" for k, v in XIE_OPTIMUM.items()))
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = common.OneLineParser(prog="xie2021_funnel_chain.py", description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="tiny", choices=sorted(funnel.PRESETS))
    ap.add_argument("--device", default=None)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=1, help="worlds (seeds) per design run")
    ap.add_argument("--response", default="angle_of_repose_deg",
                    choices=("angle_of_repose_deg", "angle_of_repose_line_deg"))
    ap.add_argument("--path-step", type=float, default=0.4,
                    help="coded units of mu_r per path step")
    ap.add_argument("--path-steps", type=int, default=6)
    ap.add_argument("--alpha", type=float, default=0.05, help="the reduction's level")
    ap.add_argument("--confirm", type=int, default=5)
    ap.add_argument("--until", default="confirm", choices=STEPS)
    ap.add_argument("--workers", type=int, default=1,
                    help="processes to split each step's worlds over (CPU cores)")
    a = ap.parse_args(argv)
    global WORKERS
    WORKERS = a.workers
    if (a.seeds < 1 or a.confirm < 2 or a.path_steps < 3 or not a.path_step > 0
            or a.workers < 1):
        ap.error("--seeds >= 1, --confirm >= 2, --path-steps >= 3, --path-step > 0 and "
                 "--workers >= 1")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = out / "screen.failed.json"
    earlier = json.loads(failed.read_text())["records"] if failed.exists() else None
    runners = {"screen": lambda done: step_screen(a, earlier),
               "path": lambda done: step_path(a, done["screen"]),
               "box-behnken": lambda done: step_box_behnken(a, done["path"]),
               "confirm": lambda done: step_confirm(a, done["box-behnken"])}
    done = {}
    for name in STEPS:
        path = out / f"{name}.json"
        if path.exists():
            done[name] = json.loads(path.read_text())
        else:
            t0 = time.perf_counter()
            print(f"{name} ...", flush=True)
            res = runners[name](done)
            res["seconds"] = time.perf_counter() - t0
            if name == "screen" and "effects" not in res:
                failed.write_text(json.dumps(common.to_jsonable(res)))
                print(f"the screen has runs without a usable {a.response}: see {failed} "
                      f"(its records are analysed again, not rerun, on the next call)",
                      file=sys.stderr)
                return 1
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(common.to_jsonable(res), indent=1))
            tmp.replace(path)
            done[name] = res
        if name == a.until:
            break
    text = summary(a, done)
    (out / "summary.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
