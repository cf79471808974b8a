"""Validation cases: each runs a small simulation and compares one measured number with
theory or with LIGGGHTS 3.8, at a stated tolerance.

:func:`run_cases` returns a list of dicts with keys ``case``, ``inputs`` (SI values),
``measured``, ``expected``, ``tolerance`` (relative unless the case says ``abs``),
``source`` and ``passed``.  ``demwarp validate`` prints them.

Tolerances and why:

* head-on impact, rebound e: 1% (the issue's); the integration is run at dt = t_c/1000,
  where velocity Verlet's own error is far below that.
* contact time and maximum overlap against elastic Hertz: 2%; the 2.87 prefactor is the
  rounded closed form (the exact one is 2.868).
* dropped sphere, e from the rebound height: 2%; gravity acts during the contact
  (its impulse is g t_c / v ~ 0.5% of the rebound speed at e = 0.3 from 5 mm).
* elastic bouncing sphere, energy after 3 bounces: 0.5%.
* sliding sphere: final rolling speed 5/7 v0 at 1% and sliding deceleration mu_s g at 2%.
* CDT rolling deceleration 5/7 mu_r g: 2% (the lever is R - dn/2, the normal force
  oscillates slightly about m g).
* float32 against float64 (same case, same device): 1e-3 in rebound e.
* LIGGGHTS pair impact: peak force and contact time 0.5%, the whole force curve within
  1% of the peak force (same deck, same dt).
* LIGGGHTS settled bed (3000 spheres, same initial state): bed height 1%, mean
  coordination number 0.1 absolute.  A poured bed is chaotic, so two codes (or two
  seeds) end in different packings.  Measured: demwarp 12.42 mm / Z 4.17 against
  LIGGGHTS 12.43 mm / 4.19 (CED 0), 13.04 / 3.89 against 12.98 / 3.92 (CED 2e4);
  LIGGGHTS' own seed-to-seed spread is 0.03 mm and 0.035 in Z.
"""

from __future__ import annotations

import math

import numpy as np

from demwarp.materials import (ContactLaw, Material, effective_youngs, hertz_contact_time,
                        hertz_max_overlap)
from demwarp.model import ModelBuilder, Wall
from demwarp.simulation import Simulation

MAT = Material(5.0e6, 0.3, 1000.0)
D = 1.1e-3
R = D / 2
G = 9.81
BIG_BOX = ([-0.05, -0.05, -0.05], [0.05, 0.05, 0.05])


def _case(case, inputs, measured, expected, tolerance, source, absolute=False):
    err = abs(measured - expected) if absolute else abs(measured - expected) / abs(expected)
    return {"case": case, "inputs": inputs, "measured": float(measured),
            "expected": float(expected), "tolerance": float(tolerance),
            "tolerance_kind": "absolute" if absolute else "relative", "source": source,
            "passed": bool(err <= tolerance)}


def pair_impact(restitution: float, speed: float, dt: float, *, ced: float = 0.0,
                precision: str | None = None, device: str | None = None) -> dict:
    """Two equal spheres (d 1.1 mm) head-on at relative ``speed``, starting with a
    surface gap of 2 speed dt (as the LIGGGHTS deck of :mod:`twins.liggghts`): time
    series of overlap and normal force on sphere 1, contact time, maximum overlap,
    rebound e."""
    b = ModelBuilder(gravity=(0, 0, 0))
    gap = speed * dt
    b.add_world([[-R - gap, 0, 0], [R + gap, 0, 0]], [R, R], material=MAT,
                law=ContactLaw(restitution, 0.5, 0.0, ced), box=BIG_BOX,
                velocities=[[speed / 2, 0, 0], [-speed / 2, 0, 0]])
    sim = Simulation(b.finalize(), dt=dt, precision=precision or DEVICE["precision"],
                     device=device or DEVICE["device"], check_every=10**6)
    m = MAT.density * 4 / 3 * math.pi * R**3
    tc = hertz_contact_time(m / 2, R / 2, effective_youngs(MAT, MAT), speed)
    t, overlap, force = [], [], []
    for _ in range(int(3 * tc / dt)):
        sim.step(1)
        x = sim.positions()
        t.append(sim.time)
        overlap.append(2 * R - (x[1, 0] - x[0, 0]))
        force.append(-sim.forces()[0, 0])
        if overlap[-1] < 0 and len(overlap) > 10 and max(overlap) > 0:
            break
    sim.step(5)
    v = sim.velocities()
    t, overlap, force = map(np.asarray, (t, overlap, force))
    inside = overlap > 0
    return {"t": t, "overlap": overlap, "force": force,
            "contact_duration": float(inside.sum() * dt), "max_overlap": float(overlap.max()),
            "rebound_restitution": float((v[1, 0] - v[0, 0]) / speed)}


