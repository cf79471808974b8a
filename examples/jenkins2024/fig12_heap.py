"""The heap angles of Jenkins et al. (2024), Fig. 12, against demwarp's, by both angle
definitions.

    python examples/jenkins2024/fig12_heap.py [--preset paper] [--device cuda] [--seeds 0 1]
                                              [--out fig12.json]

CoR 0.5 and CED 2e4 J/m^3 throughout (the figure's). The paper's text gives, for
spheres: at mu_s 1.0 the angle rises from 18.8 deg (mu_r 0.01) to 35.9 deg (mu_r 0.2);
at mu_s below 0.3 from 6.5 to 18.8 deg over the same mu_r. Every set runs with every seed
as the worlds of one heap batch. Prints a table (mean over the seeds and the seed range)
of the equal-area triangle's angle (``angle_of_repose_deg``, the twin's measure) and of
the flank line fit (``angle_of_repose_flank_deg``) next to the paper's value, and writes
every record's measures to ``--out`` (JSON) if given.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from compare import FIG12 as PAPER  # (mu_s, mu_r) -> the paper's angle [deg]

from twins import heap

SETS = [(1.0, 0.01), (1.0, 0.05), (1.0, 0.1), (1.0, 0.2), (0.2, 0.01), (0.2, 0.2)]
MEASURES = ("angle_of_repose_deg", "angle_of_repose_flank_deg", "heap_height_mm", "heap_mass_g")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="paper", choices=list(heap.PRESETS))
    p.add_argument("--device", default=None)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    sets = [dict(restitution=0.5, ced=2.0e4, mu_s=ms, mu_r=mr) for ms, mr in SETS
            for _ in a.seeds]
    seeds = [s for _ in SETS for s in a.seeds]
    t0 = time.perf_counter()
    recs = heap.run_heap_batch(sets, preset=a.preset, seeds=seeds, device=a.device)
    wall = time.perf_counter() - t0
    rows = [dict(mu_s=r["parameters"]["mu_s"], mu_r=r["parameters"]["mu_r"], seed=r["seed"],
                 status=r["status"], **{m: r.get(m) for m in MEASURES}) for r in recs]
    print(f"preset {a.preset}, {len(recs)} heaps ({recs[0]['n_particles']} spheres each) on "
          f"{recs[0]['device']} in {wall:.0f} s")
    print("| mu_s | mu_r | paper (deg) | triangle (deg) | flank fit (deg) |")
    print("|---|---|---|---|---|")
    for ms, mr in SETS:
        mine = [r for r in rows if r["mu_s"] == ms and r["mu_r"] == mr and r["status"] == "ok"]
        cells = []
        for m in MEASURES[:2]:
            v = np.array([r[m] for r in mine], float)
            cells.append(f"{v.mean():.1f} ({v.min():.1f}-{v.max():.1f})" if v.size else "-")
        paper = PAPER.get((ms, mr))
        print(f"| {ms:g} | {mr:g} | {'' if paper is None else paper} | {cells[0]} | {cells[1]} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(dict(preset=a.preset, device=str(recs[0]["device"]), wall_s=wall,
                           n_particles=recs[0]["n_particles"], paper={f"{k[0]},{k[1]}": v
                                                                        for k, v in PAPER.items()},
                           records=rows), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
