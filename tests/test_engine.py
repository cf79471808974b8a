"""Engine: input checks, contact law against theory, batched worlds, determinism,
neighbour history, walls, sinks, failure reports, snapshots."""

import math

import numpy as np
import pytest
import warp as wp

from demwarp import io
from demwarp.materials import (ContactLaw, Material, SizeDistribution, check_time_step,
                               reference_medium_distribution, time_step_limits)
from demwarp.model import ModelBuilder, Wall, lattice_fill
from demwarp.simulation import Simulation, SimulationError, Solver
from twins import validation as validate

MAT = Material(5e6, 0.3, 1000.0)
R = 0.55e-3
BOX = ([-0.05] * 3, [0.05] * 3)


# ----------------------------------------------------------------------------- inputs
@pytest.mark.parametrize("kw, word", [
    (dict(restitution=0.0), "restitution"), (dict(restitution=1.5), "restitution"),
    (dict(mu_s=-0.1), "mu_s"), (dict(mu_r=-1), "mu_r"), (dict(ced=-5.0), "ced"),
    (dict(restitution=float("nan")), "restitution")])
def test_bad_contact_law_names_the_value(kw, word):
    with pytest.raises(ValueError, match=word):
        ContactLaw(**kw)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="empty"):
        SizeDistribution((), ())
    with pytest.raises(ValueError, match="diameters"):
        SizeDistribution((1e-3, -1e-3), (0.5, 0.5))
    b = ModelBuilder()
    with pytest.raises(ValueError, match="radius of particle 1"):
        b.add_world([[0, 0, 0], [0, 0, 0.01]], [R, 0.0], material=MAT, law=ContactLaw(), box=BOX)
    floor = Wall.plane([0, 0, 0], [0, 0, 1])
    with pytest.raises(ValueError, match="overlapping walls 0"):
        b.add_world([[0, 0, 0.01]], [R], material=MAT, law=ContactLaw(), box=BOX,
                    walls=[floor, Wall.plane([0, 0, 0], [0, 0, -1])])
    with pytest.raises(ValueError, match="particle 0 .* overlaps wall 0"):
        b.add_world([[0, 0, 0.0]], [R], material=MAT, law=ContactLaw(), box=BOX, walls=[floor])
    with pytest.raises(ValueError, match="hole radius"):
        Wall.disc([0, 0, 0], [0, 0, 1], radius=0.01, hole=0.02)
    with pytest.raises(ValueError, match="youngs"):
        Material(youngs=-1.0)


def test_time_step_default_and_refusal():
    lim = time_step_limits(0.35e-3, MAT)
    assert lim.default == pytest.approx(0.2 * lim.rayleigh)
    assert check_time_step(1e-5, lim) == 1e-5  # the reference twins' step is accepted
    with pytest.raises(ValueError, match=r"stability limit 1\.\d+e-05"):
        check_time_step(5e-5, lim)
    b = ModelBuilder()
    b.add_world([[0, 0, 0.01]], [R], material=MAT, law=ContactLaw(), box=BOX)
    sim = Simulation(b.finalize())
    assert sim.dt == pytest.approx(0.2 * time_step_limits(R, MAT).rayleigh)


def test_reference_distribution():
    d = reference_medium_distribution()
    assert len(d.diameters) == 16
    assert d.d_min == pytest.approx(0.70e-3) and d.d_max == pytest.approx(1.45e-3)
    assert d.volume_weighted_mean() == pytest.approx(1.10e-3, rel=1e-6)
    assert d.diameters[int(np.argmax(d.fractions))] == pytest.approx(1.0e-3)


# ----------------------------------------------------------------------------- contact law
@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
def test_head_on_rebound_matches_restitution(e):
    res = validate.pair_impact(e, 0.5, 1.2e-7)
    assert res["rebound_restitution"] == pytest.approx(e, rel=0.01)


def test_elastic_contact_matches_hertz():
    from demwarp.materials import effective_youngs, hertz_contact_time, hertz_max_overlap

    res = validate.pair_impact(1.0, 0.5, 1.2e-7, precision="float64")
    m = MAT.density * 4 / 3 * math.pi * R**3
    ys = effective_youngs(MAT, MAT)
    assert res["contact_duration"] == pytest.approx(hertz_contact_time(m / 2, R / 2, ys, 0.5), rel=0.02)
    assert res["max_overlap"] == pytest.approx(hertz_max_overlap(m / 2, R / 2, ys, 0.5), rel=0.02)
    assert res["rebound_restitution"] == pytest.approx(1.0, abs=1e-4)