DEVICE = {"device": "cpu", "precision": "float32"}
"""Device and precision of the cases (``run_cases`` sets them)."""


def _single_sphere(z, velocity, spin, law, walls, dt):
    b = ModelBuilder()
    b.add_world([[0, 0, z]], [R], material=MAT, law=law, walls=walls, box=BIG_BOX,
                velocities=[velocity], spins=[spin])
    return Simulation(b.finalize(), dt=dt, check_every=10**6, **DEVICE)


def resting_overlap(radius=R, material=MAT) -> float:
    """Overlap of a sphere resting on a plane of the same material: kn dn = m g."""
    m = material.density * 4 / 3 * math.pi * radius**3
    ystar = effective_youngs(material, material)
    return (m * G / (4 / 3 * ystar * math.sqrt(radius))) ** (2 / 3)


def drop_on_plane(restitution: float, height: float = 5e-3, dt: float = 1e-6):
    """Sphere dropped from ``height`` (gap) onto a plane: the restitution seen from the
    bounce, sqrt(rebound apex height / drop height)."""
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    sim = _single_sphere(R + height, [0, 0, 0], [0, 0, 0],
                         ContactLaw(restitution, 0.5, 0.0, 0.0), [floor], dt)
    t_fall = math.sqrt(2 * height / G)
    sim.run(t_fall * 1.2)
    peak = -1.0
    for _ in range(int(4 * t_fall / dt / 50)):
        sim.step(50)
        z = sim.positions()[0, 2]
        vz = sim.velocities()[0, 2]
        peak = max(peak, z)
        if vz < 0 and z < peak:
            break
    return math.sqrt(max(peak - R, 0.0) / height)


def bouncing_energy(bounces: int = 3, height: float = 2e-3, dt: float = 1e-6):
    """Elastic sphere (e = 1) bouncing on a plane: total energy after / before."""
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    sim = _single_sphere(R + height, [0, 0, 0], [0, 0, 0], ContactLaw(1.0, 0.5, 0.0, 0.0),
                         [floor], dt)
    m = MAT.density * 4 / 3 * math.pi * R**3
    e0 = m * G * height
    sim.run(bounces * 2 * math.sqrt(2 * height / G) + 0.5 * math.sqrt(2 * height / G))
    z = sim.positions()[0, 2]
    return (float(sim.kinetic_energy()[0]) + m * G * (z - R)) / e0


def sliding_sphere(mu_s: float = 0.3, v0: float = 0.1, dt: float = 1e-6):
    """Sphere launched without spin on a plane: sliding deceleration and the speed at
    which it rolls (theory: mu_s g and 5/7 v0)."""
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    dn = resting_overlap()
    sim = _single_sphere(R - dn, [v0, 0, 0], [0, 0, 0], ContactLaw(0.5, mu_s, 0.0, 0.0),
                         [floor], dt)
    t_slip = 2 * v0 / (7 * mu_s * G)
    ts, vs = [], []
    for _ in range(int(0.8 * t_slip / dt / 20)):
        sim.step(20)
        ts.append(sim.time)
        vs.append(sim.velocities()[0, 0])
    ts, vs = np.asarray(ts), np.asarray(vs)
    keep = ts > 0.2 * t_slip
    decel = -np.polyfit(ts[keep], vs[keep], 1)[0]
    sim.run(1.5 * t_slip)
    return decel, float(sim.velocities()[0, 0])


def rolling_sphere(mu_r: float = 0.1, v0: float = 0.05, dt: float = 1e-6):
    """Sphere rolling without slip on a plane under CDT: deceleration
    (theory 5/7 mu_r g for a torque mu_r m g R)."""
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    dn = resting_overlap()
    arm = R - dn / 2
    sim = _single_sphere(R - dn, [v0, 0, 0], [0, v0 / arm, 0],
                         ContactLaw(0.5, 0.5, mu_r, 0.0), [floor], dt)
    t_stop = v0 / (5 / 7 * mu_r * G)
    sim.run(0.1 * t_stop)
    ts, vs = [], []
    for _ in range(int(0.5 * t_stop / dt / 50)):
        sim.step(50)
        ts.append(sim.time)
        vs.append(sim.velocities()[0, 0])
    return -np.polyfit(ts, vs, 1)[0]


