"""GranuHeap digital twin: static angle of repose by the lifted-cylinder method.

Geometry (every preset): a tube of 40 mm inner diameter stands on a cylindrical support
of 40 mm outer diameter, so nothing escapes while it is down.  z = 0 is the support's top
face (a :meth:`~demwarp.model.Wall.disc` of radius 20 mm), the tube a
:meth:`~demwarp.model.Wall.cylinder` of radius 20 mm from z = 0 up.  Powder that runs off
the support falls out of the world's box (below z = -2 d_max) and is removed.

Procedure:

1. pour: a seeded loose lattice of spheres inside the tube rains down onto the support
   (:func:`twins.common.tube_fill`); its count fills the tube to the preset's nominal
   ``fill_level`` at a solid fraction of 0.60 (the settled level is measured and reported);
2. settle until the kinetic energy per particle is below the rest threshold
   (``fill_time_limit``; if the fill is not at rest by then the run goes on and
   ``fill_at_rest`` is False);
3. lift the tube at ``lift_speed`` until its bottom edge is above the highest sphere on
   the support (then it stops: it has cleared the heap); spheres in the tube or at its
   rim that rise with it (powder sticking to its wall) are not the heap: what the tube
   still holds at the end is reported as ``tube_retained_mass_g``, and the heap is
   measured without it;
4. settle until at rest again; the heap is measured at that moment.  If the tube has not
   cleared the heap or the heap is not at rest within ``time_limit`` s of the start of the
   lift, the status is ``timeout`` and no angle is reported (NaN / JSON null).

Measures (:func:`twins.measure.heap_angle`: silhouette over the 40 mm base, area-equivalent
isosceles triangle, 16 views over 180 deg; every world's silhouettes are painted at once on
the simulation's device by :func:`twins.measure.heap_angles`, with the same results):
``angle_of_repose_deg`` (mean of the views), ``angle_of_repose_std_deg`` (spread over the
views), ``angle_of_repose_views_deg``,
``angle_of_repose_flank_deg`` (a second definition: straight lines fitted to each view's
outline between 20 and 80 % of its height, :func:`twins.measure.flank_line_angle`),
``heap_height_mm`` (top of the highest sphere over the support), ``heap_mass_g`` (mass
left on the support), ``runoff_mass_g`` (removed), ``tube_retained_mass_g`` (powder the
tube carried up and still holds at the end: wall adhesion, or a plug), ``fill_mass_g``,
``fill_level_mm``
(settled fill, mean surface height in the tube), ``bulk_density_kg_m3`` (fill mass over
the settled fill volume).

How far each preset's angle is from ``paper`` is measured by ``python
benchmarks/presets.py --twin heap`` and recorded in benchmarks/RESULTS.md ("Twin presets
against paper"). Coarser presets give steeper heaps (fewer particles across the 40 mm base, a heap only a
few particles high); the trends with mu_r and CED keep their sign and order.  The
comparison with LIGGGHTS on the same heap is benchmarks/liggghts_twins.md.

Python API: :func:`run_heap` (one parameter set) returns the record;
:func:`run_heap_batch` runs many parameter sets (and seeds) as worlds of one simulation;
:func:`cli` is ``demwarp twin heap``.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from demwarp.materials import finite_number, reference_medium_distribution
from demwarp.model import ModelBuilder, Wall
from demwarp.simulation import Simulation

from . import common
from . import measure

TUBE_RADIUS = 0.020
SUPPORT_RADIUS = 0.020
N_VIEWS = 16
TUBE, SUPPORT = 1, 0  # wall slots


@dataclass(frozen=True)
class HeapPreset(common.Preset):
    """GranuHeap preset: particles and numerics (:class:`twins.common.Preset`) plus
    ``fill_level`` [m] (nominal), ``lift_speed`` [m/s], ``fill_time_limit`` [s] (pour and
    settle), ``time_limit`` [s] (lift and final settle, after which the run is a timeout),
    ``clearance`` [m] (gap between the tube's bottom edge and the heap top that counts as
    cleared) and ``px_per_m`` (silhouette resolution)."""

    fill_level: float = 0.020
    lift_speed: float = 0.005
    fill_time_limit: float = 3.0
    time_limit: float = 12.0
    clearance: float = 0.5e-3
    px_per_m: float = 20000.0


PRESETS = {
    "paper": HeapPreset(
        "paper",
        "reference particles (1.1 mm log-normal, 16 classes 0.70-1.45 mm, 1000 kg/m^3, "
        "E 5 MPa, nu 0.3), dt 1e-5 s, lift 5 mm/s, fill 20 mm nominal (about 24,000 "
        "spheres); for GPUs",
        reference_medium_distribution()),
    "small": HeapPreset(
        "small",
        "2 mm spheres (1.8-2.2 mm, 5 classes; about 3,600 of them), dt 2.5e-5 s, lift "
        "10 mm/s, rest below 7 mm/s, time limits 2 s / 6 s: a laptop CPU in minutes",
        common.narrow_distribution(2.0e-3), dt=2.5e-5, lift_speed=0.010, fill_time_limit=2.0,
        time_limit=6.0, rest_speed=0.007),
    "tiny": HeapPreset(
        "tiny",
        "3 mm spheres (2.7-3.3 mm, 5 classes), fill 15 mm nominal (about 790 spheres), "
        "dt 4e-5 s (0.38 Rayleigh times of the smallest sphere, the paper's ratio), "
        "lift 25 mm/s, rest below 10 mm/s, time limits 1 s / 3 s, silhouettes "
        "at 10 px/mm: under a minute on one CPU core, for tests and quick looks",
        common.narrow_distribution(3.0e-3), dt=4.0e-5, fill_level=0.015, lift_speed=0.025,
        fill_time_limit=1.0, time_limit=3.0, rest_speed=0.010, px_per_m=10000.0),
    "micro": HeapPreset(
        "micro",
        "4 mm spheres (3.6-4.4 mm, 5 classes), fill 12 mm nominal (about 260 spheres), "
        "dt 4.5e-5 s (0.32 Rayleigh times: at the paper's 0.38, 3 of 320 samples with "
        "e <= 0.16, mu_s >= 0.96 and CED >= 2.7e4 went unstable), lift 40 mm/s, rest below "
        "12 mm/s, time limits 0.8 s / 2 s, silhouettes at 8 px/mm: a heap a few spheres "
        "high, for the main job's pipeline demonstration (hundreds of samples in minutes "
        "on a laptop CPU); its angles are trends only",
        common.narrow_distribution(4.0e-3), dt=4.5e-5, fill_level=0.012, lift_speed=0.040,
        fill_time_limit=0.8, time_limit=2.0, rest_speed=0.012, px_per_m=8000.0),
}


def get_preset(name) -> HeapPreset:
    return common.get_preset(PRESETS, name, "heap")


def heap_count(preset: HeapPreset, sizes=None) -> int:
    """Spheres poured: the nominal fill level at solid fraction 0.60 (of the preset's
    size distribution, or ``sizes``)."""
    return common.fill_count(preset.fill_level, math.pi * TUBE_RADIUS**2,
                        preset.sizes if sizes is None else sizes)


def _lift_speed(preset: HeapPreset, lift_speed) -> float:
    """The lift speed [m/s]: the preset's, or ``lift_speed`` [m/s] checked."""
    v = preset.lift_speed if lift_speed is None else finite_number("lift_speed", lift_speed)
    if not v > 0:
        raise ValueError(f"lift speed must be > 0 mm/s, got {1e3 * v:g} mm/s")
    return v


