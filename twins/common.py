"""What the digital twins share: presets, parameters, the record, the fill, the CLI options.

* **Parameters** (:data:`PARAMETERS`, :func:`parse_parameters`): the catalogue of every
  parameter (the four particle properties the reference study varies, ``restitution``,
  ``mu_s``, ``mu_r``, ``ced``, and the model extensions), each with unit, range, default
  and meaning; a parameter set is checked once into a :class:`ParameterSet`. A bad value
  raises ``ValueError`` naming it. Walls share the particle set without cohesion (the
  reference twins' choice, :func:`demwarp.materials.wall_law_from`) unless the
  particle-wall values ``wall_restitution``, ``wall_mu_s``, ``wall_mu_r`` or
  ``wall_surface_energy`` are given.
* **Presets** (:class:`Preset`): frozen dataclasses. ``paper`` is the reference procedure;
  the smaller ones keep the geometry and change particle size, count, time step or
  procedure speeds; :meth:`Preset.changes` lists every field that differs from ``paper``,
  and ``note`` says why in words. Each twin subclasses :class:`Preset` with its own fields
  and keeps a registry ``{name: preset}``; :func:`get_preset` looks one up.
* **Record** (:func:`make_record`): the keys every twin returns (``twin``, ``parameters``,
  ``preset``, ``preset_changes``, ``seed``, ``simulated_s``, ``wall_s``, ``device``,
  ``n_particles``, ``status``, ``units``) plus the twin's own measures;
  :func:`to_jsonable` turns it into plain JSON (NaN and inf become ``null``).
* **Fill** (:func:`tube_fill`, :func:`settle_until_rest`, :func:`pour_tube`): a seeded
  random loose start on a jittered lattice inside a vertical tube (the "rain" of the
  reference twins' insertion), then settling under gravity until the kinetic energy per
  particle is below a threshold, with a time limit (a timeout is reported, not hidden).
* **Shape** (:func:`particle_shape`, :func:`shape_arguments`): spheres, or at
  ``aspect_ratio`` above 1 rigid clumps (:mod:`demwarp.clumps`) of the spheres' volume,
  randomly oriented; fills are spaced for the clumps' extent.
* **Command line** (:func:`add_common_arguments`, :func:`parameters_from_args`,
  :func:`emit`): ``--preset``, a flag for every catalogue parameter (``--restitution``
  or ``--cor``, ``--mu-s``, ``--mu-r``, ``--ced``, ``--rolling-damping`` ...),
  ``--seed --device --json --out``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from demwarp import clumps
from demwarp.materials import (BODY_PARAMETERS, EXTENSIONS, WALL_PARAMETERS, BodyForces,
                               ContactLaw, Material, Parameter, coarse_grained,
                               finite_number)
from demwarp.materials import PARAMETERS as ENGINE_PARAMETERS
from demwarp.materials import (SizeDistribution, stable_time_step, time_step_limits,
                               wall_law_from)

wp.set_module_options({"enable_backward": False})  # forward only: no adjoint code to compile

PARAMETERS = {**ENGINE_PARAMETERS, **{p.name: p for p in (
    Parameter("psd_width", "1", 1.0, (0.0, None),
              "spread of the size distribution in log-diameter, times the preset's",
              search=(0.3, 2.0)),
    Parameter("shear_modulus", "Pa", None, (0.0, None), "particle shear modulus G",
              search=(5.0e7, 1.5e8), low_open=True, tied_to="preset"),
    Parameter("poisson", "1", None, (0.0, 0.499), "particle Poisson's ratio",
              search=(0.2, 0.4), tied_to="preset"),
    Parameter("aspect_ratio", "1", 1.0, (1.0, 6.0),
              "particle aspect ratio: rigid clumps of spheres filling a prolate ellipsoid "
              "of the particle's volume (1: spheres)", search=(1.0, 4.0)),
    Parameter("clump_spheres", "1", 0.0, (0.0, 64.0),
              "spheres per clump (0: the fewest that overlap by half a radius)",
              search=(0.0, 16.0)),
)}}
"""The parameter catalogue: every parameter a twin takes, with unit, null value, range,
meaning, default and default search bounds.  The engine's (the contact law's,
:data:`demwarp.materials.PARAMETERS`), ``psd_width``, the spread of the size
distribution in log-diameter about its D[4,3]
(:meth:`demwarp.materials.SizeDistribution.widened`), the particles' elastic
properties ``shear_modulus`` and ``poisson`` (the preset's unless given; the EDEM
papers screen them, :func:`particle_material`), and their shape, ``aspect_ratio`` and
``clump_spheres`` (:func:`particle_shape`).  CLI flags, study designs,
discrepancy candidates, dataset attributes and the README table derive from it."""
PARAMETER_NAMES = tuple(n for n, p in PARAMETERS.items() if p.kind == "base")


def parameter_table() -> str:
    """The catalogue as a markdown table (the README's, ``demwarp parameters``)."""
    def number(x):
        return "inf" if x is None else f"{x:g}"

    rows = ["| name | unit | kind | default | null | range | search | meaning |",
            "|---|---|---|---|---|---|---|---|"]
    for p in PARAMETERS.values():
        lo, hi = p.range
        rng = f"{'(' if p.low_open else '['}{number(lo)}, {number(hi)}{')' if hi is None else ']'}"
        null = "" if p.null is None else number(p.null)
        default = f"= {p.tied_to}" if p.tied_to else number(p.default)
        rows.append(f"| `{p.name}` | {p.unit} | {p.kind} | {default} | {null} | "
                    f"{rng} | {number(p.search[0])}-{number(p.search[1])} | {p.meaning} |")
    return "\n".join(rows)


DEFAULT_PARAMETERS = {n: PARAMETERS[n].default for n in PARAMETER_NAMES}
EXTENSION_PARAMETERS = {n: p.null for n, p in PARAMETERS.items() if p.kind == "extension"}
"""Model extensions a twin takes as parameters, with their null values (the base model)."""
TIED_PARAMETERS = {n: p.tied_to for n, p in PARAMETERS.items() if p.kind in ("wall", "material")}
"""Parameters whose value, when not given, is another's: the particle-wall ones (each
with the particle-particle parameter it equals) and the particle material's (the
preset's)."""
CPU_PRESET = "small"
"""The preset a twin runs on a CPU when none is named (every twin has one)."""
DEBUG = False
"""Set by ``demwarp --debug``: user errors show their tracebacks too."""
NOMINAL_PACKING = 0.60
"""Solid fraction assumed to turn a nominal fill level into a particle count."""


# ----------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------
class ParameterSet(dict):
    """A checked, complete parameter set (read-only): the base parameters, and the
    extensions that were given.  :func:`parse_parameters` returns one and passes one
    through unchecked, so a set is parsed once however often it is handed on; its
    contact law is built once too.  A set scaled for coarse-grained particles
    (:func:`parameter_sets`) keeps the ratio in ``coarse_grain`` and the values it was
    made from in ``given``; any other set is its own ``given`` at ``coarse_grain`` 1."""

    coarse_grain = 1.0
    _given = None

    def _read_only(self, *args, **kwargs):
        raise TypeError("a ParameterSet is read-only; build a new one with parse_parameters")

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = _read_only

    @property
    def given(self) -> dict:
        """The values as the user gave them (for a coarse-grained set, before scaling)."""
        return dict(self if self._given is None else self._given)

    def coarse_grained(self, k: float) -> "ParameterSet":
        """The given values scaled to particles ``k`` times larger
        (:func:`demwarp.materials.coarse_grained`), remembering ratio and given values."""
        out = parse_parameters(coarse_grained(self.given, k, PARAMETERS))
        out.__dict__.update(coarse_grain=float(k), _given=self.given)
        return out

    @property
    def body_forces(self) -> BodyForces:
        """The body forces beside gravity (air drag) of the set."""
        return BodyForces(**{k: self[k] for k in BODY_PARAMETERS if k in self})

    @property
    def contact_law(self) -> ContactLaw:
        law = self.__dict__.get("_law")
        if law is None:
            ext = {k: self[k] for k in (*EXTENSIONS, *WALL_PARAMETERS) if k in self}
            law = ContactLaw(self["restitution"], self["mu_s"], self["mu_r"], self["ced"], **ext)
            self.__dict__["_law"] = law
        return law


def parse_parameters(params=None, **overrides) -> ParameterSet:
    """A complete, checked parameter set from ``params`` (a mapping or None) and keyword
    overrides (None values are ignored).  Missing base parameters take their catalogue
    defaults (:data:`PARAMETERS`); unknown names and values outside the catalogue's
    ranges raise ``ValueError`` naming the value.  Model extensions are kept only where
    given.  A :class:`ParameterSet` without overrides is returned as it is."""
    if isinstance(params, ParameterSet) and not any(v is not None for v in overrides.values()):
        return params
    out = dict(DEFAULT_PARAMETERS)
    given = {} if params is None else dict(params)
    given.update({k: v for k, v in overrides.items() if v is not None})
    for key, value in given.items():
        if key not in PARAMETERS:
            raise ValueError(f"unknown parameter {key!r}; the parameters are "
                             f"{', '.join(PARAMETER_NAMES)}, the extensions "
                             f"{', '.join(EXTENSION_PARAMETERS)} and the particle-wall "
                             f"and material values {', '.join(TIED_PARAMETERS)}")
        out[key] = PARAMETERS[key].check(value)
    checked = ParameterSet(out)
    checked.contact_law     # combinations (wall_friction with wall_mu_s) are checked too
    return checked


def contact_law(params: dict) -> ContactLaw:
    """The particle-particle law of a parameter set."""
    return parse_parameters(params).contact_law


def body_forces(params: dict) -> BodyForces:
    """The body forces beside gravity of a parameter set."""
    return parse_parameters(params).body_forces


def particle_sizes(preset: "Preset", params: dict) -> SizeDistribution:
    """The size distribution of a parameter set: the preset's, widened by the
    ``psd_width`` extension (1, the null value, is the preset's own)."""
    return preset.sizes.widened(parse_parameters(params).get("psd_width", 1.0))


def particle_material(preset: "Preset", params: dict) -> Material:
    """The particles' material of a parameter set: the preset's, with the set's
    ``shear_modulus`` and ``poisson`` where given (a Poisson's ratio alone keeps the
    preset's shear modulus, as the EDEM papers give G and nu)."""
    params = parse_parameters(params)
    base = preset.material
    if "shear_modulus" not in params and "poisson" not in params:
        return base
    return Material.from_shear(params.get("shear_modulus", base.shear_modulus),
                               params.get("poisson", base.poisson), base.density)


@functools.lru_cache(maxsize=64)
def _ellipsoid(aspect_ratio: float, spheres: int) -> clumps.Clump:
    return clumps.ellipsoid(aspect_ratio, spheres or None)


def particle_shape(params: dict) -> clumps.Clump:
    """The particles' shape of a parameter set: spheres (:data:`demwarp.clumps.SPHERE`)
    at ``aspect_ratio`` 1, the null value; otherwise rigid clumps of ``clump_spheres``
    spheres (0: :func:`demwarp.clumps.ellipsoid_spheres`) filling a prolate ellipsoid of
    that aspect ratio (:func:`demwarp.clumps.ellipsoid`), of the volume of the sphere
    the size distribution gives."""
    params = parse_parameters(params)
    n = params.get("clump_spheres", 0.0)
    if n != int(n) or n == 1:
        raise ValueError(f"clump_spheres must be 0 (the default count) or a whole number "
                         f">= 2, got {n!r}")
    return _ellipsoid(params.get("aspect_ratio", 1.0), int(n))


def shape_arguments(params: dict, n: int, rng: np.random.Generator) -> dict:
    """The ``shape`` and ``orientations`` (uniformly random, drawn from ``rng`` for clumps
    only, so that a sphere fill stays as it was) of :meth:`ModelBuilder.add_world` for
    ``n`` particles of a parameter set."""
    shape = particle_shape(params)
    if shape.is_sphere:
        return {"shape": shape}
    return {"shape": shape, "orientations": clumps.random_quaternions(n, rng)}


def wall_law(params: dict) -> ContactLaw:
    """The particle-wall law: the particle set without wall cohesion (reference twins)."""
    return wall_law_from(contact_law(params), cohesion=False)


def time_step_of(preset: "Preset", params: dict, period: float | None = None,
                 walls=()) -> float:
    """The step a parameter set runs at: the preset's, lowered where the engine's
    stability limit for this set (its smallest particle, its lowest restitution at 1 m/s,
    between particles or at walls, its JKR surface energies; see
    :class:`demwarp.materials.TimeStepLimits`) is below it, and then to a whole fraction
    of ``period`` if given (a sampling period the steps must divide).  ``walls``: the
    Materials of walls of their own (a stiffer wall shortens the contact time)."""
    law = contact_law(params)
    wall = wall_law(params)
    smallest = particle_sizes(preset, params).d_min * float(particle_shape(params).radii.min())
    limits = time_step_limits(smallest,
                              particle_material(preset, params),
                              1.0, min(law.restitution_at(1.0), wall.restitution_at(1.0)),
                              walls=walls, surface_energy=law.surface_energy,
                              wall_surface_energy=wall.surface_energy)
    return stable_time_step(limits, preset.dt, period)


def split_by_time_step(run, preset: "Preset", sets, seeds, period=None, walls=(), **kwargs):
    """Worlds that need different time steps cannot share one simulation without changing
    each other's results: when the parameter sets of a batch need different steps
    (:func:`time_step_of`), run each group of equal steps as its own batch with
    ``run(sets, preset=, seeds=, **kwargs)`` and return the records in the given order, so
    that every world gives what it gives alone.  None when one step serves all."""
    steps = [time_step_of(preset, s, period, walls) for s in sets]
    if len(set(steps)) <= 1:
        return None
    out = [None] * len(sets)
    for dt in sorted(set(steps)):
        idx = [i for i, d in enumerate(steps) if d == dt]
        recs = run([sets[i] for i in idx], preset=preset, seeds=[seeds[i] for i in idx],
                   **kwargs)
        for i, rec in zip(idx, recs):
            out[i] = rec
    return out


def parameter_sets(sets, preset: "Preset | None" = None) -> list[dict]:
    """Check a sequence of parameter mappings (an empty mapping means the defaults).
    With a coarse-grained ``preset`` (:meth:`Preset.coarse_grained`) the sets describe
    the particles of the preset it was made from, and each is returned scaled to this
    preset's particles (:func:`demwarp.materials.coarse_grained`, once: a set already
    scaled for this ratio passes through); its record reports the given values."""
    sets = list(sets)
    if not sets:
        raise ValueError("need at least one parameter set")
    out = [parse_parameters(s) for s in sets]
    k = 1.0 if preset is None else preset.coarse_grain
    if k == 1.0:
        return out
    return [s if s.coarse_grain == k else s.coarse_grained(k) for s in out]


def seed_list(seeds, n: int) -> list[int]:
    """``seeds`` as n integers: one int for all, or a sequence of length n."""
    if seeds is None:
        seeds = 0
    if np.ndim(seeds) == 0:
        seeds = [seeds] * n
    seeds = list(seeds)
    if len(seeds) != n:
        raise ValueError(f"{len(seeds)} seeds for {n} parameter sets")
    out = []
    for s in seeds:
        try:
            ok = not isinstance(s, bool) and int(s) == s and int(s) >= 0
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise ValueError(f"seed must be a non-negative integer, got {s!r}")
        out.append(int(s))
    return out


# ----------------------------------------------------------------------------------
# Presets
# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Preset:
    """Fidelity preset: the particles and the numerics (a twin adds its procedure).

    ``sizes``: number size distribution; ``density`` [kg/m^3]; ``youngs`` [Pa] and
    ``poisson``: the particles' elastic material; ``dt`` [s] (None: the engine default,
    0.2 Rayleigh times); ``rest_speed`` [m/s]: "at rest" means the kinetic energy per
    particle is below that of a mean particle moving at this speed; ``check_s`` [s]:
    simulated time between the host's checks (rest, tube clearance, samples).
    """

    name: str
    note: str
    sizes: SizeDistribution
    density: float = 1000.0
    youngs: float = 5.0e6
    poisson: float = 0.3
    dt: float | None = 1.0e-5
    rest_speed: float = 0.005
    check_s: float = 0.01
    coarse_grain: float = 1.0

    @property
    def material(self) -> Material:
        return Material(self.youngs, self.poisson, self.density)

    def mean_particle_mass(self) -> float:
        return self.density * self.sizes.mean_volume()

    def rest_energy(self) -> float:
        """Kinetic energy per particle [J] below which a world is at rest."""
        return 0.5 * self.mean_particle_mass() * self.rest_speed**2

    def changes(self, base: "Preset") -> dict:
        """Fields that differ from ``base`` (normally ``paper``): {field: [base, this]}."""
        out = {}
        for f in fields(self):
            if f.name in ("name", "note"):
                continue
            a, b = getattr(base, f.name), getattr(self, f.name)
            if a != b:
                out[f.name] = [_describe(a), _describe(b)]
        return out

    def with_(self, **changes) -> "Preset":
        return replace(self, **changes)

    @property
    def base_name(self) -> str:
        """The registry name this preset was made from (``NAME`` of ``NAME:cgK``)."""
        return self.name.split(":cg")[0]

    def coarse_grained(self, k: float) -> "Preset":
        """This preset with particles ``k`` times larger (k > 0), named ``NAME:cgK``
        (what :func:`get_preset` reads): the diameters and the time step (the Rayleigh
        time grows with the size) times k, the procedure and the instrument unchanged.
        Parameter sets given to a twin at this preset describe the particles of the
        preset it was made from, and are scaled to these by the coarse-graining rules of
        :func:`demwarp.materials.coarse_grained` (:func:`parameter_sets`)."""
        k = finite_number("coarse-graining ratio", k)
        if not (k > 0):
            raise ValueError(f"coarse-graining ratio must be > 0, got {k!r}")
        total = self.coarse_grain * k
        return replace(self, name=f"{self.base_name}:cg{total:g}", sizes=self.sizes.scaled(k),
                       dt=None if self.dt is None else self.dt * k, coarse_grain=total)


def _describe(value):
    if isinstance(value, SizeDistribution):
        d = np.asarray(value.diameters) * 1e3
        return (f"{len(d)} classes {d.min():.3g}-{d.max():.3g} mm, "
                f"D43 {value.volume_weighted_mean() * 1e3:.3g} mm")
    if isinstance(value, tuple):
        return list(value)
    return value


def narrow_distribution(mean: float, spread: float = 0.1, n_classes: int = 5) -> SizeDistribution:
    """A narrow uniform number distribution of ``n_classes`` diameters within
    ``mean * (1 +/- spread)``: polydisperse enough not to crystallise."""
    d = np.linspace(mean * (1 - spread), mean * (1 + spread), n_classes)
    return SizeDistribution(tuple(d), tuple(np.ones(n_classes)))


def get_preset(registry: dict, name, twin: str = "twin") -> Preset:
    """The preset called ``name`` (a :class:`Preset` passes through): one of the
    registry's, or ``NAME:cgK``, preset NAME coarse-grained to particles K times larger
    (:meth:`Preset.coarse_grained`; the parameters are NAME's particles')."""
    if isinstance(name, Preset):
        return name
    base, sep, ratio = str(name).partition(":cg")
    if base not in registry:
        raise ValueError(f"unknown preset {name!r} for the {twin}; choose from "
                         f"{', '.join(registry)} (or NAME:cgK, coarse-grained K times)")
    if not sep:
        return registry[base]
    try:
        k = float(ratio)
    except ValueError:
        k = math.nan
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"coarse-graining ratio in preset {name!r} must be a number > 0 "
                         f"(NAME:cgK, e.g. {base}:cg2), got {ratio!r}")
    return registry[base].coarse_grained(k)


