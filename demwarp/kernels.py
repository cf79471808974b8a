"""Warp kernels of the contact model, the walls, the neighbour list and the integrator.

Kernels are built for one scalar precision by :func:`kernels_for` (float32 or float64;
the same code for both) and cached.  Each particle gathers the forces acting on it from
its own neighbour list, so no force sum uses atomics and the result does not depend on
thread order: the same input on the same device gives the same trajectory, and worlds run
together give the same trajectories as worlds run alone.

Contact law (style ``hertz/mindlin/cdt/sjkr``, as LIGGGHTS 3.8 ``pair gran model hertz
tangential history cohesion sjkr rolling_friction cdt``), for particle i against j (or a
wall), overlap dn = Ri + Rj - r > 0, unit normal n from j to i, v = vi - vj:

* Hertz normal: kn = 4/3 Y* sqrt(R* dn), Sn = 2 Y* sqrt(R* dn),
  gamma_n = -2 sqrt(5/6) beta sqrt(Sn m*), Fn = kn dn - gamma_n (v . n) (no clamp).
* Mindlin tangential: kt = 8 G* sqrt(R* dn), gamma_t = -2 sqrt(5/6) beta sqrt(kt m*);
  vt = v - (v . n) n - (cr_i wi + cr_j wj) x n with contact radii cr = R - dn/2, also
  against a wall, as LIGGGHTS (zero for rolling without slip); history xi += vt dt, then projected on the tangent
  plane; Ft = -kt xi - gamma_t vt; if kt |xi| > mu_s |Fn|: Ft = mu_s |Fn| along -xi,
  xi = -Ft / kt, no damping that step.  History is zeroed when the contact opens.
* CDT rolling: M = mu_r (kn dn) R* (wi - wj)/|wi - wj| with its component along n
  removed (as LIGGGHTS does it); i receives -M.  Particle-wall: wi alone (LIGGGHTS'
  approximation, also for moving walls) and lever R - dn/2 (LIGGGHTS 3.8's, where the
  spec says R; they differ by dn/2R, about 1e-3).
* SJKR cohesion: F = -CED A along n while overlapping, A = pi a^2 of the intersection
  circle (pair) or pi (Ri^2 - h^2) (wall, only if the wall law enables cohesion); not part
  of the Coulomb cap.

Model extensions (:data:`demwarp.materials.EXTENSIONS`, each off at its null value, so
the base model runs the code above unchanged): velocity-dependent restitution
(``contact_beta``: beta of e0 / (1 + s |vn|), for normal and tangential damping), the EPSD
viscous rolling dashpot (``epsd_rolling_dashpot``, added to the CDT torque), cohesion
across a gap (``bridge_force``, particle pairs; the neighbour cutoff grows by the range),
interstitial air drag on each particle (``air_drag_force``), and at walls a friction
multiple and SJKR cohesion of their own (set on the wall law by
:func:`demwarp.materials.wall_law_from`).

Walls are analytic: kind 1 is a flat annulus (a plane of outer radius ``radius``, which
may be huge, with a hole of radius ``inner``), kind 2 a finite cylinder shell (radius,
length along the axis from the origin).  Both are two-sided and contact at the closest
point, so the rim of a hole or of a tube is a contact edge.  Walls translate with
``velocity`` and spin at ``omega`` [rad/s] about their own axis through the origin; the
wall's velocity at the contact point enters the relative velocity.
"""


import math
from types import SimpleNamespace

import warp as wp

INT_MAX = 2147483647
WALL_NONE = 0
WALL_ANNULUS = 1
WALL_CYLINDER = 2
# slots of the flags array (the rebuild request has an array of its own, for
# ``wp.capture_if``)
FLAG_BAD_PARTICLE = 0
FLAG_BAD_STEP = 1
FLAG_OVERFLOW = 2       # a neighbour list was full
FLAG_CELL_OVERFLOW = 3  # a grid bucket was full
N_FLAGS = 4

_CACHE: dict = {}
_DAMP = 2.0 * math.sqrt(5.0 / 6.0)
_AIR_VISCOSITY = 1.81e-5  # Pa s, still air at 20 C
_AIR_DENSITY = 1.204      # kg/m^3


def kernels_for(precision: str) -> SimpleNamespace:
    """The structs, functions and kernels for ``precision`` in {"float32", "float64"}."""
    if precision not in ("float32", "float64"):
        raise ValueError(f"precision must be 'float32' or 'float64', got {precision!r}")
    if precision not in _CACHE:
        _CACHE[precision] = _build(wp.float32 if precision == "float32" else wp.float64)
    return _CACHE[precision]


