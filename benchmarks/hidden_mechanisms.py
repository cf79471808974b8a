"""The spec's hidden-effect tests (discrepancy.md section 6) with two instruments, for a GPU.

    python benchmarks/hidden_mechanisms.py --case cohesion_range [--device cuda] [--out DIR] [--suggest]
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
cohesion range gets no strong evidence and wall friction 0.4 goes undetected.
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


def template():
    return discrepancy.heap_template() + discrepancy.instrument_template("drum", (10.0, 25.0, 40.0))


def run_case(name: str, device, out: Path, suggest: bool = False, presets=None) -> dict:
    hidden, ced, expect = CASES[name]
    presets = dict(PRESETS, **(presets or {}))
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=ced)
    cache = out / "cache"
    t0 = time.perf_counter()
    m = discrepancy.synthetic_measured(dict(fixed, mu_r=0.15, **hidden), preset=presets,
                             template=template(), cache=cache / f"truth-{name}", device=device)
    fwd = discrepancy.TwinForward(m, presets, fixed=fixed, cache=cache / name, device=device)
    held = discrepancy.parse_holdout(m, ["lift_mm_s=80", "rpm=40"])
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2)
    if suggest:
        res["suggestions"] = discrepancy.suggest_measurements(m, fwd, res)
    discrepancy.write_report(m, res, out / name)
    first = res["candidates"][0]["name"] if res["candidates"] else None
    row = {"case": name, "presets": presets, "hidden": hidden, "expected": expect,
           "chosen": res["chosen"],
           "ranked_first": first, "p_value_base": res["p_value_base"],
           "chi2_per_dof_base": res["chi2_per_dof_base"],
           "chi2_per_dof_extended": res.get("chi2_per_dof_extended"),
           "heldout_error_base": res["heldout_error_base"],
           "heldout_error_extended": res.get("heldout_error_extended"),
           "candidates": [{k: c.get(k) for k in ("name", "delta_bic", "explained_share",
                                                  "ambiguous_with")}
                          for c in res["candidates"]],
           "verdict": res["verdict"], "rejected": res["rejected"],
           "effective": discrepancy.effective_notes(res["effective"], res["base"]["parameters"]),
           "suggestion": res["suggestions"]["verdict"] if suggest else None,
           "simulated": fwd.n_simulated,
           "wall_s": round(time.perf_counter() - t0, 1)}
    (out / f"{name}.json").write_text(json.dumps(row, indent=1, default=str))
    return row


def summary(out: Path) -> str:
    lines = ["| hidden | expected | ranked first | chosen | p base | chi2/dof base -> ext | "
             "held-out base -> ext | ok |", "|---|---|---|---|---|---|---|---|"]
    for name in CASES:
        f = out / f"{name}.json"
        if not f.exists():
            lines.append(f"| {name} | not run | | | | | | |")
            continue
        r = json.loads(f.read_text())
        ok = (r["chosen"] is None) if r["expected"] is None else (
            r["ranked_first"] == r["expected"] and r["p_value_base"] < 0.01
            and (r["heldout_error_extended"] or 1e9) < r["heldout_error_base"])
        ext = r["chi2_per_dof_extended"]
        hx = r["heldout_error_extended"]
        lines.append(
            f"| {name} | {r['expected']} | {r['ranked_first']} | {r['chosen']} | "
            f"{r['p_value_base']:.2g} | {r['chi2_per_dof_base']:.2f} -> "
            f"{'-' if ext is None else f'{ext:.2f}'} | {r['heldout_error_base']:.2f} -> "
            f"{'-' if hx is None else f'{hx:.2f}'} | {'yes' if ok else 'NO'} |")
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
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.case:
        presets = dict(item.split("=", 1) for item in a.preset.split(",") if item)
        r = run_case(a.case, a.device, out, suggest=a.suggest, presets=presets)
        print(json.dumps({k: r[k] for k in ("case", "ranked_first", "chosen", "wall_s")}))
    print(summary(out))


if __name__ == "__main__":
    main()
