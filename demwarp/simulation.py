"""State (the arrays that change), Control (wall motion per world), the Solver (the
step) and Simulation, which holds one of each for a Model, in the manner of NVIDIA Warp's
and Newton's simulators.

One step (velocity Verlet, as LIGGGHTS' nve/sphere):

1. ``integrate_begin``: v += dt/2 f/m, w += dt/2 t/I, x += dt v (clock + 1);
2. neighbour list rebuilt if a particle moved more than skin/2 since the last build
   (a conditional node of the graph);
3. the force kernel composed from the model's contact sub-models
   (:func:`demwarp.kernels.contact_kernel`): body forces, particle-particle and
   particle-wall contacts;
4. ``integrate_end``: v += dt/2 f/m, w += dt/2 t/I; sinks; NaN / runaway check.

With rigid clumps (:mod:`demwarp.clumps`) steps 1 and 4 act on the bodies instead
(``clump_begin`` / ``clump_end``: the body's force and torque summed over its members in
their fixed order, its centre by velocity Verlet, its rotation by the free-rotation
splitting of Dullweber, Leimkuhler and McLachlan, its members placed from it); the
members are the spheres of steps 2 and 3.

Steps run as captured graphs (CUDA graphs on a GPU, Warp's replayed captures on a CPU:
the same kernels in the same order, so the same trajectory as launching them one by
one).  The host never touches particle data during a run, except to read the small flag
array every ``check_every`` steps (a NaN or runaway speed stops the run with the world,
step and particle named).  A neighbour list or grid bucket that overflows inside a graph
halts its step kernels; the host then grows it, builds again from the previous list and
goes on, as it does between launches.
"""

from __future__ import annotations

import math
import time as _time

import numpy as np
import warp as wp

from . import clumps, contact
from . import kernels
from .materials import check_time_step, time_step_limits
from .model import Model


def resolve_device(device: str | None):
    """The Warp device called ``device`` (None: Warp's default); ValueError naming it and
    the devices this machine has if there is no such device."""
    # asking Warp for a CUDA device where it has no CUDA prints a native error first
    cuda_named = isinstance(device, str) and device.startswith("cuda")
    try:
        if cuda_named and not wp.is_cuda_available():
            raise ValueError(device)
        return wp.get_device(device)
    except (RuntimeError, ValueError):
        have = ", ".join(d.alias for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available here; this machine has: "
                         f"{have}") from None


class SimulationError(RuntimeError):
    """A simulation that went wrong (NaN, runaway, neighbour overflow)."""


def _neighbor_capacity(r_min: float, r_max: float, skin: float) -> int:
    """A packing bound on neighbours within Ri + Rj + skin (0.74 of the shell volume)."""
    outer = r_max + 2.0 * r_min + skin
    bound = 0.74 * (outer**3 - r_max**3) / r_min**3
    return int(min(max(math.ceil(bound), 16), 128))


