"""The sandglass test of Adilet et al. 2021 as a digital twin (``demwarp twin sandglass``).

The seed (``../shared/seeds/adilet2021-fertilizer-sandglass.txt``, section 2.3): granular
fertiliser rests in an upper vessel whose central hole is surrounded by a ring of the
same inner radius, 5 mm high, and closed from below by a left and a right plug.  The
plugs slide away at 0.5 m/s; the material runs out through the hole, falls onto an inner
vessel standing on a micro load cell, fills it and forms a conical pile, and the excess
falls past it.  Measured, each as the seed does:

- ``discharge_mass_g`` DM: the fill's mass less what is left in the upper vessel
  (``discharge_fraction``: DM over the fill, the seed's 1285 of 1837 g is 0.70, which
  compares across presets);
- ``discharge_time_s`` DT: from the first to the last particle leaving the upper vessel
  (the seed's high-speed camera); ``discharge_time_load_cell_s``: the seed's load-cell
  method, from the first load on the inner vessel until its signal stops fluctuating
  (it stays within 2 % of its final value);
- ``angle_of_repose_deg`` AoR: straight lines fitted to the pile's outline in 4 side
  views, over the points between ``fit_near`` and ``fit_far`` of the inner vessel's
  radius from its edge (the seed: "up to 30 mm from the edge of the vessel");
- ``pile_height_mm`` H: the mean of the 5 highest points of the pile above the inner
  vessel's rim.

The seed's lab targets: DM 1285 g, DT 7.0 s, AoR 29.26 deg, H 20.96 mm (Table 3); its
CCD (Table 4) varies the particle-particle mu_s 0.2-0.6, mu_r 0.05-0.25 and restitution
0.2-0.6.

The seed's Fig. 2 (the apparatus) has no dimensions in its text.  This twin's (preset
fields, all acrylic, the seed's Table 1): an upper vessel of radius 75 mm with a hole of
radius 15 mm (the radius for which Beverloo's law, C 0.58, k 1.5, gives the seed's
discharge of about 1.3 kg in 7 s); the hole's ring; the inner vessel's rim 100 mm below
the upper vessel's floor; the inner vessel of radius 37.5 mm at its rim (a cone of the
target's 29.26 deg standing on that rim is the target's 20.96 mm high), 30 mm deep, its
upper 5 mm tilted inwards at 45 deg as in the seed; particles falling past it are removed.

The fill: the seed's 9 size classes (1-5 mm, number fractions 0.1 ... 0.4 %) and 1837 g.
The seed says 40,000 particles weighed 1837 g, but 40,000 spheres of those classes at
1575 kg/m^3 weigh 1294 g (their mean mass is 32.3 mg, not 45.9); the twin keeps the mass,
which the measures are (about 56,800 particles at ``paper``).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from demwarp.materials import SizeDistribution, get_material
from demwarp.model import ModelBuilder, Motion, Wall, lattice_fill
from demwarp.simulation import Simulation

from . import common, measure

TWIN_NAME = "sandglass"
ACRYLIC = get_material("acrylic")    # every part of the seed's rig
G = 9.81
# wall slots of every world
PLATE, RING, VESSEL, LEFT_PLUG, RIGHT_PLUG, INNER_BASE, INNER_WALL, INNER_LIP = range(8)
LOAD_CELL = (INNER_BASE, INNER_WALL, INNER_LIP)


def adilet_distribution(lo: float = 1.0e-3, hi: float = 5.0e-3) -> SizeDistribution:
    """The seed's 9 size classes, 1 to 5 mm in steps of 0.5 mm, with number fractions
    0.1, 0.8, 1.7, 19, 26, 30, 16, 6 and 0.4 %, keeping the classes from ``lo`` to ``hi``."""
    d = np.arange(1.0, 5.01, 0.5) * 1e-3
    f = np.array([0.1, 0.8, 1.7, 19, 26, 30, 16, 6, 0.4])
    keep = (d >= lo - 1e-9) & (d <= hi + 1e-9)
    return SizeDistribution(tuple(d[keep]), tuple(f[keep] / f[keep].sum()))


@dataclass(frozen=True)
class SandglassPreset(common.Preset):
    """A sandglass preset: the particles, the apparatus [m] and the procedure [s].

    ``fill_mass`` [kg]: the fill (the particle count follows from the sizes);
    ``upper_radius``, ``hole_radius``, ``ring_height``: the upper vessel;
    ``drop``: the upper vessel's floor above the inner vessel's rim; ``inner_radius``
    (at its rim), ``inner_depth``, ``lip`` (the inward 45 deg part): the inner vessel;
    ``plug_speed`` [m/s]; ``settle_s``: the fill's settling before the plugs open;
    ``discharge_s``: at most, for the discharge; ``quiet_s``, ``trickle``: the discharge
    has ended when less than ``trickle`` of the fill has left in the last ``quiet_s`` (the
    last particles of a frictional discharge creep out one by one for long after the
    flow has stopped, so "the last particle" needs a threshold); ``rest_s``: at most, for
    the pile to come to rest; ``fit_near``, ``fit_far``: the AoR's band, in fractions of
    ``inner_radius`` from the vessel's edge; ``views``; ``px_per_m``: the side views'
    resolution."""

    fill_mass: float = 1.837
    upper_radius: float = 0.075
    hole_radius: float = 0.015
    ring_height: float = 0.005
    drop: float = 0.100
    inner_radius: float = 0.0375
    inner_depth: float = 0.030
    lip: float = 0.005
    plug_speed: float = 0.5
    settle_s: float = 1.5
    discharge_s: float = 20.0
    quiet_s: float = 0.5
    trickle: float = 0.005
    rest_s: float = 2.0
    fit_near: float = 0.1
    fit_far: float = 0.8
    views: int = 4
    px_per_m: float = 10000.0

    def count(self, sizes: SizeDistribution | None = None) -> int:
        """The particles of ``fill_mass`` (of the preset's sizes or ``sizes``)."""
        sizes = self.sizes if sizes is None else sizes
        return max(1, int(round(self.fill_mass / (self.density * sizes.mean_volume()))))


_FERTILISER = dict(density=1575.0, youngs=2 * 1.24e7 * 1.25, poisson=0.25)
PRESETS = {
    "paper": SandglassPreset("paper", "the seed's fill: 1837 g of fertiliser (about 56,800 "
                             "spheres of its 9 size classes, 1-5 mm), shear modulus 1.24e7 "
                             "Pa, in the apparatus described above", adilet_distribution(),
                             dt=5.0e-6, rest_speed=0.01, check_s=0.02, **_FERTILISER),
    "small": SandglassPreset("small", "300 g of the seed's classes 2-4.5 mm (about 9,000 "
                             "spheres), softer (Y 5e6 Pa), in the apparatus at 0.6 scale",
                             adilet_distribution(2.0e-3, 4.5e-3), dt=2.0e-5, rest_speed=0.01,
                             check_s=0.02, fill_mass=0.300, upper_radius=0.045,
                             hole_radius=0.010, ring_height=0.004, drop=0.060,
                             inner_radius=0.0225, inner_depth=0.018, lip=0.003,
                             settle_s=1.0, discharge_s=10.0, quiet_s=0.3, rest_s=1.0,
                             density=1575.0, youngs=5.0e6, poisson=0.25),
    "tiny": SandglassPreset("tiny", "30 g of the seed's classes 2.5-4.5 mm (about 900 "
                            "spheres), soft (Y 5e6 Pa), in a narrow apparatus: for tests and a "
                            "laptop in half a minute", adilet_distribution(2.5e-3, 4.5e-3),
                            dt=3.0e-5, rest_speed=0.02, check_s=0.02, fill_mass=0.030,
                            upper_radius=0.018, hole_radius=0.0085, ring_height=0.003,
                            drop=0.030, inner_radius=0.014, inner_depth=0.006, lip=0.002,
                            settle_s=0.35, discharge_s=3.0, quiet_s=0.2, rest_s=0.6,
                            density=1575.0, youngs=5.0e6, poisson=0.25),
}


def get_preset(name) -> SandglassPreset:
    return common.get_preset(PRESETS, name, "sandglass")


def _walls(p: SandglassPreset, z_up: float, top: float, open_at: float, d_min: float,
           d_max: float) -> list:
    """The rig, in the order of the wall slots above."""
    z_rim = p.inner_depth
    outer = p.inner_radius + p.lip
    plug = 1.25 * p.hole_radius
    z_plug = z_up - 0.3 * d_min
    travel = p.hole_radius + plug + d_max
    walls = [Wall.disc([0, 0, z_up], [0, 0, 1], p.upper_radius, hole=p.hole_radius,
                       material=ACRYLIC, name="floor"),
             Wall.cylinder([0, 0, z_up], [0, 0, 1], p.hole_radius, p.ring_height,
                           material=ACRYLIC, name="ring"),
             Wall.cylinder([0, 0, z_up], [0, 0, 1], p.upper_radius, top - z_up,
                           material=ACRYLIC, name="upper vessel")]
    for side, name in ((-1.0, "left plug"), (1.0, "right plug")):
        walls.append(Wall.rectangle([0.5 * side * plug, 0, z_plug], [0, 0, 1], [1, 0, 0],
                                    plug, 2 * plug, material=ACRYLIC, name=name,
                                    schedule=(Motion(open_at, velocity=(side * p.plug_speed,
                                                                        0, 0)),
                                              Motion(open_at + travel / p.plug_speed,
                                                     velocity=(0, 0, 0)))))
    walls += [Wall.disc([0, 0, 0], [0, 0, 1], outer, material=ACRYLIC, name="inner floor"),
              Wall.cylinder([0, 0, 0], [0, 0, 1], outer, z_rim - p.lip, material=ACRYLIC,
                            name="inner vessel"),
              Wall.cone([0, 0, z_rim - p.lip], [0, 0, 1], outer, p.inner_radius, p.lip,
                        material=ACRYLIC, name="inner lip")]
    return walls


def run_sandglass_batch(parameter_sets, preset="tiny", seeds=0, *, device=None,
                        progress=None) -> list[dict]:
    """One record per parameter set: fill the closed upper vessel, open the plugs at a
    fixed time in every world, follow each world's discharge (the upper vessel's content
    and the load cell every ``check_s``) until it has ended, then its pile until at rest,
    and measure it."""
    p = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, p)
    seeds = common.seed_list(seeds, len(sets))
    grouped = common.split_by_time_step(run_sandglass_batch, p, sets, seeds, walls=[ACRYLIC],
                                        device=device, progress=progress)
    if grouped is not None:
        return grouped
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    open_at = p.settle_s
    z_up = p.inner_depth + p.drop
    b = ModelBuilder()
    fills, rigs = [], []
    for params, seed in zip(sets, seeds):
        sizes = common.particle_sizes(p, params)
        rng = np.random.default_rng(seed)
        n = p.count(sizes)
        d = sizes.sample(n, rng)
        reach = d * common.particle_shape(params).extent
        x = lattice_fill(n, reach, radius=p.upper_radius - 0.05 * d.max(),
                         z0=z_up + p.ring_height, rng=rng, jitter=0.05, gap=1.02)
        top = float(x[:, 2].max()) + reach.max()
        walls = _walls(p, z_up, top, open_at, float(d.min()), float(d.max()))
        rigs.append([wall for k, wall in enumerate(walls)
                     if k not in (LEFT_PLUG, RIGHT_PLUG)])     # the plugs have slid away
        span = p.upper_radius + 0.02
        b.add_world(x, 0.5 * d, material=common.particle_material(p, params),
                    law=common.contact_law(params), wall_law=common.wall_law(params),
                    body=common.body_forces(params), walls=walls,
                    box=([-span, -span, -0.01], [span, span, top + 0.02]),
                    **common.shape_arguments(params, n, rng))
        fills.append(n)
    dt = common.time_step_of(p, sets[0], walls=[ACRYLIC])
    sim = Simulation(b.finalize(), dt=dt, device=device)
    nw = len(sets)
    slices = [sim.model.world_slice(w) for w in range(nw)]
    mass = [sim.model.mass[sl] for sl in slices]
    sim.run(open_at)
    say(f"filled: t = {sim.time:.2f} s, plugs open")

    def upper_all(x, act):
        """Each world's particles in the upper vessel (``x``, ``act``: the state, read
        once per sample)."""
        inside = act & (x[:, 2] > z_up - 0.5 * p.sizes.d_min)
        return [inside[sl] for sl in slices]

    # each world is followed on its own clock, so that its record does not depend on
    # what else is in the batch: "discharging" until less than `trickle` of the fill
    # has left in the last quiet_s (its DM, DT and load-cell series end there, as the
    # seed closes the plugs), then
    # "settling" until the inner vessel's content is at rest (its pile is taken then)
    chunk = max(1, int(round(p.check_s / dt)))
    times, left_upper, load = [], [], []
    first_leave = np.full(nw, np.nan)
    window = max(1, int(round(p.quiet_s / p.check_s)))
    fill_mass = np.array([float(m.sum()) for m in mass])
    end_sample = np.full(nw, -1)                 # the sample at which the discharge ended
    ended = np.zeros(nw, bool)
    limited = np.zeros(nw, bool)                 # ended by the time limit
    done = np.zeros(nw, bool)
    at_rest = np.zeros(nw, bool)
    piles = [None] * nw
    full = np.array([u.sum() for u in upper_all(sim.positions(), sim.active())])
    vessel = p.inner_radius + p.lip + p.sizes.d_max

    def pile_energy(x, act):
        """Each world's kinetic energy per particle of the inner vessel's content, the
        fastest 1 % left out: the pile is at rest when that is, whatever still creeps
        out of the upper vessel and falls onto it one particle at a time."""
        v = sim.velocities()
        e = 0.5 * sim.model.mass * np.einsum("ij,ij->i", v, v)
        on = act & (np.hypot(x[:, 0], x[:, 1]) < vessel) & \
            (x[:, 2] < p.inner_depth + p.inner_radius)
        out = []
        for sl in slices:
            here = np.sort(e[sl][on[sl]])
            keep = here[:len(here) - int(np.ceil(0.01 * len(here)))]
            out.append(float(keep.mean()) if len(keep) else 0.0)
        return np.array(out)

    threshold = p.rest_energy()
    while True:
        sim.record_wall_loads()
        sim.step(chunk)
        t = sim.time - open_at
        times.append(t)
        x_all, act_all = sim.positions(), sim.active()
        up = upper_all(x_all, act_all)
        counts = np.array([u.sum() for u in up])
        first_leave[(counts < full) & ~np.isfinite(first_leave)] = t
        left_upper.append([float(mass[w][up[w]].sum()) for w in range(nw)])
        load.append(-sim.wall_loads(None)[0][:, list(LOAD_CELL), 2].sum(axis=1) / G)
        back = max(0, len(times) - 1 - window)
        recent = np.array(left_upper[back]) - np.array(left_upper[-1])
        flowing = np.isfinite(first_leave)
        quiet = flowing & (t - first_leave >= p.quiet_s) & (recent < p.trickle * fill_mass)
        arched = ~flowing & (t >= p.quiet_s + 2 * p.hole_radius / p.plug_speed)
        new = ~ended & (quiet | arched | (t >= p.discharge_s))
        end_sample[new] = len(times) - 1
        limited[new] = ~(quiet | arched)[new]
        ended |= new
        energy = pile_energy(x_all, act_all) if np.any(ended & ~done) else None
        for w in np.flatnonzero(ended & ~done):
            rested = energy[w] < threshold
            if rested or t - times[end_sample[w]] >= p.rest_s:
                sl = slices[w]
                act = act_all[sl]
                piles[w] = (x_all[sl][act], sim.model.radius[sl][act], t)
                at_rest[w], done[w] = rested, True
        if done.all():
            break
        say(f"t = {sim.time:.2f} s: {int((~ended).sum())} of {nw} worlds discharging, "
            f"{int((ended & ~done).sum())} settling")
    say(f"all at rest or timed out: t = {sim.time:.2f} s")
    wall_s = time.perf_counter() - t0
    times = np.array(times)
    left_upper, load = np.array(left_upper), np.array(load)
    out = []
    for w, (params, seed) in enumerate(zip(sets, seeds)):
        k = end_sample[w] + 1
        x, r, t_end = piles[w]
        fill_g = 1e3 * float(mass[w].sum())
        dm = fill_g - 1e3 * left_upper[k - 1, w]
        dt_camera = _camera_time(times[:k], left_upper[:k, w], 0 if limited[w] else window)
        dt_cell = _load_cell_time(times[:k], load[:k, w], load[k - 1, w],
                                  p.mean_particle_mass())
        pile = measure_pile(x, r, p)
        status, reason = "ok", ""
        if limited[w]:
            status, reason = "timeout", (f"still discharging {p.discharge_s:g} s after the "
                                         f"plugs opened")
        elif not at_rest[w]:
            status, reason = "timeout", f"the pile not at rest {p.rest_s:g} s after the discharge"
        if dm < 0.02 * fill_g:
            status, reason = "blocked", (f"the outlet arched: {dm:.1f} g of {fill_g:.1f} g "
                                         f"left the upper vessel")
        out.append(common.make_record(
            TWIN_NAME, p, params, seed, simulated_s=open_at + t_end, wall_s=wall_s,
            device=str(sim.device), n_particles=fills[w], status=status,
            base=PRESETS["paper"], units=UNITS, dt_s=dt, reason=reason,
            discharge_mass_g=dm, discharge_fraction=dm / fill_g, discharge_time_s=dt_camera,
            discharge_time_load_cell_s=dt_cell, fill_mass_g=fill_g,
            inner_vessel_mass_g=1e3 * load[k - 1, w], **pile,
            final={"positions": x, "radii": r, "walls": rigs[w], "times_s": times[:k],
                   "upper_mass_g": 1e3 * left_upper[:k, w], "load_cell_g": 1e3 * load[:k, w]}))
    return out


