"""The discharge-drop test of Adilet et al. 2021 as a digital twin (``demwarp twin
discharge-drop``).

The seed (``../shared/seeds/adilet2021-fertilizer-sandglass.txt``, section 2.4): between
two acrylic plates 50 mm apart, a container filled with 1640 g of granular fertiliser
stands on a drum; a plug closes the rectangular hole between the container and the drum.
The plug is lifted, the drum turns at 10 rpm and carries the material out through the
hole; it falls onto a collision plate tilted 30 deg from the horizontal and rebounds.
The drum and the plate are PLA or acrylic.  Measured:

- ``discharge_time_s`` DT: the time the drum takes to empty the container.  The seed's
  runs took 42-655 s (its Table 8), beyond a study's budget, so the twin measures the
  steady discharge rate ``discharge_rate_g_s`` over ``record_s`` after a start-up of
  ``startup_s`` and projects DT = fill mass / rate;
- ``collision_height_mm`` CH: the mean of the 36 highest points that rebounding
  particles reach, above the rig's floor (the plate's lower edge).  Each sample of the
  record window finds the particles moving up in free flight below the drum, and the apex
  of each, z + v_z^2 / 2g; a particle's highest apex counts once (with fewer rebounds
  than that, CH is their mean and the record says so).

The seed's targets (Table 7): PLA DT 60 s, CH 235 mm; acrylic DT 140 s, CH 250 mm; its
CCD (Table 8) varies the particle-material mu_s 0.15-0.35 (``wall_mu_s``), mu_r
0.05-0.25 (``wall_mu_r``) and restitution 0.3-0.7 (``wall_restitution``), with the
particle-particle values of the sandglass (mu_s 0.30, mu_r 0.05, e 0.58).

The seed's Fig. 8 has no dimensions in its text.  This twin's (preset fields): a drum of
radius 50 mm whose axis is 0.45 m above the floor, its top moving towards +x; the
container sits on the drum's rising shoulder, upstream of its top: its right wall, which
holds the hole, stands ``hole_offset`` (15 mm) before the top, where the drum's surface
rises at 17 deg towards it, and ends ``hole`` (10 mm) above the surface, which is the hole
the plug closes; its left wall stands ``2 half_width`` (20 mm) further upstream; above 60
deg hopper walls the container widens to 200 mm.  This is a metering geometry: the hole
lies uphill of the top, so that a resting drum holds the material (the heap that forms
beyond the hole stands on the drum's flat top), and only the drum's friction carries it
out, over the top and down the far side (the seed's DT falls twelvefold as the
particle-drum mu_s rises from 0.15 to 0.35).  A container over the top, with its hole on
the downhill side, lets the material run out by gravity over the drum's curved surface
whatever the drum does.  The collision plate, 300 mm long, rises from the floor at 30 deg
under the drum's discharge side, its centre below the point where the drum's surface
turns downwards.
The drum and the plate are of ``rig_material`` (PLA or acrylic, the seed's Table 1) and
take the set's particle-wall values (the CCD's factors); the container and the side
plates are acrylic, and with a PLA rig they keep the seed's particle-acrylic calibration
(Table 10: mu_s 0.266, mu_r 0.08, e 0.531), as the seed's EDEM model gives every
material pair its own values.  Particles that leave the plate are removed.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from demwarp.materials import get_material
from demwarp.model import ModelBuilder, Motion, Wall, spin_up
from demwarp.simulation import Simulation

from . import common
from .sandglass import adilet_distribution

TWIN_NAME = "discharge-drop"
ACRYLIC = get_material("acrylic")
RIG_MATERIALS = ("pla", "acrylic")
HOPPER_SLOPE = math.radians(60.0)      # the container's hopper walls from the horizontal
G = 9.81
TARGETS = {"pla": {"discharge_time_s": 60.0, "collision_height_mm": 235.0},
           "acrylic": {"discharge_time_s": 140.0, "collision_height_mm": 250.0}}
"""The seed's lab targets (Table 7, the mean of five tests) for each rig material."""
ACRYLIC_VALUES = {"wall_mu_s": 0.266, "wall_mu_r": 0.08, "wall_restitution": 0.531}
"""The seed's particle-acrylic calibration (Table 10), which the acrylic container and
side plates keep while a PLA drum and plate are calibrated."""
SANDGLASS_OPTIMUM = {"mu_s": 0.30, "mu_r": 0.05, "restitution": 0.58}
"""The seed's particle-particle calibration by the sandglass (Table 6), which its
discharge-drop CCD holds."""


