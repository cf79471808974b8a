"""Tests of twins.liggghts: the LIGGGHTS reference runner and the shared analysis.

Tests that run LIGGGHTS are marked ``liggghts`` and skipped where the
executable is missing; the analysis tests always run.  Every test takes a few
seconds at most on the 2-core build machine.
"""

import math

import numpy as np
import pytest

from twins import liggghts

needs_liggghts = [
    pytest.mark.skipif(not liggghts.available(), reason="liggghts executable not on PATH"),
    pytest.mark.liggghts,
]


def _apply(marks):
    def deco(f):
        for m in reversed(marks):
            f = m(f)
        return f
    return deco


with_liggghts = _apply(needs_liggghts)

# the spec's pair case
D, RHO, E, NU, REST, V0 = 1.1e-3, 1000.0, 5e6, 0.3, 0.5, 0.5


def sc_lattice(nx, ny, nz, a, overlap_factor=1.001):
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    pos = idx.reshape(-1, 3) * a + 0.5 * a
    rad = np.full(len(pos), 0.5 * a * overlap_factor)
    return pos, rad


# --------------------------------------------------------------------------
# analysis helpers (no LIGGGHTS needed)
# --------------------------------------------------------------------------

def test_available_is_bool():
    assert isinstance(liggghts.available(), bool)


@pytest.mark.parametrize("overlap_factor", [1.0 + 1e-9, 1.001, 1.01])
def test_coordination_simple_cubic(overlap_factor):
    nx, ny, nz = 12, 10, 8
    pos, rad = sc_lattice(nx, ny, nz, 1e-3, overlap_factor)
    nc = (nx - 1) * ny * nz + nx * (ny - 1) * nz + nx * ny * (nz - 1)
    assert liggghts.coordination_number(pos, rad) == pytest.approx(2.0 * nc / (nx * ny * nz), abs=1e-12)
    per = liggghts.coordination_number(pos, rad, per_particle=True)
    assert per.max() == 6 and per.min() == 3 and per.sum() == 2 * nc


def test_coordination_no_contact_and_nan_rows():
    pos, rad = sc_lattice(5, 5, 5, 1e-3, 0.999)        # gaps everywhere
    assert liggghts.coordination_number(pos, rad) == 0.0
    pos, rad = sc_lattice(4, 4, 4, 1e-3, 1.001)
    z_ref = liggghts.coordination_number(pos, rad)
    pos2 = np.vstack([pos, [[np.nan, np.nan, np.nan]]])
    rad2 = np.r_[rad, 0.5e-3]
    assert liggghts.coordination_number(pos2, rad2) == pytest.approx(z_ref)
    # contacts closer than tol are not counted
    assert liggghts.coordination_number(pos, rad, tol=1e-5) == 0.0


@pytest.mark.parametrize("overlap_factor", [1.0 + 1e-9, 1.001, 1.01])
def test_bed_height_simple_cubic(overlap_factor):
    a, nz = 1e-3, 8
    pos, rad = sc_lattice(12, 10, nz, a, overlap_factor)
    # N complete layers of spacing a on z = 0 fill [0, N a]
    assert liggghts.bed_height(pos, rad) == pytest.approx(nz * a, abs=2e-3 * a)
    top_expected = (nz - 0.5) * a + rad[0]
    assert liggghts.bed_height(pos, rad, method="top") == pytest.approx(top_expected, rel=1e-12)
    # shifting the bed shifts the height
    shifted = pos + np.array([0.0, 0.0, 0.37e-3])
    assert liggghts.bed_height(shifted, rad) == pytest.approx(nz * a + 0.37e-3, abs=2e-3 * a)


def test_bed_height_ignores_loose_particles():
    a, nz = 1e-3, 8
    pos, rad = sc_lattice(12, 10, nz, a)
    loose = np.array([[3e-3, 3e-3, 12e-3], [5e-3, 5e-3, 9e-3], [8e-3, 2e-3, 8.5e-3]])
    pos2 = np.vstack([pos, loose])
    rad2 = np.r_[rad, np.full(3, 0.5 * a)]
    h = liggghts.bed_height(pos2, rad2)
    assert h == pytest.approx(nz * a, abs=0.01 * a)
    # the naive definition moves by more than 10 % of a diameter
    assert liggghts.bed_height(pos2, rad2, method="top") > nz * a + 0.1 * a


