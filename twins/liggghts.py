"""LIGGGHTS 3.8 as a reference code: deck writers, runners and shared analysis.

This module drives the external ``liggghts`` executable (serial, one process)
so that demwarp can be validated and benchmarked against it from *identical*
initial states, and it provides analysis helpers (bed height, coordination
number) that work on plain numpy arrays from any code, so that LIGGGHTS and
demwarp results are reduced in exactly the same way.

It imports nothing of demwarp: the decks are written from plain numbers.  Everything is SI.

Contact model used in every deck (see ``/work/shared/spec/physics.md``)::

    atom_style granular / atom_modify map array / newton off /
    communicate single vel yes / units si
    pair_style gran model hertz tangential history cohesion sjkr rolling_friction cdt
    pair_coeff * *
    fix ... wall/gran model hertz tangential history rolling_friction cdt primitive type 1 ...
    fix ... property/global youngsModulus, poissonsRatio, coefficientRestitution,
            coefficientFriction, coefficientRollingFriction, cohesionEnergyDensity
    fix ... nve/sphere ; fix gravi all gravity 9.81 vector 0 0 -1 (optional)
    neighbor <skin> bin ; neigh_modify delay 0

Public functions
----------------
available()                       -- is ``liggghts`` on PATH?
run_pair_impact(...)              -- two-sphere head-on impact, per-step history
run_from_state(...)               -- run from an exact given particle state
loose_packing_in_cylinder(...)    -- jittered loose lattice inside a z-cylinder
hertz_pair_theory(...)            -- elastic Hertz t_c and max overlap (check)
cylinder_mesh / cone_mesh / disc_mesh / rectangle_mesh / write_stl
                                  -- faceted walls as ASCII STL meshes
run_mesh_from_state(...)          -- run a custom deck with STL mesh walls from a state
heap_lift_from_state(...)         -- GranuHeap lift + settle with a moving mesh tube
orifice_discharge_from_state(...) -- GranuFlow discharge through a mesh orifice plate
funnel_discharge_from_state(...)  -- funnel heap: sliding gate, discharge, rest
dimer_drop_multisphere(...)       -- one rigid multisphere clump dropped on a floor
bed_height(positions, radii)      -- surface height of a bed (code independent)
area_profile(positions, radii)    -- smoothed solid-area profile A(z)
coordination_number(positions, radii) -- mean particle-particle contacts

Measured with this module (LIGGGHTS 3.8.0 Debian package, serial, on the
2-core AMD EPYC build container; wall-clock numbers are for that machine)
-------------------------------------------------------------------------
Pair impact, d = 1.1 mm, rho = 1000 kg/m^3, E = 5 MPa, nu = 0.3, e = 0.5,
relative approach speed 0.5 m/s, CED 0; output every step, contact start and
end interpolated linearly between steps, max overlap = largest sampled value:

* dt = 1e-7 s: contact 1.2880e-4 s, max overlap 1.5760e-5 m, rebound e 0.49996
  (spec: 1.288e-4 s, 1.576e-5 m, 0.49996).  0.08 s loop time.
* dt = 1e-8 s: 1.28829e-4 s, 1.57624e-5 m, 0.499996 (-> damped Hertz limit).
* dt = 1e-6 s: 1.2850e-4 s, 1.5740e-5 m, 0.49992.
* dt = 1e-5 s: contact 1.2469e-4 s (3.2 % short), max overlap 1.5738e-5 m
  (sampled), rebound e 0.50567 (1.1 % high); at 1 m/s e = 0.5184 (3.7 % high).
* dt = 1e-7 s, CED = 2e4 J/m^3: contact 1.3907e-4 s, max overlap 1.6629e-5 m,
  rebound e 0.46061.
* e = 1, dt = 1e-7 s: contact 1.1783e-4 s, max overlap 2.00169e-5 m, e 1.0000
  (elastic Hertz: 1.1790e-4 s, 2.00169e-5 m).

Settled bed: 3000 spheres, d uniform in [1.0, 1.2] mm, rho 1000, E 5e6, nu 0.3,
e 0.5, mu_s 0.5, mu_r 0.1 (walls: same material, no wall cohesion), started
from ``loose_packing_in_cylinder(3000, 0.01, 1.0e-3, 1.2e-3, seed=s)`` (lattice
spacing 1.44 mm, top centres at 31 mm, at rest), zplane 0 + zcylinder R 10 mm,
gravity, dt 1e-5 s, skin 0.3 mm, box (-11, 11, -11, 11, -1, top + 2) mm,
0.4 s = 40000 steps (final KE ~1e-12 J):

=========  ====  ==============  ==============  =========  ===========  ==========
CED J/m^3  seed  bed_height mm   "top" 5 % mm    Z (2Nc/N)  phi (bulk)   loop time
=========  ====  ==============  ==============  =========  ===========  ==========
0          1     12.474          12.793          4.212      0.549        42.7 s
0          2     12.471          12.760          4.177                   43.3 s
2e4        1     13.017          13.332          3.933      0.527        43.7 s
2e4        2     13.043          13.352          3.898                   52.4 s
=========  ====  ==============  ==============  =========  ===========  ==========

(heights are absolute z, floor at 0; phi = median of the area profile between
one diameter above the floor and one below the surface, / (pi R^2)).  Pour +
settle throughput 2.3-2.8e6 particle-steps/s; continuing the settled beds
for 10000 steps: 2.35e6 (CED 0) and 2.70e6 (CED 2e4) particle-steps/s.
The spec's 20,000-particle, 40 mm tube beds give Z 4.4 / 4.2: this narrower
bed has a larger share of wall-adjacent particles (walls are not counted).

LIGGGHTS facts that matter for reproducing its results
-------------------------------------------------------
* Velocity-Verlet (``nve/sphere``): forces at step n+1 are evaluated with
  x(n+1) but with the *half-step* velocities v(n+1/2), omega(n+1/2); the
  tangential history grows by vt(n+1/2) dt.  Moment of inertia 0.4 m r^2.
* Particle-wall contacts (primitive walls) use the same contact radius as
  particle-particle contacts, cr = R - dn/2, both for the rotational part of
  the contact-point velocity and for the friction torque (-cr n x Ft).
  The CDT rolling torque against a wall uses the lever arm cr = R - dn/2,
  i.e. |M_r| = mu_r kn dn (R - dn/2), whereas particle-particle CDT uses
  R* = Ri Rj/(Ri+Rj) (no dn correction).  Against a wall the spin direction
  is the particle's own omega (the wall's velocity does not enter it).
* Walls of ``type 1`` have the *particle* material: Y* = E / (2 (1 - nu^2))
  against a wall as for two particles (the wall is not rigid), R* = R, m* = m.
* Primitive planes and cylinders are two-sided (a particle interacts with
  whichever side it is on); the cylinder is treated as locally flat (R* = R).
* The Coulomb cap uses |Fn| = |kn dn - gamma_n vn| without cohesion
  (sjkr ``tangential_reduce off``, the default).  Fn is not clamped
  (``limitForce off``), so it can become attractive at the end of a contact.
* In SI it refuses E < 5e6 Pa unless ``soft_particles yes`` and E > 1e9 unless
  ``hard_particles yes`` (both written automatically here); it needs
  0.05 < e <= 1 (checked here before running).
* ``-screen none`` crashes once a mesh is read: stdout is redirected to a
  file instead.  ``dump custom`` writes "%g" (6 digits) unless a format is
  given: the final dump here uses %.17g.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = [
    "LiggghtsError",
    "available",
    "executable",
    "run_pair_impact",
    "run_from_state",
    "loose_packing_in_cylinder",
    "hertz_pair_theory",
    "bed_height",
    "area_profile",
    "coordination_number",
    "MEASURED_BED_3000",
    "cylinder_mesh",
    "cone_mesh",
    "disc_mesh",
    "rectangle_mesh",
    "write_stl",
    "run_mesh_from_state",
    "heap_lift_from_state",
    "orifice_discharge_from_state",
    "funnel_discharge_from_state",
    "dimer_drop_multisphere",
]

# Settled-bed reference numbers measured with this module (see the docstring).
MEASURED_BED_3000 = {
    "protocol": "loose_packing_in_cylinder(3000, 0.01, 1.0e-3, 1.2e-3, seed=s); "
                "zplane 0, zcylinder 0.01; E 5e6 nu 0.3 e 0.5 mu_s 0.5 mu_r 0.1; "
                "dt 1e-5, 40000 steps, skin 3e-4, gravity",
    # (ced, seed): (bed_height [m], coordination_number)
    (0.0, 1): (12.474e-3, 4.212), (0.0, 2): (12.471e-3, 4.177),
    (2e4, 1): (13.017e-3, 3.933), (2e4, 2): (13.043e-3, 3.898),
}


class LiggghtsError(RuntimeError):
    """LIGGGHTS failed (non-zero exit, ERROR line, or missing output)."""


# --------------------------------------------------------------------------
# executable
# --------------------------------------------------------------------------

def executable() -> str | None:
    """Path of the ``liggghts`` executable (``$LIGGGHTS_EXE`` overrides), or None."""
    env = os.environ.get("LIGGGHTS_EXE")
    if env:
        return shutil.which(env) or (env if os.path.isfile(env) else None)
    return shutil.which("liggghts")


def available() -> bool:
    """Whether the ``liggghts`` executable can be found on PATH."""
    return executable() is not None


# --------------------------------------------------------------------------
# deck pieces
# --------------------------------------------------------------------------

def _f(x: float) -> str:
    """Float formatted so that it round-trips exactly."""
    return repr(float(x))


def _check_material(youngs, poisson, restitution, mu_s, mu_r, ced, what="particle"):
    if not (youngs > 0):
        raise ValueError(f"{what} youngs modulus must be > 0, got {youngs}")
    if not (-1.0 < poisson < 0.5):
        raise ValueError(f"{what} poisson ratio must be in (-1, 0.5), got {poisson}")
    if not (0.05 < restitution <= 1.0):
        raise ValueError(
            f"LIGGGHTS needs 0.05 < coefficient of restitution <= 1; {what} e = {restitution}")
    if mu_s < 0 or mu_r < 0 or ced < 0:
        raise ValueError(f"{what} mu_s, mu_r, ced must be >= 0 (got {mu_s}, {mu_r}, {ced})")


_FINAL_DUMP = ("write_dump all custom final.dump id type x y z vx vy vz omegax omegay omegaz "
               'radius modify sort id format "%d %d' + " %.17g" * 10 + '"')
"""The deck line that dumps the final state at full precision."""


def _particle_arrays(positions, radii):
    """Positions (n x 3) and radii (n) as float64 arrays; refuses an empty set."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(pos) == 0:
        raise ValueError("no particles")
    return pos, np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(pos),)).copy()