def fill_count(level: float, area: float, sizes: SizeDistribution,
               packing: float = NOMINAL_PACKING) -> int:
    """Particles that fill ``area`` [m^2] to ``level`` [m] at solid fraction ``packing``."""
    if not level > 0:
        raise ValueError(f"fill level must be > 0 m, got {level!r}")
    return max(1, int(round(packing * area * level / sizes.mean_volume())))


# ----------------------------------------------------------------------------------
# Record
# ----------------------------------------------------------------------------------
def make_record(twin: str, preset: Preset, parameters: dict, seed: int, *,
                simulated_s: float, wall_s: float, device, n_particles: int,
                status: str = "ok", base: Preset | None = None, units: dict | None = None,
                **measures) -> dict:
    """The record every twin returns: the shared keys first, then the twin's measures.
    ``units`` maps measure names to units (parameters' units are added)."""
    rec = {
        "twin": twin,
        "status": status,
        "parameters": (parameters.given if isinstance(parameters, ParameterSet)
                       else dict(parameters)),
        "preset": preset.name,
        "preset_changes": preset.changes(base) if base is not None else {},
        "seed": int(seed),
        "simulated_s": float(simulated_s),
        "wall_s": float(wall_s),
        "device": str(device),
        "n_particles": int(n_particles),
    }
    if preset.coarse_grain != 1.0:   # the values the coarse particles ran with
        rec["coarse_grain"] = preset.coarse_grain
        rec["coarse_grained_parameters"] = dict(parameters)
    rec.update(measures)
    u = {f"parameters.{k}": PARAMETERS[k].unit for k in parameters if k in PARAMETERS}
    u.update({"simulated_s": "s", "wall_s": "s"})
    u.update(units or {})
    rec["units"] = u
    return rec


