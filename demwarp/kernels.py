"""Warp kernels: the contact-force kernel composed from sub-models, walls, the neighbour
list and the integrator.

The kernels of one scalar precision (float32 or float64; the same code for both) are
built by :func:`kernels_for` and cached; the force kernel of one choice of contact
sub-models (:mod:`demwarp.contact`) by :func:`contact_kernel`, each in a module of its
own, so that a new choice compiles only its own kernel.  Each particle gathers the
forces acting on it from its own neighbour list, so no force sum uses atomics and the
result does not depend on thread order: the same input on the same device gives the
same trajectory, and worlds run together give the same trajectories as worlds run alone.

The step kernels (integration, forces, neighbour list) run one thread per entry of an
``order`` table of particle (or body) indices in increasing order, then -1 entries
that do nothing: empty (every particle, thread k for particle k) until retired worlds
fill much of the launch, then only the running worlds' (``Solver.retire_worlds``).
Thread 0 keeps the clock (and the build counter), so a launch always has one thread at
least.  Each particle's arithmetic is the same as with one thread per particle, so the
trajectories are too.  The force kernel may also give each particle several threads
(``lanes``, :func:`contact_kernel`), each summing its share of the neighbours and walls,
added in lane order by ``sum_lanes``: still a fixed order, without atomics.

Rigid clumps (:mod:`demwarp.clumps`) are bodies of member spheres: the force kernel
works on the members (members of one body are never neighbours), ``clump_end`` sums each
body's force and torque over its members in their fixed order, and ``clump_begin`` /
``clump_end`` integrate the bodies (velocity Verlet for the centre, the splitting of
Dullweber, Leimkuhler and McLachlan for the rotation) and place the members.

Walls are analytic: kind 1 is a flat annulus (a plane of outer radius ``radius``, which
may be huge, with a hole of radius ``inner``), kind 2 a finite cylinder shell (radius,
length along the axis from the origin), kind 3 a cone frustum shell (radius ``radius``
at the origin, ``top_radius`` at ``length`` along the axis), kind 4 a finite rectangle
(centre at the origin, normal ``axis``, half-sides ``half_width`` along ``tangent`` and
``half_height`` along axis x tangent).  All are two-sided and contact at the closest
point, so the rim of a hole, of a tube, of a funnel or of a plate is a contact edge.
Walls translate with ``velocity`` and spin at ``omega`` [rad/s] about their own axis
through the origin (a rectangle's tangent turns with it); the wall's velocity at the
contact point enters the relative velocity.  The force kernel can add up each wall's
force and torque (about its origin) from its contacts, with float64 atomics: those sums
are read-outs and never feed back into the motion.
"""


import hashlib
from types import SimpleNamespace

import warp as wp

INT_MAX = 2147483647
WALL_NONE = 0
WALL_ANNULUS = 1
WALL_CYLINDER = 2
WALL_CONE = 3
WALL_RECTANGLE = 4
# slots of the flags array (the rebuild request has an array of its own, for
# ``wp.capture_if``)
FLAG_BAD_PARTICLE = 0
FLAG_BAD_STEP = 1
FLAG_OVERFLOW = 2       # a neighbour list was full
FLAG_CELL_OVERFLOW = 3  # a grid bucket was full
N_FLAGS = 4
LANES = (1, 2, 4, 8)    # threads per particle the force kernel may use

_CACHE: dict = {}
_CONTACT_CACHE: dict = {}


@wp.func
def visited(order: wp.array(dtype=int), k: int):
    """The particle (or body) of thread k: k itself while ``order`` is empty (every
    particle, in order), else ``order[k]`` (-1: none)."""
    if order.shape[0] == 0:
        return k
    return order[k]


@wp.func
def halted(flags: wp.array(dtype=int)):
    """Whether a neighbour list or a grid bucket overflowed in a build inside a graph.
    Every step kernel then does nothing, so the state stays as it was at that step's
    build, and the host grows the list and finishes the step (``Solver.step``)."""
    return flags[FLAG_OVERFLOW] != 0 or flags[FLAG_CELL_OVERFLOW] != 0


def kernels_for(precision: str) -> SimpleNamespace:
    """The structs, functions and kernels for ``precision`` in {"float32", "float64"}."""
    if precision not in ("float32", "float64"):
        raise ValueError(f"precision must be 'float32' or 'float64', got {precision!r}")
    if precision not in _CACHE:
        _CACHE[precision] = _build(wp.float32 if precision == "float32" else wp.float64)
    return _CACHE[precision]