def _camera_time(times: np.ndarray, upper_mass: np.ndarray, window: int = 0) -> float:
    """First to last particle leaving: from the start of the first sampling interval in
    which the upper vessel's content fell to the end of the last one, less the final
    ``window`` samples (the quiet window that ended the discharge); NaN if nothing left."""
    prior = np.concatenate([[upper_mass[0] if len(upper_mass) else 0.0], upper_mass[:-1]])
    fell = np.flatnonzero(upper_mass < prior - 1e-12)
    if len(times) < 2 or fell.size == 0:
        return math.nan
    step = float(times[1] - times[0])
    last = fell[-1] if window == 0 else max(fell[0], len(times) - 1 - window)
    return float(times[last] - times[fell[0]] + step)


def _load_cell_time(times: np.ndarray, load: np.ndarray, final: float,
                    particle_mass: float) -> float:
    """The load-cell discharge time: from the first load above one mean particle's weight
    to the end of the last sample more than 2 % (or 3 mean particles) off the final
    reading (NaN if the cell never read a load)."""
    on = np.flatnonzero(load > particle_mass)
    if on.size == 0 or len(times) < 2:
        return math.nan
    step = float(times[1] - times[0])
    off = np.flatnonzero(np.abs(load - final) > max(0.02 * abs(final), 3 * particle_mass))
    end = times[off[-1]] if off.size else times[on[0]]
    return float(end - (times[on[0]] - step))