KEY_DIGITS = 10
"""Significant digits of the floats in a cache key or a design's fingerprint: values
computed with transcendental functions (a log-normal size distribution's fractions,
log-scaled levels) can differ in their last bits from one machine's libraries to
another's, and a copied cache or study folder must still be found."""


def to_jsonable(obj, digits: int | None = None):
    """Plain JSON types: numpy scalars and arrays to Python, NaN/inf to None.  With
    ``digits``, floats are rounded to that many significant digits and dataclasses become
    their type and fields: a form that last-bit differences do not change (cache keys)."""
    if digits is not None and is_dataclass(obj) and not isinstance(obj, type):
        return {"type": type(obj).__name__,
                **{f.name: to_jsonable(getattr(obj, f.name), digits) for f in fields(obj)}}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), digits)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            return None
        return v if digits is None else float(f"{v:.{digits}g}")
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


# ----------------------------------------------------------------------------------
# Fill and settling
# ----------------------------------------------------------------------------------
def tube_fill(n: int, sizes: SizeDistribution, rng: np.random.Generator, *,
              tube_radius: float, z0: float = 0.0, center_xy=(0.0, 0.0),
              margin: float | None = None, shape: clumps.Clump = clumps.SPHERE):
    """A seeded loose start of ``n`` particles drawn from ``sizes`` inside a vertical tube
    of ``tube_radius`` from height ``z0`` up: (centres n x 3, radii n; of clumps, the
    volume-equivalent radii).  They sit on a jittered lattice (shuffled sizes) spaced
    for ``shape``'s extent, ``margin`` (default a tenth of the largest diameter) clear of
    the tube wall; released, they rain down and settle."""
    from demwarp.model import lattice_fill

    d = sizes.sample(int(n), rng)
    reach = d * shape.extent
    gap = 0.1 * float(d.max()) if margin is None else float(margin)
    x = lattice_fill(int(n), reach, center_xy=center_xy, radius=tube_radius - gap,
                     z0=z0 + gap, rng=rng)
    return x, 0.5 * d