def _build(S):
    V = wp.types.vector(3, S)
    # forward simulation only: no adjoint code (halves compile time)
    wp.set_module_options({"enable_backward": False})

    @wp.struct
    class Wall:
        kind: int
        origin: V      # position at step ``step0``
        axis: V        # unit normal (annulus) or axis (cylinder)
        radius: S      # outer radius (annulus) or radius (cylinder)
        inner: S       # hole radius (annulus)
        length: S      # extent along the axis (cylinder, cone)
        top_radius: S  # radius at ``length`` along the axis (cone)
        tangent: V     # in-plane direction of ``half_width`` at step0 (rectangle)
        half_width: S
        half_height: S
        velocity: V
        omega: S       # spin about the axis [rad/s]
        step0: int

    # ------------------------------------------------------------------ walls
    @wp.func
    def wall_origin(wall: Wall, step: int, dt64: wp.float64):
        return wall.origin + wall.velocity * S(wp.float64(step - wall.step0) * dt64)

    @wp.func
    def wall_tangent(wall: Wall, step: int, dt64: wp.float64):
        """The rectangle's tangent, turned by the spin since step0."""
        angle = wp.float64(wall.omega) * wp.float64(step - wall.step0) * dt64
        c = S(wp.cos(angle))
        s = S(wp.sin(angle))
        return wall.tangent * c + wp.cross(wall.axis, wall.tangent) * s

    @wp.func
    def radial_direction(radial: V, rho: S, axis: V):
        """Unit vector along ``radial``; on the axis itself, any perpendicular one."""
        if rho > S(0.0):
            return radial / rho
        other = V(S(1.0), S(0.0), S(0.0))
        if wp.abs(axis[0]) > S(0.9):
            other = V(S(0.0), S(1.0), S(0.0))
        return wp.normalize(wp.cross(axis, other))

    @wp.func
    def wall_closest_point(wall: Wall, origin: V, p: V, step: int, dt64: wp.float64):
        """Closest point of the wall surface to p (two-sided) at ``step``."""
        rel = p - origin
        h = wp.dot(rel, wall.axis)
        if wall.kind == WALL_RECTANGLE:
            tangent = wall.tangent
            if wall.omega != S(0.0):
                tangent = wall_tangent(wall, step, dt64)
            side = wp.cross(wall.axis, tangent)
            return (origin + tangent * wp.clamp(wp.dot(rel, tangent), -wall.half_width,
                                                wall.half_width)
                    + side * wp.clamp(wp.dot(rel, side), -wall.half_height, wall.half_height))
        radial = rel - h * wall.axis
        rho = wp.length(radial)
        e = radial_direction(radial, rho, wall.axis)
        q = origin
        if wall.kind == WALL_ANNULUS:
            q = origin + e * wp.clamp(rho, wall.inner, wall.radius)
        elif wall.kind == WALL_CYLINDER:
            q = origin + wp.clamp(h, S(0.0), wall.length) * wall.axis + e * wall.radius
        else:
            # the cone's generatrix in the half-plane of p: (radius, 0) to (top_radius,
            # length) in (rho, h); the closest point is p's projection onto it
            dr = wall.top_radius - wall.radius
            t = wp.clamp(((rho - wall.radius) * dr + h * wall.length)
                         / (dr * dr + wall.length * wall.length), S(0.0), S(1.0))
            q = origin + (t * wall.length) * wall.axis + e * (wall.radius + t * dr)
        return q

    # ------------------------------------------------------------------ integrator
    @wp.func
    def outside(p: V, lo: V, hi: V):
        """Whether p lies outside the box lo..hi (a world's sink)."""
        return (p[0] < lo[0] or p[1] < lo[1] or p[2] < lo[2]
                or p[0] > hi[0] or p[1] > hi[1] or p[2] > hi[2])

    @wp.func
    def flag_runaway(i: int, vi: V, wi: V, max_speed: S, step: int,
                     flags: wp.array(dtype=int)):
        """Flag particle i (the lowest such index wins) and the step if its velocity or
        spin is not finite or its speed is above max_speed."""
        speed = wp.length(vi)
        if not (wp.isfinite(speed) and wp.isfinite(wp.length(wi))) or speed > max_speed:
            if flags[FLAG_BAD_PARTICLE] == INT_MAX:
                flags[FLAG_BAD_STEP] = step
            wp.atomic_min(flags, FLAG_BAD_PARTICLE, i)

    @wp.func
    def sink(i: int, step: int, active: wp.array(dtype=int),
             removed_step: wp.array(dtype=int), v: wp.array(dtype=V), w: wp.array(dtype=V)):
        """Remove particle i at ``step``: inactive, at rest, its removal step kept."""
        active[i] = 0
        removed_step[i] = step
        v[i] = V()
        w[i] = V()

    @wp.kernel
    def integrate_begin(
        order: wp.array(dtype=int),
        x: wp.array(dtype=V), v: wp.array(dtype=V), w: wp.array(dtype=V),
        f: wp.array(dtype=V), t: wp.array(dtype=V),
        inv_mass: wp.array(dtype=S), inv_inertia: wp.array(dtype=S),
        active: wp.array(dtype=int), dt: S, step: wp.array(dtype=int),
        flags: wp.array(dtype=int),
    ):
        """Velocity Verlet, first half: kick by dt/2, drift by dt; advances the clock."""
        k = wp.tid()
        if halted(flags):
            return
        if k == 0:
            step[0] = step[0] + 1
        i = visited(order, k)
        if i < 0 or active[i] == 0:
            return
        vh = v[i] + f[i] * (S(0.5) * dt * inv_mass[i])
        v[i] = vh
        w[i] = w[i] + t[i] * (S(0.5) * dt * inv_inertia[i])
        x[i] = x[i] + vh * dt

    @wp.kernel
    def integrate_end(
        order: wp.array(dtype=int),
        x: wp.array(dtype=V), v: wp.array(dtype=V), w: wp.array(dtype=V),
        f: wp.array(dtype=V), t: wp.array(dtype=V),
        inv_mass: wp.array(dtype=S), inv_inertia: wp.array(dtype=S),
        active: wp.array(dtype=int), world: wp.array(dtype=int),
        x_ref: wp.array(dtype=V), half_skin: S,
        sink_lo: wp.array(dtype=V), sink_hi: wp.array(dtype=V),
        max_speed: S, dt: S, step: wp.array(dtype=int),
        removed_step: wp.array(dtype=int), flags: wp.array(dtype=int),
        rebuild: wp.array(dtype=int),
    ):
        """Velocity Verlet, second half kick; then sinks, sanity and skin checks."""
        i = visited(order, wp.tid())
        if halted(flags) or i < 0 or active[i] == 0:
            return
        vi = v[i] + f[i] * (S(0.5) * dt * inv_mass[i])
        wi = w[i] + t[i] * (S(0.5) * dt * inv_inertia[i])
        pos_i = x[i]
        wid = world[i]
        if outside(pos_i, sink_lo[wid], sink_hi[wid]):
            sink(i, step[0], active, removed_step, v, w)
            return
        v[i] = vi
        w[i] = wi
        flag_runaway(i, vi, wi, max_speed, step[0], flags)
        if wp.length(pos_i - x_ref[i]) > half_skin:
            rebuild[0] = 1

    # ------------------------------------------------------------------ rigid clumps
    Q = wp.types.quaternion(S)

    @wp.func
    def turn(q: Q, lb: V, e: V, inertia: S, h: S):
        """Free rotation about the principal axis ``e`` for ``h``: the body turns by
        (lb . e) h / I about e, its body-frame angular momentum lb turns back."""
        r = wp.quat_from_axis_angle(e, wp.dot(lb, e) / inertia * h)
        return q * r, wp.quat_rotate_inv(r, lb)

    @wp.func
    def free_rotation(q: Q, momentum: V, inertia: V, h: S):
        """The orientation after a free rotation for ``h`` at angular momentum
        ``momentum`` (world frame), by the symmetric splitting of Dullweber, Leimkuhler
        and McLachlan (1997) into exact rotations about the principal axes
        x h/2, y h/2, z h, y h/2, x h/2: symplectic and time-reversible, it conserves the
        angular momentum exactly and the energy to O(h^2) without drift."""
        lb = wp.quat_rotate_inv(q, momentum)
        ex = V(S(1.0), S(0.0), S(0.0))
        ey = V(S(0.0), S(1.0), S(0.0))
        ez = V(S(0.0), S(0.0), S(1.0))
        half = S(0.5) * h
        q, lb = turn(q, lb, ex, inertia[0], half)
        q, lb = turn(q, lb, ey, inertia[1], half)
        q, lb = turn(q, lb, ez, inertia[2], h)
        q, lb = turn(q, lb, ey, inertia[1], half)
        q, lb = turn(q, lb, ex, inertia[0], half)
        return wp.normalize(q)

    @wp.func
    def angular_velocity(q: Q, momentum: V, inertia: V):
        return wp.quat_rotate(q, wp.cw_div(wp.quat_rotate_inv(q, momentum), inertia))

    @wp.kernel
    def clump_begin(
        body_order: wp.array(dtype=int),
        body_x: wp.array(dtype=V), body_v: wp.array(dtype=V), body_q: wp.array(dtype=Q),
        body_l: wp.array(dtype=V), body_f: wp.array(dtype=V), body_t: wp.array(dtype=V),
        body_inv_mass: wp.array(dtype=S), body_inertia: wp.array(dtype=V),
        body_active: wp.array(dtype=int), body_start: wp.array(dtype=int),
        offsets: wp.array(dtype=V), x: wp.array(dtype=V), v: wp.array(dtype=V),
        w: wp.array(dtype=V), dt: S, step: wp.array(dtype=int), flags: wp.array(dtype=int),
    ):
        """Rigid bodies, first half: kick the velocity and the angular momentum by dt/2,
        drift the centre by dt, rotate freely by dt; place the members (positions,
        velocities, spins).  Advances the clock."""
        k = wp.tid()
        if halted(flags):
            return
        if k == 0:
            step[0] = step[0] + 1
        b = visited(body_order, k)
        if b < 0 or body_active[b] == 0:
            return
        vh = body_v[b] + body_f[b] * (S(0.5) * dt * body_inv_mass[b])
        lh = body_l[b] + body_t[b] * (S(0.5) * dt)
        xb = body_x[b] + vh * dt
        inertia = body_inertia[b]
        q = free_rotation(body_q[b], lh, inertia, dt)
        body_v[b] = vh
        body_l[b] = lh
        body_x[b] = xb
        body_q[b] = q
        omega = angular_velocity(q, lh, inertia)
        for k in range(body_start[b], body_start[b + 1]):
            arm = wp.quat_rotate(q, offsets[k])
            x[k] = xb + arm
            v[k] = vh + wp.cross(omega, arm)
            w[k] = omega

    @wp.kernel
    def clump_end(
        body_order: wp.array(dtype=int),
        body_x: wp.array(dtype=V), body_v: wp.array(dtype=V), body_q: wp.array(dtype=Q),
        body_l: wp.array(dtype=V), body_f: wp.array(dtype=V), body_t: wp.array(dtype=V),
        body_mass: wp.array(dtype=S), body_inertia: wp.array(dtype=V),
        body_active: wp.array(dtype=int), body_start: wp.array(dtype=int),
        body_world: wp.array(dtype=int),
        x: wp.array(dtype=V), v: wp.array(dtype=V), w: wp.array(dtype=V),
        f: wp.array(dtype=V), t: wp.array(dtype=V), active: wp.array(dtype=int),
        gravity: V, x_ref: wp.array(dtype=V), half_skin: S,
        sink_lo: wp.array(dtype=V), sink_hi: wp.array(dtype=V),
        max_speed: S, dt: S, step: wp.array(dtype=int),
        removed_step: wp.array(dtype=int), flags: wp.array(dtype=int),
        rebuild: wp.array(dtype=int),
    ):
        """Rigid bodies, second half: the body's force (its weight at the centre of mass
        plus its members' forces) and torque (the members' torques plus their forces'
        moments about the centre), summed over the members in their fixed order; kick by
        dt/2; the members' velocities and spins; sinks (a body whose centre leaves the
        box is removed whole), sanity and skin checks on the members."""
        b = visited(body_order, wp.tid())
        if halted(flags) or b < 0 or body_active[b] == 0:
            return
        xb = body_x[b]
        m = body_mass[b]
        fb = gravity * m
        tb = V()
        first = body_start[b]
        last = body_start[b + 1]
        for k in range(first, last):
            fb = fb + f[k]
            tb = tb + t[k] + wp.cross(x[k] - xb, f[k])
        body_f[b] = fb
        body_t[b] = tb
        vb = body_v[b] + fb * (S(0.5) * dt / m)
        lb = body_l[b] + tb * (S(0.5) * dt)
        wid = body_world[b]
        if outside(xb, sink_lo[wid], sink_hi[wid]):
            body_active[b] = 0
            body_v[b] = V()
            body_l[b] = V()
            for k in range(first, last):
                sink(k, step[0], active, removed_step, v, w)
            return
        body_v[b] = vb
        body_l[b] = lb
        omega = angular_velocity(body_q[b], lb, body_inertia[b])
        for k in range(first, last):
            arm = x[k] - xb
            vk = vb + wp.cross(omega, arm)
            v[k] = vk
            w[k] = omega
            flag_runaway(k, vk, omega, max_speed, step[0], flags)
            if wp.length(x[k] - x_ref[k]) > half_skin:
                rebuild[0] = 1

    # ------------------------------------------------------------------ neighbour list
    @wp.kernel
    def pack_positions(order: wp.array(dtype=int), x: wp.array(dtype=V),
                       world: wp.array(dtype=int), world_offset: wp.array(dtype=wp.vec3),
                       packed: wp.array(dtype=wp.vec3)):
        """Grid positions: each world shifted to its own place in space."""
        i = visited(order, wp.tid())
        if i < 0:
            return
        p = x[i]
        packed[i] = wp.vec3(float(p[0]), float(p[1]), float(p[2])) + world_offset[world[i]]

    @wp.func
    def grid_cell(p: wp.vec3, inv_cell: float):
        return wp.vec3i(int(wp.floor(p[0] * inv_cell)), int(wp.floor(p[1] * inv_cell)),
                        int(wp.floor(p[2] * inv_cell)))

    @wp.func
    def cell_bucket(c: wp.vec3i, mask: int):
        h = (c[0] * 73856093) ^ (c[1] * 19349663) ^ (c[2] * 83492791)
        h = h ^ (h >> 13)
        return (h * 1274126177) & mask

    @wp.kernel
    def bin_particles(order: wp.array(dtype=int), packed: wp.array(dtype=wp.vec3),
                      active: wp.array(dtype=int),
                      inv_cell: float, mask: int, bucket_size: int,
                      bucket_count: wp.array(dtype=int), bucket_items: wp.array(dtype=int),
                      flags: wp.array(dtype=int)):
        """Put each particle in the bucket of its grid cell (a hashed uniform grid whose
        cells are at least one interaction range wide)."""
        i = visited(order, wp.tid())
        if i < 0 or active[i] == 0:
            return
        b = cell_bucket(grid_cell(packed[i], inv_cell), mask)
        s = wp.atomic_add(bucket_count, b, 1)
        if s < bucket_size:
            bucket_items[b * bucket_size + s] = i
        else:
            flags[FLAG_CELL_OVERFLOW] = 1

    @wp.kernel
    def commit_neighbors(order: wp.array(dtype=int),
                         count: wp.array(dtype=int), index: wp.array(dtype=int),
                         hist: wp.array(dtype=V), bond: wp.array(dtype=int),
                         built_count: wp.array(dtype=int), built_index: wp.array(dtype=int),
                         built_hist: wp.array(dtype=V), built_bond: wp.array(dtype=int),
                         slot_stride: int, particle_stride: int,
                         flags: wp.array(dtype=int), builds: wp.array(dtype=int)):
        """Copy each particle's freshly built neighbours over its list in use (the slots
        past its count are never read) and count the build, unless the build
        overflowed: the list in use and its histories then stay, to be built again
        larger."""
        if halted(flags):
            return
        if wp.tid() == 0:
            builds[0] = builds[0] + 1
        i = visited(order, wp.tid())
        if i < 0:
            return
        c = built_count[i]
        count[i] = c
        for k in range(c):
            slot = k * slot_stride + i * particle_stride
            index[slot] = built_index[slot]
            hist[slot] = built_hist[slot]
            bond[slot] = built_bond[slot]

    @wp.kernel
    def build_neighbor_list(
        order: wp.array(dtype=int),
        packed: wp.array(dtype=wp.vec3), inv_cell: float, mask: int, bucket_size: int,
        bucket_count: wp.array(dtype=int), bucket_items: wp.array(dtype=int),
        x: wp.array(dtype=V), radius: wp.array(dtype=S), world: wp.array(dtype=int),
        body: wp.array(dtype=int), active: wp.array(dtype=int), skin: S, capacity: int,
        slot_stride: int, particle_stride: int,
        old_count: wp.array(dtype=int), old_index: wp.array(dtype=int),
        old_hist: wp.array(dtype=V), old_bond: wp.array(dtype=int),
        new_count: wp.array(dtype=int), new_index: wp.array(dtype=int),
        new_hist: wp.array(dtype=V), new_bond: wp.array(dtype=int), x_ref: wp.array(dtype=V),
        flags: wp.array(dtype=int), rebuild: wp.array(dtype=int),
    ):
        """Neighbours within Ri + Rj + skin from the 27 surrounding cells, sorted by
        index, carrying each pair's tangential history and bond flag (a contact held in
        tension) over from the previous list; clears the rebuild request.  Members of
        the same rigid body (``body``, each sphere its own otherwise) are not
        neighbours."""
        if wp.tid() == 0:
            rebuild[0] = 0
        i = visited(order, wp.tid())
        if i < 0:
            return
        base = i * particle_stride
        x_ref[i] = x[i]
        if active[i] == 0:
            new_count[i] = 0
            return
        pos_i = x[i]
        ri = radius[i]
        wid = world[i]
        bi = body[i]
        ci = grid_cell(packed[i], inv_cell)
        cnt = int(0)
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    c = ci + wp.vec3i(dx, dy, dz)
                    b = cell_bucket(c, mask)
                    for s in range(wp.min(bucket_count[b], bucket_size)):
                        j = bucket_items[b * bucket_size + s]
                        # in range first (most candidates are not); a bucket may hold
                        # other cells (hash collisions): keep only this cell's
                        # particles, so that none is counted twice
                        if wp.length(pos_i - x[j]) < ri + radius[j] + skin:
                            if (body[j] != bi and world[j] == wid
                                    and grid_cell(packed[j], inv_cell) == c):
                                if cnt < capacity:
                                    new_index[cnt * slot_stride + base] = j
                                cnt += 1
        if cnt > capacity:
            flags[FLAG_OVERFLOW] = 1
            cnt = capacity
        # insertion sort by neighbour index: the force sum order is then independent of
        # the grid, of the other worlds and of the device's thread order
        for a in range(1, cnt):
            key = new_index[a * slot_stride + base]
            b = a - 1
            while b >= 0 and new_index[b * slot_stride + base] > key:
                new_index[(b + 1) * slot_stride + base] = new_index[b * slot_stride + base]
                b -= 1
            new_index[(b + 1) * slot_stride + base] = key
        # merge with the old (also sorted) list to carry the history over
        oc = old_count[i]
        b = int(0)
        for a in range(cnt):
            j = new_index[a * slot_stride + base]
            while b < oc and old_index[b * slot_stride + base] < j:
                b += 1
            h = V()
            bond = int(0)
            if b < oc and old_index[b * slot_stride + base] == j:
                h = old_hist[b * slot_stride + base]
                bond = old_bond[b * slot_stride + base]
            new_hist[a * slot_stride + base] = h
            new_bond[a * slot_stride + base] = bond
        new_count[i] = cnt

    @wp.kernel
    def retire(retired: wp.array(dtype=int), world: wp.array(dtype=int),
               active: wp.array(dtype=int), f: wp.array(dtype=V), t: wp.array(dtype=V),
               count: wp.array(dtype=int)):
        """Take the particles of the worlds flagged in ``retired`` out of the simulation:
        inactive, with no force, torque or neighbours (what the step kernels would leave
        a particle made inactive), kept where they are."""
        i = wp.tid()
        if retired[world[i]] != 0:
            active[i] = 0
            f[i] = V()
            t[i] = V()
            count[i] = 0

    @wp.kernel
    def sum_lanes(order: wp.array(dtype=int), lanes: int, lane_f: wp.array(dtype=V),
                  lane_t: wp.array(dtype=V), f: wp.array(dtype=V), t: wp.array(dtype=V),
                  flags: wp.array(dtype=int)):
        """Each particle's force and torque: the force kernel's lanes added in lane
        order (``contact_kernel`` with more than one lane)."""
        i = visited(order, wp.tid())
        if halted(flags) or i < 0:
            return
        n = f.shape[0]
        fi = lane_f[i]
        ti = lane_t[i]
        for lane in range(1, lanes):
            fi = fi + lane_f[lane * n + i]
            ti = ti + lane_t[lane * n + i]
        f[i] = fi
        t[i] = ti

    # ------------------------------------------------------------------ read-outs
    @wp.kernel
    def world_kinetic_energy(start: wp.array(dtype=int), v: wp.array(dtype=V),
                             w: wp.array(dtype=V), mass: wp.array(dtype=wp.float64),
                             inertia: wp.array(dtype=wp.float64),
                             active: wp.array(dtype=int),
                             energy: wp.array(dtype=wp.float64),
                             count: wp.array(dtype=int)):
        """Per world (one thread each, its particles in index order, so the sum does
        not depend on thread order): the kinetic energy of its active spheres in
        float64, 1/2 m v.v + 1/2 I w.w, and how many are active."""
        k = wp.tid()
        e = wp.float64(0.0)
        n = int(0)
        for i in range(start[k], start[k + 1]):
            if active[i] != 0:
                vi = v[i]
                wi = w[i]
                vx = wp.float64(vi[0])
                vy = wp.float64(vi[1])
                vz = wp.float64(vi[2])
                wx = wp.float64(wi[0])
                wy = wp.float64(wi[1])
                wz = wp.float64(wi[2])
                e += (wp.float64(0.5) * mass[i] * (vx * vx + vy * vy + vz * vz)
                      + wp.float64(0.5) * inertia[i] * (wx * wx + wy * wy + wz * wz))
                n += 1
        energy[k] = e
        count[k] = n

    return SimpleNamespace(
        scalar=S, vec=V, quat=Q, Wall=Wall, wall_origin=wall_origin,
        world_kinetic_energy=world_kinetic_energy, retire=retire, sum_lanes=sum_lanes,
        clump_begin=clump_begin, clump_end=clump_end,
        wall_closest_point=wall_closest_point, integrate_begin=integrate_begin,
        integrate_end=integrate_end, pack_positions=pack_positions,
        build_neighbor_list=build_neighbor_list, bin_particles=bin_particles,
        commit_neighbors=commit_neighbors,
    )