def _wall_types(wall_material) -> tuple[int, int]:
    """(atom types in the data file, the walls' type): walls share the particles' type 1
    unless they have a material of their own (type 2)."""
    return (1, 1) if wall_material is None else (2, 2)


def _deck_head(skin, dt, youngs, poisson, restitution, mu_s, mu_r, ced,
               wall_material=None) -> list[str]:
    """The first lines of every deck: units and atoms, the data file, the neighbour
    list, the materials, the pair style and the time step."""
    return [_HEADER, "read_data data.txt", f"neighbor {_f(skin)} bin", "neigh_modify delay 0",
            _material_block(youngs, poisson, restitution, mu_s, mu_r, ced, wall_material),
            _PAIR, f"timestep {_f(dt)}"]


def _material_block(youngs, poisson, restitution, mu_s, mu_r, ced, wall_material=None) -> str:
    """``fix property/global`` lines for 1 type (walls share it) or 2 types (walls = type 2)."""
    _check_material(youngs, poisson, restitution, mu_s, mu_r, ced)
    if wall_material is None:
        E = [youngs]
        nu = [poisson]
        mats = {
            "coefficientRestitution": [[restitution]],
            "coefficientFriction": [[mu_s]],
            "coefficientRollingFriction": [[mu_r]],
            "cohesionEnergyDensity": [[ced]],
        }
    else:
        w = dict(wall_material)
        wE = float(w.get("youngs", youngs))
        wnu = float(w.get("poisson", poisson))
        we = float(w.get("restitution", restitution))
        wmu = float(w.get("mu_s", mu_s))
        wmur = float(w.get("mu_r", mu_r))
        unknown = set(w) - {"youngs", "poisson", "restitution", "mu_s", "mu_r"}
        if unknown:
            raise ValueError(f"unknown wall_material keys {sorted(unknown)}")
        _check_material(wE, wnu, we, wmu, wmur, 0.0, what="wall")
        E = [youngs, wE]
        nu = [poisson, wnu]
        mats = {
            "coefficientRestitution": [[restitution, we], [we, we]],
            "coefficientFriction": [[mu_s, wmu], [wmu, wmu]],
            "coefficientRollingFriction": [[mu_r, wmur], [wmur, wmur]],
            "cohesionEnergyDensity": [[ced, 0.0], [0.0, 0.0]],
        }
    lines = []
    if min(E) < 5e6:
        lines.append("soft_particles yes")
    if max(E) > 1e9:
        lines.append("hard_particles yes")
    lines.append("fix m1 all property/global youngsModulus peratomtype " + " ".join(map(_f, E)))
    lines.append("fix m2 all property/global poissonsRatio peratomtype " + " ".join(map(_f, nu)))
    for k, (name, mat) in enumerate(mats.items(), start=3):
        vals = " ".join(_f(v) for row in mat for v in row)
        lines.append(f"fix m{k} all property/global {name} peratomtypepair {len(E)} {vals}")
    return "\n".join(lines)


_HEADER = """\
atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
"""

_PAIR = "pair_style gran model hertz tangential history cohesion sjkr rolling_friction cdt\npair_coeff * *"
_WALL_MODEL = "wall/gran model hertz tangential history rolling_friction cdt primitive type {t}"


def _wall_lines(walls: Iterable[Sequence], wall_type: int) -> list[str]:
    """``fix wall/gran`` lines for simple primitives.

    Accepted entries: ``("xplane"|"yplane"|"zplane", pos)``,
    ``("xcylinder"|"ycylinder"|"zcylinder", radius[, c1, c2])`` (axis through
    (c1, c2) in the other two coordinates, default 0, 0).
    """
    out = []
    for k, w in enumerate(walls):
        if isinstance(w, str) or len(w) < 2:
            raise ValueError(f"bad wall spec {w!r}")
        kind = str(w[0]).lower()
        model = _WALL_MODEL.format(t=wall_type)
        if kind in ("xplane", "yplane", "zplane"):
            if len(w) != 2:
                raise ValueError(f"plane wall takes one position: {w!r}")
            out.append(f"fix wall{k} all {model} {kind} {_f(w[1])}")
        elif kind in ("xcylinder", "ycylinder", "zcylinder"):
            if len(w) not in (2, 4):
                raise ValueError(f"cylinder wall takes radius [, c1, c2]: {w!r}")
            r = float(w[1])
            c1, c2 = (float(w[2]), float(w[3])) if len(w) == 4 else (0.0, 0.0)
            if r <= 0:
                raise ValueError(f"cylinder radius must be > 0: {w!r}")
            out.append(f"fix wall{k} all {model} {kind} {_f(r)} {_f(c1)} {_f(c2)}")
        else:
            raise ValueError(f"unknown wall kind {kind!r} (use x/y/zplane, x/y/zcylinder)")
    return out


def _write_data(path, positions, radii, density, velocities, angular_velocities, box, ntypes):
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    rad = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,))
    rho = np.broadcast_to(np.asarray(density, dtype=np.float64), (n,))
    vel = np.zeros((n, 3)) if velocities is None else np.asarray(velocities, np.float64).reshape(n, 3)
    om = (np.zeros((n, 3)) if angular_velocities is None
          else np.asarray(angular_velocities, np.float64).reshape(n, 3))
    if np.any(rad <= 0) or np.any(rho <= 0):
        raise ValueError("radii and density must be > 0")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(om))):
        raise ValueError("non-finite positions or velocities")
    lo, hi = box[0::2], box[1::2]
    if np.any(pos < lo) or np.any(pos > hi):
        raise ValueError("some particle centres lie outside the box")
    with open(path, "w") as fh:
        fh.write("demwarp generated LIGGGHTS data file\n\n")
        fh.write(f"{n} atoms\n{ntypes} atom types\n\n")
        for a, name in zip(range(3), "xyz"):
            fh.write(f"{_f(box[2 * a])} {_f(box[2 * a + 1])} {name}lo {name}hi\n")
        fh.write("\nAtoms\n\n")
        for i in range(n):
            fh.write(f"{i + 1} 1 {_f(2.0 * rad[i])} {_f(rho[i])} "
                     f"{_f(pos[i, 0])} {_f(pos[i, 1])} {_f(pos[i, 2])}\n")
        fh.write("\nVelocities\n\n")
        for i in range(n):
            fh.write(f"{i + 1} {_f(vel[i, 0])} {_f(vel[i, 1])} {_f(vel[i, 2])} "
                     f"{_f(om[i, 0])} {_f(om[i, 1])} {_f(om[i, 2])}\n")


def _parse_box(box) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape == (2, 3):
        b = np.array([b[0, 0], b[1, 0], b[0, 1], b[1, 1], b[0, 2], b[1, 2]])
    if b.shape != (6,):
        raise ValueError("box must be (xlo, xhi, ylo, yhi, zlo, zhi) or [[xlo,ylo,zlo],[xhi,yhi,zhi]]")
    if np.any(b[1::2] <= b[0::2]):
        raise ValueError(f"empty box {b}")
    return b


# --------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------

_LOOP_RE = re.compile(
    r"Loop time of\s+([0-9.eE+-]+)\s+on\s+(\d+)\s+procs.*?for\s+(\d+)\s+steps\s+with\s+(\d+)\s+atoms")