def build_heap_model(parameter_sets, preset: HeapPreset, seeds):
    """One world per (parameter set, seed): the loose fill inside the tube on the
    support.  Returns (model, fill mass per world [kg])."""
    b = ModelBuilder()
    masses = []
    for params, seed in zip(parameter_sets, seeds):
        sizes = common.particle_sizes(preset, params)
        shape = common.particle_shape(params)
        rng = np.random.default_rng(seed)
        x, r = common.tube_fill(heap_count(preset, sizes), sizes, rng,
                                tube_radius=TUBE_RADIUS, shape=shape)
        d_max = 2.0 * float(r.max())
        top = float((x[:, 2] + r * shape.extent).max())
        length = top + 2.0 * d_max
        walls = [Wall.disc([0, 0, 0], [0, 0, 1], SUPPORT_RADIUS, name="support"),
                 Wall.cylinder([0, 0, 0], [0, 0, 1], TUBE_RADIUS, length, name="tube")]
        half = TUBE_RADIUS + 0.04
        b.add_world(x, r, material=common.particle_material(preset, params),
                    law=common.contact_law(params),
                    wall_law=common.wall_law(params), body=common.body_forces(params),
                    walls=walls, **common.shape_arguments(params, len(r), rng),
                    box=([-half, -half, -2.0 * d_max], [half, half, length + 0.05]),
                    label=f"heap seed {seed}")
        masses.append(float((preset.density * 4.0 / 3.0 * math.pi * r**3).sum()))
    return b.finalize(), np.array(masses)


