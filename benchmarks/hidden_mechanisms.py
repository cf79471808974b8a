"""The spec's hidden-effect tests (discrepancy.md section 6) with two instruments, for a GPU.

    python benchmarks/hidden_mechanisms.py --case cohesion_range [--device cuda] [--out DIR] [--suggest] [--follow] [--instruments heap]
    python benchmarks/hidden_mechanisms.py --summary --out DIR

"Measured" data come from the twins themselves with one hidden extension switched on
(GranuHeap at the ``micro`` preset, lift speeds 40 and 80 mm/s, and GranuDrum at
``tiny-long``, 10, 25 and 40 rpm, every drum measure: dynamic angle, cohesive index, bed
angle and wall coverage; mean of 3 seeds plus the noise of
``studies.discrepancy.NOISE``); the workflow then calibrates the base model (mu_r free),
ranks the eight candidates and refits, holding out lift 80 mm/s and 40 rpm.  The test
suite runs the heap-only version on the CPU (tests/test_discrepancy.py); heap data alone
leave the wall and cohesion mechanisms nearly collinear with mu_r, and the drum's speed
dependence is what should separate them.  Each case is one process (run them side by
side on one GPU); ``--summary`` tabulates: misfit detected, mechanism ranked first,
held-out error before and after.  Measured on an H200 with the drum at ``tiny`` (6
images; benchmarks/RESULTS.md): its seed spread hid the mechanisms and only the
cohesion-range case was detected; ``tiny-long`` (24 images) lowers that spread to
0.7-1.6 deg, and with it (H100) rolling damping is detected but tied with air drag, while
cohesion range gets no strong evidence and wall friction 0.4 goes undetected.  With the
heap at ``small`` (H200, 2026-12-24): no mechanism named and no claim on the nulls; four
leave no significant misfit (mu_r absorbs them, 0.07-0.38 against the true 0.15), and
cohesion range and the size distribution's width are detected but taken for the width
and for shape.  ``--follow`` then measures the first suggested condition (the same truth,
noise seed 5) and diagnoses again; the summary's last column is that outcome.  With heap
data alone (``--instruments heap``, ``micro``, one CPU core, 19 min, 2026-12-24) the
cohesion-range case was first taken for wall friction (at its bound, "not the whole
story", cohesion range named as not excluded), and after the suggested 10 mm/s was
added, cohesion range was named and the fit was good (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from studies import discrepancy

CASES = {
    # name: (hidden extension, fixed ced, the mechanism the workflow should name)
    "cohesion_range": ({"cohesion_range": 0.03}, 5000.0, "cohesion range"),
    "rolling_damping": ({"rolling_damping": 0.5}, 0.0, "EPSD rolling damping"),
    "wall_friction": ({"wall_friction": 0.4}, 0.0, "wall friction"),
    "wall_ced": ({"wall_ced": 1.5e4}, 0.0, "wall cohesion"),
    "psd_width": ({"psd_width": 1.8}, 0.0, "size distribution width"),
    "air_drag": ({"air_drag": 40.0}, 0.0, "air drag"),
    "shape": ({"aspect_ratio": 2.0}, 0.0, "particle shape (aspect ratio)"),
    "null": ({}, 0.0, None),
    "null_cohesive": ({}, 5000.0, None),
}
PRESETS = {"heap": "micro", "drum": "tiny-long"}
HOLDOUT = {"heap": "lift_mm_s=80", "drum": "rpm=40"}
INSTRUMENTS = ("heap", "drum")


def template(instruments=INSTRUMENTS):
    """The observations of ``instruments``: the heap at 40 and 80 mm/s, the drum at 10, 25
    and 40 rpm."""
    parts = {"heap": discrepancy.heap_template,
             "drum": lambda: discrepancy.instrument_template("drum", (10.0, 25.0, 40.0))}
    out = parts[instruments[0]]()
    for name in instruments[1:]:
        out = out + parts[name]()
    return out


def _holdout(m):
    """The held-out conditions of the instruments ``m`` observes."""
    return discrepancy.parse_holdout(m, [HOLDOUT[i] for i in INSTRUMENTS
                                         if i in set(m.instrument.tolist())])


def _outcome(res: dict) -> dict:
    """What a diagnosis named, with the evidence and the held-out errors."""
    return {"chosen": res["chosen"],
            "ranked_first": res["candidates"][0]["name"] if res["candidates"] else None,
            "p_value_base": res["p_value_base"],
            "chi2_per_dof_base": res["chi2_per_dof_base"],
            "chi2_per_dof_extended": res.get("chi2_per_dof_extended"),
            "heldout_error_base": res["heldout_error_base"],
            "heldout_error_extended": res.get("heldout_error_extended"),
            "candidates": [{k: c.get(k) for k in ("name", "delta_bic", "explained_share",
                                                   "ambiguous_with", "detectable_beyond")}
                           for c in res["candidates"]],
            "verdict": res["verdict"], "rejected": res["rejected"],
            "effective": discrepancy.effective_notes(res["effective"],
                                                     res["base"]["parameters"])}


def run_case(name: str, device, out: Path, suggest: bool = False, presets=None,
             follow: bool = False, instruments=INSTRUMENTS) -> dict:
    """One case: its truth, the diagnosis (and with ``suggest`` the ranked extra
    measurements); with ``follow`` the first suggestion is then "measured" too (the same
    truth at its condition, noise seed 5) and the diagnosis rerun on both."""
    hidden, ced, expect = CASES[name]
    presets = dict(PRESETS, **(presets or {}))
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=ced)
    truth = dict(fixed, mu_r=0.15, **hidden)
    cache = out / "cache"
    t0 = time.perf_counter()
    m = discrepancy.synthetic_measured(truth, preset=presets, template=template(instruments),
                                       cache=cache / f"truth-{name}", device=device)
    fwd = discrepancy.TwinForward(m, presets, fixed=fixed, cache=cache / name, device=device)
    held = _holdout(m)
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2)
    if suggest or follow:
        res["suggestions"] = discrepancy.suggest_measurements(m, fwd, res)
    discrepancy.write_report(m, res, out / name)
    row = {"case": name, "presets": presets, "hidden": hidden, "expected": expect,
           **_outcome(res),
           "suggestion": res["suggestions"]["verdict"] if suggest or follow else None,
           "simulated": fwd.n_simulated,     # by this process's diagnosis; the rest cached
           "pairs_in_cache": _pairs(cache / name)}
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    (out / f"{name}.json").write_text(json.dumps(row, indent=1, default=str))
    if follow:   # the row above is kept if this is cut short (a GPU call's time limit)
        row["followed"] = _follow(name, truth, m, fwd, res, presets, cache, out, device)
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        (out / f"{name}.json").write_text(json.dumps(row, indent=1, default=str))
    return row


def _pairs(folder: Path) -> int:
    """(set, seed) pairs simulated into a case's cache so far, in every run of it."""
    f = folder / "simulations.jsonl"
    return len(f.read_text().splitlines()) if f.exists() else 0