def pile_particles(positions, radii, p: SandglassPreset):
    """The spheres of the pile on the inner vessel, z measured from its rim."""
    rim = p.inner_depth
    on = (np.hypot(positions[:, 0], positions[:, 1]) < p.inner_radius + radii) & \
         (positions[:, 2] + radii > rim) & (positions[:, 2] < rim + 0.5 * p.drop)
    return positions[on] - [0.0, 0.0, rim], radii[on]


def measure_pile(positions, radii, p: SandglassPreset) -> dict:
    """The pile on the inner vessel: AoR by edge-band line fits in ``p.views`` side
    views, and H, the mean top of its 5 highest spheres above the rim (None where the
    vessel holds no pile)."""
    x, r = pile_particles(positions, radii, p)
    tops = np.sort(x[:, 2] + r)[-5:]
    out = {"angle_of_repose_deg": None, "angle_of_repose_views_deg": [],
           "pile_height_mm": 1e3 * float(np.mean(tops)) if len(tops) else None}
    if len(r) < 10:
        return out
    views = []
    for k in range(int(p.views)):
        img = measure.heap_silhouette(x, r, math.pi * k / p.views, 2 * p.inner_radius,
                                      p.px_per_m)
        u, h = measure.silhouette_profile(img, p.px_per_m, 2 * p.inner_radius)
        try:
            views.append(measure.edge_band_angle(u, h, p.inner_radius,
                                                 p.fit_near * p.inner_radius,
                                                 p.fit_far * p.inner_radius))
        except ValueError:
            views.append(math.nan)
    good = [v for v in views if math.isfinite(v)]
    out["angle_of_repose_views_deg"] = views
    out["angle_of_repose_deg"] = float(np.mean(good)) if good else None
    return out