def _in_tube(x: np.ndarray, r: np.ndarray, edge) -> np.ndarray:
    """Spheres in the tube or at its rim: reaching above its bottom edge at ``edge`` (a
    height, or one per sphere)."""
    return (x[:, 2] + r > edge) & (np.hypot(x[:, 0], x[:, 1]) < TUBE_RADIUS + r)


@wp.kernel
def _heap_tops_kernel(x: wp.array(dtype=Any), v: wp.array(dtype=Any),
                      radius: wp.array(dtype=wp.float64), active: wp.array(dtype=int),
                      world_start: wp.array(dtype=int), edges: wp.array(dtype=wp.float64),
                      rising: wp.float64, top: wp.array(dtype=wp.float64)):
    # one thread per world, over its own particles in order, in float64 (no atomics)
    w = wp.tid()
    edge = edges[w]
    t = wp.float64(0.0)
    for p in range(world_start[w], world_start[w + 1]):
        if active[p] == 0:
            continue
        px = wp.float64(x[p][0])
        py = wp.float64(x[p][1])
        up = wp.float64(x[p][2]) + radius[p]
        rho = wp.sqrt(px * px + py * py)
        held = up > edge and rho < wp.float64(TUBE_RADIUS) + radius[p] and \
            wp.float64(v[p][2]) > rising
        if not held and rho - radius[p] < wp.float64(SUPPORT_RADIUS) and up > t:
            t = up
    top[w] = t


class HeapTops:
    """Per world: the top of the heap on the support (z + r of its highest active
    sphere over the support; 0 if none), leaving out what the tube carries up (spheres in
    the tube or at its rim, :func:`_in_tube` below ``edges[w]``, rising faster than
    ``rising`` m/s: powder stuck to its wall, or a plug).  Found on the simulation's
    device for all worlds at once; only the tops come back."""

    def __init__(self, sim, rising: float):
        m, dev = sim.model, sim.device
        self.sim = sim
        self.rising = wp.float64(rising)
        self.radius = wp.array(m.radius, dtype=wp.float64, device=dev)
        self.start = wp.array(m.world_start, dtype=int, device=dev)
        self.edges = wp.zeros(m.n_worlds, dtype=wp.float64, device=dev)
        self.top = wp.zeros(m.n_worlds, dtype=wp.float64, device=dev)

    def __call__(self, edges: np.ndarray) -> np.ndarray:
        st = self.sim.state
        self.edges.assign(np.asarray(edges, dtype=np.float64))
        wp.launch(_heap_tops_kernel, len(self.edges), device=self.sim.device,
                  inputs=[st.x, st.v, self.radius, st.active, self.start, self.edges,
                          self.rising, self.top])
        return self.top.numpy().astype(float)