def _build(S):  # noqa: C901 - one closure per precision holds every kernel
    V = wp.types.vector(3, S)
    # forward simulation only: no adjoint code (halves compile time)
    wp.set_module_options({"enable_backward": False})

    @wp.struct
    class Law:
        ystar: S   # effective Young's modulus Y*
        gstar: S   # effective shear modulus G*
        beta: S    # ln e / sqrt(ln^2 e + pi^2)
        mu_s: S
        mu_r: S
        ced: S     # 0 disables cohesion
        # extensions (ContactLaw's; 0 is the base model)
        e0: S        # restitution, for the velocity-dependent form
        e_slope: S   # e(v) = e0 / (1 + e_slope |vn|)
        eta_r: S     # EPSD viscous rolling damping ratio
        bridge: S    # cohesion range beyond contact, fraction of R*
        drag: S      # air drag, multiple of still air's

    @wp.struct
    class Wall:
        kind: int
        origin: V      # position at step ``step0``
        axis: V        # unit normal (annulus) or axis (cylinder)
        radius: S      # outer radius (annulus) or radius (cylinder)
        inner: S       # hole radius (annulus)
        length: S      # extent along the axis (cylinder)
        velocity: V
        omega: S       # spin about the axis [rad/s]
        step0: int

    # ------------------------------------------------------------------ contact law
    @wp.func
    def contact_beta(law: Law, vn: S):
        """Damping exponent beta of the contact: the law's, or that of the
        velocity-dependent restitution e0 / (1 + e_slope |vn|)."""
        if law.e_slope > S(0.0):
            e = law.e0 / (S(1.0) + law.e_slope * wp.abs(vn))
            le = wp.log(e)
            return le / wp.sqrt(le * le + S(math.pi * math.pi))
        return law.beta

    @wp.func
    def hertz_normal(law: Law, beta: S, dn: S, vn: S, root: S, mstar: S):
        """Total normal force (elastic + damping, positive repulsive) and the elastic
        part; ``root`` = sqrt(R* dn)."""
        kn = S(4.0 / 3.0) * law.ystar * root
        gamma_n = -S(_DAMP) * beta * wp.sqrt(S(2.0) * law.ystar * root * mstar)
        return kn * dn - gamma_n * vn, kn * dn

    @wp.func
    def mindlin_tangential(law: Law, beta: S, root: S, mstar: S, vt: V, n: V, xi: V, fn: S,
                           dt: S):
        """Tangential force and updated history (Mindlin spring, damping, Coulomb cap);
        ``root`` = sqrt(R* dn)."""
        kt = S(8.0) * law.gstar * root
        gamma_t = -S(_DAMP) * beta * wp.sqrt(kt * mstar)
        h = xi + vt * dt
        h = h - wp.dot(h, n) * n
        h_len = wp.length(h)
        spring = kt * h_len
        cap = law.mu_s * wp.abs(fn)
        ft = -kt * h - gamma_t * vt
        if spring > cap:
            if spring > S(0.0):
                ft = h * (-cap / h_len)
                h = ft * (-S(1.0) / kt)
            else:
                ft = V()
        return ft, h

    @wp.func
    def cdt_rolling(law: Law, fn_elastic: S, rstar: S, w_rel: V, n: V):
        """CDT rolling torque M (particle i receives -M, j receives +M)."""
        mag = wp.length(w_rel)
        m = V()
        if mag > S(0.0):
            m = w_rel * (law.mu_r * fn_elastic * rstar / mag)
            m = m - wp.dot(m, n) * n
        return m

    @wp.func
    def epsd_rolling_dashpot(law: Law, kn: S, rstar: S, inertia_r: S, w_rel: V, n: V):
        """Viscous part of the EPSD rolling model (extension ``rolling_damping``):
        C_r w_rel, C_r = 2 eta_r sqrt(I_r k_r), k_r = 2.25 kn mu_r^2 R*^2, with its
        component along n removed; i receives -M, as the CDT torque."""
        m = V()
        if law.eta_r > S(0.0):
            kr = S(2.25) * kn * law.mu_r * law.mu_r * rstar * rstar
            m = w_rel * (S(2.0) * law.eta_r * wp.sqrt(inertia_r * kr))
            m = m - wp.dot(m, n) * n
        return m

    @wp.func
    def bridge_force(law: Law, gap: S, rstar: S):
        """Magnitude of the attraction of the cohesion-range extension across ``gap``
        (negative: overlapping): ced pi R* dc (1 - max(gap, 0) / dc), dc = bridge R*,
        zero from dc on."""
        dc = law.bridge * rstar
        f = S(0.0)
        if dc > S(0.0) and gap < dc:
            f = law.ced * S(math.pi) * rstar * dc * (S(1.0) - wp.max(gap, S(0.0)) / dc)
        return f

    @wp.func
    def air_drag_force(law: Law, v: V, r: S):
        """Drag of still air (Schiller-Naumann) on a sphere of radius r, times the
        extension ``air_drag``."""
        f = V()
        if law.drag > S(0.0):
            d = S(2.0) * r
            re = S(_AIR_DENSITY / _AIR_VISCOSITY) * wp.length(v) * d
            cd = S(1.0) + S(0.15) * wp.pow(re, S(0.687))
            f = v * (-law.drag * S(3.0 * math.pi * _AIR_VISCOSITY) * d * cd)
        return f

    @wp.func
    def sjkr_pair_area(r: S, ri: S, rj: S):
        a2 = (-r + ri + rj) * (r + ri - rj) * (r - ri + rj) * (r + ri + rj) / (S(4.0) * r * r)
        return S(math.pi) * a2

    @wp.func
    def contact_force(law: Law, n: V, dn: S, rstar: S, roll_arm: S, mstar: S,
                      inertia_r: S, v: V, w_roll: V, wr: V, xi: V, area: S, dt: S):
        """Force on i, the tangential force (for the torque arm), the rolling torque on i
        and the new history of one contact. ``wr`` = cr_i wi + cr_j wj; ``roll_arm`` is
        the CDT lever: R* between particles, R - dn/2 against a wall (as LIGGGHTS);
        ``inertia_r`` the rolling inertia of the EPSD dashpot."""
        vn = wp.dot(v, n)
        vt = v - vn * n - wp.cross(wr, n)
        root = wp.sqrt(rstar * dn)
        beta = contact_beta(law, vn)
        fn, fn_el = hertz_normal(law, beta, dn, vn, root, mstar)
        ft, h = mindlin_tangential(law, beta, root, mstar, vt, n, xi, fn, dt)
        m_roll = cdt_rolling(law, fn_el, roll_arm, w_roll, n)
        m_roll = m_roll + epsd_rolling_dashpot(law, S(4.0 / 3.0) * law.ystar * root, rstar,
                                               inertia_r, w_roll, n)
        f = (fn - law.ced * area) * n + ft
        return f, ft, -m_roll, h

    # ------------------------------------------------------------------ walls
    @wp.func
    def wall_origin(wall: Wall, step: int, dt64: wp.float64):
        return wall.origin + wall.velocity * S(wp.float64(step - wall.step0) * dt64)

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
    def wall_closest_point(wall: Wall, origin: V, p: V):
        """Closest point of the wall surface to p (two-sided)."""
        rel = p - origin
        h = wp.dot(rel, wall.axis)
        radial = rel - h * wall.axis
        rho = wp.length(radial)
        e = radial_direction(radial, rho, wall.axis)
        q = origin
        if wall.kind == WALL_ANNULUS:
            q = origin + e * wp.clamp(rho, wall.inner, wall.radius)
        else:
            q = origin + wp.clamp(h, S(0.0), wall.length) * wall.axis + e * wall.radius
        return q

    # ------------------------------------------------------------------ force kernel
    @wp.kernel
    def contact_forces(
        x: wp.array(dtype=V), v: wp.array(dtype=V), w: wp.array(dtype=V),
        radius: wp.array(dtype=S), mass: wp.array(dtype=S), world: wp.array(dtype=int),
        active: wp.array(dtype=int),
        nbr_count: wp.array(dtype=int), nbr_index: wp.array(dtype=int),
        nbr_hist: wp.array(dtype=V), slot_stride: int, particle_stride: int,
        pp_law: wp.array(dtype=Law),
        walls: wp.array(dtype=Wall), wall_law: wp.array(dtype=Law),
        wall_hist: wp.array(dtype=V), n_walls: int,
        gravity: V, dt: S, dt64: wp.float64, step: wp.array(dtype=int),
        f: wp.array(dtype=V), t: wp.array(dtype=V),
    ):
        i = wp.tid()
        n_total = x.shape[0]
        if active[i] == 0:
            f[i] = V()
            t[i] = V()
            return
        xi_ = x[i]
        vi = v[i]
        wi = w[i]
        ri = radius[i]
        mi = mass[i]
        wid = world[i]
        law = pp_law[wid]
        fi = gravity * mi + air_drag_force(law, vi, ri)
        ti = V()
        ir_i = S(1.4) * mi * ri * ri  # inertia about the contact point, 7/5 m R^2
        # particle-particle contacts, in the sorted order of the neighbour list
        for k in range(nbr_count[i]):
            slot = k * slot_stride + i * particle_stride
            j = nbr_index[slot]
            d = xi_ - x[j]
            r = wp.length(d)
            rj = radius[j]
            dn = ri + rj - r
            if active[j] == 0 or dn <= S(0.0):
                nbr_hist[slot] = V()
                if law.bridge > S(0.0) and active[j] != 0:
                    fi = fi - bridge_force(law, -dn, ri * rj / (ri + rj)) * (d / r)
                continue
            rstar = ri * rj / (ri + rj)
            n = d / r
            mj = mass[j]
            mstar = mi * mj / (mi + mj)
            cri = ri - S(0.5) * dn
            crj = rj - S(0.5) * dn
            wj = w[j]
            area = S(0.0)
            if law.ced > S(0.0):
                area = sjkr_pair_area(r, ri, rj)
            ir_j = S(1.4) * mj * rj * rj
            fc, ft, mr, h = contact_force(law, n, dn, rstar, rstar, mstar,
                                          ir_i * ir_j / (ir_i + ir_j), vi - v[j], wi - wj,
                                          cri * wi + crj * wj, nbr_hist[slot], area, dt)
            nbr_hist[slot] = h
            fi = fi + fc
            if law.bridge > S(0.0):
                fi = fi - bridge_force(law, -dn, rstar) * n
            ti = ti - cri * wp.cross(n, ft) + mr
        # particle-wall contacts, in wall order
        s = step[0]
        for k in range(n_walls):
            wall = walls[wid * n_walls + k]
            slot = k * n_total + i
            if wall.kind == WALL_NONE:
                continue
            origin = wall_origin(wall, s, dt64)
            q = wall_closest_point(wall, origin, xi_)
            d = xi_ - q
            dist = wp.length(d)
            dn = ri - dist
            if dn <= S(0.0) or dist <= S(0.0):
                wall_hist[slot] = V()
                continue
            n = d / dist
            wlaw = wall_law[wid * n_walls + k]
            vw = wall.velocity + wall.omega * wp.cross(wall.axis, q - origin)
            cri = ri - S(0.5) * dn
            area = S(0.0)
            if wlaw.ced > S(0.0):
                area = S(math.pi) * (ri * ri - dist * dist)
            fc, ft, mr, h = contact_force(wlaw, n, dn, ri, cri, mi, ir_i, vi - vw, wi,
                                          cri * wi, wall_hist[slot], area, dt)
            wall_hist[slot] = h
            fi = fi + fc
            ti = ti - cri * wp.cross(n, ft) + mr
        f[i] = fi
        t[i] = ti

    # ------------------------------------------------------------------ integrator
    @wp.kernel
    def integrate_begin(
        x: wp.array(dtype=V), v: wp.array(dtype=V), w: wp.array(dtype=V),
        f: wp.array(dtype=V), t: wp.array(dtype=V),
        inv_mass: wp.array(dtype=S), inv_inertia: wp.array(dtype=S),
        active: wp.array(dtype=int), dt: S, step: wp.array(dtype=int),
    ):
        """Velocity Verlet, first half: kick by dt/2, drift by dt; advances the clock."""
        i = wp.tid()
        if i == 0:
            step[0] = step[0] + 1
        if active[i] == 0:
            return
        vh = v[i] + f[i] * (S(0.5) * dt * inv_mass[i])
        v[i] = vh
        w[i] = w[i] + t[i] * (S(0.5) * dt * inv_inertia[i])
        x[i] = x[i] + vh * dt

    @wp.kernel
    def integrate_end(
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
        i = wp.tid()
        if active[i] == 0:
            return
        vi = v[i] + f[i] * (S(0.5) * dt * inv_mass[i])
        wi = w[i] + t[i] * (S(0.5) * dt * inv_inertia[i])
        xi_ = x[i]
        wid = world[i]
        lo = sink_lo[wid]
        hi = sink_hi[wid]
        if (xi_[0] < lo[0] or xi_[1] < lo[1] or xi_[2] < lo[2]
                or xi_[0] > hi[0] or xi_[1] > hi[1] or xi_[2] > hi[2]):
            active[i] = 0
            removed_step[i] = step[0]
            v[i] = V()
            w[i] = V()
            return
        v[i] = vi
        w[i] = wi
        speed = wp.length(vi)
        if not (wp.isfinite(speed) and wp.isfinite(wp.length(wi))) or speed > max_speed:
            if flags[FLAG_BAD_PARTICLE] == INT_MAX:
                flags[FLAG_BAD_STEP] = step[0]
            wp.atomic_min(flags, FLAG_BAD_PARTICLE, i)
        if wp.length(xi_ - x_ref[i]) > half_skin:
            rebuild[0] = 1

    # ------------------------------------------------------------------ neighbour list
    @wp.kernel
    def pack_positions(x: wp.array(dtype=V), world: wp.array(dtype=int),
                       world_offset: wp.array(dtype=wp.vec3),
                       packed: wp.array(dtype=wp.vec3)):
        """Grid positions: each world shifted to its own place in space."""
        i = wp.tid()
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
    def bin_particles(packed: wp.array(dtype=wp.vec3), active: wp.array(dtype=int),
                      inv_cell: float, mask: int, bucket_size: int,
                      bucket_count: wp.array(dtype=int), bucket_items: wp.array(dtype=int),
                      flags: wp.array(dtype=int)):
        """Put each particle in the bucket of its grid cell (a hashed uniform grid whose
        cells are at least one interaction range wide)."""
        i = wp.tid()
        if active[i] == 0:
            return
        b = cell_bucket(grid_cell(packed[i], inv_cell), mask)
        s = wp.atomic_add(bucket_count, b, 1)
        if s < bucket_size:
            bucket_items[b * bucket_size + s] = i
        else:
            flags[FLAG_CELL_OVERFLOW] = 1

    @wp.kernel
    def build_neighbor_list(
        packed: wp.array(dtype=wp.vec3), inv_cell: float, mask: int, bucket_size: int,
        bucket_count: wp.array(dtype=int), bucket_items: wp.array(dtype=int),
        x: wp.array(dtype=V), radius: wp.array(dtype=S), world: wp.array(dtype=int),
        active: wp.array(dtype=int), skin: S, capacity: int,
        slot_stride: int, particle_stride: int,
        old_count: wp.array(dtype=int), old_index: wp.array(dtype=int),
        old_hist: wp.array(dtype=V),
        new_count: wp.array(dtype=int), new_index: wp.array(dtype=int),
        new_hist: wp.array(dtype=V), x_ref: wp.array(dtype=V),
        flags: wp.array(dtype=int), rebuild: wp.array(dtype=int),
    ):
        """Neighbours within Ri + Rj + skin from the 27 surrounding cells, sorted by
        index, carrying each pair's tangential history over from the previous list;
        clears the rebuild request."""
        i = wp.tid()
        base = i * particle_stride
        if i == 0:
            rebuild[0] = 0
        x_ref[i] = x[i]
        if active[i] == 0:
            new_count[i] = 0
            return
        xi_ = x[i]
        ri = radius[i]
        wid = world[i]
        ci = grid_cell(packed[i], inv_cell)
        cnt = int(0)
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    c = ci + wp.vec3i(dx, dy, dz)
                    b = cell_bucket(c, mask)
                    for s in range(wp.min(bucket_count[b], bucket_size)):
                        j = bucket_items[b * bucket_size + s]
                        # a bucket may hold other cells (hash collisions): keep only
                        # this cell's particles, so that none is counted twice
                        if j != i and world[j] == wid and grid_cell(packed[j], inv_cell) == c:
                            if wp.length(xi_ - x[j]) < ri + radius[j] + skin:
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
            if b < oc and old_index[b * slot_stride + base] == j:
                h = old_hist[b * slot_stride + base]
            new_hist[a * slot_stride + base] = h
        new_count[i] = cnt

    return SimpleNamespace(
        scalar=S, vec=V, Law=Law, Wall=Wall,
        hertz_normal=hertz_normal, mindlin_tangential=mindlin_tangential,
        cdt_rolling=cdt_rolling, sjkr_pair_area=sjkr_pair_area,
        contact_forces=contact_forces, integrate_begin=integrate_begin,
        integrate_end=integrate_end, pack_positions=pack_positions,
        build_neighbor_list=build_neighbor_list, bin_particles=bin_particles,
    )