def cohesive_pair(speed: float, ced: float = 5.0e4, restitution: float = 0.5):
    """Two spheres meeting at ``speed`` with SJKR cohesion: True if still touching after
    20 contact times."""
    m = MAT.density * 4 / 3 * math.pi * R**3
    tc = hertz_contact_time(m / 2, R / 2, effective_youngs(MAT, MAT), max(speed, 1e-3))
    dt = tc / 200
    b = ModelBuilder(gravity=(0, 0, 0))
    b.add_world([[-R - 1e-8, 0, 0], [R + 1e-8, 0, 0]], [R, R], material=MAT,
                law=ContactLaw(restitution, 0.5, 0.0, ced), box=BIG_BOX,
                velocities=[[speed / 2, 0, 0], [-speed / 2, 0, 0]])
    sim = Simulation(b.finalize(), dt=dt, check_every=10**6, **DEVICE)
    sim.run(20 * tc)
    x = sim.positions()
    return bool(x[1, 0] - x[0, 0] < 2 * R)


def run_cases(include_liggghts: bool = True, quick: bool = False, device: str = "cpu",
              precision: str = "float32") -> list[dict]:
    """Run every validation case (LIGGGHTS ones only if it is installed) on ``device``
    in ``precision`` (the float32-against-float64 case always compares both)."""
    DEVICE.update(device=device, precision=precision)
    out = []
    m = MAT.density * 4 / 3 * math.pi * R**3
    ystar = effective_youngs(MAT, MAT)
    base = {"diameter_m": D, "density_kg_m3": MAT.density, "youngs_Pa": MAT.youngs,
            "poisson": MAT.poisson}
    v = 0.5
    tc = hertz_contact_time(m / 2, R / 2, ystar, v)
    dt_fine = tc / 1000
    for e in (0.1, 0.5, 0.9):
        res = pair_impact(e, v, dt_fine)
        out.append(_case("pair impact: rebound restitution",
                         {**base, "restitution": e, "speed_m_s": v, "dt_s": dt_fine},
                         res["rebound_restitution"], e, 0.01, "input e (theory)"))
    el = pair_impact(1.0, v, dt_fine)
    inputs = {**base, "restitution": 1.0, "speed_m_s": v, "dt_s": dt_fine}
    out.append(_case("pair impact: elastic contact duration", inputs,
                     el["contact_duration"], tc, 0.02, "Hertz theory t_c"))
    out.append(_case("pair impact: elastic maximum overlap", inputs, el["max_overlap"],
                     hertz_max_overlap(m / 2, R / 2, ystar, v), 0.02, "Hertz theory"))
    e64 = pair_impact(0.5, v, dt_fine, precision="float64", device="cpu")["rebound_restitution"]
    e32 = pair_impact(0.5, v, dt_fine, precision="float32")["rebound_restitution"]
    out.append(_case(f"precision: float32 on {device} rebound e against float64 on cpu",
                     {**base, "restitution": 0.5, "speed_m_s": v, "dt_s": dt_fine},
                     e32, e64, 1e-3, "demwarp float64"))
    for e in ((0.5,) if quick else (0.3, 0.7)):
        out.append(_case("sphere dropped on a plane: sqrt(rebound height / drop height)",
                         {**base, "restitution": e, "drop_height_m": 5e-3, "dt_s": 1e-6},
                         drop_on_plane(e), e, 0.02, "input e (theory)"))
    out.append(_case("elastic bouncing sphere: energy after 3 bounces",
                     {**base, "restitution": 1.0, "drop_height_m": 2e-3, "dt_s": 1e-6},
                     bouncing_energy(), 1.0, 0.005, "energy conservation"))
    decel, v_roll = sliding_sphere()
    inputs = {**base, "mu_s": 0.3, "v0_m_s": 0.1, "dt_s": 1e-6}
    out.append(_case("sliding sphere: deceleration at the Coulomb limit", inputs, decel,
                     0.3 * G, 0.02, "theory mu_s g"))
    out.append(_case("sliding sphere: rolling speed after slip", inputs, v_roll,
                     5 / 7 * 0.1, 0.01, "theory 5/7 v0"))
    out.append(_case("rolling sphere under CDT: deceleration",
                     {**base, "mu_r": 0.1, "v0_m_s": 0.05, "dt_s": 1e-6},
                     rolling_sphere(), 5 / 7 * 0.1 * G, 0.02, "theory 5/7 mu_r g"))
    for speed, bonded in ((0.002, True), (0.5, False)):
        out.append(_case("cohesive pair: " + ("stays bonded" if bonded else "separates"),
                         {**base, "ced_J_m3": 5e4, "restitution": 0.5, "speed_m_s": speed},
                         float(cohesive_pair(speed)), float(bonded), 0.0, "SJKR behaviour",
                         absolute=True))
    if include_liggghts:
        out += liggghts_cases(quick=quick)
    return out


