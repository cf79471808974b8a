"""The Kratos DEMPack bulk-density box as a digital twin (``demwarp twin bulk-box``).

The protocol (``../shared/seeds/kratos-dempack-calibration-protocol.txt``): a cubic
container of side 10 d (d the mean particle diameter) is filled while it vibrates,
left to come to rest, the material above the rim is removed (the protocol's "bounding
box", as large as the container), and the contents are weighed by the container's total
vertical force: mass = F_z / g.  The bulk density is that mass over the container's
volume.  DEMPack needs the particle density, so the protocol's correction sets it to
rho_p target / measured, which the linear relation between the two makes exact in one
step (:func:`corrected_density`).

The twin here:

1. **Fill**: the preset's particles on a jittered lattice in a column above the floor
   (the cylinder inscribed in the square), ``overfill`` times the container's volume at
   a solid fraction of 0.6, inside an open box of five rectangles as tall as the column;
   the box vibrates vertically while the particles fall (a triangle wave of amplitude
   ``vibration_mm`` at ``vibration_hz``, as a schedule of velocity reversals), for
   ``fill_s`` seconds, and stops at its starting height.
2. **Settle** until at rest (the preset's rest speed), at most ``settle_s`` seconds.
3. **Cut**: the particles whose centres lie above the rim (z > side) are removed, and the
   rest is rebuilt in a box of the container's height.
4. **Weigh**: after ``relax_s`` seconds the walls' vertical forces are averaged over
   ``weigh_s`` seconds; mass = -sum F_z / g (the container on a load cell), and the floor's
   share alone is reported too (the side walls carry part of the weight by friction).

The seed gives no box dimensions beyond "side 10 d, a lid at least 2 d above": the
amplitude and frequency of the vibration (the protocol's "periodic movement" shows no
numbers), the overfill and the times are this twin's choices, preset fields, stated
above.  ``paper`` is the protocol's example: 50 mm spheres of particle density 2500
kg/m^3 in a 0.5 m box, about 1,150 of them after the cut.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from demwarp.model import ModelBuilder, Motion, Wall, lattice_fill
from demwarp.simulation import Simulation

from . import common

G = 9.81
TWIN_NAME = "bulk-box"


@dataclass(frozen=True)
class BoxPreset(common.Preset):
    """A bulk-density preset: the particles (:class:`common.Preset`) and the procedure.

    ``side_diameters``: the container's side in mean diameters; ``overfill``: the fill
    as a multiple of the container's volume at solid fraction 0.6; ``vibration_mm`` and
    ``vibration_hz``: the vertical vibration while filling; ``fill_s``, ``settle_s``
    (at most), ``relax_s`` and ``weigh_s`` [s]: the phases' durations."""

    side_diameters: float = 10.0
    overfill: float = 1.4
    vibration_mm: float = 2.0
    vibration_hz: float = 10.0
    fill_s: float = 2.0
    settle_s: float = 2.0
    relax_s: float = 0.2
    weigh_s: float = 0.5

    @property
    def side(self) -> float:
        """The container's side [m]."""
        return self.side_diameters * self.sizes.mean()


PRESETS = {
    "paper": BoxPreset("paper", "the protocol's example: 50 mm spheres (45-55 mm, 5 classes), "
                       "particle density 2500 kg/m^3, a 0.5 m box of side 10 d",
                       common.narrow_distribution(0.050), density=2500.0, youngs=5.0e7,
                       dt=2.0e-4, rest_speed=0.02, check_s=0.05, vibration_mm=10.0),
    "small": BoxPreset("small", "as paper, a box of side 8 d (about 590 spheres), shorter "
                       "phases", common.narrow_distribution(0.050), density=2500.0,
                       youngs=5.0e7, dt=2.0e-4, rest_speed=0.02, check_s=0.05,
                       side_diameters=8.0, vibration_mm=10.0, fill_s=1.5, settle_s=1.5),
    "tiny": BoxPreset("tiny", "as paper, a box of side 6 d (about 250 spheres), short "
                      "phases: for tests and a laptop in seconds",
                      common.narrow_distribution(0.050), density=2500.0, youngs=5.0e7,
                      dt=2.0e-4, rest_speed=0.03, check_s=0.05, side_diameters=6.0,
                      vibration_mm=10.0, fill_s=1.0, settle_s=1.0, relax_s=0.1,
                      weigh_s=0.3),
}


