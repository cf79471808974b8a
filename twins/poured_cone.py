"""The Kratos DEMPack poured angle of repose as a digital twin (``demwarp twin
poured-cone``).

The protocol (``../shared/seeds/kratos-dempack-calibration-protocol.txt``, "Internal
Friction Test - Poured Angle of Repose"): a funnel standing on a plate is filled with
about 1,500 particles, lifted slowly (a translation along z only), and the particles run
out into a heap on the plate; when it is at rest, the heap's height over the plate's
(known) radius gives the angle of repose, measured in at least two views.  The rolling
friction is then raised from 0.1 in steps of 0.05 until the angle matches the material's
(:func:`rolling_friction_search`).

The seed's figure of the geometry is not in its text; this twin's dimensions, in mean
diameters d (preset fields): the funnel is a cone frustum of radius 4 d at the plate and
9 d at 10 d above it; the plate is a disc of radius 12 d; particles that run off the
plate are removed.  The angle of each view is atan(H / R_plate), H the top of the heap's
silhouette within a central band one diameter wide; the record gives each view's angle
and their mean.  ``paper`` is the protocol's example particles: 50 mm spheres (normal,
sd 5 %, five classes 0.9-1.1 d).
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

TWIN_NAME = "poured-cone"
FUNNEL = 1          # wall slot of the funnel (0 is the plate)


@dataclass(frozen=True)
class ConePreset(common.Preset):
    """A poured-cone preset: the particles and the procedure, lengths in mean diameters.

    ``count``: particles poured into the funnel; ``funnel_bottom``, ``funnel_top``,
    ``funnel_height``: the funnel's radii at the plate and at its top, and its height;
    ``plate_radius``; ``fill_s`` [s]: settling in the funnel before the lift;
    ``lift_speed`` [m/s]; ``settle_s`` [s]: at most, after the lift; ``views``: the
    number of side views (at least 2, as the protocol asks)."""

    count: int = 1500
    funnel_bottom: float = 4.0
    funnel_top: float = 9.0
    funnel_height: float = 10.0
    plate_radius: float = 12.0
    fill_s: float = 1.5
    lift_speed: float = 0.1
    settle_s: float = 4.0
    views: int = 4


_SIZES = common.narrow_distribution(0.050)
PRESETS = {
    "paper": ConePreset("paper", "the protocol's example: about 1,500 spheres of 50 mm "
                        "(45-55 mm), a funnel lifted at 0.1 m/s", _SIZES, density=2500.0,
                        youngs=5.0e7, dt=2.0e-4, rest_speed=0.02, check_s=0.05),
    "small": ConePreset("small", "as paper, 700 spheres in a funnel 8 d high", _SIZES,
                        density=2500.0, youngs=5.0e7, dt=2.0e-4, rest_speed=0.02,
                        check_s=0.05, count=700, funnel_height=8.0, funnel_top=7.5,
                        plate_radius=9.0, fill_s=1.0, settle_s=3.0),
    "tiny": ConePreset("tiny", "as paper, 300 spheres in a funnel 6 d high, a faster lift: "
                       "for tests", _SIZES, density=2500.0, youngs=5.0e7, dt=2.0e-4,
                       rest_speed=0.03, check_s=0.05, count=300, funnel_bottom=3.0,
                       funnel_top=6.0, funnel_height=6.0, plate_radius=7.0, fill_s=0.8,
                       lift_speed=0.2, settle_s=2.5),
}


def get_preset(name) -> ConePreset:
    return common.get_preset(PRESETS, name, "poured cone")


def view_heights(positions, radii, n_views: int, band: float) -> np.ndarray:
    """The top of the heap's side silhouette over the axis in ``n_views`` views spread
    over 180 deg: the highest sphere top among the spheres within ``band`` / 2 of the
    axis, measured across the line of sight."""
    x, r = np.asarray(positions, float), np.asarray(radii, float)
    out = []
    for k in range(int(n_views)):
        th = math.pi * k / n_views
        across = x[:, 0] * math.cos(th) + x[:, 1] * math.sin(th)
        near = np.abs(across) <= 0.5 * band + r
        out.append(float((x[near, 2] + np.sqrt(np.maximum(r[near]**2 - np.maximum(
            np.abs(across[near]) - 0.5 * band, 0.0)**2, 0.0))).max()) if near.any() else 0.0)
    return np.array(out)


def run_cone_batch(parameter_sets, preset="tiny", seeds=0, *, device=None,
                   progress=None) -> list[dict]:
    """One record per parameter set: fill the funnel, lift it, let the heap come to
    rest, and measure its angle in the preset's views.  The funnel is lifted at the same
    time in every world (after ``fill_s``), so a world's procedure does not depend on the
    others; the batch ends when every heap is at rest (or at ``settle_s``)."""
    p = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, p)
    seeds = common.seed_list(seeds, len(sets))
    if int(p.views) < 2:
        raise ValueError(f"the protocol measures in at least 2 views, got {p.views}")
    grouped = common.split_by_time_step(run_cone_batch, p, sets, seeds, device=device,
                                        progress=progress)
    if grouped is not None:
        return grouped
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    d = p.sizes.mean()
    lift_s = (p.funnel_height + 2.0) * d / p.lift_speed
    b = ModelBuilder()
    for params, seed in zip(sets, seeds):
        sizes = common.particle_sizes(p, params)
        rng = np.random.default_rng(seed)
        diam = sizes.sample(int(p.count), rng)
        reach = diam * common.particle_shape(params).extent
        x = lattice_fill(int(p.count), reach, radius=(p.funnel_bottom - 0.5) * d, z0=0.0,
                         rng=rng)
        top = float(x[:, 2].max()) + reach.max()
        # a funnel tall enough to hold the loose lattice while it settles
        height = max(p.funnel_height * d, top)
        slope = (p.funnel_top - p.funnel_bottom) * d / (p.funnel_height * d)
        funnel = Wall.cone([0, 0, 0], [0, 0, 1], p.funnel_bottom * d,
                           p.funnel_bottom * d + slope * height, height, name="funnel",
                           schedule=(Motion(p.fill_s, velocity=(0, 0, p.lift_speed)),
                                     Motion(p.fill_s + lift_s, velocity=(0, 0, 0))))
        plate = Wall.disc([0, 0, 0], [0, 0, 1], p.plate_radius * d, name="plate")
        span = (p.plate_radius + 4) * d
        b.add_world(x, 0.5 * diam, material=common.particle_material(p, params),
                    law=common.contact_law(params), wall_law=common.wall_law(params),
                    body=common.body_forces(params), walls=[plate, funnel],
                    box=([-span, -span, -2 * d],
                         [span, span, height + lift_s * p.lift_speed + 4 * d]),
                    **common.shape_arguments(params, len(diam), rng))
    dt = common.time_step_of(p, sets[0])
    sim = Simulation(b.finalize(), dt=dt, device=device)
    sim.run(p.fill_s + lift_s)
    say(f"funnel lifted: t = {sim.time:.2f} s")
    rest = common.settle_until_rest(sim, p.rest_energy(), p.settle_s, check_s=p.check_s)
    say(f"at rest: t = {sim.time:.2f} s")
    wall_s = time.perf_counter() - t0
    out = []
    R = p.plate_radius * d
    for w, (params, seed) in enumerate(zip(sets, seeds)):
        act = sim.active(w)
        x, r = sim.positions(w)[act], sim.radii(w)[act]
        on_plate = x[:, 2] > -d
        heights = view_heights(x[on_plate], r[on_plate], p.views, d)
        angles = np.degrees(np.arctan(heights / R))
        mass = float(sim.model.mass[sim.model.world_slice(w)][act].sum())
        status = "ok" if rest.at_rest[w] else "timeout"
        out.append(common.make_record(
            TWIN_NAME, p, params, seed, simulated_s=sim.time, wall_s=wall_s,
            device=str(sim.device), n_particles=int(p.count), status=status,
            base=PRESETS["paper"], units=UNITS, dt_s=dt,
            reason="" if status == "ok" else f"not at rest {p.settle_s:g} s after the lift",
            angle_of_repose_deg=float(angles.mean()),
            angle_of_repose_views_deg=angles.tolist(),
            angle_of_repose_std_deg=float(angles.std(ddof=1)),
            pile_height_mm=float(1e3 * heights.mean()), heap_mass_g=1e3 * mass,
            plate_radius_mm=1e3 * R,
            final={"positions": x, "radii": r,
                   "walls": [Wall.disc([0, 0, 0], [0, 0, 1], R, name="plate")]}))
    return out


def write_outputs(record: dict, directory) -> list:
    """``--out``: a figure of the heap from the side with the angle's cone drawn on it
    (height over the plate's radius), the heap and the plate as VTK."""
    fin = record["final"]
    R = record["plate_radius_mm"]

    def draw(axes):
        (side,) = axes
        common.draw_side_view(side, fin["positions"], fin["radii"])
        H = record["pile_height_mm"]
        side.plot([-R, 0, R], [0, H, 0], "r-", lw=1.5,
                  label=f"{record['angle_of_repose_deg']:.1f} deg (height over radius)")
        side.set_ylim(0, 1.3 * max(H, side.get_ylim()[1]))
        side.legend(fontsize=8, loc="upper right")
        side.set_title("the heap at rest (x-z)", fontsize=9)

    return common.write_rig_outputs(record, directory, "poured_cone", fin["walls"], draw,
                                    panels=1, extent=1e-3 * R)


UNITS = {"angle_of_repose_deg": "deg", "angle_of_repose_views_deg": "deg",
         "angle_of_repose_std_deg": "deg", "pile_height_mm": "mm", "heap_mass_g": "g",
         "plate_radius_mm": "mm", "dt_s": "s"}


def rolling_friction_search(params, target_deg: float, preset="tiny", seed: int = 0, *,
                            start: float = 0.1, step: float = 0.05, max_steps: int = 10,
                            device=None, progress=None) -> dict:
    """The protocol's search: mu_r from ``start`` in steps of ``step`` until the angle
    reaches ``target_deg``; the last two runs bracket it and a linear interpolation
    between them gives the estimate.  Returns the runs and the estimate (None when the
    target was not reached in ``max_steps``, or lies below the first run)."""
    if not (math.isfinite(target_deg) and 0 < target_deg < 90):
        raise ValueError(f"target angle must be in (0, 90) deg, got {target_deg!r}")
    base = dict(common.parse_parameters(params))
    runs = []
    for k in range(int(max_steps)):
        mu_r = start + k * step
        rec = run_cone_batch([{**base, "mu_r": mu_r}], preset, seed, device=device,
                             progress=progress)[0]
        runs.append((mu_r, rec["angle_of_repose_deg"]))
        if rec["angle_of_repose_deg"] >= target_deg:
            break
    estimate = None
    if len(runs) >= 2 and runs[-1][1] >= target_deg:
        (m0, a0), (m1, a1) = runs[-2], runs[-1]
        estimate = m0 + (target_deg - a0) * (m1 - m0) / (a1 - a0) if a1 != a0 else m1
    return {"runs": [{"mu_r": m, "angle_of_repose_deg": a} for m, a in runs],
            "mu_r": estimate, "target_deg": target_deg}


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = common.twin_parser("poured-cone", "Kratos DEMPack poured angle of repose (a funnel "
                                          "lifted off a plate)", PRESETS)
    p.add_argument("--target-angle", type=float, default=None, metavar="DEG",
                   help="run the protocol's rolling-friction search from 0.1 in steps of "
                        "0.05 until the angle reaches DEG")
    return p


def _from_args(args) -> dict:
    params = common.parameters_from_args(args)
    if args.target_angle is not None:
        if not (math.isfinite(args.target_angle) and 0 < args.target_angle < 90):
            raise ValueError(f"--target-angle must be in (0, 90) deg, got {args.target_angle:g}")
        res = rolling_friction_search(params, args.target_angle, args.preset, args.seed,
                                      device=args.device, progress=args.progress)
        return {"twin": TWIN_NAME, "status": "ok" if res["mu_r"] is not None else "not reached",
                "preset": args.preset, "seed": args.seed, "search": res}
    rec = run_cone_batch([params], args.preset, args.seed, device=args.device,
                         progress=args.progress)[0]
    return common.with_outputs(rec, args, write_outputs)


def summary(rec: dict) -> str:
    if "search" in rec:
        s = rec["search"]
        lines = [f"poured cone ({rec['preset']}, seed {rec['seed']}): rolling-friction search "
                 f"for {s['target_deg']:g} deg"]
        lines += [f"  mu_r {r['mu_r']:.3f}: {r['angle_of_repose_deg']:.2f} deg" for r in s["runs"]]
        lines.append(f"  estimate mu_r {s['mu_r']:.4f}" if s["mu_r"] is not None else
                     "  target not bracketed")
        return "\n".join(lines)
    views = ", ".join(f"{a:.1f}" for a in rec["angle_of_repose_views_deg"])
    lines = [f"poured cone ({rec['preset']}, seed {rec['seed']}, {rec['n_particles']} spheres) "
             f"on {rec['device']}: {rec['simulated_s']:.2f} s simulated in {rec['wall_s']:.1f} s",
             f"  angle of repose {rec['angle_of_repose_deg']:.2f} deg (views {views}), pile "
             f"height {rec['pile_height_mm']:.1f} mm on a plate of radius "
             f"{rec['plate_radius_mm']:.0f} mm, {rec['heap_mass_g']:.0f} g on it"]
    if rec["status"] != "ok":
        lines.append(f"  {rec['status'].upper()}: {rec['reason']}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin poured-cone [--preset P] [parameters] [--target-angle DEG] ...``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("angle_of_repose_deg", "angle_of_repose_std_deg", "pile_height_mm", "heap_mass_g")


def flatten(rec: dict) -> dict:
    out = {k: (rec.get(k), UNITS[k], None) for k in MEASURES}
    out["angle_of_repose_views_deg"] = (rec.get("angle_of_repose_views_deg"), "deg", "view")
    return out


TWIN = common.Twin(name=TWIN_NAME, instrument="poured cone", presets=PRESETS,
                   condition=None, measures={"angle_of_repose_deg": "deg"},
                   run_batch=common.unconditioned(run_cone_batch, "poured cone"),
                   flatten=flatten, values=common.single_value, cli=cli,
                   bench_minutes=15.0)  # 3 fills and lifts
