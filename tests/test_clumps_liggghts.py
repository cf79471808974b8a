"""demwarp's rigid clumps against LIGGGHTS 3.8's multisphere method (``fix
particletemplate/multisphere`` + ``fix multisphere``, driven by
:func:`twins.liggghts.dimer_drop_multisphere`): one frictionless dimer dropped tilted on
a floor, the case of ``test_clumps.test_dimer_impact_on_a_wall_matches_an_independent_
integration``.  Skipped where the ``liggghts`` executable is missing."""

import math

import numpy as np
import pytest

from demwarp import clumps
from demwarp.materials import ContactLaw, Material
from demwarp.model import ModelBuilder, Wall
from demwarp.simulation import Simulation
from twins import liggghts

MAT = Material(5e6, 0.3, 1000.0)


@pytest.mark.liggghts
@pytest.mark.skipif(not liggghts.available(), reason="liggghts executable not on PATH")
def test_dimer_drop_matches_liggghts_multisphere():
    """A dimer (AR 1.5, volume-equivalent d 4 mm, E 5 MPa, nu 0.3, rho 1000, e 0.5,
    mu_s 0) tilted 30 deg about +y (its +x end down) falls at 1 m/s onto the plane z = 0,
    bounces off one sphere and then the other, and leaves turning the other way; 3 ms at
    dt 5e-7 s in both codes (float64 in demwarp).  Compared: the body's z, v_z and
    omega_y at the end.

    1. LIGGGHTS given demwarp's mass and principal moments (``mass ... inertia_tensor
       ... use_density``: the members stay at demwarp's offsets, no Monte Carlo).
       Measured: relative differences 4.5e-8 (z), 7.5e-7 (v_z), 4.4e-6 (omega_y): the two
       codes are the same discrete method (velocity Verlet, Hertz with the restitution
       dashpot whose m* is the *body's* mass).  Tolerance 2e-5: shifting LIGGGHTS' time
       origin by one step (the body is inserted during step 1, so the run has 1 + T/dt
       steps) moves z by 2.7e-5 and v_z by 3.9e-5; damping with the member sphere's mass
       instead of the body's would move v_z by +60 % (scipy's integration of the planar
       body).
    2. LIGGGHTS with its own mass properties (Monte Carlo, ntry = 1e7, 1.5 s).  Its
       centre of mass falls a few 1e-7 m off the members' midpoint, and v_z after the
       bounce (a small remainder of the 1 m/s impact) is sensitive to it: shifting the
       members 3e-7 m along the axis moves v_z by -2.3e-3.  Over six template seeds at
       ntry 1e7 the relative differences from demwarp had standard deviations 3.9e-3
       (v_z), 5.2e-4 (omega_y), 5.1e-4 (z), at most 5.7e-3, 6.8e-4, 7.6e-4 (this seed:
       -9.0e-4, +7.9e-5, +2.0e-5).  Tolerances 1.5e-2, 2e-3, 2e-3 (about 4 standard
       deviations).  The mass and moments themselves: Monte Carlo at 1e7 points is
       within 5e-4 of the exact union's; demwarp's voxel values are 4.0e-4 (mass) and
       7.6e-4 / 5.1e-4 (axial / transverse moment) above the exact ones; the two agree
       within 1e-3 (tolerance 2e-3).
    """
    d, tilt, e, speed, dt, duration = 4e-3, math.radians(30), 0.5, 1.0, 5e-7, 3e-3
    t = clumps.dimer(1.5)
    offsets, radii = t.scaled(d)
    r, half = radii[0], abs(offsets[0, 0])
    z0 = r + half * math.sin(tilt) + 1e-5
    q = [0.0, math.sin(tilt / 2), 0.0, math.cos(tilt / 2)]          # x y z w

    b = ModelBuilder()
    b.add_world([[0, 0, z0]], [d / 2], material=MAT,
                law=ContactLaw(restitution=e, mu_s=0.0, mu_r=0.0),
                box=([-1.0] * 3, [1.0] * 3), shape=t, orientations=[q],
                velocities=[[0, 0, -speed]], walls=[Wall.plane([0, 0, 0], [0, 0, 1])])
    sim = Simulation(b.finalize(), precision="float64", dt=dt)
    sim.run(duration)
    got = sim.bodies()
    mass, inertia = float(got["masses"][0]), sim.model.body_inertia[0]
    ours = np.array([got["positions"][0, 2], got["velocities"][0, 2], got["spins"][0, 1]])
    assert ours[1] > 0.05 and ours[2] < -100          # it bounced and turns the other way

    common = dict(density=MAT.density, youngs=MAT.youngs, poisson=MAT.poisson,
                  restitution=e, position=[0.0, 0.0, z0], orientation=q,
                  velocity=[0.0, 0.0, -speed], dt=dt, duration=duration)

    given = liggghts.dimer_drop_multisphere(offsets, radii, **common, ntry=10**5,
                                            mass=mass, inertia=inertia)
    assert given["mass"] == pytest.approx(mass, rel=1e-12)
    assert np.sort(given["inertia"]) == pytest.approx(np.sort(inertia), rel=1e-12)
    theirs = np.array([given["position"][2], given["velocity"][2],
                       given["angular_velocity"][1]])
    assert theirs == pytest.approx(ours, rel=2e-5)
    # the members tell the same: a dimer's centre and its spin normal to the axis
    assert given["member_centre"] == pytest.approx(given["position"], abs=1e-12)
    assert given["member_spin"][1] == pytest.approx(theirs[2], rel=1e-9)

    own = liggghts.dimer_drop_multisphere(offsets, radii, **common, ntry=10**7)
    assert own["mass"] == pytest.approx(mass, rel=2e-3)
    assert np.sort(own["inertia"]) == pytest.approx(np.sort(inertia), rel=2e-3)
    assert own["position"][2] == pytest.approx(ours[0], rel=2e-3)
    assert own["velocity"][2] == pytest.approx(ours[1], rel=1.5e-2)
    assert own["angular_velocity"][1] == pytest.approx(ours[2], rel=2e-3)