@dataclass(frozen=True)
class DropPreset(common.Preset):
    """A discharge-drop preset: the particles, the rig [m] and the procedure [s].

    ``fill_mass`` [kg]; ``gap``: the side plates' distance; ``drum_radius``,
    ``drum_height`` (its axis above the floor), ``rpm``; ``half_width``: half the
    container's width at the drum; ``hole_offset``: its right wall (with the hole) before
    the drum's top, upstream (-x); ``hole``: the hole's height; ``hopper_half_width``: the
    container above its 60 deg hopper walls (``half_width`` for none); ``plate_length``,
    ``plate_angle`` [deg]; ``rig_material``: the drum and plate (``pla`` or ``acrylic``);
    ``settle_s``: the fill's settling (the plug then lifts at 0.5 m/s and the drum
    spins up in 0.1 s); ``startup_s``: from the drum's start to the
    record window; ``record_s``: the window; ``sample_s``: its samples for CH;
    ``top_points``: the apexes CH averages."""

    fill_mass: float = 1.640
    gap: float = 0.050
    drum_radius: float = 0.050
    drum_height: float = 0.45
    rpm: float = 10.0
    half_width: float = 0.010
    hole_offset: float = 0.015
    hole: float = 0.010
    hopper_half_width: float = 0.100
    plate_length: float = 0.30
    plate_angle: float = 30.0
    rig_material: str = "pla"
    settle_s: float = 1.5
    startup_s: float = 1.5
    record_s: float = 5.0
    sample_s: float = 0.005
    top_points: int = 36

    def count(self) -> int:
        return max(1, int(round(self.fill_mass / (self.density * self.sizes.mean_volume()))))

    def container(self) -> tuple[float, float, float, float, float, float]:
        """(x_centre, a, A, z_left, z_hole, z_hopper): the container's centre line, its
        half widths at the drum and above the hopper, the height where its left wall
        meets the drum, the hole's top and the hopper's top."""
        a, A = self.half_width, max(self.hopper_half_width, self.half_width)
        x_centre = -(self.hole_offset + a)
        if x_centre - a <= -self.drum_radius:
            raise ValueError(f"the container's left wall (x {x_centre - a:g} m) must stand "
                             f"on the drum (radius {self.drum_radius:g} m)")
        z_left = self.drum_height + math.sqrt(self.drum_radius**2 - (x_centre - a)**2)
        z_hole = self.drum_height + math.sqrt(self.drum_radius**2 - self.hole_offset**2) + self.hole
        return x_centre, a, A, z_left, z_hole, z_hole + (A - a) * math.tan(HOPPER_SLOPE)

    def plate(self) -> tuple[np.ndarray, np.ndarray]:
        """The collision plate's centre and normal: it rises from the floor towards the
        drum (-x), its centre under the point where the drum's surface turns downwards
        (x = R)."""
        theta = math.radians(self.plate_angle)
        return (np.array([self.drum_radius, 0.0, 0.5 * self.plate_length * math.sin(theta)]),
                np.array([math.sin(theta), 0.0, math.cos(theta)]))


_FERTILISER = dict(density=1575.0, youngs=2 * 1.24e7 * 1.25, poisson=0.25)
PRESETS = {
    "paper": DropPreset("paper", "the seed's fill: 1640 g of fertiliser (about 50,700 spheres "
                        "of its 9 size classes, 1-5 mm), shear modulus 1.24e7 Pa, in the rig "
                        "described above", adilet_distribution(), dt=5.0e-6, check_s=0.02,
                        **_FERTILISER),
    "small": DropPreset("small", "200 g of the seed's classes 2-4.5 mm (about 6,000 spheres), "
                        "softer (Y 5e6 Pa), the seed's 50 mm gap, a drum of 35 mm",
                        adilet_distribution(2.0e-3, 4.5e-3), dt=2.0e-5, check_s=0.02,
                        fill_mass=0.200, drum_radius=0.035, drum_height=0.25,
                        half_width=0.008, hole_offset=0.011, hole=0.009,
                        hopper_half_width=0.050,
                        plate_length=0.18, settle_s=0.8, startup_s=1.0, record_s=3.0,
                        density=1575.0, youngs=5.0e6, poisson=0.25),
    "tiny": DropPreset("tiny", "25 g of the seed's classes 2.5-4.5 mm (about 760 spheres), "
                       "soft (Y 5e6 Pa), between plates 20 mm apart, a drum of 25 mm: for "
                       "tests and a laptop in half a minute", adilet_distribution(2.5e-3, 4.5e-3),
                       dt=3.0e-5, check_s=0.02, fill_mass=0.025, gap=0.020,
                       drum_radius=0.025, drum_height=0.14, half_width=0.0055,
                       hole_offset=0.009, hole=0.008,
                       hopper_half_width=0.020, plate_length=0.10, settle_s=0.35,
                       startup_s=0.45, record_s=2.0, top_points=12, density=1575.0,
                       youngs=5.0e6, poisson=0.25),
}