def get_preset(name) -> BoxPreset:
    return common.get_preset(PRESETS, name, "bulk-density box")


def _vibration(preset: BoxPreset) -> tuple:
    """The box's schedule while filling: a triangle wave of amplitude a about the start,
    velocity +-4 a f (up a quarter period, then reversing every half period), still
    after the whole periods of ``fill_s``, back at its start."""
    if not (preset.vibration_mm > 0 and preset.vibration_hz > 0):
        return ()
    a, f = preset.vibration_mm * 1e-3, preset.vibration_hz
    speed, period = 4.0 * a * f, 1.0 / f
    periods = max(1, int(preset.fill_s * f))
    moves = [Motion(0.0, velocity=(0, 0, speed))]
    moves += [Motion(period / 4 + k * period / 2, velocity=(0, 0, -speed if k % 2 == 0 else speed))
              for k in range(2 * periods)]
    moves.append(Motion(periods * period, velocity=(0, 0, 0)))
    return tuple(moves)


def _box(side: float, height: float, schedule=()) -> list:
    return Wall.box([0, 0, 0], [side, side, height], schedule=schedule)


def run_box_batch(parameter_sets, preset="tiny", seeds=0, *, device=None,
                  progress=None) -> list[dict]:
    """One record per parameter set: the bulk density of the filled, vibrated, cut and
    weighed container, every set a world of one simulation per phase."""
    p = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, p)
    seeds = common.seed_list(seeds, len(sets))
    grouped = common.split_by_time_step(run_box_batch, p, sets, seeds, device=device,
                                        progress=progress)
    if grouped is not None:
        return grouped
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    side = p.side
    column = side * p.overfill * 2.2       # tall enough for the loose lattice
    schedule = _vibration(p)
    b = ModelBuilder()
    for params, seed in zip(sets, seeds):
        sizes = common.particle_sizes(p, params)
        rng = np.random.default_rng(seed)
        n = common.fill_count(side * p.overfill, side * side, sizes)
        d = sizes.sample(n, rng)
        reach = d * common.particle_shape(params).extent
        x = lattice_fill(n, reach, radius=0.5 * side, z0=0.0, rng=rng)
        top = float(x[:, 2].max()) + reach.max()
        b.add_world(x, 0.5 * d, material=common.particle_material(p, params),
                    law=common.contact_law(params), wall_law=common.wall_law(params),
                    body=common.body_forces(params),
                    walls=_box(side, max(column, top), schedule),
                    box=([-side, -side, -side], [side, side, max(3 * column, top + side)]),
                    **common.shape_arguments(params, n, rng))
    dt = common.time_step_of(p, sets[0])
    sim = Simulation(b.finalize(), dt=dt, device=device)
    sim.run(p.fill_s)
    say(f"filled and vibrated: t = {sim.time:.2f} s")
    rest = common.settle_until_rest(sim, p.rest_energy(), p.settle_s, check_s=p.check_s)
    say(f"settled: t = {sim.time:.2f} s")
    t_fill = sim.time
    # the cut: the protocol's bounding box as large as the container
    b = ModelBuilder()
    kept = []
    for w, params in enumerate(sets):
        bodies = sim.bodies(w)
        x, r = bodies["positions"], bodies["radii"]
        act = bodies["active"] & (x[:, 2] <= side)
        shape = common.particle_shape(params)
        kept.append(r[act])
        b.add_world(x[act], r[act], material=common.particle_material(p, params),
                    law=common.contact_law(params), wall_law=common.wall_law(params),
                    body=common.body_forces(params),
                    walls=_box(side, side + 2 * r.max() * shape.extent),
                    box=([-side, -side, -side], [side, side, 3 * side]), wall_overlap=0.5,
                    shape=shape, orientations=bodies["orientations"][act])
    dev = str(sim.device)
    del sim
    sim = Simulation(b.finalize(), dt=dt, device=device)
    sim.run(p.relax_s)
    sim.record_wall_loads()
    sim.run(p.weigh_s)
    say(f"weighed: t = {t_fill + sim.time:.2f} s")
    wall_s = time.perf_counter() - t0
    out = []
    for w, (params, seed) in enumerate(zip(sets, seeds)):
        force, _ = sim.wall_loads(w)
        mass = float(-force[:, 2].sum() / G)
        floor_mass = float(-force[0, 2] / G)
        counted = float(sim.model.mass[sim.model.world_slice(w)].sum())
        r = kept[w]
        solid = float((4.0 / 3.0 * math.pi * r**3).sum()) / side**3
        status = "ok" if rest.at_rest[w] else "timeout"
        out.append(common.make_record(
            TWIN_NAME, p, params, seed, simulated_s=t_fill + sim.time, wall_s=wall_s,
            device=dev, n_particles=len(r), status=status, base=PRESETS["paper"],
            units=UNITS, dt_s=dt,
            reason="" if status == "ok" else f"not at rest after {p.settle_s:g} s of settling",
            bulk_density_kg_m3=mass / side**3, load_cell_mass_g=1e3 * mass,
            floor_mass_g=1e3 * floor_mass, particle_mass_g=1e3 * counted,
            solid_fraction=solid, particle_density_kg_m3=p.density, side_mm=1e3 * side,
            final={"positions": sim.positions(w), "radii": sim.radii(w),
                   "walls": _box(side, side)}))
    return out