def box_fill(n: int, diameters: np.ndarray, lo, hi, rng: np.random.Generator, *,
             jitter: float = 0.05, gap: float = 1.02) -> np.ndarray:
    """Positions for ``n`` spheres of the given diameters on a jittered cubic lattice in
    the rectangle ``lo``..``hi`` (x, y) [m], layer on layer from height ``lo[2]`` up, none
    overlapping another or the rectangle's sides: the loose start of a pour into a box.
    The spacing is ``gap`` times the largest diameter; ``rng`` jitters the sites."""
    d = np.asarray(diameters, float)
    if d.size != n:
        raise ValueError(f"{n} particles but {d.size} diameters")
    a = gap * float(d.max()) * (1.0 + 2.0 * jitter)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    nx, ny = (int(np.floor((hi[k] - lo[k]) / a)) for k in (0, 1))
    if min(nx, ny) < 1:
        raise ValueError(f"a box of {hi[0] - lo[0]:.3g} x {hi[1] - lo[1]:.3g} m holds no "
                         f"sphere of {d.max():.3g} m")
    gx, gy = np.meshgrid(lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx,
                         lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny, indexing="ij")
    layer = np.column_stack([gx.ravel(), gy.ravel()])
    layers = int(np.ceil(n / len(layer)))
    pts = np.concatenate([np.column_stack([layer, np.full(len(layer), lo[2] + 0.5 * a + k * a)])
                          for k in range(layers)])[:n]
    pts += rng.uniform(-jitter * a, jitter * a, size=pts.shape) * [1, 1, 0]
    return pts


