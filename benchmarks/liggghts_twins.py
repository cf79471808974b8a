"""GranuHeap and GranuFlow twins against LIGGGHTS 3.8 on the same problem.

    python benchmarks/liggghts_twins.py [--case heap|flow|both|funnel|all]
        [--heap-preset tiny] [--flow-preset tiny] [--funnel-preset tiny] [--seeds 0 1 2]
        [--flow-seeds 0 1 2] [--funnel-seeds 0 1 2 3] [--orifices 18 24]
        [--json FILE] [--keep DIR]

Protocol (both cases): the demwarp twin runs exactly as its API does
(:func:`twins.heap.run_heap_batch`, :func:`twins.flow.run_flow_batch`, CPU), and the
moment a world leaves its fill phase (heap: the tube starts to lift; flow: the orifice
opens) its particle state (positions, velocities, spins, radii) is copied.  LIGGGHTS
then runs the rest of the procedure from that identical state, with the same particles,
material (E, nu, rho), contact law (hertz, tangential history, CDT rolling friction,
SJKR cohesion between particles, no wall cohesion), time step, neighbour skin (the
engine's default, a quarter of the mean diameter), geometry (finite walls as STL meshes
written by :mod:`twins.liggghts`), sink box, lift speed and sampling.  The LIGGGHTS
results are reduced with the twins' own measures (:func:`twins.measure.heap_angle`,
:func:`twins.measure.mass_flow_rate`), so only the physics (and the wall geometry's
faceting) differs.  Seeds give different fills, so each seed is a paired comparison.

* heap: tube lifted from the settled fill until its bottom edge is ``clearance`` above
  the heap top (checked every ``check_s``), then the heap settles until the kinetic
  energy per particle is below the twin's rest threshold; LIGGGHTS does the same checks
  in a deck loop (:func:`twins.liggghts.heap_lift_from_state`).
* flow: "instant" opening; the discharged mass (the box sink under the plate) is
  sampled at the twin's rate for ``record_s``; the twin's early stop (nothing discharged
  for one window, two windows after the opening) is applied to the LIGGGHTS record too
  (:func:`twins.liggghts.orifice_discharge_from_state`).

* funnel (:mod:`twins.funnel`, ISO 4324 after Xie 2021): the state is copied at the step
  the steel gate starts to slide (:func:`capture_at_first_motion`); LIGGGHTS slides a
  mesh gate the same way (``fix move/mesh``), runs to the twin's end of discharge and
  then tests for rest every ``check_s``
  (:func:`twins.liggghts.funnel_discharge_from_state`); walls are steel (type 2) in both
  codes; both final states go through :func:`twins.funnel.heap_measures`.

Run at most one of these at a time on a shared 2-core machine: the demwarp twin and
LIGGGHTS (serial) run one after the other, never together.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import sys
import time

import numpy as np

from twins import liggghts
from twins import common
from twins import flow, funnel, heap, measure

HEAP_SETS = {
    "mu_r 0.05": {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.05, "ced": 0.0},
    "mu_r 0.3": {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.3, "ced": 0.0},
    "CED 5e4": {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.1, "ced": 5.0e4},
}
FLOW_SET = {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.1, "ced": 0.0}


# ----------------------------------------------------------------------------------
# capture the twin's state at the end of its fill
# ----------------------------------------------------------------------------------
@contextlib.contextmanager
def capture_fill(module, slot, trigger):
    """Replace ``module.Simulation`` by a subclass that copies a world's state the first
    time ``set_wall(slot, world=w, **kw)`` is called with ``trigger(kw)`` true (before
    the wall changes).  Yields {world: state}."""
    captured: dict[int, dict] = {}
    base = module.Simulation

    class CapturingSimulation(base):
        def set_wall(self, k, world=None, **kw):
            if k == slot and world is not None and world not in captured and trigger(kw):
                act = self.active(world)
                captured[world] = {
                    "positions": self.positions(world)[act].copy(),
                    "velocities": self.velocities(world)[act].copy(),
                    "spins": self.spins(world)[act].copy(),
                    "radii": self.radii(world)[act].copy(),
                    "time_s": self.time, "n_active": int(act.sum()), "dt": float(self.dt),
                    "walls": [(wl.kind, wl.radius, wl.inner_radius, wl.length)
                              for wl in self.model.worlds[world].walls],
                }
            return super().set_wall(k, world=world, **kw)

    module.Simulation = CapturingSimulation
    try:
        yield captured
    finally:
        module.Simulation = base


def _material(preset, params):
    return dict(youngs=preset.youngs, poisson=preset.poisson,
                restitution=params["restitution"], mu_s=params["mu_s"],
                mu_r=params["mu_r"], ced=params["ced"])


def _skin(radii):
    return 0.25 * 2.0 * float(np.mean(radii))  # demwarp Simulation's default skin


def _workdir(keep, name):
    return None if keep is None else os.path.join(keep, name)


def _spread(a):
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    mean = float(a.mean()) if a.size else math.nan
    sd = float(a.std(ddof=1)) if a.size > 1 else math.nan
    return mean, sd


# ----------------------------------------------------------------------------------
# GranuHeap
# ----------------------------------------------------------------------------------
def run_heap_case(preset_name, seeds, sets=HEAP_SETS, keep=None, n_facets=180,
                  mesh_dz=0.006, say=print):
    P = heap.get_preset(preset_name)
    names = list(sets)
    psets = [sets[n] for n in names for _ in seeds]
    pseeds = [s for _ in names for s in seeds]
    say(f"[heap] demwarp twin: {len(psets)} worlds ({preset_name}) ...")
    t0 = time.perf_counter()
    with capture_fill(heap, heap.TUBE,
                      lambda kw: kw.get("velocity") is not None and kw["velocity"][2] > 0) as cap:
        recs = heap.run_heap_batch(psets, P, pseeds, device="cpu")
    dw_wall = time.perf_counter() - t0
    say(f"[heap] demwarp done in {dw_wall:.1f} s")
    rows = []
    for w, rec in enumerate(recs):
        st = cap[w]
        dt = st["dt"]  # the twin's time step (the preset's unless the engine limited it)
        check = max(1, int(round(P.check_s / dt)))
        max_steps = int(round(P.time_limit / dt))
        x, r = st["positions"], st["radii"]
        d_max = 2.0 * float(r.max())
        length = float(st["walls"][heap.TUBE][3])  # the twin's tube length
        half = heap.TUBE_RADIUS + 0.04
        box = (-half, half, -half, half, -2.0 * d_max,
               length + P.lift_speed * P.time_limit + 0.01)
        params = rec["parameters"]
        say(f"[heap] LIGGGHTS {names[w // len(seeds)]} seed {pseeds[w]} ({len(r)} spheres) ...")
        t1 = time.perf_counter()
        res = liggghts.heap_lift_from_state(
            x, r, P.density, st["velocities"], st["spins"], **_material(P, params),
            dt=dt, skin=_skin(r), tube_radius=heap.TUBE_RADIUS, tube_length=length,
            support_radius=heap.SUPPORT_RADIUS, lift_speed=P.lift_speed,
            clearance=P.clearance, rest_energy=P.rest_energy(), check_steps=check,
            max_steps=max_steps, box=box, n_facets=n_facets, mesh_dz=mesh_dz,
            workdir=_workdir(keep, f"heap_{w:02d}"), timeout=1800)
        lg_wall = time.perf_counter() - t1
        ok = np.isfinite(res["positions"][:, 0])
        xl, rl = res["positions"][ok], res["radii"][ok]
        in_time = res["cleared"] and res["rested"] and res["steps_rest"] <= max_steps
        lg_angle = lg_sd = lg_h = lg_mass = math.nan
        if in_time:
            a = measure.heap_angle(xl, rl, n_views=heap.N_VIEWS,
                                   base_diameter=2 * heap.SUPPORT_RADIUS, px_per_m=P.px_per_m)
            on = (np.hypot(xl[:, 0], xl[:, 1]) < heap.SUPPORT_RADIUS) & (xl[:, 2] > 0)
            lg_angle, lg_sd, lg_h = a["angle_deg"], a["angle_std_deg"], a["height_m"] * 1e3
            lg_mass = float((P.density * 4 / 3 * math.pi * rl[on] ** 3).sum()) * 1e3
        rows.append({
            "set": names[w // len(seeds)], "parameters": params, "seed": pseeds[w],
            "n_particles": rec["n_particles"], "fill_level_mm": rec["fill_level_mm"],
            "demwarp": {
                "status": rec["status"], "angle_deg": rec["angle_of_repose_deg"],
                "angle_views_sd_deg": rec["angle_of_repose_std_deg"],
                "height_mm": rec["heap_height_mm"], "heap_mass_g": rec["heap_mass_g"],
                "t_cleared_s": rec["t_cleared_s"] - rec["t_lift_start_s"],
                "t_rest_s": rec["t_rest_s"] - rec["t_lift_start_s"]},
            "liggghts": {
                "status": "ok" if in_time else "timeout", "angle_deg": lg_angle,
                "angle_views_sd_deg": lg_sd, "height_mm": lg_h, "heap_mass_g": lg_mass,
                "t_cleared_s": res["steps_cleared"] * dt,
                "t_rest_s": res["steps_rest"] * dt, "dt_s": dt,
                "ke_per_particle_J": res["ke_per_particle"], "loop_time_s": res["loop_time"],
                "wall_s": lg_wall, "n_left": int(ok.sum())},
        })
        say(f"        demwarp {rec['angle_of_repose_deg']:.2f} deg, LIGGGHTS {lg_angle:.2f} deg "
            f"({lg_wall:.0f} s)")
    summary = {}
    for n in names:
        d = [q["demwarp"]["angle_deg"] for q in rows if q["set"] == n]
        g = [q["liggghts"]["angle_deg"] for q in rows if q["set"] == n]
        md, sd_d = _spread(d)
        mg, sd_g = _spread(g)
        diff = np.array(g) - np.array(d)
        mdiff, sdiff = _spread(diff)
        sds = [v for v in (sd_d, sd_g) if math.isfinite(v)]
        within = bool(abs(mg - md) <= max(sds)) if sds else None  # None: one seed only
        summary[n] = {"demwarp_mean": md, "demwarp_sd": sd_d, "liggghts_mean": mg,
                      "liggghts_sd": sd_g, "diff_mean": mdiff, "diff_sd": sdiff,
                      "within_seed_spread": within}
    return {"preset": P.name, "seeds": list(seeds), "dt": P.dt, "lift_speed": P.lift_speed,
            "demwarp_wall_s": dw_wall, "rows": rows, "summary": summary,
            "n_facets": n_facets, "mesh_dz": mesh_dz}


def print_heap(res):
    print(f"\nGranuHeap, preset {res['preset']}: angle of repose [deg] (equal-area triangle, "
          f"16 views), both codes from the same settled fill per seed")
    hdr = (f"{'set':10} {'seed':>4} {'N':>4} | {'demwarp':>7} {'LIGGGHTS':>8} {'diff':>6} | "
           f"{'heap g dw/lg':>13} | {'clear s dw/lg':>13} | {'rest s dw/lg':>12}")
    print(hdr)
    print("-" * len(hdr))
    for q in res["rows"]:
        d, g = q["demwarp"], q["liggghts"]
        print(f"{q['set']:10} {q['seed']:4d} {q['n_particles']:4d} | {d['angle_deg']:7.2f} "
              f"{g['angle_deg']:8.2f} {g['angle_deg'] - d['angle_deg']:+6.2f} | "
              f"{d['heap_mass_g']:6.2f}/{g['heap_mass_g']:<6.2f} | "
              f"{d['t_cleared_s']:6.2f}/{g['t_cleared_s']:<6.2f} | "
              f"{d['t_rest_s']:5.2f}/{g['t_rest_s']:<5.2f}")
    print("\nper set: mean +/- seed sd (ddof 1)")
    for n, s in res["summary"].items():
        print(f"  {n:10}: demwarp {s['demwarp_mean']:6.2f} +/- {s['demwarp_sd']:4.2f}, "
              f"LIGGGHTS {s['liggghts_mean']:6.2f} +/- {s['liggghts_sd']:4.2f}, "
              f"paired diff {s['diff_mean']:+5.2f} +/- {s['diff_sd']:4.2f} -> "
              + ("no seed spread (one seed)" if s["within_seed_spread"] is None else
                 f"{'within' if s['within_seed_spread'] else 'OUTSIDE'} the seed spread"))


# ----------------------------------------------------------------------------------
# GranuFlow
# ----------------------------------------------------------------------------------
def _quiet_end(steps, atoms, sample, window_steps):
    """The twin's early stop: index of the first sample at least two windows after the
    opening whose count equals the one a window earlier (else the last)."""
    lag = window_steps // sample
    for k in range(len(steps)):
        if steps[k] >= 2 * window_steps and k >= lag and atoms[k] == atoms[k - lag]:
            return k
    return len(steps) - 1


def run_flow_case(preset_name, seeds, orifices_mm, params=FLOW_SET, keep=None,
                  n_facets=180, mesh_dz=0.010, say=print):
    P = flow.get_preset(preset_name)
    orif = [float(o) for o in orifices_mm]
    no = len(orif)
    say(f"[flow] demwarp twin: {len(seeds)} seeds x {no} orifices ({preset_name}) ...")
    t0 = time.perf_counter()
    with capture_fill(flow, flow.PLATE, lambda kw: bool(kw.get("inner_radius"))) as cap:
        recs = flow.run_flow_batch([params] * len(seeds), P, list(seeds), orifices=orif,
                                   device="cpu")
    dw_wall = time.perf_counter() - t0
    say(f"[flow] demwarp done in {dw_wall:.1f} s")
    if P.opening != "instant":
        raise ValueError("the LIGGGHTS flow deck models the 'instant' opening only")
    rows = []
    for i, rec in enumerate(recs):
        for j, D in enumerate(orif):
            w = i * no + j
            st = cap[w]
            dt = st["dt"]  # the twin's time step
            sample = int(round(1.0 / (P.sample_hz * dt)))
            window_steps = int(round(P.window_s / dt))
            x, r = st["positions"], st["radii"]
            d_max = 2.0 * float(r.max())
            length = float(st["walls"][-1][3])  # the twin's tube (its last wall)
            t_pl = P.plate_thickness
            lim = flow.PLATE_RADIUS + 0.02
            box = (-lim, lim, -lim, lim, -t_pl - 2.0 * d_max, length + 0.05)
            say(f"[flow] LIGGGHTS seed {seeds[i]} D {D:g} mm ({len(r)} spheres) ...")
            t1 = time.perf_counter()
            res = liggghts.orifice_discharge_from_state(
                x, r, P.density, st["velocities"], st["spins"], **_material(P, params),
                dt=dt, skin=_skin(r), tube_radius=flow.TUBE_RADIUS, tube_length=length,
                plate_radius=flow.PLATE_RADIUS, orifice_diameter=D * 1e-3,
                plate_thickness=t_pl if flow._has_bore(P) else 0.0, bore_gap=0.5 * P.sizes.d_max,
                sample_steps=sample, record_steps=int(round(P.record_s / dt)), box=box,
                n_facets=n_facets, mesh_dz=mesh_dz,
                workdir=_workdir(keep, f"flow_s{seeds[i]}_D{D:g}"), timeout=1800)
            lg_wall = time.perf_counter() - t1
            steps = np.rint(res["time_s"] / dt).astype(int)
            k = _quiet_end(steps, res["atoms_t"], sample, window_steps)
            t, m = res["time_s"][:k + 1], res["discharged_kg"][:k + 1]
            fm = res["fill_mass_kg"]
            lg = measure.mass_flow_rate(t, m, window=P.window_s, fill_mass=fm)
            td = np.array(rec["mass_time"]["time_s"][j])
            md = np.array(rec["mass_time"]["mass_g"][j]) * 1e-3
            # a second, less noisy reading: mean rate over the common record after 0.1 s
            t_end = min(td[-1], t[-1])

            def mean_rate(tt, mm):
                s = (tt >= 0.1 - 1e-9) & (tt <= t_end + 1e-9)
                return float(np.polyfit(tt[s], mm[s], 1)[0]) if s.sum() >= 3 else math.nan

            rows.append({
                "seed": seeds[i], "orifice_mm": D, "n_particles": rec["n_particles"],
                "fill_mass_g": fm * 1e3,
                "demwarp": {"W_g_s": rec["mass_flow_g_s"][j], "flowing": rec["flowing"][j],
                            "window_s": [rec["steady_window_start_s"][j],
                                         rec["steady_window_end_s"][j]],
                            "discharged_g": rec["discharged_g"][j],
                            "record_s": float(td[-1]),
                            "mean_rate_g_s": mean_rate(td, md) * 1e3},
                "liggghts": {"W_g_s": lg["mass_flow_rate_kg_s"] * 1e3, "flowing": lg["flowing"],
                             "window_s": [lg["window_start_s"], lg["window_end_s"]],
                             "discharged_g": lg["discharged_mass_kg"] * 1e3,
                             "record_s": float(t[-1]),
                             "mean_rate_g_s": mean_rate(t, m) * 1e3,
                             "loop_time_s": res["loop_time"], "wall_s": lg_wall, "dt_s": dt,
                             "mass_time": {"time_s": list(t), "mass_g": list(m * 1e3)}},
            })
            say(f"        demwarp {rec['mass_flow_g_s'][j]:.2f} g/s, LIGGGHTS "
                f"{lg['mass_flow_rate_kg_s'] * 1e3:.2f} g/s ({lg_wall:.0f} s)")
    summary = {}
    for D in orif:
        q = [x for x in rows if x["orifice_mm"] == D]
        out = {}
        for key in ("W_g_s", "mean_rate_g_s"):
            d = [x["demwarp"][key] for x in q]
            g = [x["liggghts"][key] for x in q]
            md, sd_d = _spread(d)
            mg, sd_g = _spread(g)
            out[key] = {"demwarp_mean": md, "demwarp_sd": sd_d, "liggghts_mean": mg,
                        "liggghts_sd": sd_g, "rel_diff": (mg - md) / md,
                        "paired_rel_diff": [(b - a) / a for a, b in zip(d, g)]}
        summary[f"{D:g}"] = out
    return {"preset": P.name, "seeds": list(seeds), "orifices_mm": orif, "parameters": params,
            "dt": P.dt, "demwarp_wall_s": dw_wall, "rows": rows, "summary": summary,
            "n_facets": n_facets, "mesh_dz": mesh_dz}


def print_flow(res):
    p = res["parameters"]
    print(f"\nGranuFlow, preset {res['preset']} (e {p['restitution']:g}, mu_s {p['mu_s']:g}, "
          f"mu_r {p['mu_r']:g}, CED {p['ced']:g}): mass flow rate [g/s], both codes from the "
          f"same settled fill, instant opening")
    hdr = (f"{'D mm':>5} {'seed':>4} {'N':>5} | {'W* dw':>6} {'W* lg':>6} {'diff %':>7} | "
           f"{'mean dw':>7} {'mean lg':>7} {'diff %':>7} | {'out g dw/lg':>13}")
    print(hdr)
    print("-" * len(hdr))
    for q in res["rows"]:
        d, g = q["demwarp"], q["liggghts"]
        print(f"{q['orifice_mm']:5g} {q['seed']:4d} {q['n_particles']:5d} | {d['W_g_s']:6.2f} "
              f"{g['W_g_s']:6.2f} {100 * (g['W_g_s'] / d['W_g_s'] - 1):+7.1f} | "
              f"{d['mean_rate_g_s']:7.2f} {g['mean_rate_g_s']:7.2f} "
              f"{100 * (g['mean_rate_g_s'] / d['mean_rate_g_s'] - 1):+7.1f} | "
              f"{d['discharged_g']:6.2f}/{g['discharged_g']:<6.2f}")
    print("\nper orifice: mean +/- seed sd; W* = twin's steadiest-window rate, mean = linear "
          "fit from 0.1 s to the end of the record")
    for D, s in res["summary"].items():
        for key, lab in (("W_g_s", "W*"), ("mean_rate_g_s", "mean")):
            v = s[key]
            print(f"  D {D:>3} mm {lab:>4}: demwarp {v['demwarp_mean']:6.2f} +/- "
                  f"{v['demwarp_sd']:4.2f}, LIGGGHTS {v['liggghts_mean']:6.2f} +/- "
                  f"{v['liggghts_sd']:4.2f}, diff {100 * v['rel_diff']:+5.1f} %")


# ----------------------------------------------------------------------------------
# Funnel heap (Xie 2021, ISO 4324)
# ----------------------------------------------------------------------------------
@contextlib.contextmanager
def capture_at_first_motion(module):
    """Replace ``module.Simulation`` by a subclass whose first ``run`` that spans the
    first wall-schedule change (the funnel's gate starting to slide) stops at that step,
    copies every world's state, and runs on: the same steps as one ``run`` (the solver
    splits its chunks at schedule changes anyway).  Yields {world: state}; each state
    has the ``step`` it was taken at, the ``end_step`` of that run, the ``dt`` and the
    world's ``walls`` (with their schedules)."""
    captured: dict[int, dict] = {}
    base = module.Simulation

    class CapturingSimulation(base):
        def run(self, duration):
            total = int(round(duration / self.dt))
            event = self.control.next_event_step(self.dt)
            if captured or event is None or not self.steps < event < self.steps + total:
                return super().run(duration)
            end = self.steps + total
            self.step(event - self.steps)
            for w in range(self.model.n_worlds):
                act = self.active(w)
                captured[w] = {
                    "positions": self.positions(w)[act].copy(),
                    "velocities": self.velocities(w)[act].copy(),
                    "spins": self.spins(w)[act].copy(),
                    "radii": self.radii(w)[act].copy(),
                    "step": self.steps, "end_step": end, "dt": float(self.dt),
                    "walls": list(self.model.worlds[w].walls),
                    "box": self.model.worlds[w].box,
                }
            self.step(end - self.steps)

    module.Simulation = CapturingSimulation
    try:
        yield captured
    finally:
        module.Simulation = base


