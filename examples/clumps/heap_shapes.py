"""Jenkins 2024 Fig. 12 with clumps: the GranuHeap angle of elongated particles without
rolling friction, against spheres with rolling friction.

    python examples/clumps/heap_shapes.py --preset small --device cuda --out DIR
    python examples/clumps/heap_shapes.py --summary DIR

Cases (mu_s 1.0, e 0.5, CED 2e4 J/m^3, the conditions of the paper's Fig. 12; seeds 0
and 1): clumps of aspect ratio 1 (spheres), 2, 3 and 4 at mu_r = 0, and spheres at mu_r
0.05-0.7.  Each case is one batch (its seeds as worlds), added to DIR/results.json
(rewritten whole, through a temporary file) when it finishes, so a rerun (on this
machine or another, with DIR carried over) skips the finished cases.  ``--summary`` prints the table and the mu_r at which spheres stand as
steep as aspect ratio 4 (linear interpolation of the seed means).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

BASE = dict(mu_s=1.0, restitution=0.5, ced=2.0e4)
ASPECT_RATIOS = (1.0, 2.0, 3.0, 4.0)
ROLLING = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7)
SEEDS = (0, 1)


def cases() -> dict:
    out = {f"ar{ar:g}": dict(BASE, mu_r=0.0, aspect_ratio=ar) for ar in ASPECT_RATIOS}
    out.update({f"mur{m:g}": dict(BASE, mu_r=m) for m in ROLLING})
    return out


def run(preset: str, device, out: Path, only=None):
    from twins import heap

    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    done = json.loads(path.read_text()) if path.exists() else {}
    for name, params in cases().items():
        if name in done or (only and name not in only):
            continue
        t0 = time.perf_counter()
        recs = heap.run_heap_batch([params] * len(SEEDS), preset, list(SEEDS), device=device)
        row = {"case": name, "parameters": params, "preset": preset,
               "angles_deg": [r["angle_of_repose_deg"] for r in recs],
               "status": [r["status"] for r in recs], "n_particles": recs[0]["n_particles"],
               "dt_s": recs[0]["dt_s"], "device": str(recs[0]["device"]),
               "wall_s": round(time.perf_counter() - t0, 1)}
        done[name] = row
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(done, indent=1))
        tmp.replace(path)
        print(f"{name}: {np.round(row['angles_deg'], 2).tolist()} deg "
              f"({row['wall_s']} s)", flush=True)


def summary(out: Path) -> str:
    path = out / "results.json"
    rows = json.loads(path.read_text()) if path.exists() else {}
    lines = ["| case | mu_r | aspect ratio | angle (seeds) | mean | wall s |",
             "|---|---|---|---|---|---|"]
    for name in cases():
        if name not in rows:
            continue
        r = rows[name]
        p = r["parameters"]
        a = np.array(r["angles_deg"], float)
        lines.append(f"| {name} | {p['mu_r']:g} | {p.get('aspect_ratio', 1.0):g} | "
                     f"{', '.join(f'{v:.1f}' for v in a)} | {a.mean():.1f} | {r['wall_s']} |")
    if "ar4" in rows and all(f"mur{m:g}" in rows for m in ROLLING):
        target = float(np.mean(rows["ar4"]["angles_deg"]))
        mu = np.array((0.0,) + ROLLING)
        ang = np.array([np.mean(rows["ar1"]["angles_deg"])]
                       + [np.mean(rows[f"mur{m:g}"]["angles_deg"]) for m in ROLLING])
        order = np.argsort(ang)
        if ang.min() <= target <= ang.max():
            match = float(np.interp(target, ang[order], mu[order]))
            lines.append(f"\nSpheres stand as steep as aspect ratio 4 ({target:.1f} deg) "
                         f"at mu_r = {match:.2f} (the paper: 0.7).")
        else:
            lines.append(f"\nAspect ratio 4 ({target:.1f} deg) lies outside the spheres' "
                         f"range {ang.min():.1f}-{ang.max():.1f} deg.")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--device", default=None)
    p.add_argument("--out", type=Path)
    p.add_argument("--only", nargs="*", help="run only these cases")
    p.add_argument("--summary", type=Path, metavar="DIR")
    a = p.parse_args(argv)
    if a.summary:
        print(summary(a.summary))
        return 0
    if a.out is None:
        p.error("--out DIR is needed to run")
    run(a.preset, a.device, a.out, a.only)
    print(summary(a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
