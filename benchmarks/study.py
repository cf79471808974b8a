"""Study throughput: samples of the jenkins2024 grid run as batched worlds by each twin.

    python benchmarks/study.py [--device cuda] [--preset tiny] [--samples 64] [--twins heap,flow,drum]

For each twin it times one batch (the twin's batch function, as the study runner calls
it) once every kernel is compiled, and prints samples per second, particle-steps per
second (sum over worlds of particles x steps, divided by the wall time), and the
projected time of the full paper-preset jenkins2024 study (756 samples for the heap and
the flow twin, 756 x 3 speeds for the drum) at that particle-step rate, from each twin's
paper-preset cost per sample (``PAPER_COST``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from studies.designs import jenkins2024
from twins import TWINS

# particle-steps per sample of the paper presets: particles x simulated time / dt
PAPER_COST = {
    # 24,515 spheres; fill about 1 s, lift 20 mm at 5 mm/s plus settling: about 6 s
    "heap": 24_515 * 6.0 / 1e-5,
    # 129,637 spheres per orifice, 7 orifices; fill 3 s, opening 1 s, record 4 s
    "flow": 7 * 129_637 * 8.0 / 1e-5,
    # 45,500 spheres per speed, 3 speeds; spin-up about 5 s, 50 images 1 s apart
    "drum": 3 * 45_500 * 55.0 / 1e-5,
}
SAMPLES = {"heap": 756, "flow": 756, "drum": 756}


def run_twin(twin: str, preset: str, n: int, device: str):
    spec = jenkins2024(twin, preset)
    X, names = spec.sample()
    rows = X[np.linspace(0, len(X) - 1, n).astype(int)]
    sets = [dict(zip(names, map(float, r))) for r in rows]
    t0 = time.perf_counter()
    model = TWINS[twin]
    recs = model.run_batch(sets, conditions=dict(spec.conditions) or None, preset=preset,
                           seeds=0, device=device)
    wall = time.perf_counter() - t0
    worlds = {"heap": 1, "flow": len(spec.conditions.get("orifice_mm", [1])),
              "drum": len(spec.conditions.get("rpm", [1]))}[twin]
    psteps = sum(r["n_particles"] * worlds * r["simulated_s"]
                 / (r.get("dt_s") or _preset_dt(twin, preset)) for r in recs)
    rate = psteps / wall
    ok = sum(r.get("status") == "ok" for r in recs)
    return dict(twin=twin, preset=preset, device=str(recs[0]["device"]), samples=n,
                samples_ok=ok, worlds=n * worlds, wall_s=round(wall, 2),
                samples_per_s=n / wall, particle_steps_per_s=rate,
                projected_paper_study_h=SAMPLES[twin] * PAPER_COST[twin] / rate / 3600)


def _preset_dt(twin, preset):
    return TWINS[twin].get_preset(preset).dt


def build_parser(description: str) -> argparse.ArgumentParser:
    """The options of this benchmark and of profile_twin.py (the same batches)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--device", default="cpu")
    p.add_argument("--preset", default="tiny")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--twins", default="heap,flow,drum")
    p.add_argument("--json", action="store_true")
    p.add_argument("--lanes", type=int, default=1,
                   help="the force kernel's threads per particle (Solver lanes)")
    return p


def load_kernels(device: str, lanes: int = 1) -> float:
    """Compile (or load) the base model's force kernel (built per choice of sub-models
    and lanes) and every other kernel, so that no timing includes it, and make ``lanes``
    the solvers' default; returns the seconds taken."""
    import warp as wp

    from demwarp import contact, kernels, simulation

    t0 = time.perf_counter()
    simulation.Solver.default_lanes = lanes
    kernels.contact_kernel("float32", contact.base_model(), lanes)
    wp.force_load(device=device)
    return time.perf_counter() - t0


def main(argv=None):
    a = build_parser(__doc__.splitlines()[0]).parse_args(argv)
    print(f"kernels loaded (compiled or from the cache) in "
          f"{load_kernels(a.device, a.lanes):.1f} s")
    rows = []
    for twin in a.twins.split(","):
        rows.append(run_twin(twin, a.preset, a.samples, a.device))
        print(json.dumps(rows[-1]) if a.json else
              f"{twin:5} {a.preset:6} {rows[-1]['device'][:24]:24} samples {a.samples:5} "
              f"worlds {rows[-1]['worlds']:5} wall {rows[-1]['wall_s']:8.1f} s "
              f"{rows[-1]['samples_per_s']:8.3f} samples/s "
              f"{rows[-1]['particle_steps_per_s']:9.3e} particle-steps/s "
              f"paper study {rows[-1]['projected_paper_study_h']:8.1f} h", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