def _funnel_liggghts(P, params, st, *, n_facets, mesh_dz, workdir):
    """LIGGGHTS from one captured funnel fill: the twin's geometry, gate motion, steps
    and rest test; returns (run dict, wall seconds)."""
    dt, e0 = st["dt"], st["step"]
    walls = {wl.name: wl for wl in st["walls"]}
    gate = walls["gate"]
    # the engine's rule: a schedule change applies from the first step at or after it
    start, stop = (math.ceil(m.time / dt - 1e-9) for m in gate.schedule)
    if start != e0:
        raise RuntimeError(f"captured at step {e0}, but the gate starts at step {start}")
    speed = float(gate.schedule[0].velocity[0])
    gate_steps = stop - start
    lo, hi = (np.asarray(c, float) for c in st["box"])
    # LIGGGHTS keeps meshes inside the domain: widen +x to the gate's whole travel
    x_hi = max(hi[0], float(gate.origin[0]) + speed * gate_steps * dt + gate.half_width + 0.01)
    box = (lo[0], x_hi, lo[1], hi[1], lo[2], hi[2])
    wl = common.wall_law(params)
    steel = gate.material
    r = st["radii"]
    t1 = time.perf_counter()
    res = liggghts.funnel_discharge_from_state(
        st["positions"], r, P.density, st["velocities"], st["spins"], **_material(P, params),
        wall_material={"youngs": steel.youngs, "poisson": steel.poisson,
                       "restitution": wl.restitution, "mu_s": wl.mu_s, "mu_r": wl.mu_r},
        dt=dt, skin=_skin(r), outlet_radius=P.outlet_radius, top_radius=P.top_radius,
        cone_height=P.cone_height, outlet_height=P.outlet_height,
        collar_length=walls["collar"].length, tray_radius=P.tray_radius,
        gate_z=float(gate.origin[2]), gate_width=2.0 * gate.half_width, gate_speed=speed,
        gate_steps=gate_steps, discharge_steps=st["end_step"] - e0,
        rest_energy=P.rest_energy(), check_steps=max(1, int(round(P.check_s / dt))),
        max_rest_steps=int(round(P.settle_s / dt)), box=box, n_facets=n_facets,
        mesh_dz=mesh_dz, workdir=workdir, timeout=1800)
    return res, time.perf_counter() - t1


