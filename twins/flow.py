"""GranuFlow digital twin: mass flow rate through an orifice and Beverloo fits.

Geometry (every preset): a tube of 47.5 mm inner diameter (a
:meth:`~demwarp.model.Wall.cylinder` from z = 0 up, 200 mm or as tall as the loose fill)
stands on a flat orifice plate (a :meth:`~demwarp.model.Wall.disc` at z = 0, 100 mm in
radius) that is ``plate_thickness`` (5 mm) thick: the orifice is a bore, a cylinder of
diameter D from z = -5 mm up to half the largest diameter under the plate's top face (the
gap keeps a sphere from touching two coincident edges at once; see :func:`_has_bore`).
Spheres that leave the world's box below the plate (2 d_max under the bore) are removed:
the sink is the balance, ``sim.removed`` gives the time and mass of each.

Procedure:

1. pour: a seeded loose lattice of spheres inside the tube rains onto the closed plate
   (:func:`twins.common.tube_fill`); its count fills the tube to the preset's nominal
   ``fill_level`` at a solid fraction of 0.60;
2. settle until the kinetic energy per particle is below the rest threshold (or
   ``fill_time_limit``; ``fill_at_rest`` says which); the static bulk density is the fill
   mass over the tube cross-section times the settled surface height (the mean, over cells
   one mean diameter wide, of the top of the highest sphere in each cell);
3. open the orifice, as the preset says:

   * ``opening="slide"`` (``paper``): the plate, with its hole and bore, starts with the
     hole's centre ``slide_distance`` (50 mm) off the tube axis, fully under the plate, and
     slides at ``slide_speed`` (0.05 m/s, as the reference twin) until the hole is centred
     (1 s), then stops;
   * ``opening="instant"`` (``small``, ``tiny``): the plate's hole appears at once under
     the tube centre (the bore is there from the start, under the closed plate);

4. record the discharged mass at ``sample_hz`` (100 Hz) and the mean top-surface height at
   the same instants, for ``record_s`` s from the start of the opening, or until the
   orifice has discharged nothing for ``window_s`` (two windows after it opened at the
   earliest).  Each world follows its own clock (its fill's rest decides when it opens),
   so a world gives the same result alone or in any batch.

Measures per orifice: :func:`twins.measure.mass_flow_rate` (steadiest ``window_s`` window;
``fill_mass`` given, so an emptied tube is not a clog; a non-flowing or clogged orifice has
rate 0 and ``flowing`` False, never a fitted number); the descent speed of the top surface
``v_top`` (linear fit of the surface height over the same window) and the flowing density
:func:`twins.measure.flowing_density` (NaN, with ``flowing_density_reason``, where the
surface did not descend or the result exceeds 0.74 of the particle density: then the
surface lagged the discharge, as in a start-up, an arch or a rathole).  Over the orifices of one parameter set:
:func:`twins.measure.beverloo_fit` (C, Dmin), :func:`twins.measure.beverloo_classic` with
the static bulk density (c, k) and with the flowing densities (c, k of the flowing-density
form); d is the size distribution's volume-weighted mean diameter.  Fewer than three
flowing orifices: no fit, NaN (JSON null) and ``beverloo_reason`` says why.

How far each preset is from ``paper`` is measured by ``python benchmarks/presets.py
--twin flow`` and recorded in benchmarks/RESULTS.md ("Twin presets against paper"). The coarse presets have particles 2.3-2.7 times larger for the same orifices, so an
orifice is fewer particle diameters wide: their rates are lower and they clog earlier
(12 mm is 4 diameters at ``tiny``).  Their use is trends and tests, not the paper's
numbers; compare orifices at equal D/d across presets.  The comparison with LIGGGHTS on
the same discharge is benchmarks/liggghts_twins.md.

Python API: :func:`run_flow` (one parameter set, its orifices as worlds of one
simulation), :func:`run_flow_batch` (parameter sets x orifices, all worlds of ONE
simulation), :func:`cli` is ``demwarp twin flow``.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from demwarp.materials import reference_medium_distribution
from demwarp.model import ModelBuilder, Wall
from demwarp.simulation import Simulation

from . import common
from . import measure

TUBE_DIAMETER = 0.0475
TUBE_RADIUS = TUBE_DIAMETER / 2
TUBE_HEIGHT = 0.200
PLATE_RADIUS = 0.100
ORIFICES_MM = (2.0, 4.0, 8.0, 12.0, 18.0, 22.0, 28.0)
PLATE, BORE = 0, 1  # wall slots (the tube comes last)
MAX_SOLID_FRACTION = 0.74  # a flowing density above this times the particle density is
# not a density: the surface lagged the discharge (reported as NaN with a reason)


@dataclass(frozen=True)
class FlowPreset(common.Preset):
    """GranuFlow preset: particles and numerics (:class:`twins.common.Preset`) plus
    ``orifices_mm`` (the orifice diameters run), ``fill_level`` [m] (nominal),
    ``fill_time_limit`` [s], ``opening`` ("slide" or "instant"), ``slide_speed`` [m/s],
    ``slide_distance`` [m], ``plate_thickness`` [m], ``record_s`` [s] (longest record
    from the start of the opening), ``sample_hz``, ``window_s`` [s] (the steady window of
    :func:`twins.measure.mass_flow_rate`)."""

    orifices_mm: tuple = ORIFICES_MM
    fill_level: float = 0.075
    fill_time_limit: float = 3.0
    opening: str = "slide"
    slide_speed: float = 0.05
    slide_distance: float = 0.050
    plate_thickness: float = 0.005
    record_s: float = 5.0
    sample_hz: float = 100.0
    window_s: float = 0.5
    check_s: float = 0.01


PRESETS = {
    "paper": FlowPreset(
        "paper",
        "reference particles (1.1 mm log-normal, 16 classes 0.70-1.45 mm, 1000 kg/m^3, "
        "E 5 MPa, nu 0.3), dt 1e-5 s, orifices 2-28 mm, 75 mm nominal fill (about "
        "130,000 spheres, the reference twin's count), plate slid in at 0.05 m/s over 1 s, "
        "4 s of flow after it at 100 Hz, 0.5 s steady window; for GPUs",
        reference_medium_distribution()),
    "small": FlowPreset(
        "small",
        "2.5 mm spheres (2.25-2.75 mm, 5 classes), dt 2.5e-5 s, orifices 5, 15, 18, 22 mm "
        "(2 to 9 diameters), 50 mm nominal fill (about 6,500 spheres per orifice), "
        "instant opening, record up to 1.2 s, 0.3 s window: a laptop CPU in minutes",
        common.narrow_distribution(2.5e-3), dt=2.5e-5, orifices_mm=(5.0, 15.0, 18.0, 22.0),
        fill_level=0.050, fill_time_limit=1.5, opening="instant", record_s=1.2,
        window_s=0.3, rest_speed=0.007),
    "tiny": FlowPreset(
        "tiny",
        "3 mm spheres (2.7-3.3 mm, 5 classes), dt 4e-5 s (0.38 Rayleigh times of the "
        "smallest sphere, the paper's ratio), orifices 6, 18, 21, 24 mm (2, 6, 7 and 8 "
        "diameters), 25 mm nominal fill (about 1,850 spheres per orifice), rest below "
        "10 mm/s, instant opening, record up to 0.4 s at 200 Hz, 0.2 s window: about a "
        "minute on one CPU core, for tests and quick looks",
        common.narrow_distribution(3.0e-3), dt=4.0e-5, orifices_mm=(6.0, 18.0, 21.0, 24.0),
        fill_level=0.025, fill_time_limit=1.0, opening="instant", record_s=0.4,
        window_s=0.2, sample_hz=200.0, rest_speed=0.010),
}


def get_preset(name) -> FlowPreset:
    return common.get_preset(PRESETS, name, "flow")


def flow_count(preset: FlowPreset, sizes=None) -> int:
    """Spheres poured per orifice world: the nominal fill level at solid fraction 0.60."""
    return common.fill_count(preset.fill_level, math.pi * TUBE_RADIUS**2,
                        preset.sizes if sizes is None else sizes)


def _orifices(preset: FlowPreset, orifices) -> np.ndarray:
    o = preset.orifices_mm if orifices is None else orifices
    o = np.atleast_1d(np.asarray(o, dtype=float))
    if o.size == 0:
        raise ValueError("need at least one orifice diameter")
    for v in o:
        if not (math.isfinite(v) and 0 < v < TUBE_DIAMETER * 1e3):
            raise ValueError(f"orifice diameter must be in (0, {TUBE_DIAMETER * 1e3:g}) mm, "
                             f"got {float(v):g} mm")
    return o


def _commensurate(preset: FlowPreset, dt: float) -> int:
    """Steps per sample; refuses a sample period that is not a whole number of steps or
    a window that is not a whole number of samples (the steadiest-window search of
    :func:`twins.measure.mass_flow_rate` needs samples exactly ``window_s`` apart)."""
    per = 1.0 / (preset.sample_hz * dt)
    k = int(round(per))
    if k < 1 or abs(per - k) > 1e-6 * per:
        raise ValueError(f"sample rate {preset.sample_hz:g} Hz is not a whole number of "
                         f"time steps of {dt:g} s")
    win = preset.window_s * preset.sample_hz
    if abs(win - round(win)) > 1e-6 * win or round(win) < 2:
        raise ValueError(f"window_s {preset.window_s:g} s is not a whole number (>= 2) of "
                         f"samples at {preset.sample_hz:g} Hz")
    return k


def _has_bore(preset: FlowPreset) -> bool:
    """The orifice bore is modelled when the plate is thicker than the largest sphere's
    radius: the bore then runs from ``-plate_thickness`` up to that radius under the
    plate's top face, so that no sphere touches the plate's hole rim and the bore's top
    edge at once (two analytic walls meeting at an edge would count it twice) and no
    sphere above a closed plate feels the bore.  A thinner plate is a flat disc with a
    hole."""
    t = preset.plate_thickness
    if not (math.isfinite(t) and t >= 0):
        raise ValueError(f"plate_thickness must be >= 0 m, got {t!r}")
    return t > 0.5 * preset.sizes.d_max


def build_flow_model(parameter_sets, preset: FlowPreset, seeds, orifices_mm):
    """Worlds set-major: world ``i * len(orifices) + j`` is parameter set i over orifice j;
    the orifices of a set share its seeded fill.  Returns (model, fill mass per world)."""
    b = ModelBuilder()
    masses = []
    t = preset.plate_thickness
    gap = 0.5 * preset.sizes.d_max  # bore top this far under the plate's top face
    slide = preset.opening == "slide"
    for params, seed in zip(parameter_sets, seeds):
        sizes = common.particle_sizes(preset, params)
        shape = common.particle_shape(params)
        rng = np.random.default_rng(seed)
        x, r = common.tube_fill(flow_count(preset, sizes), sizes, rng,
                                tube_radius=TUBE_RADIUS, shape=shape)
        particles = common.shape_arguments(params, len(r), rng)
        d_max = 2.0 * float(r.max())
        length = max(TUBE_HEIGHT, float((x[:, 2] + r * shape.extent).max()) + 2.0 * d_max)
        law, wlaw = common.contact_law(params), common.wall_law(params)
        material = common.particle_material(preset, params)
        body = common.body_forces(params)
        mass = float((preset.density * 4.0 / 3.0 * math.pi * r**3).sum())
        for D in orifices_mm:
            hole = 0.5 * D * 1e-3
            off = np.array([preset.slide_distance if slide else 0.0, 0.0, 0.0])
            walls = [Wall.disc(off, [0, 0, 1], PLATE_RADIUS, hole=hole if slide else 0.0,
                               name="plate")]
            if _has_bore(preset):
                walls.append(Wall.cylinder(off + [0, 0, -t], [0, 0, 1], hole, t - gap,
                                           name="orifice bore"))
            walls.append(Wall.cylinder([0, 0, 0], [0, 0, 1], TUBE_RADIUS, length, name="tube"))
            lo = [-PLATE_RADIUS - 0.02, -PLATE_RADIUS - 0.02, -t - 2.0 * d_max]
            hi = [PLATE_RADIUS + 0.02, PLATE_RADIUS + 0.02, length + 0.05]
            b.add_world(x, r, material=material, law=law, wall_law=wlaw, walls=walls,
                        body=body, box=(lo, hi), label=f"flow D {D:g} mm seed {seed}",
                        **particles)
            masses.append(mass)
    return b.finalize(), np.array(masses)


def _cumulative(times, masses, t_grid) -> np.ndarray:
    if len(times) == 0:
        return np.zeros(len(t_grid))
    c = np.cumsum(masses)
    idx = np.searchsorted(times, t_grid, side="right")
    return np.where(idx > 0, c[np.maximum(idx - 1, 0)], 0.0)


def run_flow_batch(parameter_sets, preset="tiny", seeds=0, *, orifices=None, device=None,
                   progress=None) -> list[dict]:
    """Run the GranuFlow twin for each parameter set over the orifices (``orifices`` in
    mm, default the preset's):
    parameter sets x orifices as worlds of ONE simulation.  ``seeds``: one seed for all
    sets or one per set.  Returns one record per parameter set (see the module
    docstring); ``wall_s`` is the wall time of the whole batch (``batch_size`` worlds)."""
    preset = get_preset(preset)
    sets = common.parameter_sets(parameter_sets, preset)
    seeds = common.seed_list(seeds, len(sets))
    grouped = common.split_by_time_step(run_flow_batch, preset, sets, seeds,
                                   period=1.0 / preset.sample_hz, orifices=orifices,
                                   device=device, progress=progress)
    if grouped is not None:
        return grouped
    orif = _orifices(preset, orifices)
    if preset.opening not in ("slide", "instant"):
        raise ValueError(f"opening must be 'slide' or 'instant', got {preset.opening!r}")
    no = orif.size
    t0 = time.perf_counter()
    model, fill_mass = build_flow_model(sets, preset, seeds, orif)
    sim = Simulation(model, dt=common.time_step_of(preset, sets[0], 1.0 / preset.sample_hz),
                     device=device)
    sample = _commensurate(preset, sim.dt)
    nw = model.n_worlds
    say = progress or (lambda msg: None)
    cell = preset.sizes.mean()

    surfaces = common.SurfaceProbe(sim, tube_radius=TUBE_RADIUS, cell=cell).read

    # Every world runs its own procedure (pour and settle, open, record), on one clock of
    # samples every ``sample`` steps; rest is checked every ``check_s``.  A world never
    # waits for another, so it gives the same result in any batch (the orifices of one
    # parameter set share an identical fill and open together).
    FILL, RECORD, DONE = range(3)
    phase = np.full(nw, FILL)
    thr = preset.rest_energy()
    k_check = max(1, int(round(preset.check_s * preset.sample_hz)))
    fill_min = int(round(0.05 / sim.dt))
    fill_max = int(round(preset.fill_time_limit / sim.dt))
    record_steps = int(round(preset.record_s / sim.dt))
    window_steps = int(round(preset.window_s / sim.dt))
    slide_steps = (sample * int(round(preset.slide_distance / preset.slide_speed / sim.dt / sample))
                   if preset.opening == "slide" else 0)
    open_step = np.full(nw, -1, dtype=np.int64)
    opened_step = np.full(nw, -1, dtype=np.int64)
    end_step = np.full(nw, -1, dtype=np.int64)
    fill_rest = np.zeros(nw, bool)
    t_fill = np.full(nw, np.nan)
    level = np.full(nw, np.nan)
    steps, heights, counts = [sim.steps], [], []
    h, cnt = surfaces()
    heights.append(h)
    counts.append(cnt)
    slide_v = [-preset.slide_speed, 0.0, 0.0]
    moving = (PLATE, BORE) if _has_bore(preset) else (PLATE,)
    n = 0
    while np.any(phase < DONE):
        sim.step(sample)
        n += 1
        step = sim.steps
        h, cnt = surfaces()
        steps.append(step)
        heights.append(h)
        counts.append(cnt)
        for w in np.flatnonzero(phase == RECORD):
            if step == opened_step[w] and slide_steps:  # the hole is centred: stop
                for k in moving:
                    z = sim.wall_origin(w, k)[2]
                    sim.set_wall(k, world=w, velocity=[0.0, 0.0, 0.0], origin=[0.0, 0.0, z])
            past = step - opened_step[w]
            quiet = (past >= 2 * window_steps and
                     cnt[w] == counts[-1 - window_steps // sample][w])
            if step - open_step[w] >= record_steps or quiet:
                phase[w] = DONE  # record over, or nothing discharged for a window
                end_step[w] = step
        sim.retire_worlds(np.flatnonzero((phase == DONE) & (end_step == step)))
        if n % k_check == 0 and np.any(phase == FILL):
            ke = sim.kinetic_energy_per_particle()
            for w in np.flatnonzero(phase == FILL):
                rest = bool(ke[w] < thr) and step >= fill_min
                if not (rest or step >= fill_max):
                    continue
                fill_rest[w] = rest
                t_fill[w] = sim.time if rest else np.nan
                level[w] = h[w]
                open_step[w] = step
                opened_step[w] = step + slide_steps
                phase[w] = RECORD
                if slide_steps:
                    for k in moving:
                        sim.set_wall(k, world=w, velocity=slide_v)
                else:
                    sim.set_wall(PLATE, world=w, inner_radius=0.5 * orif[w % no] * 1e-3)
        if progress is not None and n % max(1, int(preset.sample_hz / 4)) == 0:
            say(f"t = {sim.time:.3f} s: {int((phase == FILL).sum())} filling, "
                f"{int((phase == RECORD).sum())} recording, {int((phase == DONE).sum())} done; "
                f"discharged {sim.removed_mass().sum() * 1e3:.1f} g")
    wall_s = time.perf_counter() - t0
    steps = np.array(steps)
    heights = np.array(heights)  # (samples, worlds)

    removed = sim.removed()   # every world's, in one read
    d_mean = preset.sizes.volume_weighted_mean()
    base = PRESETS["paper"]
    out = []
    for i, (params, seed) in enumerate(zip(sets, seeds)):
        ws = range(i * no, (i + 1) * no)
        W, flowing, clogged, reasons, curves, vtop, rho_f, windows, discharged = \
            [], [], [], [], [], [], [], [], []
        rho_note, times = [], []
        for j, w in enumerate(ws):
            sel_w = (steps >= open_step[w]) & (steps <= end_step[w])
            t_grid = (steps[sel_w] - open_step[w]) * sim.dt
            h_w = heights[sel_w, w]
            tr, mr = removed[w]
            m = _cumulative(tr - open_step[w] * sim.dt, mr, t_grid)
            curves.append(m)
            times.append(t_grid)
            res = measure.mass_flow_rate(t_grid, m, window=preset.window_s,
                                         fill_mass=fill_mass[w])
            W.append(res["mass_flow_rate_kg_s"])
            flowing.append(bool(res["flowing"]))
            clogged.append(bool(res["clogged"]))
            reasons.append(res["reason"])
            windows.append([res["window_start_s"], res["window_end_s"]])
            discharged.append(res["discharged_mass_kg"])
            v = float("nan")
            rf = float("nan")
            note = "not flowing"
            if res["flowing"]:
                sel = (t_grid >= res["window_start_s"] - 1e-9) & (t_grid <= res["window_end_s"] + 1e-9)
                if sel.sum() >= 2:
                    v = -float(np.polyfit(t_grid[sel], h_w[sel], 1)[0])
                if not v > 0:
                    note = "the top surface did not descend in the steady window"
                else:
                    rf = float(measure.flowing_density(res["mass_flow_rate_kg_s"], v,
                                                       TUBE_DIAMETER))
                    note = ""
                    if rf > MAX_SOLID_FRACTION * preset.density:
                        note = (f"implausible {rf:.0f} kg/m^3 (above {MAX_SOLID_FRACTION} of the "
                                f"particle density): the surface lags the discharge (start-up, "
                                f"arching or ratholing)")
                        rf = float("nan")
            vtop.append(v)
            rho_f.append(rf)
            rho_note.append(note)
        W = np.array(W)
        fl = np.array(flowing)
        Dm = orif * 1e-3
        rho_b = float(np.mean(fill_mass[list(ws)] / (math.pi * TUBE_RADIUS**2 * level[list(ws)])))
        bev = measure.beverloo_fit(Dm, W, fl)
        cls = measure.beverloo_classic(Dm, W, rho_b, d_mean, fl)
        rf_arr = np.array(rho_f)
        fl_f = fl & np.isfinite(rf_arr)
        clf = measure.beverloo_classic(Dm, W, np.where(fl_f, rf_arr, 1.0), d_mean, fl_f)
        rec = common.make_record(
            "flow", preset, params, seed, simulated_s=float(end_step[list(ws)].max() * sim.dt),
            wall_s=wall_s, dt_s=float(sim.dt),
            device=sim.device, n_particles=model.particle_count(i * no),
            status="ok", base=base,
            units={"orifice_mm": "mm", "mass_flow_g_s": "g s-1", "bulk_density_kg_m3": "kg m-3",
                   "flowing_density_kg_m3": "kg m-3", "flowing_density_mean_kg_m3": "kg m-3",
                   "v_top_mm_s": "mm s-1", "beverloo_C": "kg m-3", "beverloo_C_err": "kg m-3",
                   "beverloo_Dmin_mm": "mm", "beverloo_Dmin_err_mm": "mm", "beverloo_c": "1",
                   "beverloo_k": "1", "beverloo_c_flowing": "1", "beverloo_k_flowing": "1",
                   "d_particle_mm": "mm", "fill_mass_g": "g", "fill_level_mm": "mm",
                   "discharged_g": "g", "steady_window_start_s": "s",
                   "steady_window_end_s": "s", "time_s": "s", "mass_g": "g",
                   "t_open_s": "s", "t_opened_s": "s"},
            orifice_mm=list(orif), mass_flow_g_s=list(W * 1e3), flowing=list(flowing),
            clogged=list(clogged), flow_reason=reasons,
            steady_window_start_s=[a for a, _ in windows],
            steady_window_end_s=[b for _, b in windows],
            discharged_g=list(np.array(discharged) * 1e3),
            v_top_mm_s=list(np.array(vtop) * 1e3),
            flowing_density_kg_m3=list(rho_f), flowing_density_reason=rho_note,
            flowing_density_mean_kg_m3=float(np.nanmean(rf_arr)) if np.isfinite(rf_arr).any()
            else float("nan"),
            bulk_density_kg_m3=rho_b,
            beverloo_ok=bool(bev["ok"]), beverloo_n_flowing=int(bev["n_flowing"]),
            beverloo_reason=bev["reason"],
            beverloo_C=bev["C_kg_m3"], beverloo_C_err=bev["C_err_kg_m3"],
            beverloo_Dmin_mm=bev["Dmin_m"] * 1e3, beverloo_Dmin_err_mm=bev["Dmin_err_m"] * 1e3,
            beverloo_c=cls["c"], beverloo_c_err=cls["c_err"], beverloo_k=cls["k"],
            beverloo_k_err=cls["k_err"],
            beverloo_c_flowing=clf["c"], beverloo_c_flowing_err=clf["c_err"],
            beverloo_k_flowing=clf["k"], beverloo_k_flowing_err=clf["k_err"],
            d_particle_mm=d_mean * 1e3,
            fill_mass_g=fill_mass[i * no] * 1e3,
            fill_level_mm=float(np.mean(level[list(ws)])) * 1e3,
            fill_at_rest=bool(np.all(fill_rest[list(ws)])),
            t_fill_rest_s=float(np.max(t_fill[list(ws)])),
            opening=preset.opening, t_open_s=list(open_step[list(ws)] * sim.dt),
            t_opened_s=list(opened_step[list(ws)] * sim.dt),
            mass_time={"time_s": [list(t) for t in times],
                       "mass_g": [list(c * 1e3) for c in curves]},
            batch_size=nw)
        out.append(rec)
    return out


def run_flow(parameters=None, preset="tiny", seed=0, *, orifices=None, device=None,
             progress=None) -> dict:
    """Run the GranuFlow twin for one parameter set (its orifices as worlds of one
    simulation); returns its record."""
    return run_flow_batch([common.parse_parameters(parameters)], preset, [seed], orifices=orifices,
                          device=device, progress=progress)[0]


# ----------------------------------------------------------------------------------
# Output files
# ----------------------------------------------------------------------------------
def write_outputs(record: dict, directory) -> list:
    """``flow_mass_time.png`` (discharged mass against time, the steady windows marked)
    and ``flow_beverloo.png`` (rates against D with the Beverloo fit)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = common.out_dir(directory)
    paths = []
    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=100)
    for D, t, m, fl, win in zip(record["orifice_mm"], record["mass_time"]["time_s"],
                                record["mass_time"]["mass_g"], record["flowing"],
                                zip(record["steady_window_start_s"],
                                    record["steady_window_end_s"])):
        t = np.array(t)
        line, = ax.plot(t, m, lw=1.2, label=f"D {D:g} mm" + ("" if fl else " (no flow)"))
        if fl:
            sel = (t >= win[0]) & (t <= win[1])
            ax.plot(t[sel], np.array(m)[sel], lw=7.0, alpha=0.3, color=line.get_color())
    paths.append(_finish_figure(fig, ax, d / "flow_mass_time.png", "time from opening [s]",
                                "discharged mass [g]",
                                f"GranuFlow ({record['preset']}): thick = steadiest window"))

    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=100)
    D = np.array(record["orifice_mm"])
    W = np.array(record["mass_flow_g_s"])
    fl = np.array(record["flowing"])
    ax.plot(D[fl], W[fl], "o", label="flowing")
    ax.plot(D[~fl], W[~fl], "x", color="k", label="not flowing / clogged")
    if record["beverloo_ok"]:
        Cb, Dmin = record["beverloo_C"], record["beverloo_Dmin_mm"]
        x = np.linspace(max(Dmin, 0.0), D.max() * 1.05, 200)
        ax.plot(x, Cb * math.sqrt(9.81) * ((x - Dmin) * 1e-3) ** 2.5 * 1e3, "-",
                label=f"Beverloo C {Cb:.0f} kg/m3, Dmin {Dmin:.2f} mm")
    else:
        ax.text(0.05, 0.9, f"no fit: {record['beverloo_reason']}", transform=ax.transAxes)
    paths.append(_finish_figure(fig, ax, d / "flow_beverloo.png", "orifice diameter D [mm]",
                                "mass flow rate [g/s]",
                                f"GranuFlow ({record['preset']}): W = C sqrt(g) (D - Dmin)^2.5"))
    return paths