@dataclass
class RestResult:
    """Outcome of :func:`settle_until_rest` for each world: ``at_rest`` (bool) and
    ``time_s`` (simulation time when it first came to rest, NaN on timeout)."""

    at_rest: np.ndarray
    time_s: np.ndarray
    energy: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def all_at_rest(self) -> bool:
        return bool(np.all(self.at_rest))


def settle_until_rest(sim, threshold: float, time_limit: float, *, check_s: float = 0.01,
                      min_time: float = 0.0, worlds=None, on_check=None) -> RestResult:
    """Step ``sim`` until every world in ``worlds`` (default all) has a kinetic energy
    per active particle below ``threshold`` [J], checked every ``check_s`` s of simulated
    time, but for at least ``min_time`` and at most ``time_limit`` s from now.

    ``on_check(sim)`` is called after every check interval (for samples or wall moves).
    A world that has come to rest counts as done even if it moves again later (the first
    rest time is kept).  Returns a :class:`RestResult`; worlds not at rest by the limit
    have ``at_rest`` False and ``time_s`` NaN (the caller reports the timeout)."""
    if not threshold > 0:
        raise ValueError(f"rest threshold must be > 0 J, got {threshold!r}")
    if not time_limit >= 0:
        raise ValueError(f"time limit must be >= 0 s, got {time_limit!r}")
    nw = sim.model.n_worlds
    worlds = np.arange(nw) if worlds is None else np.asarray(list(worlds), dtype=int)
    at_rest = np.zeros(nw, bool)
    times = np.full(nw, np.nan)
    chunk = max(1, int(round(check_s / sim.dt)))
    t_start = sim.time
    t_end = t_start + time_limit
    energy = sim.kinetic_energy_per_particle()
    while True:
        if sim.time - t_start >= min_time - 1e-12:
            energy = sim.kinetic_energy_per_particle()
            new = (~at_rest) & (energy < threshold)
            at_rest |= new
            times[new] = sim.time
            if np.all(at_rest[worlds]):
                break
        if sim.time >= t_end - 1e-12:
            break
        sim.step(min(chunk, max(1, int(round((t_end - sim.time) / sim.dt)))))
        if on_check is not None:
            on_check(sim)
    mask = np.zeros(nw, bool)
    mask[worlds] = True
    return RestResult(at_rest & mask, np.where(mask, times, np.nan), energy)


def pour_tube(counts, sizes: SizeDistribution, material: Material, laws, seeds, *,
              tube_radius: float, threshold: float, time_limit: float, dt=None,
              device=None, check_s: float = 0.01, min_time: float = 0.05, bodies=None):
    """Pour seeded random fills into vertical tubes on a floor (one world per entry of
    ``laws`` / ``seeds`` / ``counts``) and settle them until at rest.

    The floor is the plane z = 0 and the tube a cylinder of ``tube_radius`` about the z
    axis; walls use each law without cohesion.  Returns ``(sim, rest)``: the
    :class:`~demwarp.simulation.Simulation` (read the settled ``positions(w)``,
    ``velocities(w)``, ``radii(w)``, e.g. to cut a bed at a level and build a new model)
    and the :class:`RestResult`.  ``bodies``: each world's :class:`BodyForces` (default
    none)."""
    from demwarp.model import ModelBuilder, Wall
    from demwarp.simulation import Simulation

    laws = list(laws)
    n = len(laws)
    counts = [int(counts)] * n if np.ndim(counts) == 0 else [int(c) for c in counts]
    seeds = seed_list(seeds, n)
    bodies = [BodyForces()] * n if bodies is None else list(bodies)
    b = ModelBuilder()
    for law, body, seed, count in zip(laws, bodies, seeds, counts):
        x, r = tube_fill(count, sizes, np.random.default_rng(seed), tube_radius=tube_radius)
        top = float((x[:, 2] + r).max()) + 4.0 * float(r.max())
        b.add_world(x, r, material=material, law=law, wall_law=wall_law_from(law), body=body,
                    walls=[Wall.plane([0, 0, 0], [0, 0, 1], extent=2 * tube_radius,
                                      name="floor"),
                           Wall.cylinder([0, 0, 0], [0, 0, 1], tube_radius, top, name="tube")],
                    box=([-2 * tube_radius, -2 * tube_radius, -0.01],
                         [2 * tube_radius, 2 * tube_radius, top]))
    sim = Simulation(b.finalize(), dt=dt, device=device)
    rest = settle_until_rest(sim, threshold, time_limit, check_s=check_s, min_time=min_time)
    return sim, rest