def get_preset(name) -> DropPreset:
    return common.get_preset(PRESETS, name, "discharge-drop")


def rig_walls(p: DropPreset, top: float, open_at: float, d_min: float, d_max: float) -> list:
    """The rig's walls: the side plates, the drum, the container on the drum's rising
    shoulder (with the hole in its right wall, before the drum's top, which moves
    towards +x), the plug and the collision plate."""
    rig = get_material(p.rig_material)
    y0 = -0.5 * p.gap
    zc = p.drum_height
    xc, a, A, z_left, z_hole, z_hopper = p.container()
    walls = [Wall.plane([0, y0, 0], [0, 1, 0], material=ACRYLIC, name="front plate"),
             Wall.plane([0, -y0, 0], [0, -1, 0], material=ACRYLIC, name="back plate"),
             Wall.cylinder([0, y0, zc], [0, 1, 0], p.drum_radius, p.gap, material=rig,
                           name="drum", schedule=spin_up(p.rpm, 0.1, start=open_at, steps=5))]

    def upright(x, z_lo, z_hi, name):
        return Wall.rectangle([x, 0, 0.5 * (z_lo + z_hi)], [1, 0, 0], [0, 1, 0], p.gap,
                              z_hi - z_lo, material=ACRYLIC, name=name)

    bottom = z_left - 0.3 * p.hole           # the left wall reaches into the drum
    if A > a:
        # the left wall up to the hole's top, 60 deg hopper walls from there (the right
        # one from the hole's top edge) to the upright walls at xc +- A
        walls.append(upright(xc - a, bottom, z_hole, "left wall"))
        run = (A - a) / math.cos(HOPPER_SLOPE)
        for side in (-1.0, 1.0):
            mid = [xc + side * 0.5 * (a + A), 0, 0.5 * (z_hole + z_hopper)]
            walls.append(Wall.rectangle(mid, [-side * math.sin(HOPPER_SLOPE), 0,
                                              math.cos(HOPPER_SLOPE)],
                                        [0, 1, 0], p.gap, run, material=ACRYLIC,
                                        name="hopper left" if side < 0 else "hopper right"))
        walls += [upright(xc - A, z_hopper, top, "upper left"),
                  upright(xc + A, z_hopper, top, "upper right")]
    else:
        walls += [upright(xc - a, bottom, top, "left wall"),
                  upright(xc + a, z_hole, top, "right wall")]
    plug_x = xc + a + 0.3 * d_min
    plug_low = z_hole - 1.3 * p.hole         # the plug reaches into the drum under the hole
    walls.append(Wall.rectangle([plug_x, 0, 0.5 * (plug_low + z_hole)], [1, 0, 0],
                                [0, 1, 0], p.gap, z_hole - plug_low,
                                material=ACRYLIC, name="plug",
                                schedule=(Motion(open_at, velocity=(0, 0, 0.5)),
                                          Motion(open_at + 2 * (p.hole + d_max) / 0.5,
                                                 velocity=(0, 0, 0)))))
    centre, normal = p.plate()
    walls.append(Wall.rectangle(centre, normal, [0, 1, 0], p.gap, p.plate_length,
                                material=rig, name="collision plate"))
    return walls


