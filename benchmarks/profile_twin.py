"""Where a twin's batch spends its wall time: stepping on the device or the host between.

    python benchmarks/profile_twin.py [--device cuda] [--preset tiny] [--samples 256] [--twins heap,flow,drum] [--json] [--functions 25] [--lanes 4]

Issue 18 asks why the twins' batches run at a fraction of the engine's particle-step
rate.  This runs one batch of each twin (the jenkins2024 samples of benchmarks/study.py,
kernels compiled first) with :meth:`demwarp.simulation.Simulation.step` timed: each call
ends with a device synchronisation, so its time is the device's stepping (plus launch
overhead), and the rest of the wall time is the twin's host work (read-outs, measuring,
bookkeeping).  Before each call it also reads the number of active particles (timed
apart and left out of all three: wall, stepping and host), which gives:

- the device's own rate: active particle-steps per second of stepping;
- the time per step as the batch empties (worlds retire as they finish): tenths of the
  batch's steps with their mean active particles and microseconds per step.  A time per
  step that stays flat while the active count falls is launch latency, not work.
"""

from __future__ import annotations

import cProfile
import io
import json
import pstats
import sys
import time

import numpy as np

from demwarp import simulation
from study import build_parser, load_kernels, run_twin  # benchmarks/study.py, beside this file

CALLS: list = []   # (steps, seconds, active particles, particles, seconds of the count)


def _timed_step(original):
    def step(self, n=1):
        t0 = time.perf_counter()
        active = int(self.state.active.numpy().sum())
        t1 = time.perf_counter()
        original(self, n)
        CALLS.append((int(n), time.perf_counter() - t1, active, int(self.state.n), t1 - t0))
    return step


def profile(twin: str, preset: str, n: int, device: str) -> dict:
    CALLS.clear()
    t0 = time.perf_counter()
    row = run_twin(twin, preset, n, device)
    calls = np.array(CALLS, dtype=float).reshape(-1, 5)
    steps, secs, active, total, counting = calls.T
    wall = time.perf_counter() - t0 - float(counting.sum())
    stepping = float(secs.sum())
    # tenths of the batch's steps, in order
    edges = np.linspace(0, steps.sum(), 11)
    where = np.searchsorted(edges[1:-1], np.cumsum(steps) - 0.5 * steps)
    tenths = []
    for k in range(10):
        sel = where == k
        if sel.any():
            tenths.append(dict(active=round(float(np.average(active[sel], weights=steps[sel]))),
                               us_per_step=round(1e6 * secs[sel].sum() / steps[sel].sum(), 1)))
    return dict(twin=twin, preset=preset, device=row["device"], samples=n,
                samples_ok=row["samples_ok"], worlds=row["worlds"],
                particles=int(total.max()) if total.size else 0, wall_s=round(wall, 2),
                stepping_s=round(stepping, 2), host_s=round(wall - stepping, 2),
                step_calls=int(steps.size), steps=int(steps.sum()),
                rate_wall=row["particle_steps_per_s"] * row["wall_s"] / wall,
                rate_stepping=float((steps * active).sum() / stepping) if stepping else 0.0,
                tenths=tenths)


def main(argv=None):
    parser = build_parser(__doc__.splitlines()[0])
    parser.add_argument("--functions", type=int, default=0,
                        help="list the N functions with the most time (cProfile)")
    a = parser.parse_args(argv)
    load_kernels(a.device, a.lanes)
    simulation.Simulation.step = _timed_step(simulation.Simulation.step)
    for twin in a.twins.split(","):
        profiler = cProfile.Profile() if a.functions else None
        if profiler:
            profiler.enable()
        r = profile(twin, a.preset, a.samples, a.device)
        if profiler:
            profiler.disable()
            text = io.StringIO()
            stats = pstats.Stats(profiler, stream=text)
            stats.sort_stats("cumulative").print_stats(r"/(twins|demwarp)/", a.functions)
            stats.sort_stats("tottime").print_stats(a.functions)
            print(text.getvalue(), file=sys.stderr, flush=True)
        if a.json:
            print(json.dumps(r), flush=True)
            continue
        print(f"{twin} {a.preset} {r['device']} lanes {a.lanes}: {r['samples']} samples, {r['worlds']} worlds, "
              f"{r['particles']} particles; wall {r['wall_s']} s = stepping {r['stepping_s']} s "
              f"+ host {r['host_s']} s; {r['steps']} steps in {r['step_calls']} calls; "
              f"{r['rate_wall']:.3e} particle-steps/s of wall, {r['rate_stepping']:.3e} of "
              f"stepping", flush=True)
        for k, t in enumerate(r["tenths"]):
            print(f"  tenth {k}: {t['active']:8d} active, {t['us_per_step']:8.1f} us per step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
