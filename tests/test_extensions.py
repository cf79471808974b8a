"""Model extensions of the contact law (demwarp.materials.ContactLaw): null values give
the base model; each extension does what its documentation says, against theory."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from demwarp.materials import (EXTENSIONS, BodyForces, ContactLaw, SizeDistribution,
                               stable_time_step, time_step_limits, wall_law_from)
from demwarp.model import ModelBuilder, Wall
from demwarp.simulation import Simulation
from twins.validation import BIG_BOX, MAT, R, _single_sphere, resting_overlap

G = 9.81


def test_null_values_are_the_base_model():
    law = ContactLaw(0.5, 0.4, 0.1, 1e3)
    assert law.extensions == {}
    assert all(getattr(law, k) == v for k, v in EXTENSIONS.items())
    wall = wall_law_from(law)
    assert (wall.mu_s, wall.mu_r, wall.ced, wall.cohesion) == (0.4, 0.1, 0.0, False)
    with pytest.raises(ValueError, match="air_drag"):
        BodyForces(air_drag=-1.0)
    with pytest.raises(TypeError):          # a body force, not a contact-law parameter
        ContactLaw(air_drag=1.0)


def test_wall_law_takes_wall_friction_and_wall_cohesion():
    law = ContactLaw(0.5, 0.4, 0.1, 1e3, wall_friction=0.5, wall_ced=2e4)
    wall = wall_law_from(law)
    assert wall.mu_s == pytest.approx(0.2) and wall.mu_r == pytest.approx(0.05)
    assert wall.ced == 2e4 and wall.cohesion
    assert wall_law_from(law, cohesion=True).ced == 1e3


def _slide(law, v0=0.1, dt=1e-6):
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    sim = _single_sphere(R - resting_overlap(), [v0, 0, 0], [0, 0, 0], law, [floor], dt)
    ts, vs = [], []
    for _ in range(40):
        sim.step(25)
        ts.append(sim.time)
        vs.append(sim.velocities()[0, 0])
    return -np.polyfit(ts[10:], vs[10:], 1)[0]


def test_wall_friction_scales_sliding_deceleration():
    """A sphere sliding on a wall decelerates at wall_friction x mu_s x g (1%)."""
    decel = _slide(ContactLaw(0.5, 0.3, 0.0, 0.0, wall_friction=0.5))
    assert decel == pytest.approx(0.5 * 0.3 * G, rel=0.01)


def test_wall_cohesion_deepens_the_resting_overlap():
    """At rest on a floor with wall cohesion: Hertz force = m g + wall_ced pi (R^2 - h^2)
    (the SJKR wall area), solved for the overlap; 1%."""
    ced = 2e4
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    law = ContactLaw(0.5, 0.5, 0.0, 0.0, wall_ced=ced)
    sim = _single_sphere(R - resting_overlap(), [0, 0, 0], [0, 0, 0], law, [floor], 1e-6)
    sim.run(0.01)
    dn = R - sim.positions()[0, 2]
    m = MAT.density * 4 / 3 * math.pi * R**3
    ystar = MAT.youngs / (2 * (1 - MAT.poisson**2))

    def balance(d):
        return 4 / 3 * ystar * math.sqrt(R * d) * d - m * G - ced * math.pi * (R**2 - (R - d)**2)

    expected = brentq(balance, 1e-12, 0.2 * R)
    assert expected > 1.5 * resting_overlap()
    assert dn == pytest.approx(expected, rel=0.01)


def test_air_drag_terminal_velocity():
    """A sphere falling in still air (air_drag x Schiller-Naumann) reaches the speed where
    drag balances weight (0.5%)."""
    k = 300.0
    b = ModelBuilder()
    b.add_world([[0, 0, 0.04]], [R], material=MAT, law=ContactLaw(),
                body=BodyForces(air_drag=k), box=BIG_BOX)
    sim = Simulation(b.finalize(), dt=1e-5)
    sim.run(0.1)  # 12 time constants m / drag
    v = -sim.velocities()[0, 2]
    mu, rho, d = 1.81e-5, 1.204, 2 * R
    m = MAT.density * 4 / 3 * math.pi * R**3

    def balance(u):
        re = rho * u * d / mu
        return k * 3 * math.pi * mu * d * u * (1 + 0.15 * re**0.687) - m * G

    assert v == pytest.approx(brentq(balance, 1e-9, 10.0), rel=0.005)


def test_cohesion_range_attracts_across_a_gap():
    """Two spheres a gap g < c R* apart attract with ced pi R* (c R*) (1 - g / (c R*));
    none beyond c R* (force on the first step, relative 1e-4)."""
    ced, c = 1e4, 0.2
    rstar = R / 2
    dc = c * rstar
    for gap, expected in ((0.5 * dc, ced * math.pi * rstar * dc * 0.5), (1.2 * dc, 0.0)):
        b = ModelBuilder(gravity=(0, 0, 0))
        b.add_world([[-R - gap / 2, 0, 0], [R + gap / 2, 0, 0]], [R, R], material=MAT,
                    law=ContactLaw(0.5, 0.5, 0.0, ced, cohesion_range=c), box=BIG_BOX)
        sim = Simulation(b.finalize(), dt=1e-6)
        sim.step(1)
        f = sim.forces()[0, 0]  # on the left sphere, towards +x if attracted
        assert f == pytest.approx(expected, rel=1e-4, abs=1e-12)


def _impact_e(law, speed, dt=2e-7):
    b = ModelBuilder(gravity=(0, 0, 0))
    gap = speed * dt
    b.add_world([[-R - gap, 0, 0], [R + gap, 0, 0]], [R, R], material=MAT, law=law,
                box=BIG_BOX, velocities=[[speed / 2, 0, 0], [-speed / 2, 0, 0]])
    sim = Simulation(b.finalize(), dt=dt, check_every=10**6)
    sim.run(4e-4)
    v = sim.velocities()
    return (v[1, 0] - v[0, 0]) / speed


def test_velocity_dependent_restitution():
    """e(v) = e / (1 + s |vn|) with the instantaneous vn: the rebound e lies between
    e / (1 + s v0) and e, falls with the impact speed, and is e without the slope."""
    e0, s = 0.6, 2.0
    assert _impact_e(ContactLaw(e0, 0.5, 0.0, 0.0), 0.4) == pytest.approx(e0, rel=0.01)
    slow = _impact_e(ContactLaw(e0, 0.5, 0.0, 0.0, restitution_slope=s), 0.1)
    fast = _impact_e(ContactLaw(e0, 0.5, 0.0, 0.0, restitution_slope=s), 0.4)
    assert e0 / (1 + s * 0.4) < fast < slow < e0


def test_rolling_damping_adds_to_cdt():
    """A rolling sphere slows faster with the EPSD dashpot than with CDT alone, and the
    extra torque is viscous: it grows with the spin."""
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    dn = resting_overlap()

    def final_speed(eta, v0):
        law = ContactLaw(0.5, 0.5, 0.1, 0.0, rolling_damping=eta)
        sim = _single_sphere(R - dn, [v0, 0, 0], [0, v0 / (R - dn / 2), 0], law, [floor], 1e-6)
        sim.run(0.01)
        return sim.velocities()[0, 0]

    base, damped = final_speed(0.0, 0.05), final_speed(0.5, 0.05)
    assert damped < base - 1e-4
    # CDT alone: 5/7 mu_r g per second, whatever the speed; the dashpot adds more at speed
    loss_slow = 0.02 - final_speed(0.5, 0.02)
    loss_fast = 0.05 - damped
    assert loss_fast > loss_slow


def test_widened_size_distribution():
    sizes = SizeDistribution((1e-3, 1.2e-3, 1.5e-3), (0.3, 0.4, 0.3))
    assert sizes.widened(1.0) is sizes
    wide = sizes.widened(2.0)
    assert wide.volume_weighted_mean() == pytest.approx(sizes.volume_weighted_mean())
    assert np.log(wide.d_max / wide.d_min) == pytest.approx(2 * np.log(sizes.d_max / sizes.d_min))
    with pytest.raises(ValueError, match="psd_width"):
        sizes.widened(-1.0)


def test_damped_time_step_limit():
    """Low restitution lowers the limit (the damped tangential-rotational mode); above
    e of about 0.45 the 0.5 T_R bound governs; Simulation refuses a step above it and
    stable_time_step lowers one below it on the ladder dt 0.9^k (then to a divisor of a
    sampling period if asked)."""
    lim = {e: time_step_limits(0.35e-3, MAT, restitution=e) for e in (0.1, 0.3, 0.5, 0.9)}
    assert lim[0.1].limit < lim[0.3].limit < lim[0.5].limit <= 0.5 * lim[0.5].rayleigh
    assert lim[0.9].limit == pytest.approx(min(0.5 * lim[0.9].rayleigh, 0.3 * lim[0.9].contact))
    assert lim[0.1].damped / lim[0.1].rayleigh == pytest.approx(0.247, abs=0.002)
    b = ModelBuilder()
    b.add_world([[0, 0, 0.0]], [0.35e-3], material=MAT, law=ContactLaw(0.1, 0.5, 0.0, 0.0),
                box=BIG_BOX)
    model = b.finalize()
    dt = 0.4 * lim[0.1].rayleigh
    with pytest.raises(ValueError, match="damped mode"):
        Simulation(model, dt=dt)
    sim = Simulation(model, dt=stable_time_step(lim[0.1], dt))
    assert 0.9 * lim[0.1].limit < sim.dt <= lim[0.1].limit  # the first rung of 0.9^k below
    near = [stable_time_step(time_step_limits(0.35e-3, MAT, restitution=e), dt)
            for e in (0.10, 0.11, 0.12)]
    assert len(set(near)) == 1  # nearby limits share a rung, hence a batched simulation
    step = stable_time_step(lim[0.1], dt, period=1e-2)
    assert step <= lim[0.1].limit and (1e-2 / step) == pytest.approx(round(1e-2 / step))
    assert stable_time_step(lim[0.9], 1e-7, period=1e-2) == 1e-7  # unchanged when stable