def write_outputs(record: dict, directory) -> list:
    """``--out``: a figure of a section through the weighed bed, the bed and the
    container as VTK."""
    fin = record["final"]
    side = record["side_mm"]

    def draw(axes):
        (section,) = axes
        r = fin["radii"]
        common.draw_side_view(section, fin["positions"], r, slab=float(np.mean(r)))
        section.set_title(f"mid section of the cut bed\n{record['bulk_density_kg_m3']:.0f} "
                          f"kg/m^3, solid fraction {record['solid_fraction']:.3f}", fontsize=9)
        section.set_xlim(-0.6 * side, 0.6 * side)
        section.set_ylim(-0.05 * side, 1.1 * side)
        section.plot([-side / 2, -side / 2, side / 2, side / 2], [side, 0, 0, side], "k-", lw=1)

    return common.write_rig_outputs(record, directory, "bulk_box", fin["walls"], draw,
                                    panels=1, extent=1e-3 * side)


UNITS = {"bulk_density_kg_m3": "kg m-3", "load_cell_mass_g": "g", "floor_mass_g": "g",
         "particle_mass_g": "g", "solid_fraction": "1", "particle_density_kg_m3": "kg m-3",
         "side_mm": "mm", "dt_s": "s"}


def corrected_density(particle_density: float, measured_bulk: float, target_bulk: float) -> float:
    """The protocol's correction: the particle density that gives ``target_bulk``,
    rho_p target / measured (bulk density is proportional to particle density at a
    given packing)."""
    for name, v in (("particle density", particle_density), ("measured bulk density",
                                                            measured_bulk),
                    ("target bulk density", target_bulk)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0 kg/m^3, got {v!r}")
    return particle_density * target_bulk / measured_bulk


def calibrate_density(params, target_bulk: float, preset="tiny", seed: int = 0, *,
                      device=None, progress=None) -> dict:
    """The protocol's loop: one run at the preset's particle density, the corrected
    density, and a confirmation run at it.  Returns both records and the density."""
    p = get_preset(preset)
    first = run_box_batch([params], p, seed, device=device, progress=progress)[0]
    rho = corrected_density(p.density, first["bulk_density_kg_m3"], target_bulk)
    second = run_box_batch([params], p.with_(density=rho), seed, device=device,
                           progress=progress)[0]
    return {"first": first, "particle_density_kg_m3": rho, "confirmation": second,
            "relative_error_percent": 100 * abs(second["bulk_density_kg_m3"] - target_bulk)
            / target_bulk}


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = common.twin_parser("bulk-box", "Kratos DEMPack bulk-density box (vibrated fill, "
                                       "weighed by the container's vertical force)", PRESETS)
    p.add_argument("--target-bulk-density", type=float, default=None, metavar="KG_M3",
                   help="run the protocol's correction: the particle density for this bulk "
                        "density, and a confirmation run")
    return p


def _from_args(args) -> dict:
    params = common.parameters_from_args(args)
    if args.target_bulk_density is not None:
        if not (math.isfinite(args.target_bulk_density) and args.target_bulk_density > 0):
            raise ValueError(f"--target-bulk-density must be > 0 kg/m^3, got "
                             f"{args.target_bulk_density:g}")
        res = calibrate_density(params, args.target_bulk_density, args.preset, args.seed,
                                device=args.device, progress=args.progress)
        rec = dict(res["confirmation"])
        rec["correction"] = {"first_bulk_density_kg_m3": res["first"]["bulk_density_kg_m3"],
                             "first_particle_density_kg_m3":
                                 res["first"]["particle_density_kg_m3"],
                             "particle_density_kg_m3": res["particle_density_kg_m3"],
                             "target_bulk_density_kg_m3": args.target_bulk_density,
                             "relative_error_percent": res["relative_error_percent"]}
        return common.with_outputs(rec, args, write_outputs)
    rec = run_box_batch([params], args.preset, args.seed, device=args.device,
                        progress=args.progress)[0]
    return common.with_outputs(rec, args, write_outputs)


def summary(rec: dict) -> str:
    head = (f"bulk-density box ({rec['preset']}, seed {rec['seed']}, side {rec['side_mm']:.0f} "
            f"mm, {rec['n_particles']} spheres of {rec['particle_density_kg_m3']:.0f} kg/m^3) "
            f"on {rec['device']}: {rec['simulated_s']:.2f} s simulated in {rec['wall_s']:.1f} s")
    lines = [head, f"  bulk density {rec['bulk_density_kg_m3']:.1f} kg/m^3 (load cell "
                   f"{rec['load_cell_mass_g']:.1f} g, of which the floor {rec['floor_mass_g']:.1f}"
                   f" g; the particles weigh {rec['particle_mass_g']:.1f} g; solid fraction "
                   f"{rec['solid_fraction']:.3f})"]
    if rec["status"] != "ok":
        lines.append(f"  {rec['status'].upper()}: {rec['reason']}")
    c = rec.get("correction")
    if c:
        lines.append(f"  correction: {c['first_particle_density_kg_m3']:.0f} kg/m^3 gave "
                     f"{c['first_bulk_density_kg_m3']:.1f}; {c['particle_density_kg_m3']:.1f} "
                     f"kg/m^3 gives {rec['bulk_density_kg_m3']:.1f} against the target "
                     f"{c['target_bulk_density_kg_m3']:g} ({c['relative_error_percent']:.2f} %)")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin bulk-box [--preset P] [parameters] [--target-bulk-density X] ...``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("bulk_density_kg_m3", "load_cell_mass_g", "floor_mass_g", "particle_mass_g",
            "solid_fraction")


def flatten(rec: dict) -> dict:
    return {k: (rec.get(k), UNITS[k], None) for k in MEASURES}


TWIN = common.Twin(name=TWIN_NAME, instrument="bulk-density box", presets=PRESETS,
                   condition=None, measures={"bulk_density_kg_m3": "kg m-3"},
                   run_batch=common.unconditioned(run_box_batch, "bulk-density box"),
                   flatten=flatten, values=common.single_value, cli=cli,
                   bench_minutes=10.0)  # fill, tap, weigh, 3 times