def liggghts_cases(quick: bool = False) -> list[dict]:
    """Cases run against LIGGGHTS 3.8 on the same decks (empty if not installed)."""
    from . import liggghts

    if not liggghts.available():
        return []
    out = []
    v, e, dt = 0.5, 0.5, 1e-7
    ref = liggghts.run_pair_impact(D, MAT.density, MAT.youngs, MAT.poisson, e, v, dt)
    ours = pair_impact(e, v, dt, precision="float64")
    inputs = {"diameter_m": D, "density_kg_m3": MAT.density, "youngs_Pa": MAT.youngs,
              "poisson": MAT.poisson, "restitution": e, "speed_m_s": v, "dt_s": dt}
    out.append(_case("LIGGGHTS pair impact: contact duration", inputs,
                     ours["contact_duration"], ref["contact_duration"], 0.005, "LIGGGHTS 3.8"))
    out.append(_case("LIGGGHTS pair impact: peak force", inputs, ours["force"].max(),
                     ref["force"].max(), 0.005, "LIGGGHTS 3.8"))
    # force-time curves on LIGGGHTS' time grid (both start from the same gap)
    curve = np.interp(ref["t"], ours["t"], ours["force"])
    inside = ref["overlap"] > 0
    dev = np.abs(curve[inside] - ref["force"][inside]).max() / ref["force"].max()
    out.append(_case("LIGGGHTS pair impact: force-time curve, max deviation / peak",
                     inputs, dev, 0.0, 0.01, "LIGGGHTS 3.8", absolute=True))
    out.append(_case("LIGGGHTS pair impact: rebound restitution", inputs,
                     ours["rebound_restitution"], ref["rebound_restitution"], 0.002,
                     "LIGGGHTS 3.8"))
    out += liggghts_bed_cases(quick=quick)
    return out


def poured_bed(n: int, seed: int, ced: float, settle_s: float, *, device: str = "cpu",
               tube_radius: float = 0.01):
    """A bed of n spheres (1.0-1.2 mm) poured from a loose lattice into a tube on a floor
    and settled: returns (initial positions, radii, final Simulation)."""
    from .liggghts import loose_packing_in_cylinder

    x0, r = loose_packing_in_cylinder(n, tube_radius, 1.0e-3, 1.2e-3, seed=seed)
    top = float(x0[:, 2].max()) + 0.01
    b = ModelBuilder()
    b.add_world(x0, r, material=MAT, law=ContactLaw(0.5, 0.5, 0.1, ced),
                walls=[Wall.plane([0, 0, 0], [0, 0, 1]),
                       Wall.cylinder([0, 0, 0], [0, 0, 1], tube_radius, top)],
                box=([-2 * tube_radius, -2 * tube_radius, -0.01],
                     [2 * tube_radius, 2 * tube_radius, top]))
    sim = Simulation(b.finalize(), dt=1e-5, skin=0.3e-3, device=device)
    sim.run(settle_s)
    return x0, r, sim


def liggghts_bed_cases(n: int = 3000, seed: int = 1, quick: bool = False) -> list[dict]:
    from . import liggghts

    out = []
    for ced in ((0.0,) if quick else (0.0, 2.0e4)):
        x0, r, sim = poured_bed(n, seed, ced, 0.4)
        top = float(x0[:, 2].max()) + 0.01
        ref = liggghts.run_from_state(
            x0, r, MAT.density, youngs=MAT.youngs, poisson=MAT.poisson, restitution=0.5,
            mu_s=0.5, mu_r=0.1, ced=ced, dt=1e-5, steps=40000, skin=0.3e-3,
            box=(-0.02, 0.02, -0.02, 0.02, -0.01, top),
            walls=[("zplane", 0.0), ("zcylinder", 0.01)])
        inputs = {"particles": n, "diameter_m": [1.0e-3, 1.2e-3], "restitution": 0.5,
                  "mu_s": 0.5, "mu_r": 0.1, "ced_J_m3": ced, "dt_s": 1e-5,
                  "settle_s": 0.4, "tube_radius_m": 0.01, "seed": seed}
        x, rr = sim.positions(), sim.radii()
        out.append(_case("LIGGGHTS settled bed: bed height", inputs,
                         liggghts.bed_height(x, rr),
                         liggghts.bed_height(ref["positions"], ref["radii"]), 0.01,
                         "LIGGGHTS 3.8"))
        out.append(_case("LIGGGHTS settled bed: coordination number", inputs,
                         liggghts.coordination_number(x, rr),
                         liggghts.coordination_number(ref["positions"], ref["radii"]),
                         0.1, "LIGGGHTS 3.8", absolute=True))
    return out