def parameter_struct(precision: str, fields: tuple):
    """The per-pair parameter struct holding ``fields`` (all of the scalar type)."""
    key = ("struct", precision, fields)
    if key not in _CONTACT_CACHE:
        S = kernels_for(precision).scalar
        tag = hashlib.sha1(repr((precision, fields)).encode()).hexdigest()[:10]
        cls = type(f"ContactParameters_{tag}", (),
                   {"__annotations__": {f: S for f in fields}, "__module__": __name__})
        _CONTACT_CACHE[key] = wp.struct(cls)
    return _CONTACT_CACHE[key]


def contact_kernel(precision: str, selection: dict, lanes: int = 1):
    """The force kernel of the sub-models ``selection`` (family -> name, see
    :func:`demwarp.contact.select`) and its parameter struct, built once and cached.

    Per particle, in a fixed order: the body force, then particle-particle contacts in
    the sorted order of the neighbour list, then particle-wall contacts in wall order.
    A cohesion sub-model with a reach adds its attraction across gaps to neighbours in
    the list; a normal sub-model that holds contacts in tension (JKR) keeps a bonded
    contact down to its break overlap (below zero) and flags it in ``bond``; without
    them that code is not in the kernel.  With ``record[0]`` set, each wall's force and
    torque from its contacts are added to ``wall_force`` and ``wall_torque``.
    ``mass`` is the mass the body-force sub-model weighs (zero for the members of a
    rigid clump, whose body carries its weight), ``contact_mass`` the one the contact
    laws see (a clump member's is its body's, as LIGGGHTS' multisphere).

    ``lanes`` threads share each particle (``launch`` particles, ``lanes * launch``
    threads): lane l takes the neighbour slots and walls l, l + lanes, ... in order and
    writes its sum to ``f[l * n + i]`` (lane 0's starts with the body force);
    ``sum_lanes`` then adds the lanes in order.  With one lane that is the sum above and
    ``f`` is the particles' force; with more, each step's sums are grouped by lane, so
    trajectories agree with one lane's to round-off, and are the same for the same
    number of lanes whatever the batch."""
    from . import contact

    if lanes not in LANES:
        raise ValueError(f"lanes must be one of {LANES}, got {lanes!r}")
    key = ("kernel", precision, tuple(sorted(selection.items())), lanes)
    if key in _CONTACT_CACHE:
        return _CONTACT_CACHE[key]
    base = kernels_for(precision)
    S, V, Wall = base.scalar, base.vec, base.Wall
    wall_origin, wall_closest_point = base.wall_origin, base.wall_closest_point
    Params = parameter_struct(precision, contact.fields_of(selection))
    chosen = {f: contact.REGISTRY[f][selection[f]] for f in contact.FAMILIES}
    normal = chosen["normal"].function
    holds = chosen["normal"].hold is not None
    # a function is needed for the static branch even without a hold
    hold = chosen["normal"].hold if holds else chosen["damping"].function
    damping = chosen["damping"].function
    tangential = chosen["tangential"].function
    rolling = chosen["rolling"].function
    cohesion_pair = chosen["cohesion"].function["pair"]
    cohesion_wall = chosen["cohesion"].function["wall"]
    has_reach = chosen["cohesion"].reach is not None
    cohesion_gap = chosen["cohesion"].function.get("gap", cohesion_wall)
    body = chosen["body"].function

    @wp.func
    def contact_force(p: Params, n: V, dn: S, rstar: S, lever: S, mstar: S,
                      inertia_r: S, v: V, w_roll: V, wr: V, history: V, cohesion: S, dt: S):
        """Force on i, the tangential force (for the torque arm), the rolling torque on i
        and the new history of one contact. ``wr`` = cr_i wi + cr_j wj; ``lever`` is the
        rolling lever: R* between particles, R - dn/2 against a wall (as LIGGGHTS);
        ``inertia_r`` the rolling inertia; ``cohesion`` the attraction in contact."""
        vn = wp.dot(v, n)
        vt = v - vn * n - wp.cross(wr, n)
        beta = damping(p, vn)
        fn, fn_elastic, kn, a = normal(p, beta, dn, vn, rstar, mstar)
        ft, h = tangential(p, beta, a, mstar, vt, n, history, fn, dt)
        m_roll = rolling(p, fn_elastic, kn, lever, rstar, inertia_r, w_roll, n)
        f = (fn - cohesion) * n + ft
        return f, ft, -m_roll, h

    @wp.func
    def touching(p: Params, dn: S, rstar: S, bonded: int):
        """Whether a contact of a normal sub-model that holds in tension acts:
        overlapping, or bonded and above the break overlap."""
        if dn > S(0.0):
            return True
        if bonded != 0 and dn > hold(p, rstar):
            return True
        return False

    @wp.kernel(module="unique", enable_backward=False)  # forward only, as the rest
    def contact_forces(
        x: wp.array(dtype=V), v: wp.array(dtype=V), w: wp.array(dtype=V),
        radius: wp.array(dtype=S), mass: wp.array(dtype=S), contact_mass: wp.array(dtype=S),
        world: wp.array(dtype=int), active: wp.array(dtype=int),
        order: wp.array(dtype=int), launch: int,
        nbr_count: wp.array(dtype=int), nbr_index: wp.array(dtype=int),
        nbr_hist: wp.array(dtype=V), nbr_bond: wp.array(dtype=int),
        slot_stride: int, particle_stride: int,
        pair_params: wp.array(dtype=Params),
        walls: wp.array(dtype=Wall), wall_params: wp.array(dtype=Params),
        wall_hist: wp.array(dtype=V), wall_bond: wp.array(dtype=int), n_walls: int,
        gravity: V, dt: S, dt64: wp.float64, step: wp.array(dtype=int),
        record: wp.array(dtype=int), wall_force: wp.array(dtype=wp.vec3d), wall_torque: wp.array(dtype=wp.vec3d),
        f: wp.array(dtype=V), t: wp.array(dtype=V), flags: wp.array(dtype=int),
    ):
        lane = int(0)
        k_thread = wp.tid()
        if wp.static(lanes > 1):
            lane = k_thread // launch
            k_thread = k_thread - lane * launch
        i = visited(order, k_thread)
        n_total = x.shape[0]
        if halted(flags) or i < 0:
            return
        out = lane * n_total + i
        if active[i] == 0:
            f[out] = V()
            t[out] = V()
            return
        xi = x[i]
        vi = v[i]
        wi = w[i]
        ri = radius[i]
        mi = contact_mass[i]
        wid = world[i]
        p = pair_params[wid]
        if wp.static(lanes == 1):
            fi = body(p, gravity, vi, ri, mass[i])
        else:
            fi = V()
            if lane == 0:
                fi = body(p, gravity, vi, ri, mass[i])
        ti = V()
        inertia_i = S(1.4) * mi * ri * ri  # inertia about the contact point, 7/5 m R^2
        # particle-particle contacts, in the sorted order of the neighbour list
        for k in range(lane, nbr_count[i], lanes):
            slot = k * slot_stride + i * particle_stride
            j = nbr_index[slot]
            d = xi - x[j]
            r = wp.length(d)
            rj = radius[j]
            dn = ri + rj - r
            acts = dn > S(0.0)
            if wp.static(holds):
                acts = touching(p, dn, ri * rj / (ri + rj), nbr_bond[slot])
            if active[j] == 0 or not acts:
                nbr_hist[slot] = V()
                if wp.static(holds):
                    nbr_bond[slot] = 0
                if wp.static(has_reach):
                    if active[j] != 0:
                        fi = fi - cohesion_gap(p, -dn, ri * rj / (ri + rj)) * (d / r)
                continue
            if wp.static(holds):
                nbr_bond[slot] = 1
            rstar = ri * rj / (ri + rj)
            n = d / r
            mj = contact_mass[j]
            mstar = mi * mj / (mi + mj)
            cri = ri - S(0.5) * dn
            crj = rj - S(0.5) * dn
            wj = w[j]
            inertia_j = S(1.4) * mj * rj * rj
            cohesion = S(0.0)
            if dn > S(0.0):
                cohesion = cohesion_pair(p, r, ri, rj, dn, rstar)
            fc, ft, mr, h = contact_force(p, n, dn, rstar, rstar, mstar,
                                          inertia_i * inertia_j / (inertia_i + inertia_j),
                                          vi - v[j], wi - wj, cri * wi + crj * wj,
                                          nbr_hist[slot], cohesion, dt)
            nbr_hist[slot] = h
            fi = fi + fc
            if wp.static(has_reach):
                fi = fi - cohesion_gap(p, -dn, rstar) * n
            ti = ti - cri * wp.cross(n, ft) + mr
        # particle-wall contacts, in wall order
        s = step[0]
        for k in range(lane, n_walls, lanes):
            wall = walls[wid * n_walls + k]
            slot = k * n_total + i
            if wall.kind == WALL_NONE:
                continue
            origin = wall_origin(wall, s, dt64)
            q = wall_closest_point(wall, origin, xi, s, dt64)
            d = xi - q
            dist = wp.length(d)
            dn = ri - dist
            pw = wall_params[wid * n_walls + k]
            acts = dn > S(0.0)
            if wp.static(holds):
                acts = touching(pw, dn, ri, wall_bond[slot])
            if dist <= S(0.0) or not acts:
                wall_hist[slot] = V()
                if wp.static(holds):
                    wall_bond[slot] = 0
                continue
            if wp.static(holds):
                wall_bond[slot] = 1
            n = d / dist
            vw = wall.velocity + wall.omega * wp.cross(wall.axis, q - origin)
            cri = ri - S(0.5) * dn
            cohesion = S(0.0)
            if dn > S(0.0):
                cohesion = cohesion_wall(pw, ri, dist)
            fc, ft, mr, h = contact_force(pw, n, dn, ri, cri, mi, inertia_i, vi - vw, wi,
                                          cri * wi, wall_hist[slot], cohesion, dt)
            wall_hist[slot] = h
            fi = fi + fc
            ti = ti - cri * wp.cross(n, ft) + mr
            if record[0] != 0:
                fw = wp.vec3d(wp.float64(-fc[0]), wp.float64(-fc[1]), wp.float64(-fc[2]))
                arm = q - origin
                tw = wp.cross(wp.vec3d(wp.float64(arm[0]), wp.float64(arm[1]),
                                       wp.float64(arm[2])), fw)
                tw = tw - wp.vec3d(wp.float64(mr[0]), wp.float64(mr[1]), wp.float64(mr[2]))
                wp.atomic_add(wall_force, wid * n_walls + k, fw)
                wp.atomic_add(wall_torque, wid * n_walls + k, tw)
        f[out] = fi
        t[out] = ti

    _CONTACT_CACHE[key] = (contact_forces, Params)
    return _CONTACT_CACHE[key]