def test_area_profile_integrates_to_volume():
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 5e-3, size=(300, 3))
    rad = rng.uniform(0.4e-3, 0.6e-3, size=300)
    z, A = liggghts.area_profile(pos, rad)
    assert np.trapezoid(A, z) == pytest.approx(np.sum(4.0 / 3.0 * np.pi * rad ** 3), rel=1e-6)
    assert np.all(A >= -1e-18)


def test_loose_packing_in_cylinder():
    rc = 10e-3
    pos, rad = liggghts.loose_packing_in_cylinder(3000, rc, 1.0e-3, 1.2e-3, seed=5)
    assert pos.shape == (3000, 3) and rad.shape == (3000,)
    assert rad.min() >= 0.5e-3 and rad.max() <= 0.6e-3
    assert liggghts.coordination_number(pos, rad) == 0.0
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + rad < rc)
    assert np.all(pos[:, 2] - rad > 0.0)
    again, _ = liggghts.loose_packing_in_cylinder(3000, rc, 1.0e-3, 1.2e-3, seed=5)
    assert np.array_equal(pos, again)


def test_hertz_theory_matches_spec_numbers():
    th = liggghts.hertz_pair_theory(D, RHO, E, NU, V0)
    # spec: elastic Hertz 1.178e-4 s, 2.002e-5 m
    assert th["contact_duration"] == pytest.approx(1.178e-4, rel=1e-3)
    assert th["max_overlap"] == pytest.approx(2.002e-5, rel=1e-3)


def test_bad_inputs_raise_before_running():
    pos = np.array([[0.0, 0.0, 1e-3]])
    kw = dict(youngs=E, poisson=NU, restitution=REST, mu_s=0.5, mu_r=0.1, ced=0.0, dt=1e-5,
              steps=10, box=(-1e-2, 1e-2, -1e-2, 1e-2, -1e-3, 1e-2), walls=[("zplane", 0.0)],
              skin=3e-4)
    with pytest.raises(ValueError, match="restitution"):
        liggghts.run_from_state(pos, 5e-4, RHO, **{**kw, "restitution": 0.04})
    with pytest.raises(ValueError, match="wall kind"):
        liggghts.run_from_state(pos, 5e-4, RHO, **{**kw, "walls": [("sphere", 1.0)]})
    with pytest.raises(ValueError, match="outside the box"):
        liggghts.run_from_state(pos + 1.0, 5e-4, RHO, **kw)
    with pytest.raises(ValueError):
        liggghts.run_pair_impact(D, RHO, E, NU, 1.5, V0, 1e-7)


# --------------------------------------------------------------------------
# LIGGGHTS runs
# --------------------------------------------------------------------------

@with_liggghts
def test_pair_impact_matches_spec_liggghts_numbers():
    r = liggghts.run_pair_impact(D, RHO, E, NU, REST, V0, 1e-7)
    # spec, "LIGGGHTS 3.8 as the reference: facts measured"
    assert r["contact_duration"] == pytest.approx(1.288e-4, rel=5e-3)
    assert r["max_overlap"] == pytest.approx(1.576e-5, rel=5e-3)
    assert r["rebound_restitution"] == pytest.approx(0.49996, rel=5e-3)
    # tighter: what this module measured (serial LIGGGHTS is deterministic)
    assert r["contact_duration"] == pytest.approx(1.2880e-4, rel=5e-4)
    assert r["rebound_restitution"] == pytest.approx(0.49996, abs=2e-5)
    # momentum is conserved, the spheres start apart and end apart
    assert np.max(np.abs(r["v1"] + r["v2"])) < 1e-12
    assert r["overlap"][0] < 0 and r["overlap"][-1] < 0
    assert r["t"][0] == 0.0 and np.allclose(np.diff(r["t"]), 1e-7)
    # at maximum overlap vn = 0: the force is the elastic Hertz force kn dn
    i = int(np.argmax(r["overlap"]))
    th = r["hertz_elastic"]
    dn = r["overlap"][i]
    kn = 4.0 / 3.0 * th["effective_youngs"] * math.sqrt(th["effective_radius"] * dn)
    assert r["force"][i] == pytest.approx(kn * dn, rel=2e-3)
    # no force while apart; the unclamped damping makes it attractive at the end
    assert np.all(r["force"][r["overlap"] < 0] == 0.0)
    assert r["force"].min() < 0.0


