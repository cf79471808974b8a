"""Rigid clumps: the union's mass properties against a dimer's exact values, free rotation
against Euler's equations (the intermediate-axis flip), a dimer's impact on a wall
against an independent integration, a settled clump bed, determinism and batching."""

import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from scipy.integrate import solve_ivp

from demwarp import clumps
from demwarp.contact import DAMPING_FACTOR
from demwarp.materials import ContactLaw, Material, damping_beta, effective_youngs
from demwarp.model import ModelBuilder, Wall, lattice_fill
from demwarp.simulation import Simulation

MAT = Material(5e6, 0.3, 1000.0)
BIG = ([-1.0] * 3, [1.0] * 3)


# ----------------------------------------------------------------------------- templates
def dimer_exact(s: float):
    """Volume and principal moments (unit density) of the union of two unit spheres at
    +-s/2 on the z axis (0 <= s < 2), by exact integration of its discs: at height
    z >= 0 the disc radius is rho^2 = 1 - (z - s/2)^2."""
    rho2 = Polynomial([1.0 - s * s / 4.0, s, -1.0])       # 1 - (z - s/2)^2
    top = s / 2.0 + 1.0
    z2 = Polynomial([0.0, 0.0, 1.0])
    def twice(p):
        q = p.integ()
        return 2.0 * (q(top) - q(0.0))
    volume = twice(math.pi * rho2)
    axial = twice(math.pi / 2.0 * rho2**2)
    transverse = twice(math.pi / 4.0 * rho2**2 + math.pi * rho2 * z2)
    return volume, axial, transverse


@pytest.mark.parametrize("s", [0.5, 1.0, 1.6])
def test_dimer_union_properties_match_exact_values(s):
    volume, axial, transverse = dimer_exact(s)
    lens = math.pi * (4.0 + s) * (2.0 - s) ** 2 / 12.0
    assert volume == pytest.approx(2 * 4 / 3 * math.pi - lens, rel=1e-12)
    got_v, centre, tensor = clumps.union_properties([[0, 0, -s / 2], [0, 0, s / 2]], [1, 1])
    assert got_v == pytest.approx(volume, rel=2e-3)
    assert np.abs(centre).max() < 1e-9
    assert np.sort(np.linalg.eigvalsh(tensor)) == pytest.approx(
        sorted([axial, transverse, transverse]), rel=3e-3)
    # the template: principal frame, volume-equivalent diameter 1, I / (m d^2)
    t = clumps.Clump.from_spheres([[0, 0, -s / 2], [0, 0, s / 2]], [1, 1])
    d_eq = (6 * volume / math.pi) ** (1 / 3)
    assert t.inertia == pytest.approx(np.array([axial, transverse, transverse])
                                      / volume / d_eq**2, rel=3e-3)
    assert t.aspect_ratio == pytest.approx((2 + s) / 2)
    assert np.abs(t.offsets[:, 1:]).max() < 1e-9        # the long axis is the first
    assert np.sum((2 * t.radii) ** 3) > 1.0 + 1e-3   # the members overlap: counted once
    # a sum over the spheres would count the lens twice: its volume differs by the lens
    assert 2 * 4 / 3 * math.pi - volume == pytest.approx(lens)


def test_templates_and_their_errors():
    d = clumps.dimer(1.5)
    assert d.n_spheres == 2 and d.aspect_ratio == pytest.approx(1.5)
    t = clumps.trimer(3.0)                  # touching spheres
    assert t.n_spheres == 3 and t.aspect_ratio == pytest.approx(3.0)
    e = clumps.ellipsoid(3.0)
    assert e.n_spheres == clumps.ellipsoid_spheres(3.0) >= 3
    assert e.aspect_ratio == pytest.approx(3.0, rel=0.1)
    assert e.inertia[0] < e.inertia[1] == pytest.approx(e.inertia[2], rel=1e-2)
    assert clumps.ellipsoid(1.0) is clumps.SPHERE and clumps.SPHERE.is_sphere
    with pytest.raises(ValueError, match=r"aspect ratio in \(1, 2\]"):
        clumps.dimer(2.5)
    with pytest.raises(ValueError, match="leave gaps"):
        clumps.ellipsoid(4.0, 3)
    with pytest.raises(ValueError, match="sphere 1 touches none"):
        clumps.Clump.from_spheres([[0, 0, 0], [3, 0, 0]], [1, 1])
    with pytest.raises(ValueError, match="aspect ratio must be >= 1"):
        clumps.ellipsoid(0.5)
    b = ModelBuilder()
    with pytest.raises(ValueError, match="orientations must be 1 finite"):
        b.add_world([[0, 0, 0]], [1e-3], material=MAT, law=ContactLaw(), box=BIG,
                    shape=d, orientations=[[0, 0, 0]])


