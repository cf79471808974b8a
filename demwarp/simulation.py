"""State (the arrays that change) and the simulation loop.

One step (velocity Verlet, as LIGGGHTS' nve/sphere):

1. ``integrate_begin``: v += dt/2 f/m, w += dt/2 t/I, x += dt v (clock + 1);
2. neighbour list rebuilt if a particle moved more than skin/2 since the last build
   (conditional node inside a CUDA graph on the GPU);
3. the force kernel composed from the model's contact sub-models
   (:func:`demwarp.kernels.contact_kernel`): body forces, particle-particle and
   particle-wall contacts;
4. ``integrate_end``: v += dt/2 f/m, w += dt/2 t/I; sinks; NaN / runaway check.

The host never touches particle data during a run, except to read the small flag array
every ``check_every`` steps (a NaN or runaway speed stops the run with the world, step and
particle named).
"""

from __future__ import annotations

import math
import time as _time

import numpy as np
import warp as wp

from . import contact
from . import kernels as K
from .materials import check_time_step, time_step_limits
from .model import Model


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
        self.step = wp.zeros(1, dtype=int, device=device)
        flags = np.zeros(K.N_FLAGS, dtype=np.int32)
        flags[K.FLAG_BAD_PARTICLE] = K.INT_MAX
        self.flags = wp.array(flags, dtype=int, device=device)
        self.rebuild = wp.ones(1, dtype=int, device=device)
        self.allocate_neighbors(capacity, device, V)

    def allocate_neighbors(self, capacity: int, device, V, keep=None):
        """(Re)allocate the neighbour list and its scratch copy for ``capacity``
        neighbours per particle, keeping the list ``keep`` = (count, index, hist) numpy
        arrays of a smaller capacity if given (slot-major, so it is a prefix)."""
        n = self.n
        self.capacity = capacity
        # slot k of particle i lives at k * slot_stride + i * particle_stride: slot-major
        # on GPUs (neighbouring threads read neighbouring memory), particle-major on CPUs
        # (one thread walks its own list); the layout never changes the result
        self.strides = (n, 1) if wp.get_device(device).is_cuda else (1, capacity)
        make = lambda: (wp.zeros(n, dtype=int, device=device),  # noqa: E731
                        wp.zeros(capacity * n, dtype=int, device=device),
                        wp.zeros(capacity * n, dtype=V, device=device))
        self.nbr, self.scratch = make(), make()
        if keep is not None:  # re-lay the kept list out for the new capacity
            count, index, hist = keep
            old = self._slots(len(index) // n, wp.get_device(device).is_cuda)
            new = self._slots(capacity, wp.get_device(device).is_cuda)[: old.shape[0]]
            self.nbr[0].assign(count)
            for dst, src in ((self.nbr[1], index), (self.nbr[2], hist)):
                full = dst.numpy()
                full[new.ravel()] = src[old.ravel()]
                dst.assign(full)

    def _slots(self, capacity: int, cuda: bool) -> np.ndarray:
        """Memory slot of (neighbour k, particle i) as a (capacity, n) table."""
        k, i = np.meshgrid(np.arange(capacity), np.arange(self.n), indexing="ij")
        return k * self.n + i if cuda else k + i * capacity


class Simulation:
    """A batch of worlds stepping together on one device.

    Parameters: ``dt`` (default: :attr:`TimeStepLimits.default`, 0.2 Rayleigh times;
    refused above the stability limit; :func:`demwarp.materials.stable_time_step` lowers a
    requested step to it), ``skin`` [m] (default a quarter of the mean
    diameter), ``precision`` "float32" (default) or "float64", ``max_speed`` [m/s] beyond
    which a particle counts as a runaway, ``impact_speed`` [m/s] for the contact-time
    check, ``check_every`` steps between the host's sanity checks, ``graph`` to capture
    steps in CUDA graphs (default on CUDA devices).
    """

    def __init__(self, model: Model, *, dt: float | None = None, skin: float | None = None,
                 device: str | None = None, precision: str = "float32",
                 max_speed: float = 50.0, impact_speed: float = 1.0,
                 check_every: int = 200, graph: bool | None = None):
        self.model = model
        self.device = wp.get_device(device)
        self.kern = K.kernels_for(precision)
        self.precision = precision
        r_min = float(model.radius.min())
        r_max = float(model.radius.max())
        soft = min(model.worlds, key=lambda w: w.material.shear_modulus / w.material.density)
        e_min = min(law.restitution_at(impact_speed) for law in model.laws)
        self.limits = time_step_limits(r_min, soft.material, impact_speed, e_min)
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
        self.r_max = r_max
        # interaction range beyond contact (a cohesion sub-model with a reach, as a
        # fraction of R*): pairs that close to within it are in the neighbour list;
        # R* <= r_max / 2 between particles
        reach = contact.reach_parameter(model.submodels)
        self.reach = 0.0 if reach is None else \
            max(w.law.value(reach) for w in model.worlds) * 0.5 * r_max
        self.force_kernel, self.Parameters = K.contact_kernel(precision, model.submodels)
        self.state = State(model, self.kern, self.device,
                           _neighbor_capacity(r_min, r_max, self.skin + self.reach))
        self._setup_worlds()
        self._setup_grid(r_min, r_max)
        self.use_graph = self.device.is_cuda if graph is None else bool(graph)
        self._graph = None
        self.graph_steps = 25
        self.rebuilds = 0
        self.wall_s = 0.0
        self._record_launches()
        self._rebuild_eager()

    # ------------------------------------------------------------------ set-up
    def _setup_worlds(self):
        m, kern, dev = self.model, self.kern, self.device
        # the walls as they move in this simulation (the Model keeps the initial ones)
        self.world_walls = [list(w.walls) for w in m.worlds]
        V = kern.vec
        pair = [self._parameters(m.pair_law_values(w)) for w in range(m.n_worlds)]
        self.pair_params = wp.array(pair, dtype=self.Parameters, device=dev)
        self._wall_structs = []
        laws = []
        for w in range(m.n_worlds):
            for k in range(m.n_walls):
                walls = m.worlds[w].walls
                self._wall_structs.append(self._wall(walls[k] if k < len(walls) else None, 0))
                laws.append(self._parameters(m.wall_law_values(w, k)))
        if not laws:
            laws = [self._parameters(m.wall_law_values(0, 0))]
            self._wall_structs = [self._wall(None, 0)]
        self.walls = wp.array(self._wall_structs, dtype=kern.Wall, device=dev)
        self.wall_params = wp.array(laws, dtype=self.Parameters, device=dev)
        self.sink_lo = wp.array(m.box_lo, dtype=V, device=dev)
        self.sink_hi = wp.array(m.box_hi, dtype=V, device=dev)
        # worlds side by side in space for one hash grid
        extent = (m.box_hi - m.box_lo).max(axis=0) + 2.0 * (2.0 * float(m.radius.max()) + 1.0)
        side = int(math.ceil(m.n_worlds ** (1.0 / 3.0) - 1e-9))
        idx = np.arange(m.n_worlds)
        lattice = np.stack([idx % side, (idx // side) % side, idx // (side * side)], axis=1)
        offset = lattice * extent - m.box_lo
        self.world_offset = wp.array(offset.astype(np.float32), dtype=wp.vec3, device=dev)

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

    def _parameters(self, values: dict):
        """The parameter struct of one pair type, from the Model's values (by field)."""
        params = self.Parameters()
        S = self.kern.scalar
        for name in contact.fields_of(self.model.submodels):
            if name not in values:
                raise ValueError(f"contact sub-models {self.model.submodels} need parameter "
                                 f"{name!r}, which the contact law does not give")
            setattr(params, name, S(values[name]))
        return params

    def _wall(self, wall, step0: int, origin=None):
        kern = self.kern
        S, V = kern.scalar, kern.vec
        s = kern.Wall()
        if wall is None:
            s.kind = K.WALL_NONE
            s.axis = V(0.0, 0.0, 1.0)
            return s
        s.kind = K.WALL_ANNULUS if wall.kind == "annulus" else K.WALL_CYLINDER
        o = wall.origin if origin is None else origin
        s.origin = V(*[float(c) for c in o])
        s.axis = V(*[float(c) for c in wall.axis])
        s.radius = S(wall.radius)
        s.inner = S(wall.inner_radius)
        s.length = S(wall.length)
        s.velocity = V(*[float(c) for c in wall.velocity])
        s.omega = S(wall.omega)
        s.step0 = int(step0)
        return s

    # ------------------------------------------------------------------ walls in time
    def wall_origin(self, world: int, k: int) -> np.ndarray:
        """Current position of wall slot k's origin in ``world``."""
        s = self._wall_structs[world * self.model.n_walls + k]
        o = np.array([s.origin[0], s.origin[1], s.origin[2]], dtype=float)
        vel = np.array([s.velocity[0], s.velocity[1], s.velocity[2]], dtype=float)
        return o + vel * (self.steps - s.step0) * self.dt

    def set_wall(self, k: int, world: int | None = None, *, velocity=None, rpm=None,
                 inner_radius=None, radius=None, origin=None):
        """Change wall slot k (in one world or all) from now on; the wall keeps the
        position it has reached unless ``origin`` is given."""
        worlds = range(self.model.n_worlds) if world is None else [world]
        step = self.steps
        for w in worlds:
            walls = self.world_walls[w]
            if not 0 <= k < len(walls):
                raise ValueError(f"world {w} has no wall slot {k}")
            now = self.wall_origin(w, k) if origin is None else np.asarray(origin, float)
            changes = {"origin": now}
            if velocity is not None:
                changes["velocity"] = np.asarray(velocity, float)
            if rpm is not None:
                changes["rpm"] = float(rpm)
            if inner_radius is not None:
                changes["inner_radius"] = float(inner_radius)
            if radius is not None:
                changes["radius"] = float(radius)
            walls[k] = walls[k].moved(**changes)
            self._wall_structs[w * self.model.n_walls + k] = self._wall(walls[k], step)
        self.walls = wp.array(self._wall_structs, dtype=self.kern.Wall, device=self.device)
        self._record_launches()

    # ------------------------------------------------------------------ stepping
    def _record_launches(self):
        st, kern, dev = self.state, self.kern, self.device
        S = kern.scalar
        dt = S(self.dt)
        self._graph = None
        self._begin = wp.launch(kern.integrate_begin, st.n, device=dev, record_cmd=True,
                                inputs=[st.x, st.v, st.w, st.f, st.t, st.inv_mass,
                                        st.inv_inertia, st.active, dt, st.step])
        self._end = wp.launch(kern.integrate_end, st.n, device=dev, record_cmd=True,
                              inputs=[st.x, st.v, st.w, st.f, st.t, st.inv_mass,
                                      st.inv_inertia, st.active, st.world, st.x_ref,
                                      S(0.5 * self.skin), self.sink_lo, self.sink_hi,
                                      S(self.max_speed), dt, st.step, st.removed_step,
                                      st.flags, st.rebuild])
        self._forces = wp.launch(
            self.force_kernel, st.n, device=dev, record_cmd=True,
            inputs=[st.x, st.v, st.w, st.radius, st.mass, st.world, st.active, *st.nbr,
                    *st.strides, self.pair_params, self.walls, self.wall_params, st.wall_hist,
                    self.model.n_walls, kern.vec(*self.model.gravity), dt,
                    wp.float64(self.dt), st.step, st.f, st.t])

    def _build_neighbors(self):
        """Bin the particles and build the neighbour list into the scratch buffers."""
        st, kern, dev = self.state, self.kern, self.device
        wp.launch(kern.pack_positions, st.n, inputs=[st.x, st.world, self.world_offset,
                                                     st.packed], device=dev)
        self.bucket_count.zero_()
        grid = [self.inv_cell, self.bucket_mask, self.bucket_size, self.bucket_count,
                self.bucket_items]
        wp.launch(kern.bin_particles, st.n, device=dev,
                  inputs=[st.packed, st.active, *grid[:3], *grid[3:], st.flags])
        wp.launch(kern.build_neighbor_list, st.n, device=dev,
                  inputs=[st.packed, *grid, st.x, st.radius, st.world, st.active,
                          kern.scalar(self.skin + self.reach), st.capacity, *st.strides, *st.nbr,
                          *st.scratch, st.x_ref, st.flags, st.rebuild])

    def _rebuild(self):
        """Build the neighbour list, then copy it in place: kernels and copies only, so
        that it also runs as a conditional node of a CUDA graph."""
        self._build_neighbors()
        for dst, src in zip(self.state.nbr, self.state.scratch):
            wp.copy(dst, src)

    def _rebuild_eager(self):
        """Rebuild outside a graph; if the list or a grid bucket overflowed, grow it and
        build again from the untouched previous list (and its histories)."""
        st = self.state
        while True:
            self._build_neighbors()
            flags = st.flags.numpy()
            if not (flags[K.FLAG_OVERFLOW] or flags[K.FLAG_CELL_OVERFLOW]):
                for dst, src in zip(st.nbr, st.scratch):
                    wp.copy(dst, src)
                self.rebuilds += 1
                return
            if max(st.capacity, self.bucket_size) >= 512:
                raise SimulationError("neighbour list or grid cell overflow at 512 particles")
            if flags[K.FLAG_CELL_OVERFLOW]:
                self._setup_grid(float(self.model.radius.min()), self.r_max,
                                 2 * self.bucket_size)
            if flags[K.FLAG_OVERFLOW]:
                keep = [a.numpy().copy() for a in st.nbr]
                st.allocate_neighbors(2 * st.capacity, self.device, self.kern.vec, keep)
            flags[K.FLAG_OVERFLOW] = flags[K.FLAG_CELL_OVERFLOW] = 0
            st.flags.assign(flags)
            st.rebuild.fill_(1)
            self._record_launches()

    def _one_step(self, capturing: bool):
        st = self.state
        self._begin.launch()
        if capturing:
            wp.capture_if(st.rebuild, on_true=self._rebuild)
        elif st.rebuild.numpy()[0]:
            self._rebuild_eager()
        self._forces.launch()
        self._end.launch()

    def step(self, n: int = 1):
        """Advance ``n`` steps, checking for NaN / runaways every ``check_every`` steps."""
        n = int(n)
        if n < 0:
            raise ValueError(f"step count must be >= 0, got {n!r}")
        t0 = _time.perf_counter()
        done = 0
        while done < n:
            chunk = min(self.check_every, n - done)
            self._advance(chunk)
            done += chunk
            self._check()
        wp.synchronize_device(self.device)
        self.wall_s += _time.perf_counter() - t0

    def _advance(self, k: int):
        """k steps: whole CUDA graphs of ``graph_steps`` steps, the rest eagerly."""
        rest = k
        if self.use_graph:
            full, rest = divmod(k, self.graph_steps)
            if full and self._graph is None:
                if self.state.rebuild.numpy()[0]:
                    self._rebuild_eager()
                with wp.ScopedCapture(device=self.device) as cap:
                    for _ in range(self.graph_steps):
                        self._one_step(True)
                self._graph = cap.graph
            for _ in range(full):
                wp.capture_launch(self._graph)
        for _ in range(rest):
            self._one_step(False)

    def run(self, duration: float):
        """Advance by ``duration`` seconds (rounded to whole steps)."""
        self.step(int(round(duration / self.dt)))

    def _check(self):
        st = self.state
        flags = st.flags.numpy()
        if flags[K.FLAG_OVERFLOW] or flags[K.FLAG_CELL_OVERFLOW]:
            raise SimulationError(
                f"neighbour list ({st.capacity} per particle) or grid cell "
                f"({self.bucket_size}) overflow inside a CUDA graph "
                f"before step {self.steps}; rerun with graph=False to let the list grow")
        bad = int(flags[K.FLAG_BAD_PARTICLE])
        if bad != K.INT_MAX:
            w = int(self.model.world[bad])
            local = bad - int(self.model.world_start[w])
            v = st.v.numpy()[bad]
            x = st.x.numpy()[bad]
            raise SimulationError(
                f"world {w}, step {int(flags[K.FLAG_BAD_STEP])}, particle {local} "
                f"(global {bad}): velocity {np.round(v, 6).tolist()} m/s at "
                f"{np.round(x, 6).tolist()} m is not finite or above max_speed "
                f"{self.max_speed} m/s; the time step {self.dt:.3g} s may be unstable "
                f"(limit {self.limits.limit:.3g} s)")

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

    def kinetic_energy(self) -> np.ndarray:
        """Translational + rotational kinetic energy of each world's active particles [J]."""
        m = self.model.mass
        v = self.state.v.numpy().astype(float)
        w = self.state.w.numpy().astype(float)
        e = 0.5 * m * (v**2).sum(1) + 0.5 * 0.4 * m * self.model.radius**2 * (w**2).sum(1)
        e = np.where(self.active(), e, 0.0)
        return np.array([e[self.model.world_slice(k)].sum() for k in range(self.model.n_worlds)])

    def removed(self, world: int) -> tuple[np.ndarray, np.ndarray]:
        """Times [s] and masses [kg] of the particles the sink removed from ``world``,
        in the order of removal."""
        sl = self.model.world_slice(world)
        step = self.state.removed_step.numpy()[sl]
        gone = np.flatnonzero(step >= 0)
        order = gone[np.argsort(step[gone], kind="stable")]
        return step[order] * self.dt, self.model.mass[sl][order]

    def removed_mass(self, world: int) -> float:
        return float(self.removed(world)[1].sum())

    def contact_counts(self, world: int | None = None) -> np.ndarray:
        """Number of particle-particle contacts (overlap > 0) of each particle."""
        st = self.state
        cnt, idx, _ = (a.numpy() for a in st.nbr)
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