class State:
    """Device arrays of a batch: positions, velocities, spins, forces, torques, activity,
    neighbour list with tangential histories, wall histories and bookkeeping."""

    def __init__(self, model: Model, kern, device, capacity: int):
        S, V = kern.scalar, kern.vec
        n = model.n_particles
        self.n = n
        self.capacity = capacity
        arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device=device)  # noqa: E731
        self.x = arr(model.positions, V)
        self.v = arr(model.velocities, V)
        self.w = arr(model.spins, V)
        self.f = wp.zeros(n, dtype=V, device=device)
        self.t = wp.zeros(n, dtype=V, device=device)
        self.x_ref = wp.zeros(n, dtype=V, device=device)
        self.radius = arr(model.radius, S)
        self.mass = arr(model.mass, S)
        self.inv_mass = arr(1.0 / model.mass, S)
        self.inv_inertia = arr(1.0 / (0.4 * model.mass * model.radius**2), S)
        self.world = arr(model.world, int)
        self.active = wp.ones(n, dtype=int, device=device)
        self.removed_step = wp.full(n, -1, dtype=int, device=device)
        self.packed = wp.zeros(n, dtype=wp.vec3, device=device)
        self.wall_hist = wp.zeros(max(model.n_walls, 1) * n, dtype=V, device=device)
        self.wall_bond = wp.zeros(max(model.n_walls, 1) * n, dtype=int, device=device)
        slots = max(model.n_walls * model.n_worlds, 1)
        self.wall_force = wp.zeros(slots, dtype=wp.vec3d, device=device)
        self.wall_torque = wp.zeros(slots, dtype=wp.vec3d, device=device)
        self.record = wp.zeros(1, dtype=int, device=device)
        self.step = wp.zeros(1, dtype=int, device=device)
        flags = np.zeros(kernels.N_FLAGS, dtype=np.int32)
        flags[kernels.FLAG_BAD_PARTICLE] = kernels.INT_MAX
        self.flags = wp.array(flags, dtype=int, device=device)
        self.rebuild = wp.ones(1, dtype=int, device=device)
        self.builds = wp.zeros(1, dtype=int, device=device)  # neighbour lists built
        self.allocate_neighbors(capacity, device, V)
        # the worlds still simulated, the particles the step kernels visit (empty: all;
        # else their indices, then -1) and how many threads they launch
        # (``Solver.retire_worlds``)
        self.running = np.ones(model.n_worlds, dtype=bool)
        self.order = wp.zeros(0, dtype=int, device=device)
        self.launch = n
        self.lane_forces = None     # the force kernel's per-lane sums (Solver ``lanes``)
        if not model.clumped:
            # a sphere is its own body: it weighs and meets others with its own mass
            self.body_of = arr(np.arange(n), int)
            self.weight_mass = self.contact_mass = self.mass
            return
        # rigid clumps: the members carry no weight (their body does) and meet others
        # with their body's mass; the bodies' state
        self.body_of = arr(model.body_of, int)
        self.weight_mass = wp.zeros(n, dtype=S, device=device)
        self.contact_mass = arr(model.body_mass[model.body_of], S)
        nb = model.n_bodies
        self.body_x = arr(model.body_positions, V)
        self.body_v = arr(model.body_velocities, V)
        self.body_q = arr(model.body_orientations, kern.quat)
        self.body_l = arr(angular_momentum(model.body_orientations, model.body_inertia,
                                           model.body_spins), V)
        self.body_f = wp.zeros(nb, dtype=V, device=device)
        self.body_t = wp.zeros(nb, dtype=V, device=device)
        self.body_mass = arr(model.body_mass, S)
        self.body_inv_mass = arr(1.0 / model.body_mass, S)
        self.body_inertia = arr(model.body_inertia, V)
        self.body_active = wp.ones(nb, dtype=int, device=device)
        self.body_order = wp.zeros(0, dtype=int, device=device)
        self.body_launch = nb
        self.body_start = arr(model.body_start, int)
        self.body_world = arr(model.body_world, int)
        self.offsets = arr(model.member_offsets, V)

    def allocate_neighbors(self, capacity: int, device, V, keep=None):
        """(Re)allocate the neighbour list (count, index, tangential history, bond flag)
        and its scratch copy for ``capacity`` neighbours per particle, keeping the list
        ``keep`` = (count, index, hist, bond) numpy arrays of another capacity if given
        (its counts must fit in ``capacity``)."""
        n = self.n
        self.capacity = capacity
        # slot k of particle i lives at k * slot_stride + i * particle_stride: slot-major
        # on GPUs (neighbouring threads read neighbouring memory), particle-major on CPUs
        # (one thread walks its own list); the layout never changes the result
        self.strides = (n, 1) if wp.get_device(device).is_cuda else (1, capacity)
        make = lambda: (wp.zeros(n, dtype=int, device=device),  # noqa: E731
                        wp.zeros(capacity * n, dtype=int, device=device),
                        wp.zeros(capacity * n, dtype=V, device=device),
                        wp.zeros(capacity * n, dtype=int, device=device))
        self.nbr, self.scratch = make(), make()
        if keep is not None:  # re-lay the kept list out for the new capacity
            count, index, hist, bond = keep
            cuda = wp.get_device(device).is_cuda
            kept = min(len(index) // n, capacity)
            old = self._slots(len(index) // n, cuda)[:kept]
            new = self._slots(capacity, cuda)[:kept]
            self.nbr[0].assign(count)
            for dst, src in ((self.nbr[1], index), (self.nbr[2], hist), (self.nbr[3], bond)):
                full = dst.numpy()
                full[new.ravel()] = src[old.ravel()]
                dst.assign(full)

    def _slots(self, capacity: int, cuda: bool) -> np.ndarray:
        """Memory slot of (neighbour k, particle i) as a (capacity, n) table."""
        k, i = np.meshgrid(np.arange(capacity), np.arange(self.n), indexing="ij")
        return k * self.n + i if cuda else k + i * capacity


def angular_momentum(orientations, inertia, spins) -> np.ndarray:
    """World-frame angular momenta R diag(I) R^T w of bodies with principal moments
    ``inertia`` (n x 3), orientations (n x 4, x y z w) and angular velocities ``spins``."""
    r = clumps.rotation_matrices(orientations)
    body = np.einsum("nji,nj->ni", r, np.asarray(spins, float)) * inertia
    return np.einsum("nij,nj->ni", r, body)


class Control:
    """Wall motion per world: the walls as they move (host records, the Model keeps the
    initial ones), their schedules, and the device array the force kernel reads.
    :meth:`set_wall` changes a wall on the host; :meth:`upload` (which the solver calls
    before it steps) copies the changed slots into that array in place, so a captured
    graph keeps reading the same array and stays valid."""

    KINDS = {"annulus": kernels.WALL_ANNULUS, "cylinder": kernels.WALL_CYLINDER,
             "cone": kernels.WALL_CONE, "rectangle": kernels.WALL_RECTANGLE}

    def __init__(self, model: Model, kern, device):
        self.model = model
        self.kern = kern
        self.device = device
        self.world_walls = [list(w.walls) for w in model.worlds]
        # the kernel's Wall struct of every slot, as a numpy table on the host: its
        # vectors at the kernels' precision, its scalars as given (rounded on upload)
        self.device_dtype = np.dtype(kern.Wall.numpy_dtype())
        fields = self.device_dtype.fields
        self.table = np.zeros(max(model.n_worlds * model.n_walls, 1), dtype=[
            (name, np.float64 if fields[name][0].kind == "f" else fields[name][0])
            for name in self.device_dtype.names])
        self.table["axis"] = (0.0, 0.0, 1.0)     # empty slots (kind WALL_NONE)
        for w, walls in enumerate(self.world_walls):
            for k, wall in enumerate(walls):
                self._write(w * model.n_walls + k, wall, 0)
        self.walls = wp.array(self.table.astype(self.device_dtype), dtype=kern.Wall,
                              device=device)
        self.changed: set[int] = set()   # slots set on the host since the last upload
        # pending schedule entries: (time, world, slot, Motion), earliest first
        self.pending = sorted(((m.time, w, k, m) for w, walls in enumerate(self.world_walls)
                               for k, wall in enumerate(walls) for m in wall.schedule),
                              key=lambda e: (e[0], e[1], e[2]))

    def _write(self, slot: int, wall, step0: int):
        """Slot ``slot`` of the table: the kernel's Wall struct of ``wall`` from step
        ``step0``."""
        row = self.table[slot]
        row["kind"] = self.KINDS[wall.kind]
        row["origin"] = wall.origin
        row["axis"] = wall.axis
        row["radius"] = wall.radius
        row["inner"] = wall.inner_radius
        row["length"] = wall.length
        row["top_radius"] = wall.top_radius
        row["tangent"] = wall.tangent if wall.tangent is not None else (1.0, 0.0, 0.0)
        row["half_width"] = wall.half_width
        row["half_height"] = wall.half_height
        row["velocity"] = wall.velocity
        row["omega"] = wall.omega
        row["step0"] = int(step0)

    def wall_origin(self, world: int, k: int, step: int, dt: float) -> np.ndarray:
        """Position of wall slot k's origin in ``world`` at ``step``."""
        return self.wall_origins(k, [world], step, dt)[0]

    def wall_origins(self, k: int, worlds, step: int, dt: float) -> np.ndarray:
        """Positions (n x 3) of wall slot k's origin in each of ``worlds`` at ``step``."""
        s = self.table[np.asarray(worlds, dtype=np.int64) * self.model.n_walls + k]
        origin = s["origin"].astype(float)
        velocity = s["velocity"].astype(float)
        return origin + velocity * (step - s["step0"].astype(np.int64))[:, None] * dt

    def wall_tangent(self, world: int, k: int, step: int, dt: float) -> np.ndarray | None:
        """Wall slot k's tangent at ``step`` (a rectangle turns with its spin)."""
        wall = self.world_walls[world][k]
        if wall.tangent is None:
            return None
        s = self.table[world * self.model.n_walls + k]
        angle = float(s["omega"]) * (step - int(s["step0"])) * dt
        return (wall.tangent * math.cos(angle)
                + np.cross(wall.axis, wall.tangent) * math.sin(angle))

    def set_wall(self, k: int, world: int | None, step: int, dt: float, *, velocity=None,
                 rpm=None, inner_radius=None, radius=None, origin=None):
        """Change wall slot k (in one world or all) from ``step`` on; the wall keeps the
        position (and a rectangle the orientation) it has reached unless ``origin`` is
        given."""
        worlds = range(self.model.n_worlds) if world is None else [world]
        for w in worlds:
            walls = self.world_walls[w]
            if not 0 <= k < len(walls):
                raise ValueError(f"world {w} has no wall slot {k}")
            now = (self.wall_origin(w, k, step, dt) if origin is None
                   else np.asarray(origin, float))
            changes = {"origin": now}
            if walls[k].tangent is not None:
                changes["tangent"] = self.wall_tangent(w, k, step, dt)
            if velocity is not None:
                changes["velocity"] = np.asarray(velocity, float)
            if rpm is not None:
                changes["rpm"] = float(rpm)
            if inner_radius is not None:
                changes["inner_radius"] = float(inner_radius)
            if radius is not None:
                changes["radius"] = float(radius)
            walls[k] = walls[k].moved(**changes)
            self._write(w * self.model.n_walls + k, walls[k], step)
            self.changed.add(w * self.model.n_walls + k)

    def upload(self):
        """Copy the wall slots changed since the last upload into the device array, in
        place, one copy per run of neighbouring slots (a twin that moves one world's
        wall at a time then costs one small copy, not the whole batch's walls)."""
        if not self.changed:
            return
        slots = sorted(self.changed)
        self.changed.clear()
        src = wp.array(self.table[slots].astype(self.device_dtype), dtype=self.kern.Wall,
                       device=self.device)
        start = 0
        for j in range(1, len(slots) + 1):
            if j == len(slots) or slots[j] != slots[j - 1] + 1:
                wp.copy(self.walls, src, dest_offset=slots[start], src_offset=start,
                        count=j - start)
                start = j

    def next_event_step(self, dt: float) -> int | None:
        """The step of the next pending schedule entry (None if none is left): the
        first step at or after its time."""
        if not self.pending:
            return None
        return int(math.ceil(self.pending[0][0] / dt - 1e-9))

    def apply_schedule(self, step: int, dt: float):
        """Apply every pending schedule entry due at or before ``step``."""
        while self.pending and self.next_event_step(dt) <= step:
            _, w, k, motion = self.pending.pop(0)
            self.set_wall(k, w, step, dt, velocity=motion.velocity, rpm=motion.rpm)


class Solver:
    """The step of a Model (velocity Verlet with the composed force kernel, neighbour
    list with skin, hashed grid, captured graphs): ``solver.step(state, control,
    dt, n)``.

    Parameters: ``dt`` (default: :attr:`TimeStepLimits.default`, 0.2 Rayleigh times;
    refused above the stability limit; :func:`demwarp.materials.stable_time_step` lowers a
    requested step to it), ``skin`` [m] (default a quarter of the mean diameter),
    ``precision`` "float32" (default) or "float64", ``max_speed`` [m/s] beyond which a
    particle counts as a runaway, ``impact_speed`` [m/s] for the contact-time check,
    ``check_every`` steps between the host's sanity checks, ``graph`` to capture steps in
    graphs (default; False launches each kernel from Python, as a reference),
    ``relaunch_idle``: how many threads the step kernels may spend on the particles of
    retired worlds before they are launched again for the running ones only (default
    2**18: recording and capturing anew costs more than a few idle threads save),
    ``lanes``: threads per particle in the force kernel, 1, 2, 4 or 8 (default
    :attr:`default_lanes`, 1; more shorten each thread's walk over its neighbours and
    walls, for small batches on a GPU, and group the force sums by lane, so the
    trajectories agree with one lane's to round-off).  The launches are recorded for
    one state and one control at a time (recorded again when others are passed)."""

    default_lanes = 1   # the force kernel's threads per particle when not given

    def __init__(self, model: Model, *, dt: float | None = None, skin: float | None = None,
                 device: str | None = None, precision: str = "float32",
                 max_speed: float = 50.0, impact_speed: float = 1.0,
                 check_every: int = 200, graph: bool | None = None,
                 relaunch_idle: int = 1 << 18, lanes: int | None = None):
        self.model = model
        self.device = resolve_device(device)
        self.kern = kernels.kernels_for(precision)
        self.precision = precision
        r_min = float(model.radius.min())
        r_max = float(model.radius.max())
        # the binding limit over the worlds' particle materials (a batch may vary them),
        # with every wall material, the lowest restitution and the largest surface energies
        e_min = min(law.restitution_at(impact_speed) for law in model.laws)
        wall_materials = [wall.material for w in model.worlds for wall in w.walls
                          if wall.material is not None]
        wall_laws = [w.wall_law for w in model.worlds] + \
            [wall.law for w in model.worlds for wall in w.walls if wall.law is not None]
        self.limits = min(
            (time_step_limits(r_min, material, impact_speed, e_min, walls=wall_materials,
                              surface_energy=max(w.law.surface_energy for w in model.worlds),
                              wall_surface_energy=max(law.surface_energy for law in wall_laws))
             for material in {w.material for w in model.worlds}),
            key=lambda limits: (limits.limit, limits.default))
        self.dt = self.limits.default if dt is None else check_time_step(dt, self.limits)
        mean_d = 2.0 * float(model.radius.mean())
        self.skin = 0.25 * mean_d if skin is None else float(skin)
        if not (self.skin > 0 and math.isfinite(self.skin)):
            raise ValueError(f"skin must be > 0 m, got {skin!r}")
        if not (max_speed > 0):
            raise ValueError(f"max_speed must be > 0 m/s, got {max_speed!r}")
        if int(check_every) < 1:
            raise ValueError(f"check_every must be >= 1, got {check_every!r}")
        self.max_speed = float(max_speed)
        self.check_every = int(check_every)
        if int(relaunch_idle) < 0:
            raise ValueError(f"relaunch_idle must be >= 0 threads, got {relaunch_idle!r}")
        self.relaunch_idle = int(relaunch_idle)
        self.r_max = r_max
        # interaction range beyond contact (a cohesion sub-model with a reach, as a
        # fraction of R*): pairs that close to within it are in the neighbour list;
        # R* <= r_max / 2 between particles
        reach = contact.reach_parameter(model.submodels)
        self.reach = 0.0 if reach is None else \
            max(w.law.value(reach) for w in model.worlds) * 0.5 * r_max
        # a normal sub-model that holds bonded contacts in tension (JKR) needs them in the
        # list out to its break separation (largest for the largest spheres)
        self.reach = max([self.reach] + [contact.hold_range(model.submodels,
                                                            model.pair_law_values(w),
                                                            0.5 * r_max)
                                         for w in range(model.n_worlds)])
        self.lanes = self.default_lanes if lanes is None else lanes
        if self.lanes not in kernels.LANES:
            raise ValueError(f"lanes must be one of {kernels.LANES}, got {lanes!r}")
        self.force_kernel, self.Parameters = kernels.contact_kernel(precision, model.submodels,
                                                                    self.lanes)
        self.fields = contact.fields_of(model.submodels)
        self.capacity = _neighbor_capacity(r_min, r_max, self.skin + self.reach)
        self._setup_parameters()
        self._setup_world_offsets()
        self._setup_grid(r_min, r_max)
        self.use_graph = graph is None or bool(graph)
        self._graphs = {}       # captured graphs by their number of steps
        self._bound = None
        self.graph_steps = 25
        self.resumed = 0        # graphs halted by a list overflow and resumed

    # ------------------------------------------------------------------ set-up
    def _setup_parameters(self):
        m, dev = self.model, self.device
        pair = [self._parameters(m.pair_law_values(w)) for w in range(m.n_worlds)]
        self.pair_params = wp.array(pair, dtype=self.Parameters, device=dev)
        walls = [self._parameters(m.wall_law_values(w, k))
                 for w in range(m.n_worlds) for k in range(m.n_walls)]
        if not walls:
            walls = [self._parameters(m.wall_law_values(0, 0))]
        self.wall_params = wp.array(walls, dtype=self.Parameters, device=dev)
        self.sink_lo = wp.array(m.box_lo, dtype=self.kern.vec, device=dev)
        self.sink_hi = wp.array(m.box_hi, dtype=self.kern.vec, device=dev)

    def _setup_world_offsets(self):
        """Worlds side by side in space for one hash grid."""
        m = self.model
        extent = (m.box_hi - m.box_lo).max(axis=0) + 2.0 * (2.0 * float(m.radius.max()) + 1.0)
        side = int(math.ceil(m.n_worlds ** (1.0 / 3.0) - 1e-9))
        idx = np.arange(m.n_worlds)
        lattice = np.stack([idx % side, (idx // side) % side, idx // (side * side)], axis=1)
        offset = lattice * extent - m.box_lo
        self.world_offset = wp.array(offset.astype(np.float32), dtype=wp.vec3, device=self.device)

    def _setup_grid(self, r_min: float, r_max: float, bucket_size: int | None = None):
        """Hashed uniform grid: cells one interaction range (2 r_max + skin) wide, a
        power-of-two table of at least 4 n buckets, each holding up to ``bucket_size``
        particles (default: a packing bound for the smallest spheres)."""
        cell = 2.0 * r_max + self.skin + self.reach
        if bucket_size is None:  # twice the packing bound: room for hash collisions
            bound = 0.74 * cell**3 / (4.0 / 3.0 * math.pi * r_min**3)
            bucket_size = int(min(max(math.ceil(2.0 * bound) + 8, 16), 512))
        n_buckets = 1 << max(4, int(math.ceil(math.log2(4 * self.model.n_particles))))
        self.inv_cell = 1.0 / cell
        self.bucket_size = bucket_size
        self.bucket_mask = n_buckets - 1
        self.bucket_count = wp.zeros(n_buckets, dtype=int, device=self.device)
        self.bucket_items = wp.zeros(n_buckets * bucket_size, dtype=int, device=self.device)
        self._bound = None

    def _parameters(self, values: dict):
        """The parameter struct of one pair type, from the Model's values (by field)."""
        params = self.Parameters()
        S = self.kern.scalar
        for name in self.fields:
            if name not in values:
                raise ValueError(f"contact sub-models {self.model.submodels} need parameter "
                                 f"{name!r}, which the contact law does not give")
            setattr(params, name, S(values[name]))
        return params

    def new_state(self) -> State:
        """A State of the Model's initial particles on this solver's device, with its
        neighbour list built."""
        state = State(self.model, self.kern, self.device, self.capacity)
        self.rebuild_neighbors(state)
        return state

    def new_control(self) -> Control:
        """A Control of the Model's initial walls on this solver's device."""
        return Control(self.model, self.kern, self.device)

    # ------------------------------------------------------------------ stepping
    def _bind(self, state: State, control: Control):
        """Record the launches for ``state`` and ``control`` (once per pair)."""
        key = (id(state), id(control), state.capacity, id(state.nbr[1]), id(state.order),
               state.launch)
        if self._bound == key:
            return
        kern, dev = self.kern, self.device
        S = kern.scalar
        dt = S(self.dt)
        self._graphs = {}
        checks = [S(0.5 * self.skin), self.sink_lo, self.sink_hi, S(self.max_speed), dt,
                  state.step, state.removed_step, state.flags, state.rebuild]
        if self.model.clumped:
            bodies = [state.body_x, state.body_v, state.body_q, state.body_l, state.body_f,
                      state.body_t]
            self._begin = wp.launch(
                kern.clump_begin, state.body_launch, device=dev, record_cmd=True,
                inputs=[state.body_order, *bodies, state.body_inv_mass, state.body_inertia,
                        state.body_active, state.body_start, state.offsets, state.x,
                        state.v, state.w, dt, state.step, state.flags])
            self._end = wp.launch(
                kern.clump_end, state.body_launch, device=dev, record_cmd=True,
                inputs=[state.body_order, *bodies, state.body_mass, state.body_inertia,
                        state.body_active, state.body_start, state.body_world, state.x,
                        state.v, state.w, state.f, state.t, state.active,
                        kern.vec(*self.model.gravity), state.x_ref, *checks])
        else:
            spheres = [state.order, state.x, state.v, state.w, state.f, state.t,
                       state.inv_mass, state.inv_inertia, state.active]
            self._begin = wp.launch(kern.integrate_begin, state.launch, device=dev,
                                    record_cmd=True,
                                    inputs=[*spheres, dt, state.step, state.flags])
            self._end = wp.launch(kern.integrate_end, state.launch, device=dev,
                                  record_cmd=True,
                                  inputs=[*spheres, state.world, state.x_ref, *checks])
        lanes = self.lanes
        out = [state.f, state.t]
        self._sum_lanes = None
        if lanes > 1:
            if state.lane_forces is None or state.lane_forces[0].shape[0] != lanes * state.n:
                state.lane_forces = tuple(wp.zeros(lanes * state.n, dtype=kern.vec, device=dev)
                                          for _ in range(2))
            out = list(state.lane_forces)
            self._sum_lanes = wp.launch(
                kern.sum_lanes, state.launch, device=dev, record_cmd=True,
                inputs=[state.order, lanes, *state.lane_forces, state.f, state.t,
                        state.flags])
        self._forces = wp.launch(
            self.force_kernel, lanes * state.launch, device=dev, record_cmd=True,
            inputs=[state.x, state.v, state.w, state.radius, state.weight_mass,
                    state.contact_mass, state.world,
                    state.active, state.order, state.launch, *state.nbr, *state.strides,
                    self.pair_params,
                    control.walls, self.wall_params, state.wall_hist, state.wall_bond,
                    self.model.n_walls, kern.vec(*self.model.gravity), dt,
                    wp.float64(self.dt), state.step, state.record, state.wall_force,
                    state.wall_torque, *out, state.flags])
        self._state = state
        self._bound = key

    def _build_neighbors(self, state: State):
        """Bin the particles and build the neighbour list into the scratch buffers."""
        kern, dev = self.kern, self.device
        wp.launch(kern.pack_positions, state.launch, device=dev,
                  inputs=[state.order, state.x, state.world, self.world_offset, state.packed])
        self.bucket_count.zero_()
        grid = [self.inv_cell, self.bucket_mask, self.bucket_size, self.bucket_count,
                self.bucket_items]
        wp.launch(kern.bin_particles, state.launch, device=dev,
                  inputs=[state.order, state.packed, state.active, *grid[:3], *grid[3:],
                          state.flags])
        wp.launch(kern.build_neighbor_list, state.launch, device=dev,
                  inputs=[state.order, state.packed, *grid, state.x, state.radius, state.world,
                          state.body_of, state.active, kern.scalar(self.skin + self.reach),
                          state.capacity,
                          *state.strides, *state.nbr, *state.scratch, state.x_ref,
                          state.flags, state.rebuild])

    def _rebuild(self):
        """Build the neighbour list, then copy it in place unless it overflowed: kernels
        only, so that it runs as a conditional node of a graph.  An overflow halts the
        graph's step kernels (``kernels.halted``) until :meth:`step` grows the list."""
        state = self._state
        self._build_neighbors(state)
        self._commit_neighbors(state)

    def _commit_neighbors(self, state: State):
        wp.launch(self.kern.commit_neighbors, state.launch, device=self.device,
                  inputs=[state.order, *state.nbr, *state.scratch, *state.strides,
                          state.flags, state.builds])

    def rebuild_neighbors(self, state: State):
        """Rebuild outside a graph; if the list or a grid bucket overflowed, grow it and
        build again from the untouched previous list (and its histories)."""
        while True:
            self._build_neighbors(state)
            flags = state.flags.numpy()
            if not (flags[kernels.FLAG_OVERFLOW] or flags[kernels.FLAG_CELL_OVERFLOW]):
                self._commit_neighbors(state)
                return
            if max(state.capacity, self.bucket_size) >= 512:
                raise SimulationError("neighbour list or grid cell overflow at 512 particles")
            if flags[kernels.FLAG_CELL_OVERFLOW]:
                self._setup_grid(float(self.model.radius.min()), self.r_max,
                                 2 * self.bucket_size)
            if flags[kernels.FLAG_OVERFLOW]:
                keep = [a.numpy().copy() for a in state.nbr]
                state.allocate_neighbors(2 * state.capacity, self.device, self.kern.vec, keep)
                self.capacity = state.capacity
            flags[kernels.FLAG_OVERFLOW] = flags[kernels.FLAG_CELL_OVERFLOW] = 0
            state.flags.assign(flags)
            state.rebuild.fill_(1)
            self._bound = None

    def _one_step(self, state: State, control: Control, capturing: bool):
        self._begin.launch()
        if capturing:
            wp.capture_if(state.rebuild, on_true=self._rebuild)
        elif state.rebuild.numpy()[0]:
            self.rebuild_neighbors(state)
            self._bind(state, control)
        self._launch_forces()
        self._end.launch()

    def _launch_forces(self):
        self._forces.launch()
        if self._sum_lanes is not None:
            self._sum_lanes.launch()

    def step(self, state: State, control: Control, dt: float | None = None, n: int = 1):
        """Advance ``state`` by ``n`` steps of ``dt`` (the solver's step; another is
        refused, since the launches and graphs are recorded with it), checking for NaN
        and runaways every ``check_every`` steps."""
        if dt is not None and dt != self.dt:
            raise ValueError(f"this solver steps at dt = {self.dt!r} s, got {dt!r}; build a "
                             f"Solver for another step")
        n = int(n)
        if n < 0:
            raise ValueError(f"step count must be >= 0, got {n!r}")
        clock = int(state.step.numpy()[0])
        target = clock + n
        while clock < target:
            chunk = min(self.check_every, target - clock)
            if control.pending:     # stop at the next wall schedule change
                control.apply_schedule(clock, self.dt)
                event = control.next_event_step(self.dt)
                if event is not None:
                    chunk = min(chunk, max(event - clock, 1))
            self._advance(state, control, chunk)
            clock += chunk
            flags = state.flags.numpy()
            if flags[kernels.FLAG_OVERFLOW] or flags[kernels.FLAG_CELL_OVERFLOW]:
                clock = self._resume_halted(state, control)
                flags = state.flags.numpy()
            self.check(state, flags)
        if control.pending:
            control.apply_schedule(clock, self.dt)
        wp.synchronize_device(self.device)

    def _resume_halted(self, state: State, control: Control) -> int:
        """After a build inside a graph overflowed (the step kernels then did nothing
        more): grow the list or the grid, build again from the untouched previous list
        and finish the halted step, as stepping without a graph would have.  Returns the
        step reached."""
        reached = int(state.step.numpy()[0])   # the halted step's first half is done
        self.rebuild_neighbors(state)
        self._bind(state, control)
        self._launch_forces()
        self._end.launch()
        self.resumed += 1
        return reached

    def _advance(self, state: State, control: Control, k: int):
        """k steps: whole graphs of ``graph_steps`` steps and one graph of the rest
        (each step count captured once), or, without graphs, each kernel launched."""
        control.upload()
        self._bind(state, control)
        if not self.use_graph:
            for _ in range(k):
                self._one_step(state, control, False)
            return
        full, rest = divmod(k, self.graph_steps)
        for count, times in ((self.graph_steps, full), (rest, 1)):
            if count == 0 or times == 0:
                continue
            graph = self._graphs.get(count)
            if graph is None:
                if state.rebuild.numpy()[0]:
                    self.rebuild_neighbors(state)
                    self._bind(state, control)
                with wp.ScopedCapture(device=self.device) as cap:
                    for _ in range(count):
                        self._one_step(state, control, True)
                graph = self._graphs[count] = cap.graph
            for _ in range(times):
                wp.capture_launch(graph)

    def retire_worlds(self, state: State, worlds):
        """Stop simulating ``worlds`` (indices) of ``state``: their particles (and bodies)
        become inactive where they are.  The step kernels run one thread per particle
        of ``state.order`` (at first all of them).  Once at least half of those threads,
        and at least ``relaunch_idle`` of them, would find their particle retired, the
        table is laid out again with the running worlds' particles only, and the
        launches are recorded for that many threads (the graphs captured anew)."""
        m = self.model
        worlds = np.unique(np.asarray(worlds, dtype=np.int64).ravel())
        if worlds.size == 0:
            return
        if worlds.min() < 0 or worlds.max() >= m.n_worlds:
            raise ValueError(f"worlds to retire must be in 0..{m.n_worlds - 1}, got "
                             f"{worlds.tolist()}")
        state.running[worlds] = False
        retired = wp.array((~state.running).astype(np.int32), dtype=int, device=self.device)
        wp.launch(self.kern.retire, state.n, device=self.device,
                  inputs=[retired, state.world, state.active, state.f, state.t,
                          state.nbr[0]])
        state.order, state.launch = self._relaid(state.order, state.running[m.world],
                                                 state.launch)
        if m.clumped:
            body_active = state.body_active.numpy()
            for w in worlds:
                body_active[m.world_body_start[w]:m.world_body_start[w + 1]] = 0
            state.body_active.assign(body_active)
            state.body_order, state.body_launch = self._relaid(
                state.body_order, state.running[m.body_world], state.body_launch)

    def _relaid(self, order: wp.array, running: np.ndarray, launch: int):
        """(table, threads) to launch for the particles (or bodies) flagged ``running``:
        ``order`` and ``launch`` kept while the idle threads are fewer than half of the
        launch or than ``relaunch_idle`` (a retired entry's thread finds its particle
        inactive), else a new table of the running indices in increasing order, then
        -1, and as many threads as run (at least one)."""
        keep = np.flatnonzero(running)
        idle = launch - len(keep)
        if 2 * idle < launch or idle < self.relaunch_idle:
            return order, launch
        table = np.full(len(running), -1, dtype=np.int32)
        table[:len(keep)] = keep
        return wp.array(table, dtype=int, device=self.device), max(len(keep), 1)

    def check(self, state: State, flags: np.ndarray | None = None):
        """Raise SimulationError naming world, step and particle if the state went bad
        (``flags``: the state's flags if already read)."""
        flags = state.flags.numpy() if flags is None else flags
        bad = int(flags[kernels.FLAG_BAD_PARTICLE])
        if bad != kernels.INT_MAX:
            w = int(self.model.world[bad])
            local = bad - int(self.model.world_start[w])
            v = state.v.numpy()[bad]
            x = state.x.numpy()[bad]
            if state.active.numpy()[bad]:
                what = (f"velocity {np.round(v, 6).tolist()} m/s at {np.round(x, 6).tolist()} m "
                        f"is not finite or above max_speed {self.max_speed} m/s")
            else:   # it flew out of its world's box (the sink stopped it) since
                what = (f"went faster than max_speed {self.max_speed} m/s (or not finite) and "
                        f"then left its world's box at {np.round(x, 6).tolist()} m")
            who = f"particle {local} (global {bad})"
            if self.model.clumped:
                body = int(self.model.body_of[bad])
                who = (f"particle {body - int(self.model.world_body_start[w])} (a clump; "
                       f"its member sphere {bad - int(self.model.body_start[body])})")
            raise SimulationError(
                f"world {w}, step {int(flags[kernels.FLAG_BAD_STEP])}, {who}: {what}; the time "
                f"step {self.dt:.3g} s may be unstable (limit {self.limits.limit:.3g} s) or a "
                f"force too strong for it")


class Simulation:
    """A batch of worlds stepping together on one device: a Model with one
    :class:`Solver`, :class:`State` and :class:`Control`, and read-outs of the state.

    Takes the :class:`Solver`'s parameters.  ``sim.solver``, ``sim.state`` and
    ``sim.control`` are the parts; ``step``, ``run`` and ``set_wall`` drive them.
    """

    def __init__(self, model: Model, **solver_options):
        self.model = model
        self.solver = Solver(model, **solver_options)
        self.device = self.solver.device
        self.kern = self.solver.kern
        self.precision = self.solver.precision
        self.dt = self.solver.dt
        self.limits = self.solver.limits
        self.state = self.solver.new_state()
        self.control = self.solver.new_control()
        self.wall_s = 0.0

    @property
    def rebuilds(self) -> int:
        """How many times the neighbour list was built."""
        return int(self.state.builds.numpy()[0])

    # ------------------------------------------------------------------ driving
    def step(self, n: int = 1):
        """Advance ``n`` steps, checking for NaN / runaways every ``check_every`` steps."""
        t0 = _time.perf_counter()
        self.solver.step(self.state, self.control, n=n)
        self.wall_s += _time.perf_counter() - t0

    def run(self, duration: float):
        """Advance by ``duration`` seconds (rounded to whole steps)."""
        self.step(int(round(duration / self.dt)))

    def retire_worlds(self, worlds):
        """Stop simulating ``worlds`` (indices): their particles (and bodies) become
        inactive, keeping the state they had, so that they cost no work and meet nothing
        from now on. A batch whose worlds finish at different times spends its steps on
        those still running; the other worlds are unaffected. Read a world before
        retiring it (its particles then read as inactive, and it has no kinetic energy);
        what its sink removed stays readable (:meth:`removed`)."""
        self.solver.retire_worlds(self.state, worlds)

    def wall_origin(self, world: int, k: int) -> np.ndarray:
        """Current position of wall slot k's origin in ``world``."""
        return self.control.wall_origin(world, k, self.steps, self.dt)

    def wall_origins(self, k: int, worlds=None) -> np.ndarray:
        """Current positions (n x 3) of wall slot k's origin in ``worlds`` (indices,
        default all), with one read of the clock."""
        worlds = np.arange(self.model.n_worlds) if worlds is None else worlds
        return self.control.wall_origins(k, worlds, self.steps, self.dt)

    def set_wall(self, k: int, world: int | None = None, **changes):
        """Change wall slot k (in one world or all) from now on (``velocity``, ``rpm``,
        ``inner_radius``, ``radius``, ``origin``); the wall keeps the position it has
        reached unless ``origin`` is given.  In place: a captured graph stays valid."""
        self.control.set_wall(k, world, self.steps, self.dt, **changes)

    def record_wall_loads(self, on: bool = True):
        """Start (or stop) adding up each wall's force and torque from its contacts;
        starting clears the sums.  :meth:`wall_loads` reads their means."""
        if on:
            self.state.wall_force.zero_()
            self.state.wall_torque.zero_()
            self._loads_from = self.steps
        self.state.record.fill_(1 if on else 0)

    def wall_loads(self, world: int | None = 0) -> tuple[np.ndarray, np.ndarray]:
        """Mean force [N] and torque about the wall's origin [N m] on each wall slot of
        ``world`` from its contacts, over the steps since :meth:`record_wall_loads`
        (arrays n_walls x 3; ``world=None``: every world's in one read, n_worlds x
        n_walls x 3).  A load cell under a vessel reads mass = F_z / g."""
        start = getattr(self, "_loads_from", None)
        if start is None:
            raise ValueError("wall loads are not being recorded: call record_wall_loads() "
                             "first")
        steps = max(self.steps - start, 1)
        nw, nk = self.model.n_worlds, self.model.n_walls
        force = self.state.wall_force.numpy()[: nw * nk].reshape(nw, nk, 3) / steps
        torque = self.state.wall_torque.numpy()[: nw * nk].reshape(nw, nk, 3) / steps
        if world is None:
            return force, torque
        self.model.world_slice(world)     # checks the index
        return force[world], torque[world]

    # ------------------------------------------------------------------ read-out
    @property
    def steps(self) -> int:
        return int(self.state.step.numpy()[0])

    @property
    def time(self) -> float:
        return self.steps * self.dt

    def _per_world(self, a: np.ndarray, world: int | None):
        return a if world is None else a[self.model.world_slice(world)]

    def positions(self, world: int | None = None) -> np.ndarray:
        return self._per_world(self.state.x.numpy().astype(float), world)

    def velocities(self, world: int | None = None) -> np.ndarray:
        return self._per_world(self.state.v.numpy().astype(float), world)

    def spins(self, world: int | None = None) -> np.ndarray:
        return self._per_world(self.state.w.numpy().astype(float), world)

    def forces(self, world: int | None = None) -> np.ndarray:
        return self._per_world(self.state.f.numpy().astype(float), world)

    def active(self, world: int | None = None) -> np.ndarray:
        return self._per_world(self.state.active.numpy().astype(bool), world)

    def radii(self, world: int | None = None) -> np.ndarray:
        return self._per_world(self.model.radius, world)

    def bodies(self, world: int | None = None) -> dict:
        """The particles as bodies: ``positions`` (centres of mass), ``radii``
        (volume-equivalent), ``orientations`` (x, y, z, w), ``velocities``, ``spins``
        (angular velocities, world frame), ``masses`` and ``active``, one row per
        particle (a clump's, or a sphere's, whose orientation is not tracked and reads as
        the identity).  What a twin needs to build a new model from a settled one
        (``add_world(positions, radii, shape=..., orientations=..., ...)``)."""
        m = self.model
        if not m.clumped:
            n = m.n_particles
            out = dict(positions=self.positions(), radii=m.radius.copy(),
                       orientations=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                       velocities=self.velocities(), spins=self.spins(),
                       masses=m.mass.copy(), active=self.active())
            return out if world is None else {k: v[m.particle_slice(world)] for k, v in out.items()}
        st = self.state
        q, r, momentum = self._body_momenta()
        spins = np.einsum("nij,nj->ni", r, momentum / m.body_inertia)
        out = dict(positions=st.body_x.numpy().astype(float), radii=m.body_radius.copy(),
                   orientations=q, velocities=st.body_v.numpy().astype(float), spins=spins,
                   masses=m.body_mass.copy(), active=st.body_active.numpy().astype(bool))
        if world is None:
            return out
        sl = m.particle_slice(world)
        return {k: v[sl] for k, v in out.items()}

    def _body_momenta(self):
        """The bodies' orientations, rotation matrices and body-frame angular momenta."""
        q = self.state.body_q.numpy().astype(float)
        r = clumps.rotation_matrices(q)
        return q, r, np.einsum("nji,nj->ni", r, self.state.body_l.numpy().astype(float))

    def particle_counts(self) -> np.ndarray:
        """Active particles (spheres, or clumps: bodies) of each world."""
        m = self.model
        if m.clumped:
            act = self.state.body_active.numpy()
            return np.bincount(m.body_world, act, minlength=m.n_worlds).astype(np.int64)
        return np.bincount(m.world, self.state.active.numpy(),
                           minlength=m.n_worlds).astype(np.int64)

    def kinetic_energy(self) -> np.ndarray:
        """Translational + rotational kinetic energy of each world's active particles [J]
        (of clumps: of their bodies, 1/2 M v^2 + 1/2 w . L)."""
        m = self.model
        if m.clumped:
            _, _, momentum = self._body_momenta()
            v = self.state.body_v.numpy().astype(float)
            e = 0.5 * m.body_mass * (v**2).sum(1) + 0.5 * (momentum**2 / m.body_inertia).sum(1)
            e = np.where(self.state.body_active.numpy() != 0, e, 0.0)
            return np.bincount(m.body_world, e, minlength=m.n_worlds)
        return self._sphere_energies()[0]

    def kinetic_energy_per_particle(self) -> np.ndarray:
        """Kinetic energy per active particle (sphere or clump) of each world [J]; 0 for a
        world with none left."""
        if self.model.clumped:
            return self.kinetic_energy() / np.maximum(self.particle_counts(), 1)
        energy, count = self._sphere_energies()
        return energy / np.maximum(count, 1)

    def _sphere_energies(self):
        """Each world's kinetic energy [J] and active sphere count, summed on the device
        (one thread per world, in particle order): only n_worlds numbers come back."""
        m, st = self.model, self.state
        if not hasattr(self, "_energy_args"):
            dev = self.device
            self._energy_args = (
                wp.array(m.world_start, dtype=int, device=dev), st.v, st.w,
                wp.array(m.mass, dtype=wp.float64, device=dev),
                wp.array(0.4 * m.mass * m.radius**2, dtype=wp.float64, device=dev),
                st.active, wp.zeros(m.n_worlds, dtype=wp.float64, device=dev),
                wp.zeros(m.n_worlds, dtype=int, device=dev))
        a = self._energy_args
        wp.launch(self.kern.world_kinetic_energy, m.n_worlds, inputs=list(a),
                  device=self.device)
        return a[6].numpy().astype(float), a[7].numpy().astype(np.int64)

    def removed(self, world: int | None = None):
        """Times [s] and masses [kg] of the particles the sink removed from ``world``,
        in the order of removal (``world=None``: a list of them for every world, from
        one read of the device)."""
        m = self.model
        step_all = self.state.removed_step.numpy()
        out = []
        for w in range(m.n_worlds) if world is None else [world]:
            sl = m.world_slice(w)
            step = step_all[sl]
            gone = np.flatnonzero(step >= 0)
            order = gone[np.argsort(step[gone], kind="stable")]
            out.append((step[order] * self.dt, m.mass[sl][order]))
        return out if world is None else out[0]

    def removed_mass(self, world: int | None = None):
        """Mass [kg] the sink removed from ``world`` (None: of each world, one read)."""
        gone = self.state.removed_step.numpy() >= 0
        if world is None:
            return np.bincount(self.model.world, np.where(gone, self.model.mass, 0.0),
                               minlength=self.model.n_worlds)
        sl = self.model.world_slice(world)
        return float(self.model.mass[sl][gone[sl]].sum())

    def contact_counts(self, world: int | None = None) -> np.ndarray:
        """Number of particle-particle contacts (overlap > 0) of each particle."""
        st = self.state
        cnt, idx = st.nbr[0].numpy(), st.nbr[1].numpy()
        x = st.x.numpy().astype(float)
        r = self.model.radius
        act = st.active.numpy().astype(bool)
        n = st.n
        out = np.zeros(n, dtype=np.int64)
        for k in range(int(cnt.max(initial=0))):
            has = cnt > k
            i = np.flatnonzero(has & act)
            j = idx[k * st.strides[0] + i * st.strides[1]]
            gap = np.linalg.norm(x[i] - x[j], axis=1) - r[i] - r[j]
            out[i] += ((gap < 0) & act[j]).astype(np.int64)
        return self._per_world(out, world)