def test_float32_agrees_with_float64():
    a = validate.pair_impact(0.5, 0.5, 1.2e-7, precision="float32")
    b = validate.pair_impact(0.5, 0.5, 1.2e-7, precision="float64")
    assert a["rebound_restitution"] == pytest.approx(b["rebound_restitution"], rel=1e-3)
    assert a["max_overlap"] == pytest.approx(b["max_overlap"], rel=1e-3)


def test_drop_bounce_and_energy():
    assert validate.drop_on_plane(0.5) == pytest.approx(0.5, rel=0.02)
    assert validate.bouncing_energy() == pytest.approx(1.0, abs=0.005)


def test_sliding_sphere_reaches_coulomb_limit_then_rolls():
    decel, v_roll = validate.sliding_sphere(mu_s=0.3, v0=0.1)
    assert decel == pytest.approx(0.3 * 9.81, rel=0.02)
    assert v_roll == pytest.approx(5 / 7 * 0.1, rel=0.01)


def test_cdt_rolling_deceleration():
    assert validate.rolling_sphere(mu_r=0.1) == pytest.approx(5 / 7 * 0.1 * 9.81, rel=0.02)


def test_cohesive_pair_bonds_slow_and_separates_fast():
    assert validate.cohesive_pair(0.002)
    assert not validate.cohesive_pair(0.5)
    assert not validate.cohesive_pair(0.002, ced=0.0)


def test_moving_belt_drags_sphere_to_two_sevenths():
    """A sphere at rest on a plane sliding at u ends rolling at 2/7 u (angular momentum
    about the contact point is conserved): the wall velocity enters the contact."""
    u = 0.1
    dn = validate.resting_overlap()
    belt = Wall.plane([0, 0, 0], [0, 0, 1], velocity=[u, 0, 0])
    sim = validate._single_sphere(R - dn, [0, 0, 0], [0, 0, 0], ContactLaw(0.5, 0.3, 0.0, 0.0),
                                  [belt], 1e-6)
    sim.run(0.01)
    assert sim.velocities()[0, 0] == pytest.approx(2 / 7 * u, rel=0.01)


def test_rotating_drum_hull_drags_in_its_direction():
    drum = Wall.cylinder([0, -0.005, 0], [0, 1, 0], 0.02, 0.01, rpm=30.0)
    b = ModelBuilder()
    b.add_world([[0, 0, -0.02 + R]], [R], material=MAT, law=ContactLaw(0.5, 0.5, 0.0, 0.0),
                box=BOX, walls=[drum])
    sim = Simulation(b.finalize(), dt=2e-6)
    sim.run(0.005)
    # omega along +y: at the bottom (r = -z) the surface moves along y x (-z) = -x
    assert sim.velocities()[0, 0] < -1e-3


