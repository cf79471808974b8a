"""The ISO 4324 funnel angle of repose of Xie et al. 2021 as a digital twin (``demwarp twin
funnel``).

The seed (``../shared/seeds/xie2021-organic-fertilizer-aor.txt``): the material runs
slowly out of a funnel on a support into a steel tray and forms a conical heap; the
angle of repose comes from the heap's side-view profile, to which a Gaussian
y0 + A / (w sqrt(pi/2)) exp(-2 (x - xc)^2 / w^2) is fitted: the angle of the tangent at
its inflection point, arctan|4 A / (w^2 sqrt(2 e pi))|.  The simulation used 5,000
spheres of mean 3.75 mm (normal, sd 0.1 mm, limits 0.7-1.2 of the mean), particle density
1280 kg/m^3, a steel funnel and tray.

The seed's Fig. 3 (the apparatus, in mm) is not in its text; this twin's dimensions
(preset fields): a steel cone frustum of radius 12.5 mm at its outlet and 45 mm at 60 mm
above it, with a cylindrical collar of that radius above (to hold the loose fill), its
outlet 50 mm above a steel tray of radius 50 mm; a steel gate under the outlet slides
away at 0.5 m/s once the fill has settled, and the heap grows on the tray as the funnel
empties (a batch discharge, where the ISO test feeds the funnel continuously).  The angle
is measured both ways the issue asks: by the Gaussian fit, and by straight lines fitted to
the flanks between 20 and 80 % of the heap's height, each in 4 views (the record gives
both means and each view).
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

TWIN_NAME = "funnel"
STEEL = get_material("steel")     # the funnel, collar, gate and tray (Xie 2021)


def xie_distribution(mean: float = 3.75e-3, sd: float = 0.1e-3, n_classes: int = 7) -> SizeDistribution:
    """The seed's size distribution: normal with ``mean`` and ``sd``, cut at 0.7 and
    1.2 of the mean, in ``n_classes`` classes (number fractions by the normal density)."""
    lo, hi = max(0.7 * mean, mean - 3 * sd), min(1.2 * mean, mean + 3 * sd)
    d = np.linspace(lo, hi, n_classes)
    return SizeDistribution(tuple(d), tuple(np.exp(-0.5 * ((d - mean) / sd) ** 2)))


@dataclass(frozen=True)
class FunnelPreset(common.Preset):
    """A funnel preset: the particles and the apparatus [m].

    ``count``: spheres; ``outlet_radius``, ``top_radius``, ``cone_height``: the funnel;
    ``outlet_height``: the outlet above the tray; ``tray_radius``; ``gate_speed`` [m/s];
    ``settle_s``: at most, for the fill and for the heap; ``discharge_s`` [s]: time for
    the funnel to empty; ``views``; ``px_per_m``: the side views' resolution."""

    count: int = 5000
    outlet_radius: float = 0.0125
    top_radius: float = 0.045
    cone_height: float = 0.060
    outlet_height: float = 0.050
    tray_radius: float = 0.050
    gate_speed: float = 0.5
    settle_s: float = 1.0
    discharge_s: float = 2.0
    views: int = 4
    px_per_m: float = 10000.0


PRESETS = {
    "paper": FunnelPreset("paper", "the seed's particles: 5,000 spheres, 3.75 mm mean (sd 0.1 "
                          "mm), 1280 kg/m^3, shear modulus 1e8 Pa (Xie 2021's centre)",
                          xie_distribution(), density=1280.0, youngs=2.6e8, poisson=0.3,
                          dt=2.0e-6, rest_speed=0.01, check_s=0.02),
    "small": FunnelPreset("small", "2,000 spheres of the seed's size, softer (Y 5e6 Pa) for a "
                          "10x larger step", xie_distribution(), density=1280.0, youngs=5.0e6,
                          dt=1.5e-5, rest_speed=0.01, check_s=0.02, count=2000),
    "tiny": FunnelPreset("tiny", "1,500 spheres of the seed's size, soft (Y 5e6 Pa), a "
                         "shorter discharge: for tests and a laptop in a minute",
                         xie_distribution(), density=1280.0, youngs=5.0e6, dt=2.5e-5,
                         rest_speed=0.02, check_s=0.02, count=1500, discharge_s=1.2,
                         settle_s=0.8),
}


def get_preset(name) -> FunnelPreset:
    return common.get_preset(PRESETS, name, "funnel")


