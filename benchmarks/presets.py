"""How far each twin preset's bulk measures move from the ``paper`` preset.

    python benchmarks/presets.py [--twin heap|flow] [--presets paper,small,tiny] [--seeds 2]
                                 [--device cuda] [--orifice 8 12 18]

Runs the same parameter sets (a non-cohesive and a cohesive point of the reference ranges,
plus high rolling friction for the heap) at every preset, each (set, seed) a world of one
simulation per preset, and prints a table: per set and preset the mean and seed-to-seed
standard deviation of the heap angle (heap) or of the mass flow rate per orifice (flow),
and the difference from ``paper``.  Used for the presets' "how far from paper" statements
in twins/heap.py and twins/flow.py; results in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

SETS = {
    "base": {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.1, "ced": 0.0},
    "rolling": {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.4, "ced": 0.0},
    "cohesive": {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.1, "ced": 5.0e4},
}


def run(twin: str, preset: str, seeds: int, device: str, orifices):
    names = list(SETS) if twin == "heap" else ["base", "cohesive"]
    sets = [SETS[n] for n in names for _ in range(seeds)]
    seed_ids = [s for _ in names for s in range(seeds)]
    t0 = time.perf_counter()
    if twin == "heap":
        from twins.heap import run_heap_batch

        recs = run_heap_batch(sets, preset=preset, seeds=seed_ids, device=device)
        values = [[r["angle_of_repose_deg"]] for r in recs]
    else:
        from twins.flow import run_flow_batch

        recs = run_flow_batch(sets, preset=preset, seeds=seed_ids, device=device,
                              orifices=orifices)
        values = [r["mass_flow_g_s"] for r in recs]
    wall = time.perf_counter() - t0
    out = {}
    for i, name in enumerate(names):
        v = np.array(values[i * seeds:(i + 1) * seeds], float)
        out[name] = dict(mean=v.mean(axis=0).tolist(),
                         std=(v.std(axis=0, ddof=1) if seeds > 1 else 0 * v[0]).tolist(),
                         status=[recs[i * seeds + k].get("status") for k in range(seeds)])
    return dict(twin=twin, preset=preset, device=str(recs[0]["device"]), wall_s=wall,
                n_particles=int(recs[0]["n_particles"]), results=out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--twin", default="heap", choices=("heap", "flow"))
    p.add_argument("--presets", default="paper,small,tiny")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--device", default=None)
    p.add_argument("--orifice", type=float, nargs="+", default=[8.0, 12.0, 18.0])
    a = p.parse_args(argv)
    rows = []
    for preset in a.presets.split(","):
        row = run(a.twin, preset, a.seeds, a.device, a.orifice)
        rows.append(row)
        print(json.dumps(row), flush=True)
    ref = rows[0]
    unit = "deg" if a.twin == "heap" else "g/s"
    print(f"\n{a.twin}: mean +- seed std ({unit}); difference from {ref['preset']}")
    for row in rows:
        for name, r in row["results"].items():
            d = np.array(r["mean"]) - np.array(ref["results"][name]["mean"])
            cells = ", ".join(f"{m:.2f}+-{s:.2f} ({x:+.2f})"
                              for m, s, x in zip(r["mean"], r["std"], d))
            print(f"{row['preset']:6} {row['n_particles']:7d} {name:9} {cells}   "
                  f"[{row['wall_s']:.0f} s, {row['device'][:20]}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