def _tube_cells(tube_radius: float, cell: float) -> tuple[int, np.ndarray]:
    """The square cells of :func:`surface_height`: m (2m x 2m cells of side ``cell``
    around the axis) and which of them have their centre inside the tube (flat, row-major
    in x then y)."""
    m = int(math.ceil(tube_radius / cell))
    g = (np.arange(-m, m) + 0.5) * cell
    cx, cy = np.meshgrid(g, g, indexing="ij")
    return m, (np.hypot(cx, cy) <= tube_radius).ravel()


def surface_height(positions, radii, *, tube_radius: float, cell: float,
                   center_xy=(0.0, 0.0), groups=None, n_groups: int | None = None):
    """Mean height [m] of a granular bed's top surface in a vertical tube: the cross-
    section is cut into square cells of side ``cell`` (those whose centre lies inside the
    tube), the top of the highest sphere in each cell is its height (0 for an empty cell),
    and the heights are averaged over the cells.

    With ``groups`` (an integer per sphere, e.g. its world, in 0..n_groups-1) the spheres
    are separate beds in identical tubes and an array of n_groups heights is returned."""
    p = np.asarray(positions, float).reshape(-1, 3)
    r = np.asarray(radii, float).reshape(-1)
    single = groups is None
    g_id = np.zeros(len(r), int) if single else np.asarray(groups, int).reshape(-1)
    ng = 1 if single else int(n_groups if n_groups is not None else (g_id.max(initial=-1) + 1))
    m, inside = _tube_cells(tube_radius, cell)
    top = np.zeros((ng, (2 * m) ** 2))
    if len(r):
        ix = np.floor((p[:, 0] - center_xy[0]) / cell).astype(int) + m
        iy = np.floor((p[:, 1] - center_xy[1]) / cell).astype(int) + m
        ok = (ix >= 0) & (ix < 2 * m) & (iy >= 0) & (iy < 2 * m)
        np.maximum.at(top, (g_id[ok], ix[ok] * 2 * m + iy[ok]), p[ok, 2] + r[ok])
    h = top[:, inside].mean(axis=1)
    return float(h[0]) if single else h


@wp.kernel
def _cell_tops(x: wp.array(dtype=Any), radius: wp.array(dtype=wp.float64),
               active: wp.array(dtype=int), world: wp.array(dtype=int),
               cell: wp.float64, m: int, top: wp.array2d(dtype=wp.float64),
               count: wp.array(dtype=int)):
    # one thread per particle: a maximum and a count, whatever the order of the threads
    p = wp.tid()
    if active[p] == 0:
        return
    w = world[p]
    wp.atomic_add(count, w, 1)
    z = wp.float64(x[p][2])
    if z <= wp.float64(0.0):
        return
    ix = int(wp.floor(wp.float64(x[p][0]) / cell)) + m
    iy = int(wp.floor(wp.float64(x[p][1]) / cell)) + m
    side = 2 * m
    if ix >= 0 and ix < side and iy >= 0 and iy < side:
        wp.atomic_max(top, w, ix * side + iy, z + radius[p])


@wp.kernel
def _mean_tops(top: wp.array2d(dtype=wp.float64), inside: wp.array(dtype=int),
               height: wp.array(dtype=wp.float64)):
    # one thread per world, its cells inside the tube in order
    w = wp.tid()
    total = wp.float64(0.0)
    for k in range(inside.shape[0]):
        total += top[w, inside[k]]
    height[w] = total / wp.float64(inside.shape[0])


