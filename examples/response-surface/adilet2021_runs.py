"""The Adilet et al. 2021 runs on demwarp's sandglass and discharge-drop twins: the seed's
two central composite designs (the factor levels of its Tables 4 and 8) and its optima
(Tables 6 and 10), at a preset and on a device of your choice, one batch per job.

    python examples/response-surface/adilet2021_runs.py --preset small --device cuda \\
        --out runs/adilet [--jobs sandglass-ccd,sandglass-optimum,...]

Each job writes ``OUT/<job>-<preset>.json`` (its records) and ``.csv`` (its run table, the
seed's factor letters and the twin's measures, for ``demwarp study anova``); a job whose
JSON exists is skipped, so an interrupted session resumes where it stopped (a copied
folder resumes on another machine).  Only numpy, scipy and Warp are needed (no study
stack), so it runs where only those are installed.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from twins import common, discharge_drop, sandglass  # noqa: E402

SANDGLASS_OPTIMUM = discharge_drop.SANDGLASS_OPTIMUM
DROP_OPTIMA = {"pla": {"wall_mu_s": 0.294, "wall_mu_r": 0.099, "wall_restitution": 0.491},
               "acrylic": {"wall_mu_s": 0.266, "wall_mu_r": 0.08, "wall_restitution": 0.531}}
"""Table 10: the particle-material values the seed calibrated for each rig material."""
SANDGLASS_FACTORS = {"A": "mu_s", "B": "mu_r", "C": "restitution"}
DROP_FACTORS = {"D": "wall_mu_s", "E": "wall_mu_r", "F": "wall_restitution"}
SANDGLASS_MEASURES = ("discharge_mass_g", "discharge_fraction", "discharge_time_s",
                      "discharge_time_load_cell_s", "angle_of_repose_deg", "pile_height_mm")
DROP_MEASURES = ("discharge_time_s", "discharge_rate_g_s", "collision_height_mm")


def design_rows(table: str, factors: dict) -> list[dict]:
    """The factor settings of a run table of the seed (its letters mapped to parameters)."""
    with open(HERE / table) as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    return [{name: float(row[letter]) for letter, name in factors.items()} for row in rows]


def jobs(preset: str) -> dict:
    """name -> (run, parameter sets, factor letters, measures, preset)."""
    sg = design_rows("adilet2021-sandglass-ccd.csv", SANDGLASS_FACTORS)
    dd = [dict(SANDGLASS_OPTIMUM, **row)
          for row in design_rows("adilet2021-discharge-drop-ccd.csv", DROP_FACTORS)]
    drop = discharge_drop.get_preset(preset)
    return {
        "sandglass-optimum": (sandglass.run_sandglass_batch, [SANDGLASS_OPTIMUM], {},
                              SANDGLASS_MEASURES, preset),
        "sandglass-ccd": (sandglass.run_sandglass_batch, sg, SANDGLASS_FACTORS,
                          SANDGLASS_MEASURES, preset),
        "drop-optimum-pla": (discharge_drop.run_drop_batch,
                             [dict(SANDGLASS_OPTIMUM, **DROP_OPTIMA["pla"])], {},
                             DROP_MEASURES, drop.with_(rig_material="pla")),
        "drop-optimum-acrylic": (discharge_drop.run_drop_batch,
                                 [dict(SANDGLASS_OPTIMUM, **DROP_OPTIMA["acrylic"])], {},
                                 DROP_MEASURES, drop.with_(rig_material="acrylic")),
        "drop-ccd": (discharge_drop.run_drop_batch, dd, DROP_FACTORS, DROP_MEASURES,
                     drop.with_(rig_material="pla")),
    }


def main(argv=None) -> int:
    ap = common.OneLineParser(prog="adilet2021_runs.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="tiny", choices=list(sandglass.PRESETS))
    ap.add_argument("--device", default=None)
    ap.add_argument("--out", required=True)
    ap.add_argument("--jobs", default=None, help="comma-separated job names (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    table = jobs(args.preset)
    names = list(table) if args.jobs is None else args.jobs.split(",")
    unknown = [n for n in names if n not in table]
    if unknown:
        ap.error(f"unknown job {unknown[0]!r}; the jobs are {', '.join(table)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        path = out / f"{name}-{args.preset}.json"
        if path.exists():
            print(f"{name}: done before ({path})", flush=True)
            continue
        run, sets, factors, measures, preset = table[name]
        t0 = time.perf_counter()
        # a fill seed of its own for every run, so that the replicated centre points
        # replicate the procedure (as the seed's EDEM runs do) rather than one run
        recs = run(sets, preset, [args.seed + i for i in range(len(sets))],
                   device=args.device)
        wall = time.perf_counter() - t0
        for rec in recs:
            rec.pop("final", None)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(common.to_jsonable({"job": name, "wall_s": wall,
                                                      "records": recs}), indent=1))
        tmp.replace(path)
        with open(out / f"{name}-{args.preset}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(factors) + list(measures) + ["status"])
            for s, rec in zip(sets, recs):
                w.writerow([s[p] for p in factors.values()] + [rec.get(m) for m in measures]
                           + [rec["status"]])
        ok = sum(r["status"] == "ok" for r in recs)
        print(f"{name}: {len(recs)} runs ({ok} ok) in {wall:.0f} s on {recs[0]['device']}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