FUNNEL_KEYS = ("angle_of_repose_deg", "angle_of_repose_line_deg", "pile_height_mm",
               "heap_mass_g", "left_in_funnel")


def run_funnel_case(preset, seeds, params=FLOW_SET, keep=None, n_facets=90, mesh_dz=None,
                    say=print):
    """The funnel twin (one world per seed, CPU) and LIGGGHTS from each world's fill, as
    the gate starts to slide; both final states measured by
    :func:`twins.funnel.heap_measures`.  ``preset``: a name or a FunnelPreset."""
    P = funnel.get_preset(preset)
    seeds = list(seeds)
    say(f"[funnel] demwarp twin: {len(seeds)} seeds ({P.name}, {P.count} spheres) ...")
    t0 = time.perf_counter()
    with capture_at_first_motion(funnel) as cap:
        recs = funnel.run_funnel_batch([params] * len(seeds), P, seeds, device="cpu")
    dw_wall = time.perf_counter() - t0
    say(f"[funnel] demwarp done in {dw_wall:.1f} s")
    rows = []
    for w, rec in enumerate(recs):
        st = cap[w]
        say(f"[funnel] LIGGGHTS seed {seeds[w]} ({len(st['radii'])} spheres) ...")
        res, lg_wall = _funnel_liggghts(P, rec["parameters"], st, n_facets=n_facets,
                                        mesh_dz=mesh_dz, workdir=_workdir(keep, f"funnel_{w:02d}"))
        ok = np.isfinite(res["positions"][:, 0])
        x, r = res["positions"][ok], res["radii"][ok]
        lg = funnel.heap_measures(x, r, P.density * 4.0 / 3.0 * math.pi * r ** 3, P)
        dt = st["dt"]
        rows.append({
            "seed": seeds[w], "n_particles": rec["n_particles"], "dt_s": dt,
            "t_open_s": st["step"] * dt,
            "demwarp": {**{k: rec[k] for k in FUNNEL_KEYS}, "status": rec["status"],
                        "views_deg": rec["angle_of_repose_views_deg"],
                        "line_views_deg": rec["angle_of_repose_line_views_deg"],
                        "t_rest_s": rec["simulated_s"] - st["step"] * dt},
            "liggghts": {**{k: lg[k] for k in FUNNEL_KEYS},
                         "status": "ok" if res["rested"] else "timeout",
                         "views_deg": lg["angle_of_repose_views_deg"],
                         "line_views_deg": lg["angle_of_repose_line_views_deg"],
                         "t_rest_s": res["steps_rest"] * dt,  # LIGGGHTS counts from 0
                         "ke_per_particle_J": res["ke_per_particle"],
                         "loop_time_s": res["loop_time"], "wall_s": lg_wall,
                         "n_left": int(ok.sum())},
        })
        say(f"        demwarp {rec['angle_of_repose_deg']:.2f} / "
            f"{rec['angle_of_repose_line_deg']:.2f} deg, LIGGGHTS "
            f"{lg['angle_of_repose_deg']:.2f} / {lg['angle_of_repose_line_deg']:.2f} deg "
            f"({lg_wall:.0f} s)")
    summary = {}
    for key in FUNNEL_KEYS[:4]:
        d = [q["demwarp"][key] for q in rows]
        g = [q["liggghts"][key] for q in rows]
        md, sd_d = _spread(d)
        mg, sd_g = _spread(g)
        mdiff, sdiff = _spread(np.array(g) - np.array(d))
        summary[key] = {"demwarp_mean": md, "demwarp_sd": sd_d, "liggghts_mean": mg,
                        "liggghts_sd": sd_g, "diff_mean": mdiff, "diff_sd": sdiff}
    return {"preset": P.name, "count": P.count, "seeds": seeds, "parameters": params,
            "demwarp_wall_s": dw_wall, "rows": rows, "summary": summary,
            "n_facets": n_facets, "mesh_dz": mesh_dz}