def run_heap_batch(parameter_sets, preset="tiny", seeds=0, *, device=None,
                   lift_speed=None, fill_level=None, progress=None) -> list[dict]:
    """Run the GranuHeap twin for each parameter set as a world of ONE simulation.

    ``parameter_sets``: mappings of ``restitution, mu_s, mu_r, ced`` (missing names take
    the defaults); ``seeds``: one seed for all or one per set (the same set with several
    seeds gives the seed-to-seed spread); ``lift_speed`` [m/s] and ``fill_level`` [m]
    override the preset.  Returns one record per set (see the module docstring); each
    record's ``wall_s`` is the wall time of the whole batch (``batch_size`` worlds) and
    ``final`` holds the measured particles (positions, radii; not JSON-printed by the CLI).
    """
    preset = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, preset)
    seeds = common.seed_list(seeds, len(sets))
    grouped = common.split_by_time_step(run_heap_batch, preset, sets, seeds, device=device,
                                   lift_speed=lift_speed, fill_level=fill_level,
                                   progress=progress)
    if grouped is not None:
        return grouped
    changes = {}
    if lift_speed is not None:
        changes["lift_speed"] = _lift_speed(preset, lift_speed)
    if fill_level is not None:
        lvl = finite_number("fill_level", fill_level)
        if not lvl > 0:
            raise ValueError(f"fill_level must be > 0 m, got {fill_level!r}")
        changes["fill_level"] = lvl
    if changes:
        preset = preset.with_(**changes)
    t0 = time.perf_counter()
    model, fill_mass = build_heap_model(sets, preset, seeds)
    sim = Simulation(model, dt=common.time_step_of(preset, sets[0]), device=device)
    nw = model.n_worlds
    thr = preset.rest_energy()
    say = progress or (lambda msg: None)

    # Every world runs its own procedure (pour and settle, lift, settle), checked every
    # check_s; the phases of one world never wait for another, so a world gives the same
    # result in any batch.
    FILL, LIFT, SETTLE, DONE, TIMEOUT = range(5)
    phase = np.full(nw, FILL)
    retired = np.zeros(nw, bool)
    fill_rest = np.zeros(nw, bool)
    t_fill = np.full(nw, np.nan)
    t_lift = np.full(nw, np.nan)
    t_clear = np.full(nw, np.nan)
    t_rest = np.full(nw, np.nan)
    level = np.full(nw, np.nan)
    runoff = np.full(nw, np.nan)
    retained = np.full(nw, np.nan)
    final = [None] * nw
    timed_out_in = np.full(nw, -1)
    t_end = np.full(nw, np.nan)
    v = preset.lift_speed
    chunk = max(1, int(round(preset.check_s / sim.dt)))
    fill_min = int(round(0.05 / sim.dt))
    fill_max = int(round(preset.fill_time_limit / sim.dt))
    lift_max = int(round(preset.time_limit / sim.dt))
    lift_step = np.zeros(nw, dtype=np.int64)
    cell = preset.sizes.mean()
    heap_tops = HeapTops(sim, rising=0.5 * v)
    while np.any(phase < DONE):
        sim.step(chunk)
        step = sim.steps
        ke = sim.kinetic_energy_per_particle()
        lifting = np.flatnonzero(phase == LIFT)
        if lifting.size:  # the heaps' tops, for all lifting worlds at once
            edges = np.full(nw, np.inf)
            edges[lifting] = sim.wall_origins(TUBE, lifting)[:, 2]
            tops = heap_tops(edges)
        # every particle's position, read only when a world's fill or settling ends
        ending = (phase == FILL) & ((ke < thr) & (step >= fill_min) | (step >= fill_max)) \
            | (phase == SETTLE) & (ke < thr)
        if ending.any():
            x_all, act_all = sim.positions(), sim.active()
        for w in range(nw):
            if ending[w]:
                sl = model.world_slice(w)
                act = act_all[sl]
            if phase[w] == FILL:
                rest = bool(ke[w] < thr) and step >= fill_min
                if rest or step >= fill_max:
                    fill_rest[w] = rest
                    t_fill[w] = sim.time if rest else np.nan
                    level[w] = common.surface_height(x_all[sl][act], model.radius[sl][act],
                                                tube_radius=TUBE_RADIUS, cell=cell)
                    sim.set_wall(TUBE, world=w, velocity=[0.0, 0.0, v])
                    phase[w] = LIFT
                    t_lift[w] = sim.time
                    lift_step[w] = step
            elif phase[w] == LIFT:
                if edges[w] > tops[w] + preset.clearance:
                    sim.set_wall(TUBE, world=w, velocity=[0.0, 0.0, 0.0])
                    phase[w] = SETTLE
                    t_clear[w] = sim.time
            elif phase[w] == SETTLE and ke[w] < thr:
                phase[w] = DONE
                t_rest[w] = sim.time
                runoff[w] = float(model.mass[sl][~act].sum())
                t_end[w] = sim.time
                xs, rs, ms = x_all[sl][act], model.radius[sl][act], model.mass[sl][act]
                inside = _in_tube(xs, rs, sim.wall_origin(w, TUBE)[2])
                retained[w] = float(ms[inside].sum())
                final[w] = (xs[~inside].copy(), rs[~inside].copy(), ms[~inside].copy())
            if phase[w] in (LIFT, SETTLE) and step - lift_step[w] >= lift_max:
                timed_out_in[w] = phase[w]
                phase[w] = TIMEOUT
                t_end[w] = sim.time
        # the measured worlds: the batch's steps go to the others
        sim.retire_worlds(np.flatnonzero((phase >= DONE) & ~retired))
        retired |= phase >= DONE
        say(f"t = {sim.time:.3f} s: {int((phase >= SETTLE).sum())} cleared, "
            f"{int((phase == DONE).sum())} at rest, {int((phase == TIMEOUT).sum())} timed out "
            f"of {nw}")
    wall_s = time.perf_counter() - t0

    base = PRESETS["paper"]
    measured = [w for w in range(nw) if final[w] is not None]
    views = dict(zip(measured, measure.heap_angles(
        [final[w][:2] for w in measured], n_views=N_VIEWS, base_diameter=2 * SUPPORT_RADIUS,
        px_per_m=preset.px_per_m, device=sim.device)))
    out = []
    for w in range(nw):
        status = "ok" if phase[w] == DONE else "timeout"
        reason = ""
        if phase[w] == TIMEOUT:
            reason = (f"the tube had not cleared the heap within the time limit "
                      f"({preset.time_limit:g} s from the start of the lift)"
                      if timed_out_in[w] == LIFT else
                      f"the heap was not at rest within the time limit ({preset.time_limit:g} s "
                      f"from the start of the lift)")
        measures = dict(angle_of_repose_deg=float("nan"), angle_of_repose_std_deg=float("nan"),
                        angle_of_repose_flank_deg=float("nan"),
                        angle_of_repose_views_deg=[float("nan")] * N_VIEWS,
                        view_angles_deg=list(np.degrees(np.arange(N_VIEWS) * np.pi / N_VIEWS)),
                        heap_height_mm=float("nan"), heap_mass_g=float("nan"))
        fin = None
        if final[w] is not None:
            x, r, m = final[w]
            res = views[w]
            on = (np.hypot(x[:, 0], x[:, 1]) < SUPPORT_RADIUS) & (x[:, 2] > 0)
            measures.update(angle_of_repose_deg=res["angle_deg"],
                            angle_of_repose_std_deg=res["angle_std_deg"],
                            angle_of_repose_flank_deg=res["flank_angle_deg"],
                            angle_of_repose_views_deg=list(res["angles_deg"]),
                            heap_height_mm=res["height_m"] * 1e3,
                            heap_mass_g=float(m[on].sum()) * 1e3)
            fin = {"positions": x, "radii": r, "areas_m2": res["areas_m2"],
                   "view_angles_rad": res["view_angles_rad"], "px_per_m": preset.px_per_m}
        rec = common.make_record(
            "heap", preset, sets[w], seeds[w], simulated_s=t_end[w], wall_s=wall_s,
            device=sim.device, n_particles=model.particle_count(w),
            status=status, base=base, dt_s=float(sim.dt),
            units={"angle_of_repose_deg": "deg", "angle_of_repose_std_deg": "deg",
                   "angle_of_repose_flank_deg": "deg",
                   "angle_of_repose_views_deg": "deg", "view_angles_deg": "deg",
                   "heap_height_mm": "mm", "heap_mass_g": "g", "runoff_mass_g": "g",
                   "tube_retained_mass_g": "g",
                   "fill_mass_g": "g", "fill_level_mm": "mm", "bulk_density_kg_m3": "kg m-3",
                   "lift_speed_mm_s": "mm s-1", "t_fill_rest_s": "s", "t_lift_start_s": "s",
                   "t_cleared_s": "s", "t_rest_s": "s"},
            reason=reason, **measures,
            runoff_mass_g=runoff[w] * 1e3, tube_retained_mass_g=retained[w] * 1e3,
            fill_mass_g=fill_mass[w] * 1e3, fill_level_mm=level[w] * 1e3,
            bulk_density_kg_m3=fill_mass[w] / (math.pi * TUBE_RADIUS**2 * level[w]),
            fill_at_rest=bool(fill_rest[w]), t_fill_rest_s=t_fill[w],
            lift_speed_mm_s=v * 1e3, t_lift_start_s=t_lift[w], t_cleared_s=t_clear[w],
            t_rest_s=t_rest[w], batch_size=nw, world=w)
        rec["final"] = fin
        out.append(rec)
    return out