class SurfaceProbe:
    """:func:`surface_height` of every world's bed (its active spheres above z = 0, in a
    tube on the world's axis) and its count of active particles, for all worlds of a
    :class:`demwarp.simulation.Simulation` at once, on the simulation's device: only the
    heights and counts come back (the heights equal the host function's to round-off:
    the mean over the cells is summed in another order)."""

    def __init__(self, sim, *, tube_radius: float, cell: float):
        self.sim = sim
        nw = sim.model.n_worlds
        self.m, inside = _tube_cells(tube_radius, cell)
        self.cell = float(cell)
        dev = sim.device
        self._radius = wp.array(np.asarray(sim.model.radius, np.float64), dtype=wp.float64,
                                device=dev)
        self._inside = wp.array(np.flatnonzero(inside).astype(np.int32), dtype=int, device=dev)
        self._top = wp.zeros((nw, (2 * self.m) ** 2), dtype=wp.float64, device=dev)
        self._height = wp.zeros(nw, dtype=wp.float64, device=dev)
        self._count = wp.zeros(nw, dtype=int, device=dev)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(surface height of each world [m], active particles of each world)."""
        st, dev = self.sim.state, self.sim.device
        self._top.zero_()
        self._count.zero_()
        wp.launch(_cell_tops, dim=st.n, device=dev,
                  inputs=[st.x, self._radius, st.active, st.world, wp.float64(self.cell),
                          self.m, self._top, self._count])
        wp.launch(_mean_tops, dim=self.sim.model.n_worlds, device=dev,
                  inputs=[self._top, self._inside, self._height])
        # copies: on a CPU ``numpy()`` is a view of the array, which the next read fills
        return self._height.numpy().copy(), self._count.numpy().copy()


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Condition:
    """An operating condition of a twin: ``name`` (also the dataset dimension and the
    measured-data column), ``unit``, ``meaning``; ``optional``: an observation may leave
    it out (the preset's own value is then used, given to ``run_batch`` as None);
    ``plan``: the values the instrument is usually run at, from which a measurement plan
    proposes the ones not yet measured (``demwarp diagnose --suggest``); ``flag``: the name
    of a flattened 0/1 variable along this condition that says whether the measures at each
    value stand on their own (the drum's ``steady``). A sample whose status is not ``ok``
    because of one value still has usable measures at the others, and studies analyse
    them there."""

    name: str
    unit: str
    meaning: str
    optional: bool = False
    plan: tuple = ()
    flag: str | None = None


@dataclass(frozen=True)
class Twin:
    """A digital twin behind the one protocol that studies, calibration and the command
    line use.

    ``run_batch(sets, *, conditions=None, preset="tiny", seeds=0, device=None,
    progress=None) -> records``: one record per parameter set, every set a world of one
    batched simulation; ``conditions`` maps the twin's condition name to its values
    (None: the preset's); ``progress(message)``, if given, is told the stage and the
    simulated time as the run goes (one line of text).  ``flatten(record)`` lays a
    record out as
    ``{key: (value or list, unit, dimension or None)}`` for a dataset;
    ``values(record, measure)`` gives a measure at each condition value, in order.
    ``measures``: the measures a measured-data file may give, name -> unit.
    ``bench_minutes``: the instrument time one measurement takes in the laboratory (one
    condition value with its usual repeats, filling and cleaning included), an estimate
    for measurement plans; each twin's module states what it assumes.
    """

    name: str
    instrument: str
    presets: dict
    condition: Condition | None
    measures: dict
    run_batch: object
    flatten: object
    values: object
    cli: object
    bench_minutes: float = 0.0

    @property
    def condition_name(self) -> str | None:
        return None if self.condition is None else self.condition.name

    def get_preset(self, name) -> Preset:
        return get_preset(self.presets, name, self.instrument)


def unconditioned(run, instrument: str):
    """The protocol's ``run_batch`` of a twin without an operating condition, from its
    ``run(sets, preset, seeds, device=, progress=)``: conditions are refused."""
    def run_batch(parameter_sets, *, conditions=None, preset="tiny", seeds=0, device=None,
                  progress=None) -> list[dict]:
        if conditions:
            raise ValueError(f"the {instrument} has no operating conditions, got "
                             f"{sorted(conditions)}")
        return run(parameter_sets, preset, seeds, device=device, progress=progress)

    run_batch.__doc__ = f"The protocol's batch of the {instrument} (no operating condition)."
    return run_batch


def single_value(rec: dict, measure: str) -> list:
    """The protocol's ``values`` of a twin without a condition: the one value."""
    return [rec.get(measure)]


def record_units(rec: dict, key: str, default: str = "1") -> str:
    """The unit a record gives for ``key``."""
    return (rec.get("units") or {}).get(key, default)


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (``prog: error: ...``, exit
    code 2), naming the bad value, without the usage block; subparsers inherit it."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def twin_parser(name: str, description: str, presets: dict,
                default: str = "paper") -> OneLineParser:
    """The parser of ``demwarp twin NAME`` with the options every twin takes."""
    parser = OneLineParser(prog=f"demwarp twin {name}", description=description)
    return add_common_arguments(parser, presets, default=default)


def add_common_arguments(parser: argparse.ArgumentParser, presets: dict,
                         default: str = "paper", *, preset_help: str | None = None,
                         out_help: str | None = None) -> argparse.ArgumentParser:
    """The options every twin takes (``preset_help`` and ``out_help`` replace the default
    help of ``--preset`` and ``--out``)."""
    def preset_name(text):
        try:
            get_preset(presets, text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        return text

    parser.add_argument("--preset", default=None, type=preset_name,
                        help=preset_help or f"fidelity preset: {', '.join(presets)}, or "
                                            f"NAME:cgK coarse-grained K times (default: "
                                            f"{default} on a GPU, {CPU_PRESET} on a CPU)")
    parser.set_defaults(preset_table=presets, gpu_preset=default)
    for name, p in PARAMETERS.items():
        flags = [f"--{name.replace('_', '-')}"] + (["--cor"] if name == "restitution" else [])
        default = {"base": lambda: f"default {p.default:g}",
                   "extension": lambda: f"null value {p.null:g}",
                   "wall": lambda: f"default: as {p.tied_to}",
                   "material": lambda: "default: the preset's"}[p.kind]()
        unit = "" if p.unit == "1" else f" [{p.unit}]"
        parser.add_argument(*flags, dest=name, type=float, default=None, metavar="X",
                            help=f"{p.meaning}{unit} ({default})")
    parser.add_argument("--shape", default=None, choices=["sphere", "clump"],
                        help="particle shape: sphere (default) or clump, rigid clumps of "
                             "spheres of --aspect-ratio > 1 (--clump-spheres of them)")
    parser.add_argument("--seed", type=int, default=0, help="fill seed (default 0)")
    parser.add_argument("--device", default=None,
                        help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object (and nothing else) on stdout")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress line on stderr")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help=out_help or "also write figures and the final particles (VTK) "
                                         "to DIR")
    return parser


def parameters_from_args(args) -> ParameterSet:
    """The parameter set of the catalogue flags given on the command line; ``--shape``
    must agree with ``--aspect-ratio`` (a clump's is above 1, a sphere's 1)."""
    params = parse_parameters(**{name: getattr(args, name) for name in PARAMETERS})
    shape = getattr(args, "shape", None)
    ratio = params.get("aspect_ratio", 1.0)
    if shape == "clump" and ratio == 1.0:
        raise ValueError("--shape clump needs --aspect-ratio above 1 (1 is a sphere)")
    if shape == "sphere" and ratio != 1.0:
        raise ValueError(f"--shape sphere has aspect ratio 1, got --aspect-ratio {ratio:g}; "
                         f"use --shape clump")
    return params


def emit(record: dict, as_json: bool, summary) -> None:
    """Print the record: one JSON object on stdout, or the human ``summary(record)``."""
    if as_json:
        sys.stdout.write(json.dumps(to_jsonable(record)) + "\n")
    else:
        print(summary(record))


def out_dir(path) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def with_outputs(rec: dict, args, write_outputs) -> dict:
    """A twin CLI's record after its run: ``--out``'s files written by
    ``write_outputs(rec, folder)`` (listed under ``files``) and the final state, which
    is no part of the printed record, dropped."""
    if getattr(args, "out", None):
        rec["files"] = [str(f) for f in write_outputs(rec, args.out)]
    rec.pop("final", None)
    return rec


def draw_side_view(ax, positions, radii, color="0.35", slab: float | None = None):
    """The particles seen from the side (x-z, orthographic), as discs in mm; ``slab``
    [m]: only those whose centres lie within that of the plane y = 0 (a section)."""
    from matplotlib.collections import EllipseCollection

    x = np.asarray(positions, float) * 1e3
    d = 2e3 * np.asarray(radii, float)
    if slab is not None:
        keep = np.abs(x[:, 1]) < 1e3 * slab
        x, d = x[keep], d[keep]
    ax.add_collection(EllipseCollection(d, d, np.zeros_like(d), units="xy",
                                        offsets=x[:, [0, 2]], offset_transform=ax.transData,
                                        facecolors=color, edgecolors="none"))
    if len(x):
        ax.set_xlim(x[:, 0].min() - 5, x[:, 0].max() + 5)
        ax.set_ylim(min(0.0, x[:, 2].min()) - 5, x[:, 2].max() + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")


def write_rig_outputs(record: dict, directory, name: str, walls, draw, *, panels: int,
                      extent: float) -> list:
    """The ``--out`` files of a rig twin: ``<name>.png`` with ``panels`` panels side by
    side drawn by ``draw(axes)``, the final particles ``<name>.vtu`` (from
    ``record["final"]``'s positions and radii) and the ``walls`` as ``<name>_walls.vtu``
    (an unbounded plane cut to ``extent`` [m]); returns the paths written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demwarp import io

    d = out_dir(directory)
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 4.0), squeeze=False)
    draw(list(axes[0]))
    fig.suptitle(f"{name} ({record['preset']}, seed {record['seed']}): {record['status']}",
                 fontsize=10)
    fig.tight_layout()
    paths = [d / f"{name}.png"]
    fig.savefig(paths[0], dpi=100)
    plt.close(fig)
    paths.append(write_final_particles(d / f"{name}.vtu", record))
    paths.append(io.write_walls(d / f"{name}_walls.vtu", walls, extent=extent))
    return paths


def write_final_particles(path, record: dict) -> Path:
    """A record's final particles (``record["final"]``'s positions and radii, at rest)
    as a ``.vtu`` snapshot stamped with the record's simulated time and step."""
    from demwarp import io

    x, r = record["final"]["positions"], record["final"]["radii"]
    step = int(round(record["simulated_s"] / record["dt_s"])) if record.get("dt_s") else 0
    return io.write_snapshot(path, {"position": x, "radius": r, "velocity": np.zeros_like(x),
                                    "spin": np.zeros_like(x), "world": np.zeros(len(r), int),
                                    "index": np.arange(len(r)),
                                    "time": record["simulated_s"], "step": step})


def run_cli(argv, build_parser, run_from_args, summary) -> int:
    """Shared CLI driver: parse, check the output folder, run, print; bad input gives
    exit code 2 and a message on stderr (never a traceback), before anything runs."""
    parser = build_parser()
    args = parser.parse_args(list(argv))
    out = getattr(args, "out", None)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        print(f"{parser.prog}: error: --out {out} is a file, not a folder", file=sys.stderr)
        return 2
    if args.preset is None:
        try:
            parameters_from_args(args)      # a bad value is refused before the note
            from demwarp.simulation import resolve_device

            gpu = resolve_device(args.device).is_cuda
        except ValueError as exc:
            if DEBUG:
                raise
            print(f"{parser.prog}: error: {exc}", file=sys.stderr)
            return 2
        args.preset = args.gpu_preset if gpu else CPU_PRESET
        if not gpu:
            print(f"{parser.prog}: no --preset given: running '{args.preset}' on the CPU "
                  f"('{args.gpu_preset}' is for a GPU): "
                  f"{args.preset_table[args.preset].note}", file=sys.stderr)
    bars = []

    def progress(message):
        """The run's stage on one status line of stderr (a terminal only), opened at the
        first message, so that an error found before the run starts stays one line."""
        if not bars:
            from tqdm import tqdm

            bars.append(tqdm(desc=parser.prog, bar_format="{desc} [{elapsed}] {postfix}",
                             file=sys.stderr, leave=False, disable=None))
        bars[0].set_postfix_str(message, refresh=True)

    args.progress = None if args.quiet else progress
    try:
        record = run_from_args(args)
    except ValueError as exc:
        if DEBUG:
            raise
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        for bar in bars:
            bar.close()
    emit(record, args.json, summary)
    return 0 if record.get("status") == "ok" else 1
