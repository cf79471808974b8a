"""What one step of a twin's batch costs on the device, kernel by kernel, as it empties.

    python benchmarks/step_kernels.py [--device cuda] [--preset tiny] [--samples 256] [--steps 200] [--lanes 1,4]

Issue 18: the heap's batches step at 39-50 us per step whether 1,100 or 68,000 spheres
are active (benchmarks/RESULTS.md, session 19), which is a floor, not work.  This builds
the heap batch of the first ``--samples`` jenkins2024 samples, lets it pour for
``--pour`` steps, then, with all worlds active and again with 90 % and 99 % of them
retired (as the batch empties), measures:

- the wall time per step of whole CUDA graphs (the twins' way of stepping);
- the same steps launched one by one, with each kernel's device time
  (``wp.timing_begin``/``timing_end``), averaged per step; the neighbour-list kernels
  run only on the steps that rebuild.

It prints one table per state: kernel, launches per step, device microseconds per step.
``--lanes 1,4``: each state is stepped by a solver of each number of force-kernel lanes
in turn (the same state goes on), so the tables compare them on the same batch.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

import numpy as np
import warp as wp

from demwarp.simulation import Simulation, Solver
from studies.designs import jenkins2024
from study import load_kernels  # benchmarks/study.py, beside this file
from twins import common, heap


def _graph_us_per_step(sim: Simulation, steps: int) -> float:
    sim.solver.use_graph = True
    sim.step(steps)               # the graph captured and warm
    t0 = time.perf_counter()
    sim.step(steps)
    return 1e6 * (time.perf_counter() - t0) / steps


def _kernels_per_step(sim: Simulation, steps: int) -> tuple[dict, float]:
    sim.solver.use_graph = False
    sim.step(steps)
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    t0 = time.perf_counter()
    sim.step(steps)
    wall = 1e6 * (time.perf_counter() - t0) / steps
    results = wp.timing_end()
    per = collections.defaultdict(lambda: [0, 0.0])
    for r in results:
        per[r.name][0] += 1
        per[r.name][1] += r.elapsed * 1e3       # ms -> us
    return {k: (n / steps, us / steps) for k, (n, us) in per.items()}, wall


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--preset", default="tiny")
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--pour", type=int, default=4000)
    p.add_argument("--lanes", default="1", help="force-kernel lanes to compare, e.g. 1,4")
    a = p.parse_args(argv)
    lanes = [int(v) for v in a.lanes.split(",")]
    for n in lanes:
        load_kernels(a.device, n)
    spec = jenkins2024("heap", a.preset)
    X, names = spec.sample()
    rows = X[np.linspace(0, len(X) - 1, a.samples).astype(int)]
    preset = heap.get_preset(a.preset)
    sets = common.parameter_sets([dict(zip(names, map(float, r))) for r in rows], preset)
    dt = min(common.time_step_of(preset, s) for s in sets)
    model, _ = heap.build_heap_model(sets, preset, common.seed_list(0, len(sets)))
    sim = Simulation(model, dt=dt, device=a.device, lanes=lanes[0])
    solvers = {n: sim.solver if n == lanes[0] else Solver(model, dt=dt, device=a.device,
                                                          lanes=n) for n in lanes}
    sim.step(a.pour)
    nw = model.n_worlds
    print(f"heap {a.preset} on {sim.device}: {nw} worlds, {sim.state.n} spheres, dt {dt:.3g} s, "
          f"after {a.pour} steps of pouring", flush=True)
    for fraction in (0.0, 0.9, 0.99):
        for n_lanes, solver in solvers.items():
            sim.solver = solver
            sim.retire_worlds(np.arange(int(round(fraction * nw))))
            active = int(sim.state.active.numpy().sum())
            graph = _graph_us_per_step(sim, a.steps)
            table, eager = _kernels_per_step(sim, a.steps)
            total = sum(us for _, us in table.values())
            print(f"\n{active} active spheres ({100 * fraction:.0f} % of worlds retired), "
                  f"{n_lanes} lane(s): graph {graph:.1f} us per step, launched one by one "
                  f"{eager:.1f} us per step, kernels {total:.1f} us of device time per step",
                  flush=True)
            for name, (n, us) in sorted(table.items(), key=lambda kv: -kv[1][1]):
                print(f"  {name:48s} {n:6.2f} launches {us:8.2f} us", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