# ----------------------------------------------------------------------------- rotation
ASYMMETRIC = clumps.Clump.from_spheres([[0, 0, 0], [1.2, 0, 0], [0, 0.8, 0]], [1.0, 0.8, 0.6])


def free_body(spin_body, dt, steps_per_check, checks, q0=(0, 0, 0, 1)):
    """A clump alone without gravity, spinning at ``spin_body`` (body frame); its body
    frame angular velocity, energy and momentum every ``steps_per_check`` steps."""
    b = ModelBuilder(gravity=(0, 0, 0))
    q0 = np.asarray(q0, float) / np.linalg.norm(q0)
    spin = clumps.rotate(q0, np.asarray(spin_body, float))
    b.add_world([[0, 0, 0]], [0.05], material=Material(1e6, 0.3, 1000.0),
                law=ContactLaw(), box=BIG, shape=ASYMMETRIC, orientations=[q0], spins=[spin])
    sim = Simulation(b.finalize(), precision="float64", dt=dt)
    inertia = sim.model.body_inertia[0]
    out = []
    for _ in range(checks + 1):
        body = sim.bodies()
        rot = clumps.rotation_matrices(body["orientations"])[0]
        w_body = rot.T @ body["spins"][0]
        out.append((sim.time, w_body, 0.5 * np.dot(inertia * w_body, w_body),
                    rot @ (inertia * w_body)))
        sim.step(steps_per_check)
    return inertia, out


def euler(inertia, w0, times):
    i1, i2, i3 = inertia

    def rhs(t, w):
        return [(i2 - i3) / i1 * w[1] * w[2], (i3 - i1) / i2 * w[2] * w[0],
                (i1 - i2) / i3 * w[0] * w[1]]
    return solve_ivp(rhs, (0, times[-1]), w0, t_eval=times, rtol=1e-11, atol=1e-12).y.T


def test_free_rotation_follows_euler_equations_and_flips_about_the_intermediate_axis():
    w0 = np.array([1e-2, 30.0, 1e-2])          # about the intermediate axis, perturbed
    inertia, out = free_body(w0, 2e-4, 250, 40)  # 2 s: the flip comes at about 1 s
    assert inertia[0] < inertia[1] < inertia[2]
    times = np.array([o[0] for o in out])
    w = np.array([o[1] for o in out])
    ref = euler(inertia, w0, times)
    err = np.abs(w - ref).max()
    assert err < 0.02 * 30.0, err
    assert w[:, 1].min() < -25.0               # the flip (Dzhanibekov): w2 reverses
    energy = np.array([o[2] for o in out])
    momentum = np.array([o[3] for o in out])
    assert np.abs(energy / energy[0] - 1).max() < 1e-4
    assert np.abs(momentum - momentum[0]).max() < 1e-10 * np.linalg.norm(momentum[0])


def test_free_rotation_about_a_principal_axis_is_steady():
    for axis in (0, 2):                         # the stable axes stay put
        w0 = np.zeros(3)
        w0[axis] = 10.0
        w0[1] = 1e-3
        _, out = free_body(w0, 2e-4, 500, 6, q0=(0.2, -0.3, 0.1, 0.9))
        w = np.array([o[1] for o in out])
        assert np.abs(w[:, axis] - 10.0).max() < 1e-3
        assert np.abs(w[:, 1]).max() < 2e-2