def run_drop_batch(parameter_sets, preset="tiny", seeds=0, *, device=None,
                   progress=None) -> list[dict]:
    """One record per parameter set: fill the closed container, lift the plug and start
    the drum at a fixed time in every world, and after the start-up measure the rate
    and the rebounds over the record window."""
    p = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, p)
    seeds = common.seed_list(seeds, len(sets))
    rig = get_material(p.rig_material)
    grouped = common.split_by_time_step(run_drop_batch, p, sets, seeds, walls=[ACRYLIC, rig],
                                        device=device, progress=progress)
    if grouped is not None:
        return grouped
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    open_at = p.settle_s
    xc, a, A, _, z_hole, z_hopper = p.container()
    zc = p.drum_height
    z_fill = max(z_hopper, zc + p.drum_radius)
    b = ModelBuilder()
    n = p.count()
    rigs = []
    for params, seed in zip(sets, seeds):
        sizes = common.particle_sizes(p, params)
        rng = np.random.default_rng(seed)
        d = sizes.sample(n, rng)
        reach = d * common.particle_shape(params).extent
        margin = 0.05 * d.max()
        x = common.box_fill(n, reach, [xc - A + margin, -0.5 * p.gap + margin, z_fill],
                            [xc + A - margin, 0.5 * p.gap - margin], rng)
        top = float(x[:, 2].max()) + reach.max()
        walls = rig_walls(p, top, open_at, float(d.min()), float(d.max()))
        if p.rig_material != "acrylic":
            # the acrylic parts keep the seed's calibrated particle-acrylic values; the
            # set's particle-material values are the drum's and the plate's
            fixed = common.wall_law(dict(params, **ACRYLIC_VALUES))
            walls = [replace(w, law=fixed) if w.material is ACRYLIC else w for w in walls]
        rigs.append(walls)
        span = max(A - xc, p.drum_radius + p.plate_length) + 0.05
        b.add_world(x, 0.5 * d, material=common.particle_material(p, params),
                    law=common.contact_law(params), wall_law=common.wall_law(params),
                    body=common.body_forces(params), walls=walls,
                    box=([-span, -0.5 * p.gap - 0.01, -0.02], [span, 0.5 * p.gap + 0.01,
                                                              top + 0.02]),
                    **common.shape_arguments(params, n, rng))
    dt = common.time_step_of(p, sets[0], walls=[ACRYLIC, rig])
    sim = Simulation(b.finalize(), dt=dt, device=device)
    nw = len(sets)
    sim.run(open_at + p.startup_s)
    say(f"filled and started: t = {sim.time:.2f} s")
    slices = [sim.model.world_slice(w) for w in range(nw)]
    mass = [sim.model.mass[sl] for sl in slices]

    def in_container():
        """Each world's particles above the hole's top, or before the hole's wall."""
        x = sim.positions()
        inside = sim.active() & (x[:, 2] > zc) & ((x[:, 2] > z_hole) | (x[:, 0] < xc + a))
        return [inside[sl] for sl in slices]

    start = [float(mass[w][c].sum()) for w, c in enumerate(in_container())]
    t_start = sim.time
    apex = [np.full(n, -np.inf) for _ in range(nw)]
    chunk = max(1, int(round(p.sample_s / dt)))
    plate_point, normal = p.plate()
    bodies = [sim.model.particle_slice(w) for w in range(nw)]
    while sim.time - t_start < p.record_s - 1e-12:
        sim.step(chunk)
        now = sim.bodies()          # the particles' centres (of clumps: their bodies')
        x, v, r = now["positions"], now["velocities"], now["radii"]
        free = (now["active"] & (v[:, 2] > 0) & (x[:, 2] < zc - p.drum_radius - r)
                & ((x - plate_point) @ normal > 2 * r) & (x[:, 0] > xc + a))
        reach = np.where(free, x[:, 2] + v[:, 2] ** 2 / (2 * G), -np.inf)
        for w, sl in enumerate(bodies):
            np.maximum(apex[w], reach[sl], out=apex[w])
        say(f"recording: t = {sim.time:.2f} s")
    window = sim.time - t_start
    inside = in_container()
    x_end, act_end = sim.positions(), sim.active()
    wall_s = time.perf_counter() - t0
    out = []
    for w, (params, seed) in enumerate(zip(sets, seeds)):
        fill_g = 1e3 * float(mass[w].sum())
        left = float(mass[w][inside[w]].sum())
        rate = 1e3 * (start[w] - left) / window
        tops = np.sort(apex[w][np.isfinite(apex[w])])[-int(p.top_points):]
        status, reason = "ok", ""
        if rate <= 0:
            status, reason = "blocked", "nothing left the container in the record window"
        elif len(tops) == 0:
            status, reason = "no rebounds", "no particle rebounded from the plate"
        elif len(tops) < p.top_points:
            reason = (f"CH is the mean of {len(tops)} rebounds, fewer than the preset's "
                      f"{p.top_points}")
        out.append(common.make_record(
            TWIN_NAME, p, params, seed, simulated_s=sim.time, wall_s=wall_s,
            device=str(sim.device), n_particles=n, status=status, base=PRESETS["paper"],
            units=UNITS, dt_s=dt, reason=reason, rig_material=p.rig_material,
            fill_mass_g=fill_g, discharge_rate_g_s=rate,
            discharge_time_s=fill_g / rate if rate > 0 else None,
            collision_height_mm=1e3 * float(np.mean(tops)) if len(tops) else None,
            rebounds=int(np.isfinite(apex[w]).sum()),
            final={"positions": x_end[slices[w]][act_end[slices[w]]],
                   "radii": sim.model.radius[slices[w]][act_end[slices[w]]],
                   "apex_mm": 1e3 * tops,
                   "walls": [wall for wall in rigs[w] if wall.name != "plug"]}))
    return out