def _run_deck(workdir: str, deck: str, timeout: float | None) -> dict:
    """Write ``deck.in`` into ``workdir``, run LIGGGHTS serially, return log info."""
    exe = executable()
    if exe is None:
        raise LiggghtsError("liggghts executable not found on PATH")
    with open(os.path.join(workdir, "deck.in"), "w") as fh:
        fh.write(deck)
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    with open(os.path.join(workdir, "stdout.txt"), "w") as out:
        try:
            proc = subprocess.run(
                [exe, "-in", "deck.in", "-log", "log.lammps", "-echo", "none"],
                cwd=workdir, stdout=out, stderr=subprocess.STDOUT, env=env,
                timeout=timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as exc:
            raise LiggghtsError(f"LIGGGHTS timed out after {timeout} s in {workdir}") from exc
    wall = time.perf_counter() - t0
    with open(os.path.join(workdir, "stdout.txt"), errors="replace") as fh:
        text = fh.read()
    err = [ln for ln in text.splitlines() if ln.startswith("ERROR")]
    if proc.returncode != 0 or err:
        tail = "\n".join(text.splitlines()[-25:])
        raise LiggghtsError(
            f"LIGGGHTS failed (exit {proc.returncode}) in {workdir}:\n{tail}")
    loops = [m.groups() for m in _LOOP_RE.finditer(text)]
    return {"stdout": text, "wall_time": wall, "loops": loops,
            "thermo": _parse_thermo(text)}


def _parse_thermo(text: str) -> dict[str, np.ndarray]:
    """Thermo table(s) from LIGGGHTS output, concatenated over runs (header must match)."""
    cols: list[str] | None = None
    rows: list[list[float]] = []
    reading = False
    for ln in text.splitlines():
        s = ln.split()
        if s and s[0] == "Step":
            cols = cols or s
            reading = s == cols
            continue
        if ln.startswith("Loop time"):
            reading = False
            continue
        if reading and cols and len(s) == len(cols):
            try:
                rows.append([float(v) for v in s])
            except ValueError:
                reading = False
    if not cols or not rows:
        return {}
    a = np.array(rows)
    return {c: a[:, k] for k, c in enumerate(cols)}


class _Workdir:
    """Temporary directory (removed afterwards) unless the caller names one.

    After a LIGGGHTS failure the temporary directory is kept, so that the
    path in the error message can be inspected (deck.in, stdout.txt).
    """

    def __init__(self, workdir):
        self.given = workdir
        self.tmp: str | None = None

    def __enter__(self) -> str:
        if self.given is not None:
            os.makedirs(self.given, exist_ok=True)
            return os.fspath(self.given)
        self.tmp = tempfile.mkdtemp(prefix="demwarp_liggghts_")
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        keep = exc_type is not None and issubclass(exc_type, LiggghtsError)
        if self.tmp is not None and not keep:
            shutil.rmtree(self.tmp, ignore_errors=True)
        return False


# --------------------------------------------------------------------------
# theory helper
# --------------------------------------------------------------------------

def hertz_pair_theory(diameter, density, youngs, poisson, velocity) -> dict:
    """Elastic Hertz head-on impact of two equal spheres (for checks only).

    Returns ``contact_duration`` t_c = 2.87 (m*^2 / (R* Y*^2 v0))^(1/5) and
    ``max_overlap`` (15 m* v0^2 / (16 Y* sqrt(R*)))^(2/5), with R* = R/2,
    m* = m/2, Y* = E / (2 (1 - nu^2)), v0 the relative approach speed.
    """
    R = 0.5 * diameter
    m = density * 4.0 / 3.0 * math.pi * R ** 3
    rs, ms = 0.5 * R, 0.5 * m
    ys = youngs / (2.0 * (1.0 - poisson ** 2))
    tc = 2.87 * (ms ** 2 / (rs * ys ** 2 * velocity)) ** 0.2
    dmax = (15.0 * ms * velocity ** 2 / (16.0 * ys * math.sqrt(rs))) ** 0.4
    return {"contact_duration": tc, "max_overlap": dmax, "mass": m,
            "effective_mass": ms, "effective_radius": rs, "effective_youngs": ys}


# --------------------------------------------------------------------------
# pair impact
# --------------------------------------------------------------------------

def _crossings(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Linear-interpolated first up-crossing and following down-crossing of y = 0."""
    pos = y > 0
    if not pos.any():
        return math.nan, math.nan
    i0 = int(np.argmax(pos))
    rest = ~pos[i0:]
    if not rest.any():
        return math.nan, math.nan
    i1 = i0 + int(np.argmax(rest))          # first sample with y <= 0 after contact

    def interp(a, b):
        return t[a] + (t[b] - t[a]) * (0.0 - y[a]) / (y[b] - y[a])

    ton = interp(i0 - 1, i0) if i0 > 0 else t[0]
    toff = interp(i1 - 1, i1)
    return ton, toff


def run_pair_impact(diameter, density, youngs, poisson, restitution, velocity, dt,
                    ced=0.0, mu_s=0.5, mu_r=0.0, n_out=1, *, t_end=None, gap=None,
                    workdir=None, timeout=600.0) -> dict:
    """Two equal spheres head-on along x in LIGGGHTS; per-step contact history.

    Sphere 1 (id 1) sits at x < 0 moving +x at velocity/2, sphere 2 at x > 0
    moving -x at velocity/2; y = z = 0, no gravity, large fixed box.  At t = 0
    the gap between the surfaces is ``gap`` (default 2 * velocity * dt, i.e.
    contact starts in the third step).  The run lasts ``t_end`` (default: the
    approach time plus 4 elastic Hertz contact times, longer with cohesion).

    Parameters
    ----------
    diameter, density, youngs, poisson, restitution : sphere material (SI)
    velocity : relative approach speed [m/s] (> 0)
    dt : time step [s]
    ced : cohesion energy density [J/m^3] (sjkr)
    mu_s, mu_r : sliding and rolling friction (irrelevant head-on, but set)
    n_out : output every ``n_out`` steps (``dump custom``, %.17g)
    workdir : keep all files there (default: a temporary directory, removed)

    Returns
    -------
    dict with arrays (one row per output step, t = step * dt, state at the end
    of that step, i.e. after the final velocity half-kick)
        ``t``, ``overlap`` (d - |x2 - x1|, negative when apart),
        ``force`` (normal force on sphere 1 along n = (x1 - x2)/|x1 - x2|,
        positive = repulsive; it is the total force on sphere 1, which here is
        the contact force alone), ``v1``, ``v2`` (x components),
        ``x1``, ``x2`` (centres, x), ``v1_vec``, ``v2_vec``, ``w1_vec``,
        ``w2_vec`` (velocities and angular velocities, (n, 3)),
    and scalars
        ``contact_duration`` (time with overlap > 0, start and end crossings
        interpolated linearly between samples), ``max_overlap`` (largest
        sampled overlap), ``rebound_restitution`` (relative separation speed
        at the last sample / initial approach speed; NaN if still in contact),
        ``contact_start``, ``contact_end``, ``loop_time``, ``wall_time``,
        ``steps``, ``dt``, ``deck``, ``hertz_elastic`` (hertz_pair_theory).
    """
    if velocity <= 0 or dt <= 0 or diameter <= 0:
        raise ValueError("velocity, dt and diameter must be > 0")
    n_out = int(n_out)
    if n_out < 1:
        raise ValueError("n_out must be >= 1")
    d = float(diameter)
    gap = 2.0 * velocity * dt if gap is None else float(gap)
    if gap <= 0:
        raise ValueError("gap must be > 0 (spheres just not touching at t = 0)")
    theo = hertz_pair_theory(d, density, youngs, poisson, velocity)
    if t_end is None:
        t_end = gap / velocity + 4.0 * theo["contact_duration"] * (2.0 if ced > 0 else 1.0)
    steps = int(math.ceil(t_end / dt))
    L = 5.0 * d
    box = np.array([-L, L, -L, L, -L, L])
    x0 = 0.5 * (d + gap)
    pos = np.array([[-x0, 0.0, 0.0], [x0, 0.0, 0.0]])
    vel = np.array([[0.5 * velocity, 0.0, 0.0], [-0.5 * velocity, 0.0, 0.0]])
    skin = max(0.1 * d, 2.0 * gap)
    deck = "\n".join([
        *_deck_head(skin, dt, youngs, poisson, restitution, mu_s, mu_r, ced),
        "fix integr all nve/sphere",
        f"dump hist all custom {n_out} history.dump id x y z vx vy vz fx fy fz omegax omegay omegaz",
        'dump_modify hist sort id format "%d' + ' %.17g' * 12 + '"',
        "thermo_style custom step atoms ke",
        f"thermo {max(steps // 10, 1)}",
        "thermo_modify norm no",
        f"run {steps}",
        "",
    ])
    with _Workdir(workdir) as wd:
        _write_data(os.path.join(wd, "data.txt"), pos, 0.5 * d, density, vel, None, box, 1)
        info = _run_deck(wd, deck, timeout)
        steps_out, frames = _read_dump_frames(os.path.join(wd, "history.dump"), 2, 13)
    t = steps_out * float(dt)
    x1v, x2v = frames[:, 0, 1:4], frames[:, 1, 1:4]
    v1v, v2v = frames[:, 0, 4:7], frames[:, 1, 4:7]
    f1 = frames[:, 0, 7:10]
    sep = x1v - x2v
    dist = np.linalg.norm(sep, axis=1)
    nvec = sep / dist[:, None]
    overlap = d - dist
    force = np.einsum("ij,ij->i", f1, nvec)
    ton, toff = _crossings(t, overlap)
    if overlap[-1] < 0:
        nlast = (x1v[-1] - x2v[-1]) / np.linalg.norm(x1v[-1] - x2v[-1])
        e_reb = float(np.dot(v1v[-1] - v2v[-1], nlast) / velocity)
    else:
        e_reb = math.nan
    loop = info["loops"][-1] if info["loops"] else (math.nan, 1, steps, 2)
    return {
        "t": t, "overlap": overlap, "force": force,
        "v1": v1v[:, 0].copy(), "v2": v2v[:, 0].copy(),
        "x1": x1v[:, 0].copy(), "x2": x2v[:, 0].copy(),
        "v1_vec": v1v, "v2_vec": v2v,
        "w1_vec": frames[:, 0, 10:13], "w2_vec": frames[:, 1, 10:13],
        "contact_duration": float(toff - ton),
        "contact_start": float(ton), "contact_end": float(toff),
        "max_overlap": float(np.max(overlap)),
        "rebound_restitution": e_reb,
        "loop_time": float(loop[0]), "wall_time": info["wall_time"],
        "steps": steps, "dt": float(dt), "deck": deck,
        "hertz_elastic": theo,
    }


# --------------------------------------------------------------------------
# run from a given state
# --------------------------------------------------------------------------

def run_from_state(positions, radii, density, velocities=None, *, youngs, poisson,
                   restitution, mu_s, mu_r, ced, dt, steps, box, walls, gravity=True,
                   skin, thermo_every=1000, dump_final=True, angular_velocities=None,
                   wall_material=None, workdir=None, timeout=None) -> dict:
    """Run LIGGGHTS from exactly the given particle state.

    The state is written to a ``read_data`` file (atom_style granular:
    ``id type diameter density x y z``, a ``Velocities`` section
    ``id vx vy vz wx wy wz``), all floats with 17 significant digits, so
    that demwarp can start from bit-identical inputs.  Atom ids are
    1..N in input order; outputs are returned in the same order.

    Parameters
    ----------
    positions : (N, 3) centres [m]
    radii : (N,) or scalar radii [m]
    density : (N,) or scalar [kg/m^3]; LIGGGHTS uses m = rho 4/3 pi r^3
    velocities, angular_velocities : (N, 3) or None (zero)
    youngs, poisson, restitution, mu_s, mu_r, ced : particle material; walls
        are ``type 1`` and so share it, unless ``wall_material`` (dict with
        any of youngs, poisson, restitution, mu_s, mu_r) makes walls type 2
        (the particle-wall pair then uses those e, mu_s, mu_r; E and nu of
        the wall enter Y*).  There is never wall cohesion.
    dt, steps : time step [s] and number of steps
    box : (xlo, xhi, ylo, yhi, zlo, zhi), fixed (``boundary f f f``);
        particles that leave it are lost (``thermo_modify lost ignore``) and
        come back as NaN rows.
    walls : list of primitives: ``("zplane", z0)``, ``("xplane", x0)``,
        ``("yplane", y0)``, ``("zcylinder", R)`` (axis x = y = 0) or
        ``("zcylinder", R, cx, cy)``; x/ycylinder likewise.  LIGGGHTS
        primitives are two-sided and infinite.
    gravity : add ``fix gravi all gravity 9.81 vector 0 0 -1``
    skin : neighbour skin [m] (``neighbor skin bin``, ``neigh_modify delay 0``)
    thermo_every : thermo output interval (step atoms ke cpu)
    dump_final : write and return the final state
    workdir : keep the files there (default: temporary directory, removed)

    Returns
    -------
    dict: ``positions``, ``radii``, ``velocities``, ``angular_velocities``
    (final, ordered by atom id; only if dump_final), ``loop_time`` [s]
    (LIGGGHTS' own "Loop time" of the run), ``steps``, ``atoms`` (number at
    the end of the run), ``n_lost``, ``throughput`` (atoms * steps /
    loop_time, particle-steps per second), ``wall_time`` (whole process),
    ``thermo`` (dict of arrays), ``deck`` (input script text).
    """
    pos, rad = _particle_arrays(positions, radii)
    n = len(pos)
    b = _parse_box(box)
    steps = int(steps)
    if steps < 0 or dt <= 0 or skin <= 0:
        raise ValueError("steps >= 0, dt > 0 and skin > 0 are required")
    ntypes, wall_type = _wall_types(wall_material)
    lines = [
        *_deck_head(skin, dt, youngs, poisson, restitution, mu_s, mu_r, ced, wall_material),
        *_wall_lines(walls, wall_type),
        "fix integr all nve/sphere",
    ]
    if gravity:
        lines.append("fix gravi all gravity 9.81 vector 0 0 -1")
    lines += [
        "thermo_style custom step atoms ke cpu",
        f"thermo {max(int(thermo_every), 1)}",
        "thermo_modify lost ignore norm no",
        f"run {steps}",
    ]
    if dump_final:
        lines.append(_FINAL_DUMP)
    lines.append("")
    deck = "\n".join(lines)
    out: dict[str, Any] = {"deck": deck, "steps": steps}
    with _Workdir(workdir) as wd:
        _write_data(os.path.join(wd, "data.txt"), pos, rad, density, velocities,
                    angular_velocities, b, ntypes)
        info = _run_deck(wd, deck, timeout)
        if dump_final:
            out.update(_read_final_dump(os.path.join(wd, "final.dump"), n))
    if not info["loops"]:
        raise LiggghtsError("no 'Loop time' line in LIGGGHTS output")
    lt, nprocs, lsteps, latoms = info["loops"][-1]
    lt, lsteps, latoms = float(lt), int(lsteps), int(latoms)
    out.update({
        "loop_time": lt, "steps": lsteps, "atoms": latoms, "n_lost": n - latoms,
        "procs": int(nprocs),
        "throughput": (latoms * lsteps / lt) if lt > 0 else math.nan,
        "wall_time": info["wall_time"], "thermo": info["thermo"],
    })
    return out


def _read_dump_frames(path: str, natoms: int, ncols: int):
    """All frames of a sorted ``dump custom`` file: (timesteps, array (F, natoms, ncols))."""
    steps, frames = [], []
    with open(path) as fh:
        lines = fh.read().splitlines()
    k = 0
    while k < len(lines):
        if lines[k].startswith("ITEM: TIMESTEP"):
            steps.append(int(lines[k + 1]))
            k += 2
        elif lines[k].startswith("ITEM: ATOMS"):
            block = lines[k + 1:k + 1 + natoms]
            frames.append(np.array([ln.split() for ln in block], dtype=np.float64))
            k += 1 + natoms
        else:
            k += 1
    if not frames or any(f.shape != (natoms, ncols) for f in frames):
        raise LiggghtsError(f"unexpected dump layout in {path}")
    return np.array(steps, dtype=np.int64), np.array(frames)


def _read_final_dump(path: str, n: int) -> dict:
    with open(path) as fh:
        lines = fh.read().splitlines()
    try:
        k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    except StopIteration as exc:
        raise LiggghtsError(f"malformed dump {path}") from exc
    rows = [ln.split() for ln in lines[k + 1:] if ln.strip()]
    data = np.array(rows, dtype=np.float64).reshape(-1, 12)
    ids = data[:, 0].astype(np.int64)
    full = np.full((n, 12), np.nan)
    full[ids - 1] = data
    return {
        "positions": full[:, 2:5], "velocities": full[:, 5:8],
        "angular_velocities": full[:, 8:11], "radii": full[:, 11],
        "ids": np.arange(1, n + 1),
    }


# --------------------------------------------------------------------------
# initial states
# --------------------------------------------------------------------------

def loose_packing_in_cylinder(n, cyl_radius, d_min, d_max, *, z0=0.0, spacing=None,
                              jitter=0.15, seed=0, wall_gap=None):
    """A loose, jittered simple-cubic lattice of ``n`` spheres inside a z-cylinder.

    Diameters are uniform in [d_min, d_max].  Lattice spacing ``spacing``
    (default 1.2 d_max); each centre is displaced by a uniform random offset
    of up to ``jitter * (spacing - d_max)`` per coordinate (jitter < 0.5), so that no two
    spheres touch and no sphere touches the cylinder (axis x = y = 0) or
    the floor plane at ``z0``.  Layers are filled from the bottom.

    Returns ``positions`` (n, 3) and ``radii`` (n,), float64.
    """
    rng = np.random.default_rng(seed)
    s = 1.2 * d_max if spacing is None else float(spacing)
    if s <= d_max:
        raise ValueError("spacing must exceed d_max")
    if not (0.0 <= jitter < 0.5):
        raise ValueError("jitter must be in [0, 0.5)")
    amp = jitter * (s - d_max)  # max |offset| per coordinate; 2 amp < s - d_max
    gap = 0.5 * (s - d_max) if wall_gap is None else float(wall_gap)
    rmax_centre = cyl_radius - 0.5 * d_max - gap - math.sqrt(2.0) * amp
    if rmax_centre <= 0:
        raise ValueError("cylinder too small for the particles")
    m = int(math.floor(rmax_centre / s))
    g = np.arange(-m, m + 1) * s
    gx, gy = np.meshgrid(g, g, indexing="ij")
    keep = gx ** 2 + gy ** 2 <= rmax_centre ** 2
    layer = np.column_stack([gx[keep], gy[keep]])
    per = len(layer)
    nlay = int(math.ceil(n / per))
    zc = z0 + 0.5 * d_max + gap + amp + np.arange(nlay) * s
    pts = np.column_stack([np.tile(layer, (nlay, 1)), np.repeat(zc, per)])[:n]
    pts = pts + rng.uniform(-amp, amp, size=pts.shape)
    radii = 0.5 * rng.uniform(d_min, d_max, size=n)
    return pts, radii


# --------------------------------------------------------------------------
# analysis (code independent)
# --------------------------------------------------------------------------

def _clean(positions, radii):
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    rad = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(pos),))
    ok = np.all(np.isfinite(pos), axis=1) & np.isfinite(rad) & (rad > 0)
    return pos[ok], np.ascontiguousarray(rad[ok])


def _volume_below(z: np.ndarray, zc: np.ndarray, r: np.ndarray, chunk: int = 4_000_000) -> np.ndarray:
    """Total sphere volume below each height z (spheres at heights zc, radii r)."""
    out = np.zeros(len(z))
    nb = max(1, chunk // max(len(z), 1))
    for s in range(0, len(zc), nb):
        u = np.clip(z[:, None] - zc[None, s:s + nb], -r[None, s:s + nb], r[None, s:s + nb])
        rr = r[None, s:s + nb]
        # integral of pi (r^2 - u^2) du from -r to u
        out += np.sum(math.pi * (rr ** 2 * u - u ** 3 / 3.0 + 2.0 / 3.0 * rr ** 3), axis=1)
    return out


def area_profile(positions, radii, *, window=None, dz=None):
    """Horizontal solid-area profile A(z), smoothed over a window.

    A(z) = (V(z + w/2) - V(z - w/2)) / w, V(z) the exact total sphere volume
    below height z, w = ``window`` (default the mean particle diameter).  For
    a container of cross-section S, A(z)/S is the slice solid fraction.
    Returns ``(z, A)`` on a grid of spacing ``dz`` (default w / 40).
    """
    pos, rad = _clean(positions, radii)
    if len(pos) == 0:
        raise ValueError("no particles")
    w = 2.0 * float(np.mean(rad)) if window is None else float(window)
    h = w / 40.0 if dz is None else float(dz)
    zc = pos[:, 2]
    lo = float(np.min(zc - rad)) - w
    hi = float(np.max(zc + rad)) + w
    z = np.arange(lo, hi + h, h)
    A = (_volume_below(z + 0.5 * w, zc, rad) - _volume_below(z - 0.5 * w, zc, rad)) / w
    return z, A


def bed_height(positions, radii, *, method="profile", window=None, top_fraction=0.05):
    """Height of the top surface of a bed of spheres (same definition for any code).

    ``method="profile"`` (default): the height at which the horizontal
    solid-area profile A(z) (see :func:`area_profile`, smoothed over one mean
    diameter) drops to half of its bulk value, searching downward from the
    top.  The bulk value is the median of A(z) between one window above the
    bottom of the bed and one window below a first estimate of the surface
    (made with the 90th percentile of A).  It is the mean surface height: a
    few loose particles on top carry almost no area and do not move it, and
    it does not need the container cross-section.  For N complete layers of
    a simple-cubic lattice of spacing a resting on z = 0 it gives N a.

    ``method="top"``: mean of (z + r) over the highest ``top_fraction`` of
    particles (sensitive to loose particles; reported for comparison).

    Particles with non-finite coordinates (lost) are ignored.  Heights are
    absolute (z coordinate), not measured from the floor.
    """
    pos, rad = _clean(positions, radii)
    if len(pos) == 0:
        raise ValueError("no particles")
    if method == "top":
        top = pos[:, 2] + rad
        k = max(1, int(round(top_fraction * len(top))))
        return float(np.mean(np.sort(top)[-k:]))
    if method != "profile":
        raise ValueError(f"unknown method {method!r}")
    w = 2.0 * float(np.mean(rad)) if window is None else float(window)
    z, A = area_profile(pos, rad, window=w)

    def top_crossing(level):
        above = np.nonzero(A >= level)[0]
        if len(above) == 0:
            return float(z[-1])
        i = int(above[-1])
        if i + 1 >= len(z):
            return float(z[i])
        return float(z[i] + (z[i + 1] - z[i]) * (A[i] - level) / (A[i] - A[i + 1]))

    h0 = top_crossing(0.5 * float(np.quantile(A, 0.9)))
    bottom = float(np.min(pos[:, 2] - rad))
    sel = (z >= bottom + w) & (z <= h0 - w)
    bulk = float(np.median(A[sel])) if np.count_nonzero(sel) >= 5 else float(np.quantile(A, 0.9))
    return top_crossing(0.5 * bulk)


def coordination_number(positions, radii, *, per_particle=False, tol=0.0):
    """Mean number of particle-particle contacts per particle, Z = 2 Nc / N.

    A contact is a pair with overlap Ri + Rj - |xi - xj| > ``tol`` (default
    0: any overlap).  Wall contacts are not counted.  Lost (non-finite)
    particles are ignored.  With ``per_particle=True`` returns the (N,)
    array of contact counts instead (of the finite particles, in order).
    Uses ``scipy.spatial.cKDTree``.
    """
    from scipy.spatial import cKDTree

    pos, rad = _clean(positions, radii)
    n = len(pos)
    if n == 0:
        return np.zeros(0, dtype=np.int64) if per_particle else math.nan
    tree = cKDTree(pos)
    pairs = tree.query_pairs(r=2.0 * float(np.max(rad)), output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        dist = np.linalg.norm(pos[i] - pos[j], axis=1)
        c = (rad[i] + rad[j] - dist) > tol
        i, j = i[c], j[c]
    else:
        i = j = np.zeros(0, dtype=np.int64)
    if per_particle:
        return np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
    return 2.0 * len(i) / n


# --------------------------------------------------------------------------
# mesh walls (STL) and twin procedures
# --------------------------------------------------------------------------
#
# LIGGGHTS has no finite primitive cylinder or disc with a hole, so the twins'
# finite walls are written as triangle meshes.  Curved surfaces are polygons
# whose *facet planes* are tangent to the analytic surface (apothem = radius):
# a sphere touching the analytic surface never overlaps a facet more than it
# overlaps the surface; at the vertices the polygon lies outside the circle by
# radius (1/cos(pi/n) - 1) (3 um for r = 20 mm, n = 180).

def cylinder_mesh(radius, z0, z1, *, n_facets=180, max_dz=None, center=(0.0, 0.0)):
    """Triangles (M, 3, 3) of the lateral surface of a z-cylinder from z0 to z1.

    ``n_facets`` planar facets around (apothem ``radius``), cut into rows no
    taller than ``max_dz`` (default 2 facet widths) to keep triangles compact.
    """
    return cone_mesh(radius, radius, z0, z1, n_facets=n_facets, max_dz=max_dz, center=center)


def cone_mesh(radius, top_radius, z0, z1, *, n_facets=180, max_dz=None, center=(0.0, 0.0)):
    """Triangles (M, 3, 3) of the lateral surface of a z-axis cone frustum: radius
    ``radius`` at z0, ``top_radius`` at z1 (:meth:`demwarp.model.Wall.cone`'s shell; a
    funnel or hopper).  Equal radii give :func:`cylinder_mesh`.

    ``n_facets`` planar trapezoid strips around, each tangent to the analytic cone along
    its middle generator (apothem = the cone's radius at every height), cut into rows no
    taller than ``max_dz`` (default 2 facet widths at the wider end).
    """
    r0, r1, z0, z1 = float(radius), float(top_radius), float(z0), float(z1)
    if not (r0 > 0 and r1 > 0 and z1 > z0 and n_facets >= 3):
        raise ValueError("need radius > 0, top_radius > 0, z1 > z0, n_facets >= 3")
    n = int(n_facets)
    cos = math.cos(math.pi / n)
    width = 2.0 * (max(r0, r1) / cos) * math.sin(math.pi / n)
    dz = 2.0 * width if max_dz is None else float(max_dz)
    nz = max(1, int(math.ceil((z1 - z0) / dz - 1e-9)))
    th = 2.0 * math.pi * np.arange(n + 1) / n
    zs = np.linspace(z0, z1, nz + 1)
    rv = (r0 + (r1 - r0) * (zs - z0) / (z1 - z0)) / cos if r1 != r0 else np.full(nz + 1, r0 / cos)
    tris = []
    for k in range(nz):
        px0, py0 = center[0] + rv[k] * np.cos(th), center[1] + rv[k] * np.sin(th)
        px1, py1 = center[0] + rv[k + 1] * np.cos(th), center[1] + rv[k + 1] * np.sin(th)
        for i in range(n):
            a = (px0[i], py0[i], zs[k])
            b = (px0[i + 1], py0[i + 1], zs[k])
            c = (px1[i + 1], py1[i + 1], zs[k + 1])
            d = (px1[i], py1[i], zs[k + 1])
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.array(tris, dtype=np.float64)


def disc_mesh(radius, hole=0.0, *, z=0.0, n_facets=180, center=(0.0, 0.0), ratio=4.0):
    """Triangles (M, 3, 3) of a flat horizontal disc (annulus if ``hole`` > 0) at ``z``.

    The outer rim and the hole rim are ``n_facets``-gons with apothem ``radius``
    and ``hole`` respectively.  Without a hole the centre is a fan; the area
    between the rims is cut into rings whose radii grow by at most ``ratio``
    (4: no triangle angle below about 2 degrees for n_facets = 180).
    """
    radius, hole = float(radius), float(hole)
    if not (radius > 0 and 0 <= hole < radius and n_facets >= 3):
        raise ValueError("need radius > 0, 0 <= hole < radius, n_facets >= 3")
    n = int(n_facets)
    sec = 1.0 / math.cos(math.pi / n)
    th = 2.0 * math.pi * np.arange(n + 1) / n
    ring = lambda r: np.column_stack([center[0] + r * sec * np.cos(th),
                                      center[1] + r * sec * np.sin(th),
                                      np.full(n + 1, float(z))])
    # ring radii: from the hole (or a small inner fan) to the rim
    r_in = hole if hole > 0 else radius / 64.0
    k = max(1, int(math.ceil(math.log(radius / r_in, float(ratio)) - 1e-9)))
    radii = r_in * (radius / r_in) ** (np.arange(k + 1) / k)
    tris = []
    if hole == 0.0:
        c = (center[0], center[1], float(z))
        p = ring(radii[0])
        for i in range(n):
            tris.append((c, tuple(p[i]), tuple(p[i + 1])))
    for j in range(k):
        p, q = ring(radii[j]), ring(radii[j + 1])
        for i in range(n):
            tris.append((tuple(p[i]), tuple(q[i]), tuple(q[i + 1])))
            tris.append((tuple(p[i]), tuple(q[i + 1]), tuple(p[i + 1])))
    return np.array(tris, dtype=np.float64)


def rectangle_mesh(width, height, *, z=0.0, center=(0.0, 0.0), max_side=None):
    """Triangles (M, 3, 3) of a flat horizontal rectangle at ``z``: ``width`` along x,
    ``height`` along y, centred on ``center`` (a gate or a plate,
    :meth:`demwarp.model.Wall.rectangle` with normal z and tangent x), cut into a grid
    of cells no longer than ``max_side`` (default: 1/6 of the longer side), two
    triangles each."""
    width, height = float(width), float(height)
    if not (width > 0 and height > 0):
        raise ValueError("need width > 0 and height > 0")
    side = max(width, height) / 6.0 if max_side is None else float(max_side)
    nx = max(1, int(math.ceil(width / side - 1e-9)))
    ny = max(1, int(math.ceil(height / side - 1e-9)))
    xs = center[0] + np.linspace(-0.5 * width, 0.5 * width, nx + 1)
    ys = center[1] + np.linspace(-0.5 * height, 0.5 * height, ny + 1)
    z = float(z)
    tris = []
    for i in range(nx):
        for j in range(ny):
            a, b = (xs[i], ys[j], z), (xs[i + 1], ys[j], z)
            c, d = (xs[i + 1], ys[j + 1], z), (xs[i], ys[j + 1], z)
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.array(tris, dtype=np.float64)


def write_stl(path, triangles, name="mesh"):
    """Write triangles (M, 3, 3) as an ASCII STL file (17 significant digits)."""
    t = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ln = np.linalg.norm(nrm, axis=1)
    if np.any(ln <= 0):
        raise ValueError("degenerate triangle in mesh")
    nrm /= ln[:, None]
    with open(path, "w") as fh:
        fh.write(f"solid {name}\n")
        for tri, nv in zip(t, nrm):
            fh.write(f" facet normal {nv[0]:.17g} {nv[1]:.17g} {nv[2]:.17g}\n  outer loop\n")
            for v in tri:
                fh.write(f"   vertex {v[0]:.17g} {v[1]:.17g} {v[2]:.17g}\n")
            fh.write("  endloop\n endfacet\n")
        fh.write(f"endsolid {name}\n")


_MESH_WALL = "fix meshwalls all wall/gran model hertz tangential history rolling_friction cdt mesh n_meshes {n} meshes {names}"


def run_mesh_from_state(positions, radii, density, velocities=None, *, youngs, poisson,
                        restitution, mu_s, mu_r, ced, dt, box, skin, meshes, body,
                        walls=(), gravity=True, angular_velocities=None,
                        curvature=None, wall_material=None, dump_final=True, workdir=None,
                        timeout=None) -> dict:
    """Run a custom LIGGGHTS deck with STL mesh walls from an exact particle state.

    As :func:`run_from_state` (same data file, material block, pair style,
    integrator and gravity; walls share the particle material, type 1, unless
    ``wall_material`` gives them their own, type 2, as there; no wall cohesion),
    plus ``meshes``: a sequence of ``(name, triangles)`` written to
    ``name.stl`` and loaded as ``fix name all mesh/surface file name.stl type
    1`` (or 2; ``curvature`` in degrees if given), all in one
    ``fix meshwalls ... wall/gran ... mesh`` (hertz, tangential history,
    rolling_friction cdt).  ``walls`` adds primitive walls (see run_from_state).
    ``body`` is the rest of the deck (text): computes, thermo, ``fix
    move/mesh``, runs, loops; it must contain at least one ``run``.  The
    final state is dumped after it (%.17g).

    Returns ``positions``, ``radii``, ``velocities``, ``angular_velocities``
    (NaN rows for lost particles), ``loops`` (all "Loop time" lines: time,
    procs, steps, atoms), ``loop_time`` (sum), ``steps`` (sum), ``atoms`` (at
    the end), ``n_lost``, ``wall_time``, ``thermo``, ``stdout``, ``deck``.
    """
    pos, rad = _particle_arrays(positions, radii)
    n = len(pos)
    b = _parse_box(box)
    if dt <= 0 or skin <= 0:
        raise ValueError("dt > 0 and skin > 0 are required")
    meshes = [(str(nm), np.asarray(tr, dtype=np.float64)) for nm, tr in meshes]
    if not meshes:
        raise ValueError("no meshes (use run_from_state for primitive walls only)")
    for nm, _ in meshes:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", nm):
            raise ValueError(f"bad mesh name {nm!r}")
    curv = "" if curvature is None else f" curvature {_f(curvature)}"
    ntypes, wall_type = _wall_types(wall_material)
    lines = [
        *_deck_head(skin, dt, youngs, poisson, restitution, mu_s, mu_r, ced, wall_material),
        *[f"fix {nm} all mesh/surface file {nm}.stl type {wall_type}{curv}"
          for nm, _ in meshes],
        _MESH_WALL.format(n=len(meshes), names=" ".join(nm for nm, _ in meshes)),
        *_wall_lines(walls, wall_type),
        "fix integr all nve/sphere",
    ]
    if gravity:
        lines.append("fix gravi all gravity 9.81 vector 0 0 -1")
    lines.append(str(body).rstrip("\n"))
    if dump_final:
        lines.append(_FINAL_DUMP)
    lines.append("")
    deck = "\n".join(lines)
    out: dict[str, Any] = {"deck": deck}
    with _Workdir(workdir) as wd:
        for nm, tr in meshes:
            write_stl(os.path.join(wd, f"{nm}.stl"), tr, nm)
        _write_data(os.path.join(wd, "data.txt"), pos, rad, density, velocities,
                    angular_velocities, b, ntypes)
        info = _run_deck(wd, deck, timeout)
        if dump_final:
            out.update(_read_final_dump(os.path.join(wd, "final.dump"), n))
    if not info["loops"]:
        raise LiggghtsError("no 'Loop time' line in LIGGGHTS output")
    loops = [(float(a), int(p), int(s), int(m)) for a, p, s, m in info["loops"]]
    lt = sum(x[0] for x in loops)
    steps = sum(x[2] for x in loops)
    atoms = loops[-1][3]
    out.update({
        "loops": loops, "loop_time": lt, "steps": steps, "atoms": atoms,
        "n_lost": n - atoms, "wall_time": info["wall_time"], "thermo": info["thermo"],
        "stdout": info["stdout"],
        "throughput": (sum(x[2] * x[3] for x in loops) / lt) if lt > 0 else math.nan,
    })
    return out


def _markers(text: str, key: str) -> list[list[float]]:
    """Numbers printed by ``print "KEY a b ..."`` lines of a deck."""
    out = []
    for ln in text.splitlines():
        s = ln.split()
        if s and s[0] == key:
            out.append([float(v) for v in s[1:]])
    return out


def _settle_loop(chunk: int, nmax: int, rest_energy: float, check_first: bool = False) -> str:
    """Deck lines: run ``chunk`` steps at a time, at most ``nmax`` times, until the
    kinetic energy per particle ``v_kepp`` is below ``rest_energy``; then print
    ``RESTSTOP step kepp``.  ``check_first``: test before each chunk (the state the
    previous run ended in counts), as :func:`twins.common.settle_until_rest` does."""
    test = f'if "${{kepp}} < {_f(rest_energy)}" then "jump SELF rested"'
    run = f"run {int(chunk)}"
    return "\n".join([f"variable b loop {int(nmax)}", "label settleloop",
                      *((test, run) if check_first else (run, test)),
                      "next b", "jump SELF settleloop", "label rested",
                      'print "RESTSTOP ${stepnow} ${kepp}"', ""])


def _rest_result(res: dict, rest_energy: float) -> dict:
    """``res`` with ``steps_rest``, ``ke_per_particle`` and ``rested`` read from the
    deck's RESTSTOP marker (:func:`_settle_loop`)."""
    rest = _markers(res["stdout"], "RESTSTOP")
    if not rest:
        raise LiggghtsError("the deck did not print its RESTSTOP marker")
    s_rest, kepp = rest[-1]
    res.update({"steps_rest": int(s_rest), "ke_per_particle": float(kepp),
                "rested": bool(kepp < rest_energy)})
    return res


def heap_lift_from_state(positions, radii, density, velocities=None, angular_velocities=None,
                         *, youngs, poisson, restitution, mu_s, mu_r, ced, dt, skin,
                         tube_radius, tube_length, support_radius, lift_speed, clearance,
                         rest_energy, check_steps, max_steps, box, n_facets=180,
                         mesh_dz=None, workdir=None, timeout=None) -> dict:
    """GranuHeap from a filled tube: lift the tube, let the heap settle, in LIGGGHTS.

    Geometry: the support is a flat mesh disc of ``support_radius`` at z = 0
    (:func:`disc_mesh`), the tube a mesh cylinder of ``tube_radius`` from z = 0
    to ``tube_length`` (:func:`cylinder_mesh`), lifted with ``fix move/mesh
    linear/variable`` at ``lift_speed`` [m/s] from step 0.  Particles that
    leave ``box`` (xlo, xhi, ylo, yhi, zlo, zhi; run-off falls below zlo) are
    lost (the sink).  The box must contain the tube at its highest.

    Procedure (the twin's, checked every ``check_steps`` steps): lift until
    the tube's bottom edge is above the highest sphere over the support by
    more than ``clearance`` (sphere over the support: sqrt(x^2 + y^2) - r <
    support_radius and z + r > 0; top = max z + r), then stop the tube and
    run until the kinetic energy per particle (translation + rotation) is
    below ``rest_energy`` [J].  Each phase is capped at ``max_steps``; the
    caller compares the total with its own time limit.

    Returns :func:`run_mesh_from_state`'s dict plus ``cleared`` (bool),
    ``steps_cleared`` (step at which the tube stopped), ``rested`` (bool),
    ``steps_rest`` (step of the rest check that passed, else the last),
    ``ke_per_particle`` at the end, ``lift_height`` (tube travel, m).
    """
    chunk = int(check_steps)
    nmax = max(1, int(math.ceil(int(max_steps) / chunk)))
    meshes = [
        ("support", disc_mesh(support_radius, n_facets=n_facets)),
        ("tube", cylinder_mesh(tube_radius, 0.0, tube_length, n_facets=n_facets,
                               max_dz=mesh_dz)),
    ]
    v, clr = float(lift_speed), float(clearance)
    body = f"""\
compute erot all erotate/sphere
compute rad all property/atom radius
variable ontop atom (sqrt(x*x+y*y)-c_rad<{_f(support_radius)})*(z+c_rad>0)*(z+c_rad)
compute top all reduce max v_ontop
variable kepp equal (ke+c_erot)/atoms
variable zero equal 0.0
variable vlift equal {_f(v)}
variable tz equal {_f(v)}*step*{_f(dt)}
variable clr equal v_tz>(c_top+{_f(clr)})
variable stepnow equal step
fix lift all move/mesh mesh tube linear/variable v_zero v_zero v_vlift
thermo_style custom step atoms ke c_erot v_kepp c_top v_tz cpu
thermo {chunk}
thermo_modify lost ignore norm no format float %.10g
variable a loop {nmax}
label liftloop
run {chunk}
if "${{clr}} > 0" then "jump SELF lifted"
next a
jump SELF liftloop
label lifted
print "LIFTSTOP ${{stepnow}} ${{clr}} ${{tz}}"
variable vlift equal 0.0
{_settle_loop(chunk, nmax, rest_energy)}"""
    res = run_mesh_from_state(positions, radii, density, velocities, youngs=youngs,
                              poisson=poisson, restitution=restitution, mu_s=mu_s, mu_r=mu_r,
                              ced=ced, dt=dt, box=box, skin=skin, meshes=meshes, body=body,
                              angular_velocities=angular_velocities, workdir=workdir,
                              timeout=timeout)
    lift = _markers(res["stdout"], "LIFTSTOP")
    if not lift:
        raise LiggghtsError("heap deck did not print its LIFTSTOP marker")
    s_clear, cleared, tz = lift[-1]
    res.update({"cleared": bool(cleared > 0), "steps_cleared": int(s_clear),
                "lift_height": float(tz)})
    return _rest_result(res, rest_energy)


def orifice_discharge_from_state(positions, radii, density, velocities=None,
                                 angular_velocities=None, *, youngs, poisson, restitution,
                                 mu_s, mu_r, ced, dt, skin, tube_radius, tube_length,
                                 plate_radius, orifice_diameter, plate_thickness=0.0,
                                 bore_gap=0.0, sample_steps, record_steps, box,
                                 n_facets=180, mesh_dz=None, workdir=None,
                                 timeout=None) -> dict:
    """GranuFlow discharge from a filled tube through an open orifice, in LIGGGHTS.

    Geometry: the orifice plate is a flat mesh annulus at z = 0 (outer radius
    ``plate_radius``, hole ``orifice_diameter``), the tube a mesh cylinder of
    ``tube_radius`` from z = 0 to ``tube_length``; with ``plate_thickness`` >
    0 the orifice's bore is a mesh cylinder of the hole's radius from z =
    -plate_thickness to -bore_gap (the twin's geometry).  The hole is open from
    step 0 ("instant" opening).  Particles that leave ``box`` are lost (the
    sink, below the plate).

    The mass left in the box (``mass(all)``) and the atom count are written
    every ``sample_steps`` for ``record_steps`` steps.  Returns
    :func:`run_mesh_from_state`'s dict plus ``time_s`` (samples, from 0),
    ``discharged_kg`` (initial mass minus mass left), ``atoms_t``.
    """
    hole = 0.5 * float(orifice_diameter)
    meshes = [("plate", disc_mesh(plate_radius, hole, n_facets=n_facets)),
              ("tube", cylinder_mesh(tube_radius, 0.0, tube_length, n_facets=n_facets,
                                     max_dz=mesh_dz))]
    if plate_thickness > 0:
        meshes.append(("bore", cylinder_mesh(hole, -float(plate_thickness), -float(bore_gap),
                                             n_facets=n_facets)))
    body = f"""\
variable mtot equal mass(all)
thermo_style custom step atoms v_mtot cpu
thermo {int(sample_steps)}
thermo_modify lost ignore norm no format float %.15g
run {int(record_steps)}
"""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    rad = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(pos),))
    rho = np.broadcast_to(np.asarray(density, dtype=np.float64), (len(pos),))
    m0 = float(np.sum(rho * 4.0 / 3.0 * math.pi * rad ** 3))
    res = run_mesh_from_state(pos, rad, density, velocities, youngs=youngs, poisson=poisson,
                              restitution=restitution, mu_s=mu_s, mu_r=mu_r, ced=ced, dt=dt,
                              box=box, skin=skin, meshes=meshes, body=body,
                              angular_velocities=angular_velocities, workdir=workdir,
                              timeout=timeout)
    th = res["thermo"]
    key = "v_mtot" if "v_mtot" in th else "mtot"  # LIGGGHTS 3.8 drops the v_ prefix
    if key not in th or "Step" not in th:
        raise LiggghtsError("no mass record in the LIGGGHTS thermo output")
    res.update({"time_s": th["Step"] * float(dt), "discharged_kg": m0 - th[key],
                "atoms_t": th["Atoms"].astype(int), "fill_mass_kg": m0})
    return res


def funnel_discharge_from_state(positions, radii, density, velocities=None,
                                angular_velocities=None, *, youngs, poisson, restitution,
                                mu_s, mu_r, ced, wall_material=None, dt, skin,
                                outlet_radius, top_radius, cone_height, outlet_height,
                                collar_length, tray_radius, gate_z, gate_width, gate_speed,
                                gate_steps, discharge_steps, rest_energy, check_steps,
                                max_rest_steps, box, n_facets=180, mesh_dz=None,
                                workdir=None, timeout=None) -> dict:
    """ISO 4324 funnel heap from a filled, gated funnel, in LIGGGHTS (the funnel twin's
    procedure from the moment its gate starts to slide, :mod:`twins.funnel`).

    Geometry (all meshes, of ``wall_material`` if given, else the particles'): the tray
    a flat disc of ``tray_radius`` at z = 0 (:func:`disc_mesh`); the funnel a cone
    frustum of ``outlet_radius`` at ``outlet_height`` widening to ``top_radius``
    ``cone_height`` above it (:func:`cone_mesh`); the collar a cylinder of
    ``top_radius`` and ``collar_length`` on top of it (:func:`cylinder_mesh`); the gate
    a square of side ``gate_width`` centred on the axis at ``gate_z``
    (:func:`rectangle_mesh`).  Particles that leave ``box`` are lost (the sink; the box
    must hold the gate's whole travel).

    Procedure: the gate slides along +x at ``gate_speed`` [m/s] for ``gate_steps``
    steps (``fix move/mesh linear``) and then stops; the run lasts ``discharge_steps``
    in all; then the kinetic energy per particle (translation + rotation) is tested
    against ``rest_energy`` [J] and the run goes on ``check_steps`` at a time, at most
    ``max_rest_steps``, until it is below (the twin's
    :func:`twins.common.settle_until_rest`, which tests before its first step).

    Returns :func:`run_mesh_from_state`'s dict plus ``rested`` (bool), ``steps_rest``
    (step of the test that passed, else the last), ``ke_per_particle`` at the end and
    ``gate_travel`` [m].
    """
    gate_steps, discharge_steps = int(gate_steps), int(discharge_steps)
    if not 0 <= gate_steps <= discharge_steps:
        raise ValueError("need 0 <= gate_steps <= discharge_steps")
    chunk = int(check_steps)
    nmax = max(1, int(math.ceil(int(max_rest_steps) / chunk)))
    z_top = float(outlet_height) + float(cone_height)
    meshes = [
        ("tray", disc_mesh(tray_radius, n_facets=n_facets)),
        ("funnel", cone_mesh(outlet_radius, top_radius, outlet_height, z_top,
                             n_facets=n_facets, max_dz=mesh_dz)),
        ("collar", cylinder_mesh(top_radius, z_top, z_top + float(collar_length),
                                 n_facets=n_facets, max_dz=mesh_dz)),
        ("gate", rectangle_mesh(gate_width, gate_width, z=gate_z)),
    ]
    slide = [f"fix slide all move/mesh mesh gate linear {_f(gate_speed)} 0.0 0.0",
             f"run {gate_steps}", "unfix slide"] if gate_steps > 0 else []
    rest = [f"run {discharge_steps - gate_steps}"] if discharge_steps > gate_steps else []
    body = "\n".join([
        "compute erot all erotate/sphere",
        "variable kepp equal (ke+c_erot)/atoms",
        "variable stepnow equal step",
        "thermo_style custom step atoms ke c_erot v_kepp cpu",
        f"thermo {chunk}",
        "thermo_modify lost ignore norm no format float %.10g",
        *slide, *rest,
        _settle_loop(chunk, nmax, rest_energy, check_first=True),
    ])
    res = run_mesh_from_state(positions, radii, density, velocities, youngs=youngs,
                              poisson=poisson, restitution=restitution, mu_s=mu_s, mu_r=mu_r,
                              ced=ced, dt=dt, box=box, skin=skin, meshes=meshes, body=body,
                              angular_velocities=angular_velocities,
                              wall_material=wall_material, workdir=workdir, timeout=timeout)
    res["gate_travel"] = float(gate_speed) * gate_steps * float(dt)
    return _rest_result(res, rest_energy)


# --------------------------------------------------------------------------
# a rigid multisphere clump dropped on a floor
# --------------------------------------------------------------------------

_MS_PROPS = (("x", "xcm", 3), ("v", "vcm", 3), ("w", "omega", 3), ("q", "quat", 4),
             ("m", "masstotal", 1), ("I", "inertia", 3))
"""(compute id, fix multisphere property, length) of the body's state read at the end."""


def dimer_drop_multisphere(offsets, radii, *, density, youngs, poisson, restitution,
                           position, orientation=(0.0, 0.0, 0.0, 1.0),
                           velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
                           dt, duration, floor_z=0.0, mu_s=0.0, mu_r=0.0, gravity=True,
                           ntry=10**7, mass=None, inertia=None, seed=15485863,
                           skin=None, box=None, thermo_every=None, workdir=None,
                           timeout=None) -> dict:
    """One rigid clump of spheres (a dimer, or any template) dropped on a floor, with
    LIGGGHTS' multisphere method; the body's state at the end.

    The clump is a ``fix particletemplate/multisphere`` of the member spheres at
    ``offsets`` (n x 3) [m] with ``radii`` (n) [m] (a dimer: two equal spheres at
    +-half along x), ``density`` [kg/m^3]; ``fix particledistribution/discrete`` holds
    it alone, and ``fix insert/pack`` inserts exactly one body (``particles_in_region 1``,
    ``insert_every once``) with its centre of mass at ``position`` (the region is a block
    a few 1e-8 of the clump's size wide: LIGGGHTS draws the insertion point at random in
    it; ``volume_limit`` is lowered so that it accepts so small a region), turned by
    ``orientation`` (unit quaternion, **x y z w** as demwarp's; written to LIGGGHTS as
    ``orientation constant w x y z``: it rotates the template's own frame, the frame of
    ``offsets``, into the world), moving at ``velocity`` and ``angular_velocity`` [rad/s,
    world frame].  ``fix multisphere`` integrates it (no nve/sphere); the floor is a
    primitive ``wall/gran ... zplane floor_z`` of the particles' material (type 1),
    ``hertz tangential history rolling_friction cdt`` with ``coefficientFriction`` mu_s and
    ``coefficientRollingFriction`` mu_r (default 0: frictionless), no cohesion; gravity
    9.81 along -z (``fix gravity``; fix multisphere applies it to the body's mass once).

    Mass properties: by default LIGGGHTS computes the union's volume (mass = density x
    volume), centre of mass and inertia tensor by Monte Carlo with ``ntry`` points in
    the members' bounding box (its noise: about 1e-3 / sqrt(ntry / 1e6) relative, and a
    centre of mass off the exact one by about 3e-4 / sqrt(ntry / 1e6) of the clump's
    length; 1e7 points take about 1.5 s, 1e8 about 10 s), and moves the members so that
    its own centre of mass is the origin.  Given ``mass`` [kg] and ``inertia`` (the
    principal moments [kg m^2] along the axes of the ``offsets`` frame, which must then
    be principal axes about the origin, the centre of mass) they are imposed instead
    (``mass ... inertia_tensor Ixx 0 0 Iyy 0 Izz use_density``: the members stay where
    ``offsets`` puts them, no Monte Carlo for them).

    Timing: the body is inserted in step 1, after that step's position update; its
    position then moves first in step 2, with the velocity given plus one step of
    acceleration (LIGGGHTS' velocity Verlet started from a half-step velocity).  The run
    lasts 1 + round(duration / dt) steps, so that its end lies ``duration`` after the
    insertion.

    Contact facts (LIGGGHTS 3.8 source, ``fix_wall_gran_base.h`` and
    ``particleToInsert_multisphere.cpp``): a member's wall contact uses m* = the
    member atom's ``rmass``, which multisphere insertion sets to the *body's* mass
    (``fix_rigid_`` there looks for a fix of style "rigid" only, and finds none), and
    R* = the member's radius; a body's members never interact with each other (fix
    multisphere excludes them from the neighbour list).

    Returns a dict: ``position``, ``velocity``, ``angular_velocity`` (3 each: the body's
    ``xcm``, ``vcm``, ``omega`` from ``compute multisphere/single``), ``quaternion``
    (x y z w, the body's principal frame in the world, as LIGGGHTS keeps it), ``mass``,
    ``inertia`` (the principal moments LIGGGHTS integrates with, in the order of its
    principal axes), ``members`` (:func:`_read_final_dump`'s dict of the member atoms at
    the end: positions, velocities, angular_velocities, radii) and, from the members
    alone, ``member_centre`` (mean of their positions: the centre of a symmetric dimer)
    and ``member_spin`` (the angular velocity normal to the line of a dimer's two
    members, (dx x dv) / |dx|^2), ``history`` (thermo every ``thermo_every`` steps,
    default 1/60 of the run: ``t`` (from the insertion), ``z``, ``vz``, ``wy`` of the
    body), ``template_log`` (LIGGGHTS' own report of the template's properties),
    ``steps``, ``loop_time``, ``wall_time``, ``deck``, ``stdout``.
    """
    off = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(radii, dtype=np.float64).reshape(-1)
    if len(rad) < 1 or len(rad) != len(off):
        raise ValueError(f"need n >= 1 offsets and as many radii, got {len(off)} and {len(rad)}")
    if np.any(rad <= 0) or not np.all(np.isfinite(off)) or density <= 0:
        raise ValueError("radii and density must be > 0 and offsets finite")
    if dt <= 0 or duration < 0:
        raise ValueError("dt > 0 and duration >= 0 are required")
    if (mass is None) != (inertia is None):
        raise ValueError("give both mass and inertia, or neither")
    q = np.asarray(orientation, dtype=np.float64).reshape(4)
    nq = float(np.linalg.norm(q))
    if not nq > 0:
        raise ValueError("orientation must be a non-zero quaternion (x, y, z, w)")
    q = q / nq
    x0 = np.asarray(position, dtype=np.float64).reshape(3)
    v0 = np.asarray(velocity, dtype=np.float64).reshape(3)
    w0 = np.asarray(angular_velocity, dtype=np.float64).reshape(3)
    size = float(np.max(np.linalg.norm(off, axis=1) + rad))     # bounding radius about 0
    if np.min(x0[2] + _quat_rotate_xyzw(q, off)[:, 2] - rad) <= floor_z:
        raise ValueError("the clump starts touching or below the floor")
    steps = 1 + int(round(duration / dt))
    skin = 0.25 * float(rad.min()) if skin is None else float(skin)
    if box is None:
        lo = np.array([x0[0] - 20 * size, x0[1] - 20 * size, min(floor_z, x0[2]) - 2 * size])
        hi = np.array([x0[0] + 20 * size, x0[1] + 20 * size, x0[2] + 20 * size])
        b = np.array([lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]])
    else:
        b = _parse_box(box)
    eps = 1e-8 * size
    every = max(1, steps // 60) if thermo_every is None else max(1, int(thermo_every))
    spheres = " ".join(f"{_f(o[0])} {_f(o[1])} {_f(o[2])} {_f(r)}" for o, r in zip(off, rad))
    props = ""
    if mass is not None:
        i3 = np.asarray(inertia, dtype=np.float64).reshape(3)
        if mass <= 0 or np.any(i3 <= 0):
            raise ValueError("mass and inertia must be > 0")
        props = (f" mass {_f(mass)} inertia_tensor {_f(i3[0])} 0.0 0.0 {_f(i3[1])} 0.0 "
                 f"{_f(i3[2])} use_density")
    lq = (q[3], q[0], q[1], q[2])                               # LIGGGHTS: w x y z
    reg = " ".join(f"{_f(c - eps)} {_f(c + eps)}" for c in x0)
    cols = []
    computes = []
    for cid, prop, n in _MS_PROPS:
        computes.append(f"compute {cid} all multisphere/single id 1 property {prop}")
        cols += [f"c_{cid}"] if n == 1 else [f"c_{cid}[{k + 1}]" for k in range(n)]
    lines = [
        _HEADER.rstrip("\n"),
        f"region domain block {' '.join(_f(v) for v in b)} units box",
        "create_box 1 domain",
        f"neighbor {_f(skin)} bin",
        "neigh_modify delay 0",
        _material_block(youngs, poisson, restitution, mu_s, mu_r, 0.0),
        _PAIR,
        f"timestep {_f(dt)}",
        f"fix floor all {_WALL_MODEL.format(t=1)} zplane {_f(floor_z)}",
    ]
    if gravity:
        lines.append("fix gravi all gravity 9.81 vector 0 0 -1")
    lines += [
        f"fix pts all particletemplate/multisphere {int(seed)} atom_type 1 density constant "
        f"{_f(density)} nspheres {len(rad)} ntry {int(ntry)} spheres {spheres} type 1{props}",
        "fix pdd all particledistribution/discrete 32452843 1 pts 1.0",
        f"region ins block {reg} units box volume_limit {_f(0.1 * (2 * eps) ** 3)}",
        "fix ins all insert/pack seed 49979687 distributiontemplate pdd "
        f"vel constant {_f(v0[0])} {_f(v0[1])} {_f(v0[2])} "
        f"omega constant {_f(w0[0])} {_f(w0[1])} {_f(w0[2])} "
        f"orientation constant {' '.join(_f(v) for v in lq)} "
        "insert_every once overlapcheck yes all_in no region ins particles_in_region 1",
        "fix ms all multisphere",
        *computes,
        "thermo_style custom step atoms " + " ".join(cols),
        f"thermo {every}",
        "thermo_modify lost ignore norm no format float %.17g",
        f"run {steps}",
        _FINAL_DUMP,
        "",
    ]
    deck = "\n".join(lines)
    with _Workdir(workdir) as wd:
        info = _run_deck(wd, deck, timeout)
        members = _read_final_dump(os.path.join(wd, "final.dump"), len(rad))
        with open(os.path.join(wd, "log.lammps"), errors="replace") as fh:
            log = fh.read()
    th = info["thermo"]
    names = [c if c in th else c[2:] for c in cols]              # 3.8 drops the c_ prefix
    if "Step" not in th or not all(c in th for c in names):
        raise LiggghtsError("no multisphere body record in the LIGGGHTS thermo output")
    if int(th["Atoms"][-1]) != len(rad):
        raise LiggghtsError(f"{int(th['Atoms'][-1])} atoms at the end, expected {len(rad)} "
                            f"(the body was not inserted, or was lost)")
    last = {c: float(th[c][-1]) for c in names}
    pre = "" if "x[1]" in last else "c_"
    vec = lambda cid, n: np.array([last[pre + cid] if n == 1 else last[f"{pre}{cid}[{k + 1}]"]
                                   for k in range(n)])
    qw = vec("q", 4)
    out: dict[str, Any] = {
        "position": vec("x", 3), "velocity": vec("v", 3), "angular_velocity": vec("w", 3),
        "quaternion": np.array([qw[1], qw[2], qw[3], qw[0]]),
        "mass": float(vec("m", 1)[0]), "inertia": vec("I", 3), "members": members,
        "member_centre": members["positions"].mean(axis=0),
    }
    if len(rad) == 2:
        dx = members["positions"][0] - members["positions"][1]
        dv = members["velocities"][0] - members["velocities"][1]
        out["member_spin"] = np.cross(dx, dv) / float(np.dot(dx, dx))
    live = th["Atoms"] > 0
    out["history"] = {"t": (th["Step"][live] - 1) * float(dt), "z": th[pre + "x[3]"][live],
                      "vz": th[pre + "v[3]"][live], "wy": th[pre + "w[2]"][live]}
    k = log.find("Finished calculating properties of template")
    out["template_log"] = log[k:log.find("Setting up run", k)].strip() if k >= 0 else ""
    loops = info["loops"]
    out.update({"steps": steps, "loop_time": float(loops[-1][0]) if loops else math.nan,
                "wall_time": info["wall_time"], "deck": deck, "stdout": info["stdout"]})
    return out


def _quat_rotate_xyzw(q, v):
    """Vectors ``v`` (n x 3) rotated by the unit quaternion ``q`` (x, y, z, w)."""
    u, w = np.asarray(q[:3], dtype=np.float64), float(q[3])
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)