def run_heap(parameters=None, preset="tiny", seed=0, *, device=None, lift_speed=None,
             fill_level=None, progress=None) -> dict:
    """Run the GranuHeap twin for one parameter set; returns its record."""
    return run_heap_batch([common.parse_parameters(parameters)], preset, [seed], device=device,
                          lift_speed=lift_speed, fill_level=fill_level,
                          progress=progress)[0]


def seed_spread(records) -> dict:
    """Seed-to-seed spread of the angle over records of one parameter set (sample
    standard deviation, ddof=1) with the mean and the seeds."""
    a = np.array([r["angle_of_repose_deg"] for r in records], float)
    return {"mean_deg": float(np.nanmean(a)),
            "std_deg": float(np.nanstd(a, ddof=1)) if np.isfinite(a).sum() > 1 else float("nan"),
            "seeds": [r["seed"] for r in records], "angles_deg": list(a)}


# ----------------------------------------------------------------------------------
# Output files
# ----------------------------------------------------------------------------------
def write_outputs(record: dict, directory) -> list:
    """``heap_overview.png`` (the silhouettes of every view with its equal-area triangle
    and angle; a note where the heap is only a few particles high), side-view PNGs of
    each view, and the final particles and the support as binary VTK (``heap.vtu``,
    ``heap_walls.vtu``); returns the paths written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demwarp import io
    from demwarp.model import Wall

    d = common.out_dir(directory)
    fin = record.get("final")
    if fin is None:
        return []
    paths = []
    x, r = fin["positions"], fin["radii"]
    b = 2 * SUPPORT_RADIUS
    res = float(fin["px_per_m"])
    height = max(record["heap_height_mm"] * 1e-3, 1e-3)
    views = list(zip(fin["view_angles_rad"], record["angle_of_repose_views_deg"]))
    images = [measure.heap_silhouette(x, r, th, b, res, height=height) for th, _ in views]
    # how many particle diameters high the heap stands: below 10 its outline is coarse
    layers = record["heap_height_mm"] * 1e-3 / (2.0 * float(np.mean(r))) if len(r) else 0.0

    def draw(ax, img, ang, title, small=False):
        top = img.shape[0] / res * 1e3
        ax.imshow(img, cmap="Greys", extent=[-b / 2 * 1e3, b / 2 * 1e3, 0, top],
                  interpolation="nearest")
        apex = b / 2 * math.tan(math.radians(ang)) * 1e3
        ax.plot([-b / 2 * 1e3, 0, b / 2 * 1e3], [0, apex, 0], "r-", lw=1.0 if small else 1.5,
                label=f"equal-area triangle, {ang:.2f} deg")
        ax.set_ylim(0, max(apex, top) * 1.05)
        ax.set_title(title, fontsize=7 if small else 10)
        if small:
            ax.set_xticks([])
            ax.set_yticks([])
        else:
            ax.set_xlabel("mm")
            ax.set_ylabel("mm")
            ax.legend(loc="upper right", fontsize=8)

    cols = 4
    rows = int(math.ceil(len(views) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(10, 1.7 * rows + 0.8), squeeze=False)
    for ax in axes.ravel()[len(views):]:
        ax.axis("off")
    for ax, img, (th, ang) in zip(axes.ravel(), images, views):
        draw(ax, img, ang, f"{math.degrees(th):.1f} deg view: {ang:.2f} deg", small=True)
    note = (f"; the heap is only {layers:.1f} particle diameters high, so its outline and "
            f"angle are coarse" if layers < 10 else "")
    fig.suptitle(f"GranuHeap ({record['preset']}): angle of repose "
                 f"{record['angle_of_repose_deg']:.2f} +- {record['angle_of_repose_std_deg']:.2f}"
                 f" deg over {len(views)} views{note}", fontsize=9)
    fig.tight_layout()
    p = d / "heap_overview.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    paths.append(p)
    for k, (img, (th, ang)) in enumerate(zip(images, views)):
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
        draw(ax, img, ang, f"GranuHeap view {k} ({math.degrees(th):.2f} deg)")
        fig.tight_layout()
        p = d / f"heap_view_{k:02d}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    paths.append(common.write_final_particles(d / "heap.vtu", record))
    support = Wall.disc([0, 0, 0], [0, 0, 1], SUPPORT_RADIUS, name="support")
    paths.append(io.write_walls(d / "heap_walls.vtu", [support], extent=SUPPORT_RADIUS))
    return paths


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = common.twin_parser("heap", "GranuHeap digital twin (static angle of repose)", PRESETS)
    p.add_argument("--lift-speed", type=float, default=None, metavar="MM_S",
                   help="tube lift speed [mm/s] (default: the preset's)")
    p.add_argument("--fill-level", type=float, default=None, metavar="MM",
                   help="nominal fill level [mm] (default: the preset's)")
    return p


def _from_args(args) -> dict:
    for flag, value in (("--lift-speed", args.lift_speed), ("--fill-level", args.fill_level)):
        if value is not None and not (math.isfinite(value) and value > 0):
            unit = "mm/s" if flag == "--lift-speed" else "mm"
            raise ValueError(f"{flag} must be > 0 {unit}, got {value:g}")
    params = common.parameters_from_args(args)
    rec = run_heap(params, args.preset, args.seed, device=args.device, progress=args.progress,
                   lift_speed=None if args.lift_speed is None else args.lift_speed * 1e-3,
                   fill_level=None if args.fill_level is None else args.fill_level * 1e-3)
    return common.with_outputs(rec, args, write_outputs)


def summary(rec: dict) -> str:
    p = rec["parameters"]
    head = (f"GranuHeap ({rec['preset']}, seed {rec['seed']}, {rec['n_particles']} spheres, "
            f"e {p['restitution']:g}, mu_s {p['mu_s']:g}, mu_r {p['mu_r']:g}, "
            f"CED {p['ced']:g} J/m^3) on {rec['device']}: {rec['simulated_s']:.3f} s simulated "
            f"in {rec['wall_s']:.1f} s wall")
    if rec["status"] != "ok":
        return f"{head}\n  TIMEOUT: {rec['reason']}"
    lines = [head,
             f"  angle of repose {rec['angle_of_repose_deg']:.2f} deg "
             f"(views {min(rec['angle_of_repose_views_deg']):.2f}-"
             f"{max(rec['angle_of_repose_views_deg']):.2f}, sd {rec['angle_of_repose_std_deg']:.2f})",
             f"  heap height {rec['heap_height_mm']:.2f} mm, heap mass {rec['heap_mass_g']:.2f} g "
             f"of {rec['fill_mass_g']:.2f} g poured (fill level {rec['fill_level_mm']:.1f} mm)"]
    for f in rec.get("files", []):
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin heap [--preset P] [--cor E] [--mu-s X] [--mu-r X] [--ced X]
    [--seed N] [--device D] [--json] [--out DIR] [--lift-speed MM_S] [--fill-level MM]``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("angle_of_repose_deg", "angle_of_repose_flank_deg", "angle_of_repose_std_deg",
            "heap_height_mm",
            "heap_mass_g", "runoff_mass_g", "tube_retained_mass_g", "fill_mass_g",
            "fill_level_mm", "bulk_density_kg_m3")
"""The record's scalar measures a study dataset keeps."""