def run_funnel_batch(parameter_sets, preset="tiny", seeds=0, *, device=None,
                     progress=None) -> list[dict]:
    """One record per parameter set: fill the closed funnel, open the gate at a fixed
    time in every world, let the heap come to rest, measure it in the preset's views."""
    p = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, p)
    seeds = common.seed_list(seeds, len(sets))
    grouped = common.split_by_time_step(run_funnel_batch, p, sets, seeds, walls=[STEEL],
                                        device=device, progress=progress)
    if grouped is not None:
        return grouped
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    z_out = p.outlet_height
    open_at = p.settle_s
    b = ModelBuilder()
    rigs = []
    for params, seed in zip(sets, seeds):
        sizes = common.particle_sizes(p, params)
        rng = np.random.default_rng(seed)
        d = sizes.sample(int(p.count), rng)
        reach = d * common.particle_shape(params).extent
        x = lattice_fill(int(p.count), reach, radius=0.9 * p.top_radius,
                         z0=z_out + p.cone_height, rng=rng)
        collar = float(x[:, 2].max()) + reach.max() - (z_out + p.cone_height)
        gate_w = 2.4 * p.outlet_radius
        walls = [Wall.disc([0, 0, 0], [0, 0, 1], p.tray_radius, material=STEEL, name="tray"),
                 Wall.cone([0, 0, z_out], [0, 0, 1], p.outlet_radius, p.top_radius,
                           p.cone_height, material=STEEL, name="funnel"),
                 Wall.cylinder([0, 0, z_out + p.cone_height], [0, 0, 1], p.top_radius, collar,
                               material=STEEL, name="collar"),
                 Wall.rectangle([0, 0, z_out - 0.6 * d.max()], [0, 0, 1], [1, 0, 0], gate_w,
                                gate_w, material=STEEL, name="gate",
                                schedule=(Motion(open_at, velocity=(p.gate_speed, 0, 0)),
                                          Motion(open_at + 4 * gate_w / p.gate_speed,
                                                 velocity=(0, 0, 0))))]
        rigs.append([w for w in walls if w.name != "gate"])      # the gate has slid away
        span = p.tray_radius + 0.05
        b.add_world(x, 0.5 * d, material=common.particle_material(p, params),
                    law=common.contact_law(params), wall_law=common.wall_law(params),
                    body=common.body_forces(params), walls=walls,
                    box=([-span, -span, -0.02], [span, span, z_out + p.cone_height + collar
                                                 + 0.02]),
                    **common.shape_arguments(params, len(d), rng))
    dt = common.time_step_of(p, sets[0], walls=[STEEL])
    sim = Simulation(b.finalize(), dt=dt, device=device)
    sim.run(open_at + p.discharge_s)
    say(f"gate opened at {open_at:g} s, discharged: t = {sim.time:.2f} s")
    rest = common.settle_until_rest(sim, p.rest_energy(), p.settle_s, check_s=p.check_s)
    say(f"at rest: t = {sim.time:.2f} s")
    wall_s = time.perf_counter() - t0
    out = []
    for w, (params, seed) in enumerate(zip(sets, seeds)):
        act = sim.active(w)
        x, r = sim.positions(w)[act], sim.radii(w)[act]
        measures = heap_measures(x, r, sim.model.mass[sim.model.world_slice(w)][act], p)
        left_in_funnel = measures["left_in_funnel"]
        status = "ok" if rest.at_rest[w] else "timeout"
        reason = "" if status == "ok" else f"not at rest {p.settle_s:g} s after the discharge"
        if status == "ok" and left_in_funnel > 0.05 * p.count:
            status, reason = "blocked", f"{left_in_funnel} spheres stayed in the funnel"
        elif measures["heap_mass_g"] == 0:
            status, reason = "empty", "no sphere stayed on the tray"
        out.append(common.make_record(
            TWIN_NAME, p, params, seed, simulated_s=sim.time, wall_s=wall_s,
            device=str(sim.device), n_particles=int(p.count), status=status,
            base=PRESETS["paper"], units=UNITS, dt_s=dt, reason=reason, **measures,
            final={"positions": x, "radii": r, "walls": rigs[w]}))
    return out


def write_outputs(record: dict, directory) -> list:
    """``--out``: a figure (the rig from the side, and the heap's first view with its
    Gaussian fit and flank lines), the final particles and the walls as VTK."""
    fin = record["final"]
    p = get_preset(record["preset"])

    def draw(axes):
        side, view = axes
        common.draw_side_view(side, fin["positions"], fin["radii"])
        side.set_title("the rig at the end (x-z)", fontsize=9)
        x, r = fin["positions"], fin["radii"]
        low = x[:, 2] < p.outlet_height
        base = 2.0 * p.tray_radius
        img = measure.heap_silhouette(x[low], r[low], 0.0, base, p.px_per_m)
        u, h = measure.silhouette_profile(img, p.px_per_m, base)
        view.plot(1e3 * u, 1e3 * h, "k-", lw=1, label="outline, view 0")
        try:
            g = measure.gaussian_profile_angle(u, h)
            fit = g["y0"] + g["A"] / (g["w"] * math.sqrt(math.pi / 2)) * np.exp(
                -2 * (u - g["xc"]) ** 2 / g["w"] ** 2)
            view.plot(1e3 * u, 1e3 * fit, "r--", lw=1,
                      label=f"Gaussian fit: {g['angle_deg']:.1f} deg")
        except ValueError:
            pass
        view.set_aspect("equal")
        view.set_xlabel("mm")
        view.set_title(f"{record['angle_of_repose_deg']:.1f} deg (Gaussian), "
                       f"{record['angle_of_repose_line_deg']:.1f} deg (flank lines)", fontsize=9)
        view.legend(fontsize=8)

    return common.write_rig_outputs(record, directory, TWIN_NAME, fin["walls"], draw,
                                    panels=2, extent=p.tray_radius)