UNITS = {"discharge_time_s": "s", "discharge_rate_g_s": "g s-1", "collision_height_mm": "mm",
         "fill_mass_g": "g", "rebounds": "1", "dt_s": "s"}


# ----------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------
def write_outputs(record: dict, directory) -> list:
    """``--out``: a figure (the rig from the side at the end of the record window, and
    the apexes CH averages), the particles and the walls as VTK; returns the paths."""
    fin = record["final"]
    p = get_preset(record["preset"]).with_(rig_material=record["rig_material"])

    def draw(axes):
        side, tops = axes
        common.draw_side_view(side, fin["positions"], fin["radii"])
        xc, _, A = p.container()[:3]
        side.set_xlim((xc - A) * 1e3 - 10,
                      (p.drum_radius + p.plate_length) * 1e3)
        side.set_ylim(0, None)
        side.set_title(f"discharging: {record['discharge_rate_g_s']:.2f} g/s", fontsize=9)
        tops.plot(np.arange(len(fin["apex_mm"])), fin["apex_mm"], "o", ms=3)
        tops.axhline(record["collision_height_mm"] or 0, color="r",
                     label=f"CH {record['collision_height_mm'] or 0:.1f} mm")
        tops.set_xlabel("rank")
        tops.set_ylabel("apex above the floor [mm]")
        tops.legend(fontsize=8)
        tops.set_title(f"the {p.top_points} highest rebounds", fontsize=9)

    return common.write_rig_outputs(record, directory, "discharge_drop", fin["walls"], draw,
                                    panels=2, extent=p.plate_length)


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = common.twin_parser("discharge-drop", "discharge-drop test (Adilet et al. 2021): "
                                             "discharge time and collision height", PRESETS)
    p.add_argument("--rig-material", default=None, choices=RIG_MATERIALS,
                   help="the drum and the collision plate (default: the preset's, pla)")
    return p


def _from_args(args) -> dict:
    params = common.parameters_from_args(args)
    preset = get_preset(args.preset)
    if args.rig_material:
        preset = preset.with_(rig_material=args.rig_material)
    rec = run_drop_batch([params], preset, args.seed, device=args.device,
                         progress=args.progress)[0]
    return common.with_outputs(rec, args, write_outputs)


def summary(rec: dict) -> str:
    target = TARGETS[rec["rig_material"]]
    dt = rec["discharge_time_s"]
    ch = rec["collision_height_mm"]
    lines = [f"discharge-drop ({rec['preset']}, {rec['rig_material']}, seed {rec['seed']}, "
             f"{rec['n_particles']} spheres, {rec['fill_mass_g']:.1f} g) on {rec['device']}: "
             f"{rec['simulated_s']:.2f} s simulated in {rec['wall_s']:.1f} s",
             f"  discharge {rec['discharge_rate_g_s']:.2f} g/s, so DT "
             f"{'-' if dt is None else format(dt, '.1f')} s; collision height "
             f"{'-' if ch is None else format(ch, '.1f')} mm ({rec['rebounds']} rebounds) "
             f"(the seed's lab: {target['discharge_time_s']:g} s, "
             f"{target['collision_height_mm']:g} mm at paper)"]
    if rec["status"] != "ok":
        lines.append(f"  {rec['status'].upper()}: {rec['reason']}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin discharge-drop [--preset P] [--rig-material M] [parameters] ...``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("discharge_time_s", "discharge_rate_g_s", "collision_height_mm", "rebounds")


def flatten(rec: dict) -> dict:
    return {k: (rec.get(k), UNITS[k], None) for k in MEASURES}


TWIN = common.Twin(name=TWIN_NAME, instrument="discharge-drop", presets=PRESETS,
                   condition=None,
                   measures={"discharge_time_s": "s", "collision_height_mm": "mm"},
                   run_batch=common.unconditioned(run_drop_batch, "discharge-drop"),
                   flatten=flatten, values=common.single_value, cli=cli,
                   bench_minutes=20.0)  # 3 drum discharges of 1-2 min, refilling between