def run_batch(parameter_sets, *, conditions=None, preset="tiny", seeds=0, device=None,
              progress=None) -> list[dict]:
    """The protocol's batch: :func:`run_heap_batch` at each lift speed of
    ``conditions["lift_mm_s"]`` [mm/s] (None in the list: the preset's), one batch per
    speed.  Without conditions the records are :func:`run_heap_batch`'s; with them each
    record is the first speed's, with ``lift_mm_s`` and ``results`` (the record at each
    speed) added, and its status the first one that is not "ok"."""
    speeds = None if conditions is None else conditions.get("lift_mm_s")
    if speeds is None:
        return run_heap_batch(parameter_sets, preset, seeds, device=device, progress=progress)
    speeds = list(speeds)
    by_speed = [run_heap_batch(parameter_sets, preset, seeds, device=device, progress=progress,
                               lift_speed=None if v is None else v * 1e-3) for v in speeds]
    out = []
    for i, first in enumerate(by_speed[0]):
        rec = dict(first)
        rec["lift_mm_s"] = [None if v is None else float(v) for v in speeds]
        rec["results"] = [b[i] for b in by_speed]
        rec["status"] = next((r["status"] for r in rec["results"] if r["status"] != "ok"), "ok")
        out.append(rec)
    return out


def flatten(rec: dict) -> dict:
    """The record's measures for a dataset: scalars, the angle of each view along
    ``view``; with several lift speeds, each measure along ``lift_mm_s``."""
    if "results" in rec:
        return {k: ([r.get(k) for r in rec["results"]], common.record_units(rec, k), "lift_mm_s")
                for k in MEASURES}
    out = {k: (rec.get(k), common.record_units(rec, k), None) for k in MEASURES if k in rec}
    if "angle_of_repose_views_deg" in rec:
        out["angle_of_repose_views_deg"] = (rec["angle_of_repose_views_deg"], "deg", "view")
    return out


def values(rec: dict, name: str) -> list:
    """Measure ``name`` at each lift speed (one value without conditions)."""
    if "results" in rec:
        return [r.get(name) for r in rec["results"]]
    return [rec.get(name)]


TWIN = common.Twin(
    name="heap", instrument="GranuHeap", presets=PRESETS,
    condition=common.Condition("lift_mm_s", "mm s-1", "tube lift speed", optional=True,
                               plan=(10.0, 20.0, 40.0, 60.0, 80.0, 120.0)),
    measures={"angle_of_repose_deg": "deg", "angle_of_repose_flank_deg": "deg",
              "heap_height_mm": "mm", "heap_mass_g": "g",
              "bulk_density_kg_m3": "kg m-3", "tube_retained_mass_g": "g"},
    run_batch=run_batch, flatten=flatten, values=values, cli=cli,
    bench_minutes=15.0)  # 3 repeats of about 5 min (fill, lift, 4 images)