# ----------------------------------------------------------------------------- impact
def test_dimer_impact_on_a_wall_matches_an_independent_integration():
    """A frictionless dimer (AR 1.5) falls tilted at 1 m/s onto a floor: demwarp (float64)
    against scipy's integration of the planar rigid body with the same Hertz law and
    dashpot, the force at each sphere's centre."""
    d, tilt, e, speed = 4e-3, math.radians(30), 0.5, 1.0
    t = clumps.dimer(1.5)
    offsets, radii = t.scaled(d)
    r = radii[0]
    half = abs(offsets[0, 0])           # centres at +-half along the body x axis
    mass = MAT.density * math.pi / 6 * d**3
    i_t = t.inertia[1] * mass * d * d   # about the transverse (y) axis
    z0 = r + half * math.sin(tilt) + 1e-5
    q = [0.0, math.sin(tilt / 2), 0.0, math.cos(tilt / 2)]  # x turned down by tilt about y
    b = ModelBuilder()
    law = ContactLaw(restitution=e, mu_s=0.0, mu_r=0.0)
    b.add_world([[0, 0, z0]], [d / 2], material=MAT, law=law, box=BIG, shape=t,
                orientations=[q], velocities=[[0, 0, -speed]],
                walls=[Wall.plane([0, 0, 0], [0, 0, 1])])
    sim = Simulation(b.finalize(), precision="float64", dt=5e-7)
    assert clumps.rotate(np.array(q), offsets[0])[2] * np.sign(offsets[0, 0]) < 0
    duration = 3e-3
    sim.run(duration)
    got = sim.bodies()
    g, y, beta = 9.81, effective_youngs(MAT, MAT), damping_beta(e)

    def rhs(_, s):
        x, z, th, vx, vz, om = s
        fz, torque = -mass * g, 0.0
        for sign in (1, -1):        # sphere centre: (x, z) + sign half (cos th, -sin th)
            ax, az = sign * half * math.cos(th), -sign * half * math.sin(th)
            dn = r - (z + az)
            if dn <= 0:
                continue
            vn = vz - om * ax       # z velocity of the centre: vz + (om x arm)_z
            root = math.sqrt(r * dn)
            gamma = -DAMPING_FACTOR * beta * math.sqrt(2 * y * root * mass)
            f = 4 / 3 * y * root * dn - gamma * vn
            fz += f
            torque += -ax * f       # (arm x F)_y = az Fx - ax Fz
        return [vx, vz, om, 0.0, fz / mass, torque / i_t]

    ref = solve_ivp(rhs, (0, duration), [0, z0, tilt, 0, -speed, 0], max_step=5e-7,
                    rtol=1e-10, atol=1e-13).y[:, -1]
    # it bounced off one sphere, then the other, and left turning the other way
    assert ref[4] > 0.05 and ref[2] < 0 and abs(ref[5]) > 100
    assert got["velocities"][0, 2] == pytest.approx(ref[4], rel=5e-3)
    assert got["spins"][0, 1] == pytest.approx(ref[5], rel=5e-3)    # th turns about +y
    assert got["positions"][0, 2] == pytest.approx(ref[1], rel=1e-3)
    assert abs(got["velocities"][0, 0]) < 1e-9 and abs(got["spins"][0, 0]) < 1e-9


# ----------------------------------------------------------------------------- beds
def clump_bed(shape, n, seed, law=None, duration=0.35, worlds=1, **solver_options):
    rng = np.random.default_rng(seed)
    d = np.full(n, 2e-3)
    b = ModelBuilder()
    radius = 8e-3
    for _ in range(worlds):
        x = lattice_fill(n, d * shape.extent, radius=radius, z0=0.0, rng=rng)
        b.add_world(x, d / 2, material=MAT, law=law or ContactLaw(0.5, 0.5, 0.0, 0.0),
                    box=([-0.02, -0.02, -0.01], [0.02, 0.02, 0.2]), shape=shape,
                    orientations=clumps.random_quaternions(n, rng),
                    walls=[Wall.plane([0, 0, 0], [0, 0, 1]),
                           Wall.cylinder([0, 0, 0], [0, 0, 1], radius, 0.2)])
    sim = Simulation(b.finalize(), **solver_options)
    sim.run(duration)
    return sim