UNITS = {"discharge_mass_g": "g", "discharge_fraction": "1", "discharge_time_s": "s",
         "discharge_time_load_cell_s": "s",
         "fill_mass_g": "g", "inner_vessel_mass_g": "g", "angle_of_repose_deg": "deg",
         "angle_of_repose_views_deg": "deg", "pile_height_mm": "mm", "dt_s": "s"}
TARGETS = {"discharge_mass_g": 1285.0, "discharge_time_s": 7.0, "angle_of_repose_deg": 29.26,
           "pile_height_mm": 20.96}
"""The seed's lab targets (Table 3, the mean of five tests)."""


# ----------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------
def write_outputs(record: dict, directory) -> list:
    """``--out``: a figure (the rig from the side, the pile's first view with its fitted
    band, the upper vessel's content and the load cell against time), the final
    particles and the walls as VTK; returns the paths written."""
    fin = record["final"]
    p = get_preset(record["preset"])

    def draw(axes):
        side, pile, trace = axes
        common.draw_side_view(side, fin["positions"], fin["radii"])
        side.set_title("the rig at the end (x-z)", fontsize=9)
        x, r = pile_particles(fin["positions"], fin["radii"], p)
        img = measure.heap_silhouette(x, r, 0.0, 2 * p.inner_radius, p.px_per_m)
        pile.imshow(img, cmap="Greys", interpolation="nearest",
                    extent=[-p.inner_radius * 1e3, p.inner_radius * 1e3, 0,
                            img.shape[0] / p.px_per_m * 1e3])
        ang = (record["angle_of_repose_views_deg"] or [math.nan])[0]
        pile.set_title(f"pile, view 0: {ang:.1f} deg; H {record['pile_height_mm'] or 0:.1f} mm",
                       fontsize=9)
        pile.set_xlabel("mm")
        trace.plot(fin["times_s"], fin["upper_mass_g"], label="upper vessel")
        trace.plot(fin["times_s"], fin["load_cell_g"], label="load cell")
        trace.set_xlabel("time after the plugs open [s]")
        trace.set_ylabel("g")
        trace.set_title(f"DM {record['discharge_mass_g']:.1f} g, DT "
                        f"{record['discharge_time_s']:.2f} s", fontsize=9)
        trace.legend(fontsize=8)

    return common.write_rig_outputs(record, directory, TWIN_NAME, fin["walls"], draw,
                                    panels=3, extent=p.upper_radius)


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    return common.twin_parser("sandglass", "sandglass test (Adilet et al. 2021): discharge "
                                           "mass and time, the pile's angle and height", PRESETS)