# ----------------------------------------------------------------------------- batching
def _bed(n, seed, z0=0.0):
    """A tight lattice (spacing 0.95 x 1.04 of the largest diameter): contacts from the
    first step."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(1.0e-3, 1.2e-3, n)
    return lattice_fill(n, d, radius=0.006, z0=z0, rng=rng, gap=0.95, jitter=0.02), d / 2


TUBE = [Wall.plane([0, 0, 0], [0, 0, 1]), Wall.cylinder([0, 0, 0], [0, 0, 1], 0.006, 0.05)]
TBOX = ([-0.01, -0.01, -0.005], [0.01, 0.01, 0.05])


def _worlds(seeds, skin=0.2e-3, **kw):
    b = ModelBuilder()
    for s in seeds:
        x, r = _bed(300, s)
        b.add_world(x, r, material=MAT, law=ContactLaw(0.5, 0.3 + 0.1 * s, 0.05 * s, 1e4 * s),
                    walls=TUBE, box=TBOX)
    return Simulation(b.finalize(), dt=1e-5, skin=skin, **kw)


def _run_worlds(seeds, steps=1500, skin=0.2e-3, **kw):
    sim = _worlds(seeds, skin, **kw)
    sim.step(steps)
    return sim


def test_batched_worlds_equal_worlds_alone_exactly():
    together = _run_worlds([0, 1, 2])
    alone = _run_worlds([1])
    assert np.array_equal(together.positions(1), alone.positions(0))
    assert np.array_equal(together.spins(1), alone.spins(0))
    assert together.rebuilds > 1
    assert together.contact_counts().mean() > 1.0


@pytest.mark.parametrize("graph", [True, False])
def test_retired_worlds_leave_the_launches_and_the_others_run_as_before(graph):
    """Retiring worlds takes their spheres out of the step kernels' launches once they
    are half of it (and ``relaunch_idle`` threads: none here), with the launches
    recorded again for fewer threads; the running worlds' trajectories stay bitwise
    those of the batch with nothing retired, and the retired ones stay where they
    were, with no force and no contacts."""
    full = _run_worlds([0, 1, 2, 3], steps=900, graph=graph)
    sim = _worlds([0, 1, 2, 3], graph=graph, relaunch_idle=0)
    n = sim.model.n_particles
    sim.step(300)
    sim.retire_worlds([0])
    # 3/4 running: one thread per particle as before (the table stays empty)
    assert sim.state.launch == n and sim.state.order.shape[0] == 0
    sim.step(300)
    kept = sim.positions(2).copy()
    sim.retire_worlds(np.array([2, 0]))
    assert sim.state.launch == 600        # half running: launched again for 600 threads
    order = sim.state.order.numpy()
    assert order[:600].tolist() == [*range(300, 600), *range(900, 1200)]
    assert (order[600:] == -1).all()
    sim.step(300)
    for w in (1, 3):
        assert np.array_equal(sim.positions(w), full.positions(w))
        assert np.array_equal(sim.spins(w), full.spins(w))
    assert np.array_equal(sim.positions(2), kept)
    assert not sim.active(2).any() and not sim.forces(2).any()
    assert sim.contact_counts(2).sum() == 0 and sim.kinetic_energy()[[0, 2]].tolist() == [0, 0]
    sim.retire_worlds([1, 3])             # none left: one thread still keeps the clock
    assert sim.state.launch == 1
    sim.step(30)
    assert sim.steps == 930
    with pytest.raises(ValueError, match="worlds to retire must be in 0..3, got"):
        sim.retire_worlds([4])
    # by default a batch this small keeps its launch: 600 idle threads cost less than
    # recording and capturing again
    small = _worlds([0, 1], graph=graph)
    small.retire_worlds([0])
    assert small.state.launch == small.model.n_particles and small.state.order.shape[0] == 0


def test_lanes_split_each_particle_over_threads_and_agree_to_round_off():
    """``lanes`` threads per particle in the force kernel (each lane a strided share of
    the neighbour slots and walls, the lanes then added in order): in float64 the forces,
    spins and positions after 100 steps (before the bed's chaos amplifies round-off)
    agree with one lane's to 1e-14; in float32 each number of lanes is deterministic,
    batched worlds equal worlds alone, graphs equal launches, and retired worlds leave
    the others' trajectories bitwise unchanged."""
    one = _run_worlds([0, 1], steps=100, precision="float64")
    assert one.contact_counts().sum() > 0
    for lanes in (2, 4, 8):
        split = _run_worlds([0, 1], steps=100, precision="float64", lanes=lanes)
        for read in ("forces", "spins", "positions"):
            a, b = getattr(one, read)(), getattr(split, read)()
            assert np.abs(a - b).max() <= 1e-14 * np.abs(a).max(), (lanes, read)
    together = _run_worlds([0, 1, 2], steps=600, lanes=4)
    alone = _run_worlds([1], steps=600, lanes=4)
    assert np.array_equal(together.positions(1), alone.positions(0))
    launched = _run_worlds([0, 1, 2], steps=600, lanes=4, graph=False)
    assert np.array_equal(launched.positions(), together.positions())
    sim = _worlds([0, 1, 2], lanes=4, relaunch_idle=0)
    sim.step(300)
    sim.retire_worlds([0, 2])
    assert sim.state.launch == 300
    sim.step(300)
    assert np.array_equal(sim.positions(1), together.positions(1))
    assert not sim.forces(0).any()
    with pytest.raises(ValueError, match=r"lanes must be one of \(1, 2, 4, 8\), got 3"):
        _worlds([0], lanes=3)


def test_same_seed_same_result_and_history_survives_rebuilds():
    a = _run_worlds([2])
    b = _run_worlds([2])
    assert np.array_equal(a.positions(), b.positions())
    # a much larger skin rebuilds far less often: the contacts and their tangential
    # histories are the same and the sums run in the same order: identical trajectories
    c = _run_worlds([2], skin=0.6e-3)
    assert c.rebuilds != a.rebuilds
    assert np.array_equal(c.positions(), a.positions())


def test_neighbour_list_grows_without_changing_results():
    a = _run_worlds([1], steps=300, graph=False)
    sim = _worlds([1], graph=False)
    r = sim.model.radius
    sim.state.allocate_neighbors(2, sim.device, sim.kern.vec)  # far too small
    sim.solver._setup_grid(float(r.min()), float(r.max()), bucket_size=2)
    sim.state.rebuild.fill_(1)
    sim.step(300)
    assert sim.state.capacity > 2 and sim.solver.bucket_size > 2
    assert np.array_equal(sim.positions(), a.positions())


def test_graphs_give_the_launches_trajectory_and_survive_list_overflow():
    """Captured graphs (the default, on a CPU too) replay the launches exactly; a list
    or bucket that overflows inside one halts its steps, and the host grows it and goes
    on from the step it stopped at, with the same trajectory."""
    a = _run_worlds([1], graph=False)
    assert np.array_equal(_run_worlds([1]).positions(), a.positions())
    sim = _worlds([1])
    r = sim.model.radius
    assert sim.solver.use_graph
    sim.step(25)                # the list is built (outside the graph) and captured
    # the list exactly as long as the longest now (the bed packs as it falls, so a
    # build inside a graph overflows it) and the grid's buckets far too small
    keep = [arr.numpy().copy() for arr in sim.state.nbr]
    capacity = int(keep[0].max())
    bucket = 2
    sim.state.allocate_neighbors(capacity, sim.device, sim.kern.vec, keep)
    sim.solver._setup_grid(float(r.min()), float(r.max()), bucket_size=bucket)
    sim.solver._bound = None
    sim.step(1475)
    assert sim.solver.resumed >= 1
    assert sim.state.capacity > capacity and sim.solver.bucket_size > bucket
    assert np.array_equal(sim.positions(), a.positions())
    assert np.array_equal(sim.spins(), a.spins())


def test_history_zeroed_when_contact_opens():
    b = ModelBuilder(gravity=(0, 0, 0))
    # glancing contact: the spheres touch, shear and separate
    b.add_world([[-R, 0, 0], [R, 0.5 * R, 0]], [R, R], material=MAT,
                law=ContactLaw(0.5, 0.5, 0.0, 0.0), box=BOX,
                velocities=[[0.05, 0, 0], [-0.05, 0, 0]])
    sim = Simulation(b.finalize(), dt=1e-7, skin=2 * R)
    hist = sim.state.nbr[2]
    seen = False
    for _ in range(400):
        sim.step(10)
        x = sim.positions()
        h = np.abs(hist.numpy()).max()
        touching = np.linalg.norm(x[0] - x[1]) < 2 * R
        seen |= touching and h > 0
        if not touching:
            assert h == 0.0
    assert seen


# ----------------------------------------------------------------------------- walls, sinks
def test_sink_removes_and_records_mass():
    b = ModelBuilder()
    plate = Wall.disc([0, 0, 0], [0, 0, 1], radius=0.01, hole=0.004)
    for x in ([[0, 0, 0.002], [0.007, 0, 0.002]], [[0.007, 0, 0.002], [0, 0, 0.002]]):
        b.add_world(x, [R, R], material=MAT, law=ContactLaw(), walls=[plate],
                    box=([-0.02, -0.02, -0.01], [0.02, 0.02, 0.02]))
    sim = Simulation(b.finalize(), dt=2e-6)
    sim.run(0.1)
    t, m = sim.removed(0)
    assert len(t) == 1  # the one above the hole fell through, the other rests on the plate
    assert sim.active(0).tolist() == [False, True]
    assert sim.active(1).tolist() == [True, False]
    assert m[0] == pytest.approx(MAT.density * 4 / 3 * math.pi * R**3)
    assert t[0] == pytest.approx(math.sqrt(2 * 0.012 / 9.81), rel=0.01)
    # every world's in one read: the same
    every = sim.removed()
    assert len(every) == 2 and every[0][0].tolist() == t.tolist()
    assert every[1][1].tolist() == m.tolist()
    assert sim.removed_mass().tolist() == [m[0], m[0]] == [sim.removed_mass(0)] * 2


def test_kinetic_energy_per_world_on_the_device():
    """Each world's kinetic energy (1/2 m v.v + 1/2 I w.w of its active spheres, summed
    on the device) against the same sum on the host, and per active particle."""
    b = ModelBuilder(gravity=(0, 0, 0))
    rng = np.random.default_rng(3)
    for n in (3, 1, 4):
        b.add_world(0.004 * np.arange(n)[:, None] * [1, 0, 0], [R] * n, material=MAT,
                    law=ContactLaw(), box=BOX, velocities=rng.normal(0, 0.1, (n, 3)),
                    spins=rng.normal(0, 10, (n, 3)))
    sim = Simulation(b.finalize(), dt=2e-6)
    sim.step(5)
    sim.retire_worlds([1])
    m, v, w = sim.model.mass, sim.velocities(), sim.spins()
    e = 0.5 * m * (v**2).sum(1) + 0.5 * 0.4 * m * R**2 * (w**2).sum(1)
    e = np.where(sim.active(), e, 0.0)
    host = np.array([e[sim.model.world_slice(k)].sum() for k in range(3)])
    assert sim.kinetic_energy() == pytest.approx(host, rel=1e-12)
    assert sim.kinetic_energy()[1] == 0.0
    assert sim.kinetic_energy_per_particle() == pytest.approx(host / [3, 1, 4], rel=1e-12)


def test_translating_wall_lifts_and_stops():
    b = ModelBuilder(gravity=(0, 0, 0))
    lid = Wall.plane([0, 0, 0], [0, 0, 1], velocity=[0, 0, 0.01])
    b.add_world([[0, 0, 0.01]], [R], material=MAT, law=ContactLaw(), walls=[lid], box=BOX)
    sim = Simulation(b.finalize(), dt=2e-6)
    sim.run(0.05)
    assert sim.wall_origin(0, 0)[2] == pytest.approx(5e-4, rel=1e-6)
    sim.set_wall(0, velocity=[0, 0, 0])
    sim.run(0.05)
    assert sim.wall_origin(0, 0)[2] == pytest.approx(5e-4, rel=1e-6)


def test_wall_changes_reach_the_device_slot_by_slot():
    """Control.upload copies only the changed slots (runs of neighbours); the device
    array then equals the host's table, and the other slots are untouched."""
    b = ModelBuilder(gravity=(0, 0, 0))
    for _ in range(5):
        b.add_world([[0, 0, 0.01]], [R], material=MAT, law=ContactLaw(), box=BOX,
                    walls=[Wall.plane([0, 0, 0], [0, 0, 1]), Wall.plane([0, 0, 0.02], [0, 0, -1])])
    solver = Solver(b.finalize(), dt=2e-6)
    control = solver.new_control()
    before = control.walls.numpy().copy()
    for w, k in [(0, 1), (1, 0), (1, 1), (4, 0)]:    # slots 1, 2, 3 and 8
        control.set_wall(k, w, 0, 2e-6, velocity=[0, 0, 0.01 * (w + 1)])
    assert control.walls.numpy().tobytes() == before.tobytes()     # not yet on the device
    control.upload()
    after = control.walls.numpy()
    host = control.table.astype(control.device_dtype)
    assert after.tobytes() == host.tobytes()
    assert np.flatnonzero(after["velocity"][:, 2]).tolist() == [1, 2, 3, 8]
    assert after["velocity"][[1, 2, 3, 8], 2].tolist() == pytest.approx([0.01, 0.02, 0.02, 0.05])
    # the origins of a slot in many worlds at once, in the order asked: each world's
    for k in (0, 1):
        many = control.wall_origins(k, [4, 0, 1], 123, 2e-6)
        assert many.tolist() == [control.wall_origin(w, k, 123, 2e-6).tolist() for w in (4, 0, 1)]
    z = control.wall_origins(0, [4, 0, 1], 123, 2e-6)[:, 2]
    assert z.tolist() == pytest.approx([0.05 * 123 * 2e-6, 0.0, 0.02 * 123 * 2e-6], rel=1e-6)


def test_solver_steps_a_state_and_control_of_its_own():
    b = ModelBuilder()
    x, r = _bed(120, 3)
    b.add_world(x, r, material=MAT, law=ContactLaw(0.5, 0.4, 0.05, 1e4), walls=TUBE, box=TBOX)
    model = b.finalize()
    sim = Simulation(model, dt=1e-5)
    sim.step(150)
    solver = Solver(model, dt=1e-5)
    state, control = solver.new_state(), solver.new_control()
    solver.step(state, control, 1e-5, n=150)
    assert np.array_equal(state.x.numpy(), sim.state.x.numpy())
    # wall motion changes in place: the array the kernels (and a CUDA graph) read stays
    before = control.walls.ptr
    control.set_wall(0, None, 150, 1e-5, velocity=[0, 0, 0.01])
    solver.step(state, control, 1e-5, n=1)     # uploads the change before stepping
    assert control.walls.ptr == before and not control.changed
    assert control.walls.numpy()[0]["velocity"].tolist() == pytest.approx([0, 0, 0.01])
    assert control.world_walls[0][0].velocity.tolist() == [0, 0, 0.01]
    assert model.worlds[0].walls[0].velocity.tolist() == [0, 0, 0]    # the Model is static
    with pytest.raises(ValueError, match="steps at dt = 1e-05 s, got 2e-05"):
        solver.step(state, control, 2e-5)


def test_runaway_names_world_step_and_particle():
    b = ModelBuilder()
    for w in range(2):
        v = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
        if w == 1:
            v[2] = [80.0, 0, 0]
        b.add_world([[0, 0, 0.01], [0.005, 0, 0.01], [-0.005, 0, 0.01]], [R] * 3,
                    material=MAT, law=ContactLaw(), box=BOX, velocities=v)
    sim = Simulation(b.finalize(), dt=1e-6, check_every=5)
    with pytest.raises(SimulationError, match=r"world 1, step 1, particle 2"):
        sim.step(20)


def test_nan_is_reported():
    b = ModelBuilder()
    b.add_world([[0, 0, 0.01]], [R], material=MAT, law=ContactLaw(), box=BOX)
    sim = Simulation(b.finalize(), dt=1e-6, check_every=3)
    v = sim.state.v.numpy()
    v[0] = np.nan
    sim.state.v.assign(v)
    with pytest.raises(SimulationError, match=r"world 0, step 1, particle 0"):
        sim.step(6)


# ----------------------------------------------------------------------------- snapshots
def test_vtu_snapshot_round_trip_and_walls(tmp_path):
    sim = _run_worlds([0, 1], steps=50)
    snap = io.snapshot(sim)
    path = io.write_snapshot(tmp_path / "s.vtu", snap)
    assert path.read_bytes().startswith(b'<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid"')
    back = io.read_snapshot(path)
    for key in ("position", "radius", "velocity", "spin"):
        assert np.allclose(back[key], snap[key], rtol=0, atol=1e-12)
    assert np.array_equal(back["world"], snap["world"])
    assert back["step"] == 50 and back["time"] == pytest.approx(sim.time)
    with pytest.raises(ValueError, match="not a VTU snapshot"):
        (tmp_path / "bad.vtu").write_text("hello\n")
        io.read_snapshot(tmp_path / "bad.vtu")
    import meshio

    walls = io.write_walls(tmp_path / "w.vtu", sim.control.world_walls[0], extent=0.02)
    mesh = meshio.read(walls)
    assert mesh.cells[0].type == "triangle"
    assert set(mesh.cell_data["wall"][0].tolist()) == set(range(len(sim.control.world_walls[0])))


def test_wall_cohesion_is_an_option_off_by_default():
    """A sphere pressed against a ceiling: with wall cohesion on (and strong) it stays;
    by default (the reference twins' choice) it falls."""
    ceiling = Wall.plane([0, 0, 0.01], [0, 0, -1])
    dn = 0.02 * R
    law = ContactLaw(0.5, 0.5, 0.0, 2e6)
    stays = {}
    for cohesion in (False, True):
        b = ModelBuilder()
        b.add_world([[0, 0, 0.01 - R + dn]], [R], material=MAT, law=law, walls=[ceiling],
                    wall_law=law.with_(cohesion=cohesion), box=BOX)
        sim = Simulation(b.finalize(), dt=1e-6)
        sim.run(0.01)
        stays[cohesion] = sim.positions()[0, 2] > 0.01 - R - 1e-5
    assert stays == {False: False, True: True}