@with_liggghts
def test_pair_impact_coarse_step_bias():
    r = liggghts.run_pair_impact(D, RHO, E, NU, REST, V0, 1e-5)
    # spec: at dt = 1e-5 s contact 3-4 % short and e 1.1 % high
    assert 0.955 < r["contact_duration"] / 1.288e-4 < 0.975
    assert r["rebound_restitution"] / REST == pytest.approx(1.011, abs=0.003)


@with_liggghts
def test_pair_impact_elastic_and_cohesive():
    r = liggghts.run_pair_impact(D, RHO, E, NU, 1.0, V0, 1e-7)
    th = liggghts.hertz_pair_theory(D, RHO, E, NU, V0)
    assert r["rebound_restitution"] == pytest.approx(1.0, abs=1e-5)
    assert r["contact_duration"] == pytest.approx(th["contact_duration"], rel=2e-3)
    assert r["max_overlap"] == pytest.approx(th["max_overlap"], rel=1e-3)
    rc = liggghts.run_pair_impact(D, RHO, E, NU, REST, V0, 1e-7, ced=2e4)
    assert rc["rebound_restitution"] == pytest.approx(0.461, rel=5e-3)   # spec: 0.461


@with_liggghts
def test_run_from_state_free_flight_exact():
    """Constant acceleration is integrated exactly: checks state round trip and ordering."""
    p = np.array([[0.0, 0.0, 0.01], [0.003, 0.0, 0.01], [-0.003, 0.002, 0.012]])
    v = np.array([[0.1, 0.0, 0.2], [0.0, -0.05, 0.0], [0.01, 0.02, -0.1]])
    w = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [-5.0, 0.0, 1.0]])
    rad = np.array([0.5e-3, 0.55e-3, 0.6e-3])
    steps, dt = 1000, 1e-5
    r = liggghts.run_from_state(
        p, rad, RHO, v, angular_velocities=w, youngs=E, poisson=NU, restitution=REST,
        mu_s=0.5, mu_r=0.1, ced=0.0, dt=dt, steps=steps,
        box=(-0.02, 0.02, -0.02, 0.02, -0.02, 0.03), walls=[], skin=3e-4)
    T = steps * dt
    g = np.array([0.0, 0.0, -9.81])
    np.testing.assert_allclose(r["positions"], p + v * T + 0.5 * g * T ** 2, rtol=0, atol=1e-14)
    np.testing.assert_allclose(r["velocities"], v + g * T, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r["angular_velocities"], w)
    np.testing.assert_array_equal(r["radii"], rad)
    assert r["steps"] == steps and r["atoms"] == 3 and r["n_lost"] == 0
    assert r["loop_time"] > 0 and r["throughput"] == pytest.approx(3 * steps / r["loop_time"])


@with_liggghts
@pytest.mark.parametrize("wall,x0,v,axis", [
    (("xplane", 0.0), [0.55e-3 + 1e-6, 0.0, 0.0], [-0.5, 0.0, 0.0], 0),
    (("yplane", 0.0), [0.0, -0.55e-3 - 1e-6, 0.0], [0.0, 0.5, 0.0], 1),
    (("zcylinder", 4e-3), [4e-3 - 0.55e-3 - 1e-6, 0.0, 0.0], [0.5, 0.0, 0.0], 0),
    (("zcylinder", 4e-3, 1e-3, 0.0), [5e-3 - 0.55e-3 - 1e-6, 0.0, 0.0], [0.5, 0.0, 0.0], 0),
])
def test_wall_rebound(wall, x0, v, axis):
    """Normal impacts on each primitive rebound with the input e (wall = particle material)."""
    common = dict(youngs=E, poisson=NU, restitution=REST, mu_s=0.5, mu_r=0.1, ced=0.0,
                  dt=1e-6, steps=1000, box=(-6e-3, 6e-3, -6e-3, 6e-3, -6e-3, 6e-3),
                  walls=[wall], gravity=False, skin=1e-4)
    r = liggghts.run_from_state(np.array([x0]), 0.55e-3, RHO, np.array([v]), **common)
    assert -r["velocities"][0, axis] / v[axis] == pytest.approx(REST, rel=1e-3)
    r = liggghts.run_from_state(np.array([x0]), 0.55e-3, RHO, np.array([v]),
                                wall_material={"restitution": 0.8}, **common)
    assert -r["velocities"][0, axis] / v[axis] == pytest.approx(0.8, rel=1e-3)


