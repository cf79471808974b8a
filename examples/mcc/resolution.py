"""The gdnature fit's base model (e 0.5, mu_s 0.5, CED 0, mu_r 0.065 from the `tiny-long`
diagnosis) with MCC's density and size-distribution shape, at coarser and finer spheres:
does its speed dependence approach the measured one as the spheres shrink?

    python examples/mcc/resolution.py [--presets tiny-long tiny-long:cg0.667 ...]
                                      [--seeds 0 1 2 3] [--rpm 10 45] [--mu-r 0.065]
                                      [--device cpu]

``NAME:cgK`` presets are NAME with spheres K times the size (K < 1: finer) and the time
step likewise, the drum's procedure unchanged; the base model's parameters need no
scaling (demwarp.materials.coarse_grained).  Prints, per preset, the dynamic angle at each
speed and its rise from the first speed to the last (mean over the seeds +- its standard
error), beside the measured rise of the gdnature series.
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numpy as np

from studies.discrepancy import apply_material
from twins import drum

HERE = Path(__file__).parent
MEASURED = {10.0: 37.85, 15.0: 41.56, 30.0: 48.57, 45.0: 54.54}  # gdnature, README


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+",
                   default=["tiny-long", "tiny-long:cg0.667", "tiny-long:cg0.444"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--rpm", type=float, nargs="+", default=[10.0, 45.0])
    p.add_argument("--mu-r", type=float, default=0.065)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    material = tomllib.loads((HERE / "mcc_drum.toml").read_text())["material"]
    base = dict(restitution=0.5, mu_s=0.5, mu_r=a.mu_r, ced=0.0)
    measured = [MEASURED.get(r) for r in a.rpm]
    if None not in measured:
        print(f"measured (gdnature): {measured}, rise {measured[-1] - measured[0]:.2f} deg")
    for name in a.presets:
        preset = apply_material(drum.get_preset(name), material)
        t0 = time.perf_counter()
        recs = drum.run_drum_batch([base] * len(a.seeds), preset=preset, seeds=a.seeds,
                                   rpm=a.rpm, device=a.device)
        wall = time.perf_counter() - t0
        angles = np.array([[r["dynamic_angle_deg"] for r in rec["results"]] for rec in recs])
        rise = angles[:, -1] - angles[:, 0]
        se = angles.std(0, ddof=1) / np.sqrt(len(a.seeds))
        cells = ", ".join(f"{rpm:g} rpm {m:.2f} +- {s:.2f}"
                          for rpm, m, s in zip(a.rpm, angles.mean(0), se))
        print(f"{name}: D43 {preset.sizes.volume_weighted_mean() * 1e3:.2f} mm, "
              f"{recs[0]['n_particles']} spheres, {wall:.0f} s; {cells}; rise "
              f"{rise.mean():.2f} +- {rise.std(ddof=1) / np.sqrt(len(a.seeds)):.2f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