def bed_measures(sim, world=0):
    """Solid fraction of the bed between 2 d above the floor and 2 d below its top, within
    the cylinder less 1 d (member volume by Monte Carlo over the union), and the mean
    number of other bodies each body touches."""
    x, r = sim.positions(world), sim.radii(world)
    top = np.sort(x[:, 2])[-max(len(x) // 20, 1)]
    rng = np.random.default_rng(0)
    lo, hi, rad = 4e-3, top - 4e-3, 8e-3 - 2e-3
    p = rng.uniform([-rad, -rad, lo], [rad, rad, hi], size=(60000, 3))
    p = p[np.hypot(p[:, 0], p[:, 1]) < rad]
    inside = np.zeros(len(p), bool)
    for c, rc in zip(x, r):
        inside |= ((p - c) ** 2).sum(1) < rc * rc
    fraction = inside.mean()
    m = sim.model
    body = m.body_of if m.clumped else np.arange(m.n_particles)
    sl = m.world_slice(world)
    xb, rb, bb = x, r, body[sl]
    touching = set()
    for i in range(len(xb)):
        gap = np.linalg.norm(xb - xb[i], axis=1) - rb - rb[i]
        for j in np.flatnonzero((gap < 0) & (bb != bb[i])):
            touching.add((min(bb[i], bb[j]), max(bb[i], bb[j])))
    n_bodies = len(np.unique(bb))
    return fraction, 2 * len(touching) / n_bodies


def test_dimer_bed_settles_denser_than_spheres_with_more_contacts():
    """Poured beds (mu_s 0.5, e 0.5), seeds 1 and 2, of 400 dimers of AR 1.5 and of 400
    spheres of the same volume.  The spheres come to a loose random packing (0.56-0.62,
    about 4 contacts each with friction 0.5: Silbert et al., PRE 2002); slightly
    elongated particles pack denser and touch more neighbours (Donev et al., Science
    2004; Williams and Philipse, PRE 2003: the packing fraction peaks near AR 1.5).
    Measured: spheres 0.581 and 0.596 with 4.1 and 4.2 contacts, dimers 0.611 and 0.622
    with 4.5."""
    spheres = np.mean([bed_measures(clump_bed(clumps.SPHERE, 400, s)) for s in (1, 2)], axis=0)
    dimers = np.mean([bed_measures(clump_bed(clumps.dimer(1.5), 400, s)) for s in (1, 2)],
                     axis=0)
    assert 0.56 < spheres[0] < 0.62 and 3.5 < spheres[1] < 5.0
    assert dimers[0] > spheres[0] + 0.01
    assert dimers[1] > spheres[1] + 0.2


def test_clump_worlds_are_deterministic_and_independent_of_the_batch():
    shape = clumps.ellipsoid(2.0)
    alone = clump_bed(shape, 40, 3, duration=0.05)
    again = clump_bed(shape, 40, 3, duration=0.05)
    assert np.array_equal(alone.positions(), again.positions())
    # the same world first in a batch of two (the second has a fill of its own)
    pair = clump_bed(shape, 40, 3, duration=0.05, worlds=2)
    assert np.array_equal(pair.positions(0), alone.positions(0))
    assert pair.bodies(1)["positions"].shape == (40, 3)
    # the second world retired half-way: the first runs on as alone, the second stays
    half = clump_bed(shape, 40, 3, duration=0.0, worlds=2)
    half.step(alone.steps // 2)
    kept = half.bodies(1)["positions"].copy()
    half.solver.relaunch_idle = 0         # relaunch even for these few idle threads
    half.retire_worlds([1])
    assert half.state.body_launch == 40 and half.state.launch == half.model.n_particles // 2
    half.step(alone.steps - alone.steps // 2)
    assert np.array_equal(half.positions(0), alone.positions(0))
    assert np.array_equal(half.bodies(1)["positions"], kept)
    # the force kernel's lanes (Solver ``lanes``) are added up before the bodies' sums
    split = clump_bed(shape, 40, 3, duration=0.05, precision="float64", lanes=4)
    one = clump_bed(shape, 40, 3, duration=0.05, precision="float64")
    assert np.abs(split.positions() - one.positions()).max() < 1e-12 * np.abs(
        one.positions()).max()


# ----------------------------------------------------------------------------- twins
def test_heap_of_elongated_clumps_stands_steeper_than_spheres_at_mu_r_zero():
    """Jenkins 2024 (Fig. 12): without rolling friction, spheres barely heap (2.1 deg) and
    superquadric ellipsoids of aspect ratio 2 stand at 20.3 deg.  At ``tiny`` (seed 0,
    mu_s 0.5, e 0.5, no cohesion) the twin gave 10.8 deg for spheres and 41.1 deg for
    clumps of 5 spheres filling an AR 2 ellipsoid (their lumps interlock more than a
    smooth superquadric's surface)."""
    from twins import heap
    base = dict(mu_r=0.0, mu_s=0.5, restitution=0.5, ced=0.0)
    spheres, clumped = heap.run_heap_batch([base, dict(base, aspect_ratio=2.0)], "tiny", 0)
    assert spheres["status"] == clumped["status"] == "ok"
    assert clumped["n_particles"] == spheres["n_particles"]       # bodies, not members
    assert clumped["fill_mass_g"] == pytest.approx(spheres["fill_mass_g"])
    assert spheres["angle_of_repose_deg"] < 15.0
    assert clumped["angle_of_repose_deg"] > spheres["angle_of_repose_deg"] + 15.0


def test_bounding_spheroid_holds_the_members_and_the_drum_gas_does_not_overlap():
    from twins import drum
    from demwarp.model import Clumps
    for t in (clumps.dimer(1.5), clumps.trimer(2.5), clumps.ellipsoid(3.0), ASYMMETRIC):
        length, width = t.bounding_spheroid()
        assert length >= width
        # the farthest surface point of every member along random directions
        u = np.random.default_rng(0).normal(size=(400, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        p = (t.offsets[:, None, :] + t.radii[:, None, None] * u[None]).reshape(-1, 3)
        inside = (p[:, 0] / (0.5 * length))**2 + (p[:, 1]**2 + p[:, 2]**2) / (0.5 * width)**2
        assert inside.max() <= 1.0 + 1e-6
    shape = clumps.ellipsoid(2.0)
    d = np.full(300, 3e-3)
    x, q = drum.clump_gas(d, shape, np.random.default_rng(1))
    xm, rm, _, _ = Clumps(shape, x, d / 2, q, np.zeros_like(x), np.zeros_like(x)).members()
    body = np.repeat(np.arange(len(d)), shape.n_spheres)
    from scipy.spatial import cKDTree
    pairs = cKDTree(xm).query_pairs(2 * rm.max(), output_type="ndarray")
    pairs = pairs[body[pairs[:, 0]] != body[pairs[:, 1]]]
    gap = np.linalg.norm(xm[pairs[:, 0]] - xm[pairs[:, 1]], axis=1) - rm[pairs].sum(1)
    assert gap.min() > 0
    hull = np.hypot(xm[:, 0], xm[:, 2]) + rm
    assert hull.max() < 0.5 * drum.DRUM_DIAMETER_M
    assert (xm[:, 1] - rm).min() > 0 and (xm[:, 1] + rm).max() < drum.DRUM_DEPTH_M
    # spheres: the gas is loose_gas's, unchanged
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    assert np.array_equal(drum.clump_gas(d, clumps.SPHERE, rng_a)[0], drum.loose_gas(d, rng_b))


def test_bulk_box_of_clumps_weighs_its_bodies():
    """The bulk box rebuilds its bed from the settled bodies after the cut: the load cell
    weighs the clumps kept (their union's mass, as many as the spheres' volume)."""
    from twins import bulk_box
    rec = bulk_box.run_box_batch([dict(aspect_ratio=2.0)], "tiny", 0)[0]
    assert rec["n_particles"] > 100
    assert rec["load_cell_mass_g"] == pytest.approx(rec["particle_mass_g"], rel=0.05)
    volume = rec["particle_mass_g"] / 1e3 / rec["particle_density_kg_m3"]
    assert rec["solid_fraction"] == pytest.approx(volume / (rec["side_mm"] / 1e3)**3, rel=1e-9)


def test_a_runaway_clump_is_named_with_world_step_and_particle():
    from demwarp.simulation import SimulationError
    b = ModelBuilder(gravity=(0, 0, 0))
    for speed in (0.0, 80.0):
        b.add_world([[0, 0, 0], [0.01, 0, 0]], [1e-3, 1e-3], material=MAT,
                    law=ContactLaw(), box=BIG, shape=clumps.dimer(1.5),
                    velocities=[[0, 0, 0], [0, 0, speed]])
    sim = Simulation(b.finalize(), check_every=10)
    with pytest.raises(SimulationError, match=r"world 1, step \d+, particle 1 \(a clump; its "
                                              r"member sphere 0\)"):
        sim.step(20)