def _from_args(args) -> dict:
    rec = run_sandglass_batch([common.parameters_from_args(args)], args.preset, args.seed,
                              device=args.device, progress=args.progress)[0]
    return common.with_outputs(rec, args, write_outputs)


def _fmt(value, spec: str) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def summary(rec: dict) -> str:
    lines = [f"sandglass ({rec['preset']}, seed {rec['seed']}, {rec['n_particles']} spheres, "
             f"{rec['fill_mass_g']:.1f} g) on {rec['device']}: {rec['simulated_s']:.2f} s "
             f"simulated in {rec['wall_s']:.1f} s",
             f"  discharge mass {rec['discharge_mass_g']:.1f} g in "
             f"{_fmt(rec['discharge_time_s'], '.2f')} s (load cell "
             f"{_fmt(rec['discharge_time_load_cell_s'], '.2f')} s); pile angle "
             f"{_fmt(rec['angle_of_repose_deg'], '.2f')} deg, height "
             f"{_fmt(rec['pile_height_mm'], '.1f')} mm "
             f"(the seed's lab: 1285 g, 7.0 s, 29.26 deg, 20.96 mm at paper)"]
    if rec["status"] != "ok":
        lines.append(f"  {rec['status'].upper()}: {rec['reason']}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin sandglass [--preset P] [parameters] ...``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("discharge_mass_g", "discharge_fraction", "discharge_time_s",
            "discharge_time_load_cell_s",
            "angle_of_repose_deg", "pile_height_mm", "inner_vessel_mass_g")


def flatten(rec: dict) -> dict:
    out = {k: (rec.get(k), UNITS[k], None) for k in MEASURES}
    out["angle_of_repose_views_deg"] = (rec.get("angle_of_repose_views_deg"), "deg", "view")
    return out


TWIN = common.Twin(name=TWIN_NAME, instrument="sandglass", presets=PRESETS, condition=None,
                   measures={k: UNITS[k] for k in TARGETS},
                   run_batch=common.unconditioned(run_sandglass_batch, "sandglass"),
                   flatten=flatten, values=common.single_value, cli=cli,
                   bench_minutes=15.0)  # 3 discharges of about 10 s, refilling between