@with_liggghts
def test_rolling_on_floor_cdt_and_wall_contact_radius():
    """Sphere rolling on a zplane: CDT deceleration mu_r g / 1.4, and the rolling
    (no-slip) state has omega (R - dn/2) = v, i.e. LIGGGHTS' wall contact radius."""
    R, v0, mur, steps, dt = 0.55e-3, 0.2, 0.1, 5000, 1e-5
    r = liggghts.run_from_state(
        np.array([[0.0, 0.0, R]]), R, RHO, np.array([[v0, 0.0, 0.0]]),
        angular_velocities=np.array([[0.0, v0 / R, 0.0]]), youngs=E, poisson=NU,
        restitution=REST, mu_s=0.5, mu_r=mur, ced=0.0, dt=dt, steps=steps,
        box=(-0.05, 0.05, -0.01, 0.01, -1e-3, 1e-2), walls=[("zplane", 0.0)], skin=3e-4)
    vx = r["velocities"][0, 0]
    decel = (v0 - vx) / (steps * dt)
    assert decel == pytest.approx(mur * 9.81 / 1.4, rel=2e-3)
    dn = R - r["positions"][0, 2]
    assert dn > 0
    ratio = r["angular_velocities"][0, 1] * R / vx
    assert ratio == pytest.approx(R / (R - 0.5 * dn), abs=1e-7)
    assert abs(ratio - R / (R - dn)) > 1e-5          # not the geometric R - dn


@with_liggghts
@pytest.mark.parametrize("ced", [0.0, 2e4])
def test_small_bed_settles(ced):
    rc, n = 5e-3, 400
    pos, rad = liggghts.loose_packing_in_cylinder(n, rc, 1.0e-3, 1.2e-3, seed=2)
    ztop = pos[:, 2].max() + 2e-3
    r = liggghts.run_from_state(
        pos, rad, RHO, youngs=E, poisson=NU, restitution=REST, mu_s=0.5, mu_r=0.1, ced=ced,
        dt=1e-5, steps=15000, box=(-rc - 1e-3, rc + 1e-3, -rc - 1e-3, rc + 1e-3, -1e-3, ztop),
        walls=[("zplane", 0.0), ("zcylinder", rc)], skin=3e-4, thermo_every=5000)
    p, rr = r["positions"], r["radii"]
    assert r["n_lost"] == 0 and r["atoms"] == n and np.all(np.isfinite(p))
    np.testing.assert_array_equal(rr, rad)
    # contained by the walls (overlaps are tiny)
    assert np.max(np.hypot(p[:, 0], p[:, 1]) + rr) < rc + 2e-5
    assert np.min(p[:, 2] - rr) > -2e-5
    # settled: kinetic energy tiny compared with the potential energy of the fall
    m = RHO * 4.0 / 3.0 * np.pi * rr ** 3
    assert r["thermo"]["KinEng"][-1] < 1e-4 * np.sum(m * 9.81 * (pos[:, 2] - p[:, 2]))
    z = liggghts.coordination_number(p, rr)
    assert 3.0 < z < 5.5
    h = liggghts.bed_height(p, rr)
    phi = np.sum(4.0 / 3.0 * np.pi * rr ** 3) / (np.pi * rc ** 2 * h)
    assert 0.45 < phi < 0.62
    assert r["throughput"] > 1e5


@with_liggghts
def test_soft_particles_and_deck_contents():
    """E below LIGGGHTS' SI limit of 5e6 runs (soft_particles yes is written)."""
    r = liggghts.run_pair_impact(D, RHO, 1e6, NU, 1.0, V0, 2e-7)
    th = liggghts.hertz_pair_theory(D, RHO, 1e6, NU, V0)
    assert r["contact_duration"] == pytest.approx(th["contact_duration"], rel=3e-3)
    deck = r["deck"]
    assert "soft_particles yes" in deck
    assert ("pair_style gran model hertz tangential history cohesion sjkr "
            "rolling_friction cdt") in deck
    for line in ("atom_style granular", "atom_modify map array", "newton off",
                 "communicate single vel yes", "units si", "neigh_modify delay 0",
                 "fix integr all nve/sphere"):
        assert line in deck
    assert "gravity" not in deck


# --------------------------------------------------------------------------
# the funnel twin against LIGGGHTS, from the same fill
# --------------------------------------------------------------------------