def print_funnel(res):
    p = res["parameters"]
    print(f"\nFunnel heap, preset {res['preset']} ({res['count']} spheres; e "
          f"{p['restitution']:g}, mu_s {p['mu_s']:g}, mu_r {p['mu_r']:g}, CED {p['ced']:g}): "
          f"both codes from the same fill, from the moment the gate starts to slide")
    hdr = (f"{'seed':>4} | {'gauss dw':>8} {'lg':>6} | {'line dw':>7} {'lg':>6} | "
           f"{'H mm dw':>7} {'lg':>5} | {'heap g dw':>9} {'lg':>6} | {'rest s dw/lg':>12} | "
           f"{'lg wall s':>9}")
    print(hdr)
    print("-" * len(hdr))
    for q in res["rows"]:
        d, g = q["demwarp"], q["liggghts"]
        print(f"{q['seed']:4d} | {d['angle_of_repose_deg']:8.2f} {g['angle_of_repose_deg']:6.2f} | "
              f"{d['angle_of_repose_line_deg']:7.2f} {g['angle_of_repose_line_deg']:6.2f} | "
              f"{d['pile_height_mm']:7.2f} {g['pile_height_mm']:5.2f} | "
              f"{d['heap_mass_g']:9.2f} {g['heap_mass_g']:6.2f} | "
              f"{d['t_rest_s']:5.2f}/{g['t_rest_s']:<5.2f} | {g['wall_s']:9.1f}")
    print(f"\nmean +/- seed sd (ddof 1); demwarp batch {res['demwarp_wall_s']:.0f} s")
    for key, s in res["summary"].items():
        print(f"  {key:26}: demwarp {s['demwarp_mean']:7.2f} +/- {s['demwarp_sd']:5.2f}, "
              f"LIGGGHTS {s['liggghts_mean']:7.2f} +/- {s['liggghts_sd']:5.2f}, paired diff "
              f"{s['diff_mean']:+6.2f} +/- {s['diff_sd']:5.2f}")