def heap_measures(x, r, mass, preset) -> dict:
    """The twin's measures of a final state (the particles left: centres ``x`` n x 3,
    radii ``r``, masses ``mass``; any code's, for cross-checks): the heap is what lies
    on the tray below the outlet; its angles in the preset's views, its mean height,
    its mass, and the count left in the funnel.  A view whose Gaussian fit does not
    converge (a flat heap spread over the whole tray) gives NaN, and the mean is over the
    others (NaN if every view failed)."""
    p = get_preset(preset)
    z_out, base = p.outlet_height, 2.0 * p.tray_radius
    on_tray = (x[:, 2] < z_out - 0.5 * r) & (np.hypot(x[:, 0], x[:, 1]) < p.tray_radius + r)
    gauss, line, tops = [], [], []
    for k in range(int(p.views) if on_tray.any() else 0):      # an empty tray: no angle
        img = measure.heap_silhouette(x[on_tray], r[on_tray], math.pi * k / p.views,
                                      base, p.px_per_m)
        u, h = measure.silhouette_profile(img, p.px_per_m, base)
        try:
            gauss.append(measure.gaussian_profile_angle(u, h)["angle_deg"])
        except ValueError:
            gauss.append(math.nan)
        line.append(measure.flank_line_angle(u, h))
        tops.append(float(h.max()))
    fitted = [g for g in gauss if math.isfinite(g)]
    return {"angle_of_repose_deg": float(np.mean(fitted)) if fitted else math.nan,
            "angle_of_repose_views_deg": gauss,
            "angle_of_repose_line_deg": float(np.mean(line)) if line else math.nan,
            "angle_of_repose_line_views_deg": line,
            "pile_height_mm": 1e3 * float(np.mean(tops)) if tops else 0.0,
            "heap_mass_g": 1e3 * float(np.asarray(mass)[on_tray].sum()),
            "left_in_funnel": int((x[:, 2] >= z_out - 0.5 * r).sum())}


UNITS = {"angle_of_repose_deg": "deg", "angle_of_repose_views_deg": "deg",
         "angle_of_repose_line_deg": "deg", "angle_of_repose_line_views_deg": "deg",
         "pile_height_mm": "mm", "heap_mass_g": "g", "left_in_funnel": "1", "dt_s": "s"}


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    return common.twin_parser("funnel", "ISO 4324 funnel angle of repose (Xie et al. 2021): "
                                        "Gaussian-fit and flank-line angles", PRESETS)


def _from_args(args) -> dict:
    rec = run_funnel_batch([common.parameters_from_args(args)], args.preset, args.seed,
                           device=args.device, progress=args.progress)[0]
    return common.with_outputs(rec, args, write_outputs)


def summary(rec: dict) -> str:
    lines = [f"funnel ({rec['preset']}, seed {rec['seed']}, {rec['n_particles']} spheres) on "
             f"{rec['device']}: {rec['simulated_s']:.2f} s simulated in {rec['wall_s']:.1f} s",
             f"  angle of repose {rec['angle_of_repose_deg']:.2f} deg by the Gaussian fit "
             f"(views {', '.join(f'{a:.1f}' for a in rec['angle_of_repose_views_deg'])}), "
             f"{rec['angle_of_repose_line_deg']:.2f} deg by flank lines; pile height "
             f"{rec['pile_height_mm']:.1f} mm, {rec['heap_mass_g']:.1f} g on the tray"]
    if rec["status"] != "ok":
        lines.append(f"  {rec['status'].upper()}: {rec['reason']}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin funnel [--preset P] [parameters] ...``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("angle_of_repose_deg", "angle_of_repose_line_deg", "pile_height_mm", "heap_mass_g")


def flatten(rec: dict) -> dict:
    out = {k: (rec.get(k), UNITS[k], None) for k in MEASURES}
    for k in ("angle_of_repose_views_deg", "angle_of_repose_line_views_deg"):
        out[k] = (rec.get(k), "deg", "view")
    return out


TWIN = common.Twin(name=TWIN_NAME, instrument="funnel", presets=PRESETS, condition=None,
                   measures={"angle_of_repose_deg": "deg", "angle_of_repose_line_deg": "deg"},
                   run_batch=common.unconditioned(run_funnel_batch, "funnel"),
                   flatten=flatten, values=common.single_value, cli=cli,
                   bench_minutes=15.0)  # 3 ISO 4324 pours
