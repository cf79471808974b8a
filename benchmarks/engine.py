"""Engine throughput: particle-steps per second on a dense settled bed, full model
(Hertz-Mindlin with history, CDT rolling friction, SJKR cohesion on).

    python benchmarks/engine.py [--device cpu|cuda] [--quick] [--json] [--clumps] [--lanes 1,4]

CPU: one bed (20,000 particles; 4,000 with --quick) settled in a 40 mm tube, then timed,
and the same settled bed, particle count and time step run by LIGGGHTS 3.8 (1 process)
when ``liggghts`` is installed.  CUDA: one big bed (tiles of a settled block side by side
in a box) of 1e4 to 4e6 particles, and batches of 256 to 4096 worlds of 2,000 particles,
each timed with every number of force-kernel lanes given by ``--lanes`` (Solver ``lanes``).
``--clumps``: instead, a settled bed of rigid dimers (aspect ratio 1.5, members of
1.0-1.2 mm) against a settled bed of as many spheres of the members' sizes, in the same
run: member-sphere steps per second of each (20,000 spheres on the CPU, 4,000 with
--quick; 200,000 on CUDA).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time

import numpy as np
import warp as wp

from demwarp import clumps
from demwarp.materials import ContactLaw, Material
from demwarp.model import ModelBuilder, Wall, lattice_fill
from demwarp.simulation import Simulation
from twins import liggghts

MATERIAL = Material(5.0e6, 0.3, 1000.0)
LAW = ContactLaw(restitution=0.5, mu_s=0.5, mu_r=0.1, ced=2.0e4)
DT = 1.0e-5
SKIN = 0.3e-3
TUBE_R = 0.020


def tube_walls(radius: float, height: float):
    return [Wall.plane([0, 0, 0], [0, 0, 1], name="floor"),
            Wall.cylinder([0, 0, 0], [0, 0, 1], radius, height, name="tube")]


def settle_tube_bed(n: int, device: str, seed: int = 0, settle_s: float = 0.15,
                    shape=clumps.SPHERE, tube_radius: float = TUBE_R):
    """n spheres of 1.0-1.2 mm poured from a loose lattice into a 40 mm tube and settled
    (or n / members clumps of ``shape`` whose members have those sizes)."""
    rng = np.random.default_rng(seed)
    k = shape.n_spheres
    d = rng.uniform(1.0e-3, 1.2e-3, n // k) / (2.0 * float(shape.radii.max()))
    x = lattice_fill(len(d), d * shape.extent, radius=tube_radius, z0=0.0, rng=rng)
    top = float(x[:, 2].max()) + 0.01
    span = tube_radius + 0.01
    b = ModelBuilder()
    b.add_world(x, d / 2, material=MATERIAL, law=LAW, walls=tube_walls(tube_radius, top),
                box=([-span, -span, -0.01], [span, span, top]), shape=shape,
                orientations=None if k == 1 else clumps.random_quaternions(len(d), rng))
    sim = Simulation(b.finalize(), dt=DT, skin=SKIN, device=device)
    sim.run(settle_s)
    return sim


def box_bed(n_target: int, tile, device: str, worlds: int = 1, lanes: int = 1):
    """Copies of a settled block (positions, radii) side by side in a box, or as
    ``worlds`` separate worlds of one block each (``lanes``: the Solver's)."""
    x0, r0 = tile
    lo, hi = x0.min(0) - r0.max(), x0.max(0) + r0.max()
    size = hi - lo
    b = ModelBuilder()
    if worlds == 1:
        k = max(1, int(round(math.sqrt(n_target / len(r0)))))
        xs, rs = [], []
        for a in range(k):
            for c in range(k):
                xs.append(x0 - lo + [a * size[0], c * size[1], 0.0])
                rs.append(r0)
        x = np.concatenate(xs)
        r = np.concatenate(rs)
        L = [k * size[0], k * size[1], size[2]]
        walls = [Wall.plane([0, 0, 0], [0, 0, 1]), Wall.plane([0, 0, 0], [1, 0, 0]),
                 Wall.plane([0, 0, 0], [0, 1, 0]), Wall.plane([L[0], 0, 0], [1, 0, 0]),
                 Wall.plane([0, L[1], 0], [0, 1, 0])]
        b.add_world(x, r, material=MATERIAL, law=LAW, walls=walls,
                    box=([-0.01, -0.01, -0.01], [L[0] + 0.01, L[1] + 0.01, L[2] + 0.02]))
    else:
        walls = tube_walls(TUBE_R, float(size[2]) + 0.01)
        for _ in range(worlds):
            b.add_world(x0, r0, material=MATERIAL, law=LAW, walls=walls,
                        box=([-0.03, -0.03, -0.01], [0.03, 0.03, float(hi[2]) + 0.02]))
    return Simulation(b.finalize(), dt=DT, skin=SKIN, device=device, lanes=lanes)


def time_steps(sim: Simulation, steps: int) -> float:
    sim.step(min(steps, 200))  # warm-up: compile, capture, first rebuilds
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(sim.device)
    return time.perf_counter() - t0


def row(code, device, particles, worlds, steps, seconds, **extra):
    return dict(code=code, device=device, particles=int(particles), worlds=int(worlds),
                steps=int(steps), seconds=round(seconds, 4),
                particle_steps_per_s=float(particles * steps / seconds), **extra)


def cpu_rows(quick: bool):
    n = 4000 if quick else 20000
    steps = 1000 if quick else 2000
    sim = settle_tube_bed(n, "cpu", settle_s=0.1 if quick else 0.15)
    name = platform.processor() or platform.machine()
    rows = [row("demwarp", f"cpu ({name})", n, 1, steps, time_steps(sim, steps),
                precision="float32", contacts_per_particle=float(sim.contact_counts().mean()))]
    if liggghts.available():
        x, r = sim.positions(), sim.radii()
        top = float(x[:, 2].max()) + 0.01
        res = liggghts.run_from_state(
            x, r, MATERIAL.density, sim.velocities(), youngs=MATERIAL.youngs,
            poisson=MATERIAL.poisson, restitution=LAW.restitution, mu_s=LAW.mu_s,
            mu_r=LAW.mu_r, ced=LAW.ced, dt=DT, steps=steps, skin=SKIN,
            box=(-0.03, 0.03, -0.03, 0.03, -0.01, top),
            walls=[("zplane", 0.0), ("zcylinder", TUBE_R)])
        rows.append(row("liggghts", "cpu (1 process)", res["atoms"], 1, res["steps"],
                        res["loop_time"]))
    return rows


def cuda_rows(quick: bool, lanes=(1,)):
    """The big beds and the batches, each timed with every number of force-kernel lanes
    in ``lanes`` in turn (the same bed)."""
    tile_sim = settle_tube_bed(2000, "cuda", settle_s=0.15)
    tile = (tile_sim.positions(), tile_sim.radii())
    rows = []
    sizes = [10_000, 100_000] if quick else [10_000, 100_000, 1_000_000, 4_000_000]
    name = wp.get_device("cuda").name
    for n in sizes:
        for n_lanes in lanes:
            sim = box_bed(n, tile, "cuda", lanes=n_lanes)
            steps = 500 if quick else 2000
            rows.append(row("demwarp", name, sim.model.n_particles, 1, steps,
                            time_steps(sim, steps), precision="float32", lanes=n_lanes))
            del sim
    for worlds in ([256] if quick else [256, 1024, 4096]):
        for n_lanes in lanes:
            sim = box_bed(0, tile, "cuda", worlds=worlds, lanes=n_lanes)
            steps = 500 if quick else 1000
            rows.append(row("demwarp", name, sim.model.n_particles, worlds, steps,
                            time_steps(sim, steps), precision="float32", lanes=n_lanes))
            del sim
    return rows


def clump_rows(device: str, quick: bool):
    """Member-sphere steps per second of a dimer bed and of a sphere bed with as many
    spheres of the members' sizes, settled alike, timed in the same run."""
    n = (4000 if quick else 20000) if device == "cpu" else 200_000
    steps = (1000 if quick else 2000) if device == "cpu" else 2000
    radius = TUBE_R * math.sqrt(n / 20000)
    name = (f"cpu ({platform.processor() or platform.machine()})" if device == "cpu"
            else wp.get_device("cuda").name)
    rows = []
    for label, shape in (("spheres", clumps.SPHERE), ("dimers AR 1.5", clumps.dimer(1.5))):
        sim = settle_tube_bed(n, device, shape=shape, tube_radius=radius)
        rows.append(row("demwarp", name, sim.model.n_particles, 1, steps,
                        time_steps(sim, steps), precision="float32", shape=label,
                        bodies=int(getattr(sim.model, "n_bodies", sim.model.n_particles))))
        del sim
    rows[1]["of_spheres"] = rows[1]["particle_steps_per_s"] / rows[0]["particle_steps_per_s"]
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", action="store_true")
    p.add_argument("--clumps", action="store_true",
                   help="a dimer bed against a sphere bed of as many spheres")
    p.add_argument("--lanes", default="1",
                   help="CUDA: force-kernel lanes to time each bed with, e.g. 1,4")
    a = p.parse_args(argv)
    if a.clumps:
        rows = clump_rows(a.device, a.quick)
    elif a.device == "cpu":
        rows = cpu_rows(a.quick)
    else:
        rows = cuda_rows(a.quick, [int(v) for v in a.lanes.split(",")])
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'code':9} {'device':28} {'particles':>10} {'worlds':>6} {'steps':>6} "
          f"{'seconds':>8} {'particle-steps/s':>16}")
    for r in rows:
        print(f"{r['code']:9} {r['device'][:28]:28} {r['particles']:>10} {r['worlds']:>6} "
              f"{r['steps']:>6} {r['seconds']:>8.3f} {r['particle_steps_per_s']:>16.3e}"
              + (f"  {r['shape']}" if "shape" in r else "")
              + (f"  lanes {r['lanes']}" if "lanes" in r else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