def _follow(name, truth, m, fwd, res, presets, cache, out, device) -> dict:
    """The first suggested measurement of ``res`` added to the data and the case
    diagnosed again (its report in ``out/NAME-followed``)."""
    options = [o for o in res["suggestions"]["options"] if o["measurable"]]
    if not options:
        return {"measurement": None}
    first = options[0]
    extra = discrepancy.synthetic_measured(
        truth, preset=presets, noise_seed=5, device=device,
        template=discrepancy.instrument_template(first["instrument"], [first["value"]],
                                                 first["measures"]),
        cache=cache / f"truth-{name}-followed")
    both = m + extra
    res2 = discrepancy.diagnose(both, fwd.for_observations(both), free=["mu_r"],
                                holdout=_holdout(both), n_rep=3,
                                n_probe=2)
    discrepancy.write_report(both, res2, out / f"{name}-followed")
    return {"measurement": first["label"], **_outcome(res2)}


def _named(expected, r: dict) -> bool:
    """Whether a diagnosis got the case right: no claim on a null; else the hidden
    mechanism first, the misfit detected and the held-out error lowered."""
    if expected is None:
        return r["chosen"] is None
    return (r["ranked_first"] == expected and r["p_value_base"] < 0.01
            and (r["heldout_error_extended"] or 1e9) < r["heldout_error_base"])


def summary(out: Path) -> str:
    lines = ["| hidden | expected | ranked first | chosen | p base | chi2/dof base -> ext | "
             "held-out base -> ext | ok | the truth; strong evidence beyond | with the first "
             "suggestion: measured, first, chosen, ok |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name in CASES:
        f = out / f"{name}.json"
        if not f.exists():
            lines.append(f"| {name} | not run | | | | | | | | |")
            continue
        r = json.loads(f.read_text())
        ext = r["chi2_per_dof_extended"]
        hx = r["heldout_error_extended"]
        then = r.get("followed")
        truth = next((c for c in r["candidates"] if c["name"] == r["expected"]), None)
        edge = "" if truth is None else "{}; {}".format(
            ", ".join(f"{v:g}" for v in r["hidden"].values()),
            "not recorded" if "detectable_beyond" not in truth else "out of range"
            if truth["detectable_beyond"] is None else f"{truth['detectable_beyond']:.3g}")
        after = "" if not then or then["measurement"] is None else (
            f"{then['measurement']}, {then['ranked_first']}, {then['chosen']}, "
            f"{'yes' if _named(r['expected'], then) else 'NO'}")
        lines.append(
            f"| {name} | {r['expected']} | {r['ranked_first']} | {r['chosen']} | "
            f"{r['p_value_base']:.2g} | {r['chi2_per_dof_base']:.2f} -> "
            f"{'-' if ext is None else f'{ext:.2f}'} | {r['heldout_error_base']:.2f} -> "
            f"{'-' if hx is None else f'{hx:.2f}'} | "
            f"{'yes' if _named(r['expected'], r) else 'NO'} | {edge} | {after} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", choices=sorted(CASES))
    p.add_argument("--device", default=None)
    p.add_argument("--out", default="runs/hidden")
    p.add_argument("--summary", action="store_true")
    p.add_argument("--preset", default="",
                   help="INSTRUMENT=PRESET,... replacing the defaults heap=micro,drum=tiny-long")
    p.add_argument("--suggest", action="store_true",
                   help="also rank the measurements that would separate the top models")
    p.add_argument("--follow", action="store_true",
                   help="then measure the first suggestion too and diagnose again")
    p.add_argument("--instruments", default=",".join(INSTRUMENTS),
                   help="the instruments observed, of heap,drum (default both)")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.case:
        presets = dict(item.split("=", 1) for item in a.preset.split(",") if item)
        instruments = tuple(i for i in a.instruments.split(",") if i)
        if not instruments or set(instruments) - set(INSTRUMENTS):
            p.error(f"--instruments {a.instruments!r}: choose from {','.join(INSTRUMENTS)}")
        r = run_case(a.case, a.device, out, suggest=a.suggest, presets=presets,
                     follow=a.follow, instruments=instruments)
        print(json.dumps({k: r[k] for k in ("case", "ranked_first", "chosen", "wall_s")}))
    print(summary(out))


if __name__ == "__main__":
    main()
