"""The heap angles of Jenkins et al. (2024), Figs. 10 and 12, against demwarp's, by both
angle definitions.

    python examples/jenkins2024/fig12_heap.py [--figure 12|10] [--preset paper]
                                              [--device cuda] [--seeds 0 1] [--out FILE.csv]

Fig. 12 (the default): CoR 0.5 and CED 2e4 J/m^3 throughout. The paper's text gives, for
spheres: at mu_s 1.0 the angle rises from 18.8 deg (mu_r 0.01) to 35.9 deg (mu_r 0.2);
at mu_s below 0.3 from 6.5 to 18.8 deg over the same mu_r. The grid's levels below 0.3
are 0.15 and 0.2, so both are run.

Fig. 10: CoR 0.5, mu_r 0.2, the grid's five mu_s levels at CED 0 and 2e4. The text gives
only rises: at CED 0 the angle climbs about 10.5 deg from mu_s 0.15 to 0.3 and 5 deg from
0.3 to 1.0, "and this trend persists across different cohesive energy densities".

Every set runs with every seed as the worlds of one heap batch. Prints a table (mean
over the seeds and the seed range) of the equal-area triangle's angle
(``angle_of_repose_deg``, the twin's measure) and of the flank line fit
(``angle_of_repose_flank_deg``), and writes one CSV row per heap to ``--out`` if given.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from compare import FIG12 as PAPER  # (mu_s, mu_r) -> the paper's angle [deg]

from twins import heap

# (CED, mu_s, mu_r) of each figure's sets
FIGURES = {
    12: [(2.0e4, ms, mr) for ms, mrs in ((1.0, (0.01, 0.05, 0.1, 0.2)), (0.2, (0.01, 0.2)),
                                          (0.15, (0.01, 0.05, 0.1, 0.2))) for mr in mrs],
    10: [(ced, ms, 0.2) for ced in (0.0, 2.0e4) for ms in (0.15, 0.2, 0.3, 0.5, 1.0)],
}
# the rises of Fig. 10 at CED 0 as the text gives them: (mu_s from, mu_s to) -> deg
FIG10_RISES = {(0.15, 0.3): 10.5, (0.3, 1.0): 5.0}
MEASURES = ("angle_of_repose_deg", "angle_of_repose_flank_deg", "heap_height_mm")


def paper_angle(ced, mu_s, mu_r):
    """The paper's Fig. 12 angle at these values (None where its text gives none)."""
    return PAPER.get((mu_s, mu_r)) if ced == 2.0e4 else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--figure", type=int, default=12, choices=sorted(FIGURES))
    p.add_argument("--preset", default="paper", choices=list(heap.PRESETS))
    p.add_argument("--device", default=None)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--out", default=None, help="a CSV file of one row per heap")
    a = p.parse_args(argv)
    chosen = FIGURES[a.figure]
    sets = [dict(restitution=0.5, ced=ced, mu_s=ms, mu_r=mr) for ced, ms, mr in chosen
            for _ in a.seeds]
    seeds = [s for _ in chosen for s in a.seeds]
    t0 = time.perf_counter()
    recs = heap.run_heap_batch(sets, preset=a.preset, seeds=seeds, device=a.device)
    wall = time.perf_counter() - t0
    rows = [dict(ced=r["parameters"]["ced"], mu_s=r["parameters"]["mu_s"],
                 mu_r=r["parameters"]["mu_r"], seed=r["seed"], status=r["status"],
                 **{m: r.get(m) for m in MEASURES}) for r in recs]
    print(f"Fig. {a.figure}, preset {a.preset}, {len(recs)} heaps "
          f"({recs[0]['n_particles']} spheres each) on {recs[0]['device']} in {wall:.0f} s")
    print("| CED | mu_s | mu_r | paper (deg) | triangle (deg) | flank fit (deg) |")
    print("|---|---|---|---|---|---|")
    means = {}
    for ced, ms, mr in chosen:
        mine = [r for r in rows if (r["ced"], r["mu_s"], r["mu_r"]) == (ced, ms, mr)
                and r["status"] == "ok"]
        cells = []
        for m in MEASURES[:2]:
            v = np.array([r[m] for r in mine], float)
            means[(ced, ms, mr, m)] = v.mean() if v.size else np.nan
            cells.append(f"{v.mean():.1f} ({v.min():.1f}-{v.max():.1f})" if v.size else "-")
        paper = paper_angle(ced, ms, mr)
        print(f"| {ced:g} | {ms:g} | {mr:g} | {'' if paper is None else paper} | "
              f"{cells[0]} | {cells[1]} |")
    if a.figure == 10:
        for ced in (0.0, 2.0e4):
            for (lo, hi), rise in FIG10_RISES.items():
                got = [means[(ced, hi, 0.2, m)] - means[(ced, lo, 0.2, m)] for m in MEASURES[:2]]
                print(f"CED {ced:g}: mu_s {lo:g} -> {hi:g} raises the triangle {got[0]:+.1f} "
                      f"and the flank fit {got[1]:+.1f} deg (paper at CED 0: +{rise:g})")
    if a.out:
        with open(a.out, "w") as f:
            f.write("ced,mu_s,mu_r,seed,paper,angle_of_repose_deg,angle_of_repose_flank_deg,"
                    "heap_height_mm\n")
            for r in rows:
                paper = paper_angle(r["ced"], r["mu_s"], r["mu_r"])
                cells = ["" if r[m] is None else f"{r[m]:.3f}" for m in MEASURES[:2]]
                height = "" if r["heap_height_mm"] is None else f"{r['heap_height_mm']:.2f}"
                f.write(f"{r['ced']:g},{r['mu_s']:g},{r['mu_r']:g},{r['seed']},"
                        f"{'' if paper is None else paper},{cells[0]},{cells[1]},{height}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