def _finish_figure(fig, ax, path, xlabel: str, ylabel: str, title: str):
    """Label ``ax``, add its legend, save ``fig`` to ``path``, close it; returns ``path``."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = common.twin_parser("flow", "GranuFlow digital twin (flow through an orifice)", PRESETS)
    p.add_argument("--orifice", type=float, nargs="+", default=None, metavar="D",
                   help="orifice diameters [mm] (default: the preset's)")
    return p


def _from_args(args) -> dict:
    params = common.parameters_from_args(args)
    rec = run_flow(params, args.preset, args.seed, orifices=args.orifice, device=args.device,
                   progress=args.progress)
    if args.out:
        rec["files"] = [str(p) for p in write_outputs(rec, args.out)]
    return rec


def summary(rec: dict) -> str:
    p = rec["parameters"]
    lines = [f"GranuFlow ({rec['preset']}, seed {rec['seed']}, {rec['n_particles']} spheres per "
             f"orifice, e {p['restitution']:g}, mu_s {p['mu_s']:g}, mu_r {p['mu_r']:g}, "
             f"CED {p['ced']:g} J/m^3) on {rec['device']}: {rec['simulated_s']:.3f} s simulated "
             f"in {rec['wall_s']:.1f} s wall",
             f"  static bulk density {rec['bulk_density_kg_m3']:.0f} kg/m^3 "
             f"(fill {rec['fill_mass_g']:.1f} g, {rec['fill_level_mm']:.1f} mm)"]
    for D, W, fl, r, rf in zip(rec["orifice_mm"], rec["mass_flow_g_s"], rec["flowing"],
                               rec["flow_reason"], rec["flowing_density_kg_m3"]):
        if fl:
            lines.append(f"  D {D:5.1f} mm: {W:8.3f} g/s, flowing density "
                         f"{rf if rf == rf else float('nan'):.0f} kg/m^3")
        else:
            lines.append(f"  D {D:5.1f} mm: not flowing ({r})")
    if rec["beverloo_ok"]:
        lines.append(f"  Beverloo C {rec['beverloo_C']:.1f} +/- {rec['beverloo_C_err']:.1f} kg/m^3, "
                     f"Dmin {rec['beverloo_Dmin_mm']:.2f} +/- {rec['beverloo_Dmin_err_mm']:.2f} mm; "
                     f"classic c {rec['beverloo_c']:.3f}, k {rec['beverloo_k']:.2f}")
    else:
        lines.append(f"  no Beverloo fit: {rec['beverloo_reason']}")
    for f in rec.get("files", []):
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin flow [--preset P] [--cor E] [--mu-s X] [--mu-r X] [--ced X]
    [--seed N] [--device D] [--json] [--out DIR] [--orifice D ...]``."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
PER_ORIFICE = ("mass_flow_g_s", "flowing", "clogged", "discharged_g", "v_top_mm_s",
               "flowing_density_kg_m3")
SCALARS = ("bulk_density_kg_m3", "flowing_density_mean_kg_m3", "beverloo_C",
           "beverloo_C_err", "beverloo_Dmin_mm", "beverloo_Dmin_err_mm", "beverloo_c",
           "beverloo_k", "beverloo_c_flowing", "beverloo_k_flowing", "beverloo_n_flowing",
           "fill_mass_g")


def run_batch(parameter_sets, *, conditions=None, preset="tiny", seeds=0, device=None,
              progress=None) -> list[dict]:
    """The protocol's batch: :func:`run_flow_batch` over ``conditions["orifice_mm"]``
    (None: the preset's orifices)."""
    orifices = None if conditions is None else conditions.get("orifice_mm")
    return run_flow_batch(parameter_sets, preset, seeds, orifices=orifices, device=device,
                          progress=progress)


def flatten(rec: dict) -> dict:
    """Per-orifice lists along ``orifice_mm`` (flags as 0/1) and the per-sample
    Beverloo fits (NaN where fewer than three orifices flow)."""
    out = {k: ([float(v) if v is not None else None for v in rec[k]],
               common.record_units(rec, k), "orifice_mm") for k in PER_ORIFICE if k in rec}
    for k in ("flowing", "clogged"):
        if k in out:
            out[k] = (out[k][0], "1", "orifice_mm")
    out.update({k: (rec.get(k), common.record_units(rec, k), None) for k in SCALARS if k in rec})
    return out


def values(rec: dict, name: str) -> list:
    """Measure ``name`` at each orifice."""
    return list(rec[name])


TWIN = common.Twin(
    name="flow", instrument="GranuFlow", presets=PRESETS,
    condition=common.Condition("orifice_mm", "mm", "orifice diameter",
                               plan=(4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 18.0, 22.0, 28.0)),
    measures={"mass_flow_g_s": "g s-1"},
    run_batch=run_batch, flatten=flatten, values=values, cli=cli,
    bench_minutes=10.0)  # 3 fills and discharges of one orifice