# ----------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("heap", "flow", "both", "funnel", "all"), default="both",
                    help="both: heap and flow; all: heap, flow and funnel")
    ap.add_argument("--heap-preset", default="tiny", choices=list(heap.PRESETS))
    ap.add_argument("--flow-preset", default="tiny", choices=list(flow.PRESETS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                    help="heap fill seeds (per parameter set)")
    ap.add_argument("--flow-seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--funnel-preset", default="tiny", choices=list(funnel.PRESETS))
    ap.add_argument("--funnel-seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--funnel-facets", type=int, default=90,
                    help="facets of the funnel's mesh circles")
    ap.add_argument("--orifices", type=float, nargs="+", default=[18.0, 24.0], metavar="MM")
    ap.add_argument("--heap-sets", nargs="+", default=list(HEAP_SETS), choices=list(HEAP_SETS))
    ap.add_argument("--n-facets", type=int, default=180, help="facets of the mesh circles")
    ap.add_argument("--json", default=None, metavar="FILE", help="write all results as JSON")
    ap.add_argument("--keep", default=None, metavar="DIR",
                    help="keep the LIGGGHTS decks, meshes and logs under DIR")
    args = ap.parse_args(argv)
    if not liggghts.available():
        print("liggghts executable not found", file=sys.stderr)
        return 2
    out = {"date": time.strftime("%Y-%m-%d"), "machine": platform.processor() or platform.machine(),
           "cpu_count": os.cpu_count()}
    say = lambda s: print(s, file=sys.stderr, flush=True)
    if args.case in ("heap", "both", "all"):
        out["heap"] = run_heap_case(args.heap_preset, args.seeds,
                                    {k: HEAP_SETS[k] for k in args.heap_sets}, keep=args.keep,
                                    n_facets=args.n_facets, say=say)
        print_heap(out["heap"])
    if args.case in ("flow", "both", "all"):
        out["flow"] = run_flow_case(args.flow_preset, args.flow_seeds, args.orifices,
                                    keep=args.keep, n_facets=args.n_facets, say=say)
        print_flow(out["flow"])
    if args.case in ("funnel", "all"):
        out["funnel"] = run_funnel_case(args.funnel_preset, args.funnel_seeds, keep=args.keep,
                                        n_facets=args.funnel_facets, say=say)
        print_funnel(out["funnel"])
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(common.to_jsonable(out), fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