def _benchmark_module():
    """benchmarks/liggghts_twins.py (not a package): its funnel case is the cross-check."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "liggghts_twins.py"
    spec = importlib.util.spec_from_file_location("liggghts_twins", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cone_and_rectangle_meshes():
    """The frustum's facets are tangent to the analytic cone along their middle
    generators (as cylinder_mesh's, which it gives for equal radii); the gate covers
    its square."""
    n = 90
    tris = liggghts.cone_mesh(0.0125, 0.045, 0.05, 0.11, n_facets=n)
    np.testing.assert_array_equal(liggghts.cone_mesh(0.02, 0.02, 0.0, 0.05, n_facets=n),
                                  liggghts.cylinder_mesh(0.02, 0.0, 0.05, n_facets=n))
    for t in tris[::37]:
        nrm = np.cross(t[1] - t[0], t[2] - t[0])
        nrm /= np.linalg.norm(nrm)
        mid = (math.floor(math.atan2(*t.mean(0)[1::-1]) % (2 * math.pi) / (2 * math.pi / n))
               + 0.5) * 2 * math.pi / n
        for z in (0.05, 0.08, 0.11):
            r = 0.0125 + 0.0325 * (z - 0.05) / 0.06
            p = np.array([r * math.cos(mid), r * math.sin(mid), z])
            assert abs((p - t[0]) @ nrm) < 1e-12
    gate = liggghts.rectangle_mesh(0.03, 0.03, z=0.047)
    area = 0.5 * np.linalg.norm(np.cross(gate[:, 1] - gate[:, 0], gate[:, 2] - gate[:, 0]), axis=1)
    assert area.sum() == pytest.approx(0.03 ** 2, rel=1e-12)
    assert np.all(gate[..., 2] == 0.047) and np.abs(gate[..., :2]).max() == pytest.approx(0.015)


@with_liggghts
def test_funnel_heap_agrees_with_liggghts():
    """The funnel twin at `tiny` (demwarp, CPU) and LIGGGHTS from the same fill (seed 0),
    from the step the steel gate starts to slide: gate, discharge and rest in both
    codes, both final states measured by twins.funnel.heap_measures.  104-127 s on the
    shared 2-core machine (demwarp about 60 s, LIGGGHTS about 45 s).

    Measured on 2026-12-16 with benchmarks/liggghts_twins.py --case funnel, seeds 0-3
    (benchmarks/liggghts_twins.md), demwarp / LIGGGHTS:
    * flank-line angle 18.42 +/- 0.74 / 17.93 +/- 0.95 deg (mean +/- seed sd); paired
      differences -0.32, +0.21, -1.01, -0.85 deg.  Tolerance 2 deg: 2.7 demwarp seed sd.
    * heap mass 47.33 +/- 0.52 / 47.13 +/- 0.27 g; paired -0.45, -0.10, +0.26, -0.55 g.
      Tolerance 1.5 g: 3 seed sd.
    * pile height 18.20 +/- 0.55 / 17.88 +/- 0.89 mm; paired -1.3, -0.4, -0.3, +0.7 mm.
      Tolerance 2.5 mm: 3 sd of the paired difference (0.82).
    * Gaussian-fit angle (the twin's mean of 4 views) 22.07 +/- 1.54 / 22.37 +/- 3.93
      deg; paired +7.35, -2.23, -1.80, -2.12 deg.  Not asserted: at `tiny` the heap
      covers the tray, the profile is a truncated triangle and the 4-parameter fit is
      ill-conditioned (seed 0 in LIGGGHTS: one view did not converge, one gave 41.9
      deg; the twin itself raised on a 1000-sphere demwarp heap).  The median over the
      views is checked instead, within 3 demwarp seed sd (4.6 deg); seed 0: 20.4 / 23.4.
    """
    from twins import funnel

    bench = _benchmark_module()
    res = bench.run_funnel_case(funnel.PRESETS["tiny"], [0], say=lambda s: None)
    row = res["rows"][0]
    d, g = row["demwarp"], row["liggghts"]
    assert d["status"] == "ok" and g["status"] == "ok"
    assert d["left_in_funnel"] == 0 and g["left_in_funnel"] == 0
    assert g["angle_of_repose_line_deg"] == pytest.approx(d["angle_of_repose_line_deg"], abs=2.0)
    assert g["heap_mass_g"] == pytest.approx(d["heap_mass_g"], abs=1.5)
    assert g["pile_height_mm"] == pytest.approx(d["pile_height_mm"], abs=2.5)
    views_d = np.asarray(d["views_deg"], float)
    views_g = np.asarray(g["views_deg"], float)
    assert np.isfinite(views_g).sum() >= 3
    assert np.nanmedian(views_g) == pytest.approx(np.median(views_d), abs=4.6)
