"""Materials, contact-law parameters, size distributions and the time step.

Everything here is plain host-side Python with validation: a bad value raises
``ValueError`` naming the value.  The contact law itself is evaluated in
:mod:`demwarp.kernels`; this module only describes its parameters.

Contact style (one documented style, as LIGGGHTS does it)
---------------------------------------------------------
``hertz/mindlin/cdt/sjkr`` -- LIGGGHTS 3.8 ``pair_style gran model hertz tangential
history cohesion sjkr rolling_friction cdt`` with ``wall/gran model hertz tangential
history rolling_friction cdt``.  See ``demwarp/kernels.py`` for the equations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def finite_number(name: str, value) -> float:
    """``value`` as a finite float, or a ValueError naming ``name`` and the value
    (booleans are refused: ``True`` is not a friction coefficient)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    _check(math.isfinite(v), f"{name} must be finite, got {value!r}")
    return v


@dataclass(frozen=True)
class Material:
    """Elastic solid: Young's modulus Y [Pa], Poisson ratio nu [-], density [kg/m^3]."""

    youngs: float = 5.0e6
    poisson: float = 0.3
    density: float = 1000.0

    def __post_init__(self):
        y = finite_number("youngs", self.youngs)
        nu = finite_number("poisson", self.poisson)
        rho = finite_number("density", self.density)
        _check(y > 0, f"youngs must be > 0 Pa, got {self.youngs!r}")
        _check(-1.0 < nu < 0.5, f"poisson must be in (-1, 0.5), got {self.poisson!r}")
        _check(rho > 0, f"density must be > 0 kg/m^3, got {self.density!r}")

    @property
    def shear_modulus(self) -> float:
        return self.youngs / (2.0 * (1.0 + self.poisson))

    @classmethod
    def from_shear(cls, shear_modulus: float, poisson: float, density: float) -> "Material":
        """The material of shear modulus G [Pa] (the EDEM papers' input): Y = 2 G (1 + nu)."""
        g = finite_number("shear_modulus", shear_modulus)
        _check(g > 0, f"shear_modulus must be > 0 Pa, got {shear_modulus!r}")
        nu = finite_number("poisson", poisson)
        return cls(2.0 * g * (1.0 + nu), nu, density)


MATERIALS = {
    "steel": (Material.from_shear(7.97e10, 0.30, 7865.0),
              "Xie et al. 2021 (funnel and tray; after Ucgul et al. 2015): G 7.97e10 Pa, "
              "nu 0.3, 7865 kg/m^3"),
    "acrylic": (Material.from_shear(1.15e9, 0.35, 1385.0),
                "Adilet et al. 2021, Table 1: G 1.15e9 Pa, nu 0.35, 1385 kg/m^3"),
    "pla": (Material.from_shear(2.42e8, 0.36, 1050.0),
            "Adilet et al. 2021, Table 1: G 2.42e8 Pa, nu 0.36, 1050 kg/m^3"),
    "glass": (Material(6.3e10, 0.23, 2500.0),
              "soda-lime glass, handbook values: Y 6.3e10 Pa, nu 0.23, 2500 kg/m^3"),
}
"""Named wall materials: name -> (Material, source).  :func:`register_material` adds
one."""


def register_material(name: str, material: Material, source: str) -> Material:
    """Add a named material (a wall's, or a particle's) to :data:`MATERIALS`."""
    _check(isinstance(name, str) and name.isidentifier(),
           f"material name must be a plain identifier, got {name!r}")
    _check(isinstance(material, Material), f"material must be a Material, got {material!r}")
    MATERIALS[name.lower()] = (material, str(source))
    return material


def get_material(name) -> Material:
    """The Material called ``name`` (:data:`MATERIALS`), or ``name`` itself if it is one."""
    if isinstance(name, Material):
        return name
    key = str(name).lower()
    if key not in MATERIALS:
        raise ValueError(f"unknown material {name!r}; the named materials are "
                         f"{', '.join(MATERIALS)} (add one with register_material)")
    return MATERIALS[key][0]


def effective_youngs(a: Material, b: Material) -> float:
    """Y* with 1/Y* = (1 - nu_a^2)/Y_a + (1 - nu_b^2)/Y_b."""
    return 1.0 / ((1 - a.poisson**2) / a.youngs + (1 - b.poisson**2) / b.youngs)


def effective_shear(a: Material, b: Material) -> float:
    """G* with 1/G* = 2(2 - nu_a)(1 + nu_a)/Y_a + 2(2 - nu_b)(1 + nu_b)/Y_b."""
    return 1.0 / (
        2 * (2 - a.poisson) * (1 + a.poisson) / a.youngs
        + 2 * (2 - b.poisson) * (1 + b.poisson) / b.youngs
    )


def damping_beta(restitution: float) -> float:
    """beta = ln(e) / sqrt(ln(e)^2 + pi^2) (<= 0; 0 for e = 1)."""
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi * math.pi)


@dataclass(frozen=True)
class Parameter:
    """An entry of the parameter catalogue.

    ``name`` (as in :class:`ContactLaw`, designs, datasets and, with dashes, on the
    command line), ``unit`` (UDUNITS spelling, as in netCDF attributes), ``null`` (for a
    model extension, the value at which it is the base model; None for a base
    parameter), ``range`` (lo, hi) of allowed values (None: unbounded; lo itself excluded
    where ``low_open``), ``meaning`` (one line, also the datasets' ``long_name``),
    ``default`` (None: the null value), ``search`` (default bounds of a design or a
    calibration; None: the range), ``tied_to`` (a particle-wall parameter: the
    particle-particle parameter whose value it takes when it is not given, the base
    model's tie; its ``null`` is None), ``size_exponent`` (coarse graining: the value
    for particles k times larger that keeps the bulk behaviour is value * k**exponent,
    :func:`coarse_grained`).
    """

    name: str
    unit: str
    null: float | None
    range: tuple
    meaning: str
    default: float | None = None
    search: tuple | None = None
    low_open: bool = False
    tied_to: str | None = None
    size_exponent: float = 0.0

    def __post_init__(self):
        if self.default is None:
            object.__setattr__(self, "default", self.null)
        if self.search is None:
            object.__setattr__(self, "search", tuple(self.range))

    @property
    def kind(self) -> str:
        """``base`` (always set), ``extension`` (null value = base model), ``wall`` (a
        particle-wall value, tied to a particle-particle one unless given) or
        ``material`` (a particle property, the preset's unless given: ``tied_to`` is
        ``"preset"``)."""
        if self.tied_to == "preset":
            return "material"
        if self.tied_to is not None:
            return "wall"
        return "base" if self.null is None else "extension"

    def check(self, value) -> float:
        """``value`` as a float, or a ValueError naming the parameter, the value and the
        allowed range."""
        v = finite_number(self.name, value)
        lo, hi = self.range
        bad = lo is not None and (v <= lo if self.low_open else v < lo)
        bad = bad or (hi is not None and v > hi)
        if bad:
            if hi is None:
                allowed = f"> {lo:g}" if self.low_open else f">= {lo:g}"
            else:
                allowed = f"in {'(' if self.low_open else '['}{lo:g}, {hi:g}]"
            raise ValueError(f"{self.name} must be {allowed}, got {value!r}")
        return v

    def as_dict(self) -> dict:
        out = {"name": self.name, "unit": self.unit, "null": self.null,
               "range": list(self.range), "meaning": self.meaning}
        if self.tied_to is not None:
            out["tied_to"] = self.tied_to
        return out


PARAMETERS = {p.name: p for p in (
    Parameter("restitution", "1", None, (0.0, 1.0), "coefficient of restitution", 0.5,
              (0.1, 0.9), low_open=True),
    Parameter("mu_s", "1", None, (0.0, None), "sliding friction coefficient", 0.5, (0.05, 1.0)),
    Parameter("mu_r", "1", None, (0.0, None), "rolling friction coefficient (CDT)", 0.1,
              (0.0, 0.5)),
    Parameter("ced", "J m-3", None, (0.0, None), "cohesive energy density (SJKR)", 0.0,
              (0.0, 1.0e5)),
    Parameter("wall_friction", "1", 1.0, (0.0, None),
              "particle-wall mu_s and mu_r as a multiple of the particle-particle ones",
              search=(0.05, 2.0)),
    Parameter("wall_ced", "J m-3", 0.0, (0.0, None),
              "particle-wall SJKR cohesive energy density", search=(0.0, 1.0e5)),
    Parameter("rolling_damping", "1", 0.0, (0.0, None),
              "viscous rolling damping ratio eta_r of the EPSD model", search=(0.0, 1.0)),
    Parameter("cohesion_range", "1", 0.0, (0.0, None),
              "range of cohesion beyond contact, as a fraction of R*", search=(0.0, 0.3)),
    Parameter("restitution_slope", "s m-1", 0.0, (0.0, None),
              "velocity-dependent restitution e / (1 + s v_n), v_n the normal speed", search=(0.0, 5.0)),
    Parameter("air_drag", "1", 0.0, (0.0, None),
              "interstitial air drag, a multiple of still air's at 20 C", search=(0.0, 200.0),
              size_exponent=2.0),
    Parameter("surface_energy", "J m-2", 0.0, (0.0, None),
              "JKR surface energy gamma between particles (pull-off 1.5 pi gamma R*)",
              search=(0.0, 0.05), size_exponent=1.0),
    Parameter("wall_surface_energy", "J m-2", 0.0, (0.0, None),
              "JKR surface energy gamma between particles and walls", search=(0.0, 0.05),
              size_exponent=1.0),
    Parameter("wall_restitution", "1", None, (0.0, 1.0),
              "particle-wall coefficient of restitution", search=(0.1, 0.9), low_open=True,
              tied_to="restitution"),
    Parameter("wall_mu_s", "1", None, (0.0, None), "particle-wall sliding friction coefficient",
              search=(0.05, 1.0), tied_to="mu_s"),
    Parameter("wall_mu_r", "1", None, (0.0, None),
              "particle-wall rolling friction coefficient (CDT)", search=(0.0, 0.5),
              tied_to="mu_r"),
)}
"""The engine's parameter catalogue: the fields of :class:`ContactLaw` and of
:class:`BodyForces` (the twins add the size distribution's ``psd_width``,
:data:`twins.common.PARAMETERS`)."""

def coarse_grained(values: dict, k: float, catalogue: dict | None = None) -> dict:
    """The parameter values for particles ``k`` times larger (k > 0; k > 1 coarse
    graining) that keep the bulk behaviour of ``values``: each value times
    k**``size_exponent`` of its catalogue entry (``catalogue``: default :data:`PARAMETERS`;
    an unknown name raises ``ValueError``).

    The rules (the coarse particles keep the density, the elastic moduli and the bulk's
    geometry, so the bulk's stresses and velocities are unchanged; a contact then carries
    k^2 times the force, and a Hertz overlap scales with the size, Bierwisch, Kraft,
    Riedel & Moseler 2009, J. Mech. Phys. Solids 57:10-31; dimensionless coefficients are
    invariant under the exact scaling of Feng & Owen 2014, Comp. Part. Mech. 1:159-168):

    - restitution, sliding and CDT rolling friction (torque mu_r R* F_n: k^3, as the
      stresses' moment), the EPSD rolling-damping ratio, the restitution slope (s/m, the
      velocities are kept), the size distribution's width and shape: unchanged;
    - SJKR cohesion, particle-particle and particle-wall: unchanged. Its force is the
      energy density times the contact area, and that area grows as k^2 with the
      overlap, which is the k^2 scaling of cohesive forces that coarse-grain models of
      cohesion prescribe (Chan & Washino 2018, Chem. Eng. Res. Des. 132:1060-1069);
    - cohesion range (a fraction of R*): unchanged, the range growing as k with the
      particles as Chan & Washino's liquid-bridge rupture distance does;
    - JKR surface energy: times k. The pull-off force 1.5 pi gamma R* grows only as k
      with gamma fixed; k gamma makes it k^2, the scaling of the adhesive force with the
      square of the particle size that Thakur, Ooi & Ahmadian (2016, Powder Technol.
      293:130-137) found to keep a cohesive bulk's response;
    - air drag: times k^2. A coarse particle stands for k^3 fine ones, and Stokes drag
      grows only as d (Sakai & Koshizuka 2009, Chem. Eng. Sci. 64:533-539: the coarse
      particle takes the drag of the fine ones it replaces); exact at low Reynolds
      number, an approximation where the drag's Reynolds correction matters.

    What no parameter rule can keep is the number of particles across the instrument:
    coarser presets give steeper heaps at the same parameters (twins/heap.py), which is
    what :func:`studies.discrepancy.resolution_check` measures."""
    catalogue = PARAMETERS if catalogue is None else catalogue
    k = finite_number("coarse-graining ratio", k)
    _check(k > 0, f"coarse-graining ratio must be > 0, got {k!r}")
    out = {}
    for name, value in values.items():
        if name not in catalogue:
            raise ValueError(f"unknown parameter {name!r} to coarse-grain; the parameters "
                             f"are {', '.join(catalogue)}")
        e = catalogue[name].size_exponent
        out[name] = value if e == 0.0 else value * k**e
    return out


BODY_PARAMETERS = ("air_drag",)
"""The catalogue entries that are fields of :class:`BodyForces`, not of a contact law."""
EXTENSIONS = {name: p.null for name, p in PARAMETERS.items()
              if p.kind == "extension" and name not in BODY_PARAMETERS}
"""Null value of every contact-law extension of :class:`ContactLaw`."""
WALL_PARAMETERS = {name: p.tied_to for name, p in PARAMETERS.items() if p.kind == "wall"}
"""The particle-wall parameters of :class:`ContactLaw`, each with the particle-particle
parameter it takes when not given (None)."""


@dataclass(frozen=True)
class BodyForces:
    """Forces on every particle of a world that are not contacts (the ``body``
    sub-model family of :mod:`demwarp.contact`; gravity itself is the Model's vector).

    air_drag: interstitial air drag, as a multiple of the drag of still air at 20 C
        (Schiller-Naumann, viscosity 1.81e-5 Pa s, density 1.204 kg/m^3), on every
        particle of the world (0: vacuum, the base model; 1: real air).
    """

    air_drag: float = 0.0

    def __post_init__(self):
        for name in BODY_PARAMETERS:
            PARAMETERS[name].check(getattr(self, name))

    def value(self, name: str) -> float:
        """The value of parameter ``name``; ValueError if it is not a body force's."""
        if name not in BODY_PARAMETERS:
            raise ValueError(f"body forces have no parameter {name!r}")
        return float(getattr(self, name))


@dataclass(frozen=True)
class ContactLaw:
    """Parameters of one contact pair type (particle-particle or particle-wall).

    Every field but ``cohesion`` and ``extra`` is an entry of :data:`PARAMETERS` (unit,
    range, meaning) and is checked against it.

    Base model (style ``hertz/mindlin/cdt/sjkr``, the reference study's):

    restitution: coefficient of restitution e in (0, 1].
    mu_s: sliding (Coulomb) friction coefficient, >= 0.
    mu_r: CDT rolling friction coefficient, >= 0.
    ced: SJKR cohesive energy density [J/m^3], >= 0.
    cohesion: for particle-wall laws only, whether the particle ``ced`` acts at the wall
        (off in the reference twins).  Particle-particle cohesion is governed by ``ced``.

    Model extensions (:data:`EXTENSIONS`): each a physical mechanism whose null value
    (the default) gives back the base model exactly, bit for bit.

    wall_friction: particle-wall mu_s and mu_r as this multiple of the particle-particle
        ones (1: the base model ties them together).
    wall_ced: particle-wall SJKR cohesive energy density [J/m^3] (0: none), used where
        the wall law does not take the particle ``ced`` (``cohesion`` False).
    rolling_damping: viscous rolling damping ratio eta_r of the EPSD model (Ai et al.
        2011, model C; LIGGGHTS ``epsd2``): a dashpot torque C_r (wi - wj), C_r = 2 eta_r
        sqrt(I_r k_r), k_r = 2.25 kn mu_r^2 R*^2, I_r = 1 / sum 1/(7/5 m R^2), added to the
        CDT torque (0: CDT alone).
    cohesion_range: range of cohesion beyond contact as a fraction c of R* (a bridge, in
        the spirit of liquid-bridge and ``sjkr2``-type models): across a gap g < c R* the
        pair attracts with F = ced pi R* (c R*) (1 - g / (c R*)), and while overlapping
        with F = ced pi c R*^2 on top of SJKR (0: cohesion only in contact).  Acts
        between particles, not at walls.
    restitution_slope: velocity-dependent restitution e(v) = e / (1 + s |v_n|), v_n the
        instantaneous normal relative speed, s in s/m (0: constant e).
    surface_energy: JKR surface energy gamma [J/m^2] between particles (0: Hertz, the
        base model); selects the ``jkr`` normal sub-model of :mod:`demwarp.contact`.
    wall_surface_energy: the same against walls (0: none).

    Particle-wall values (:data:`WALL_PARAMETERS`; None, the default, takes the
    particle-particle value, the base model's tie): ``wall_restitution``, ``wall_mu_s``,
    ``wall_mu_r``.  ``wall_friction`` scales only tied friction coefficients.

    Air drag, a body force, is not a contact-law parameter: see :class:`BodyForces`.

    extra: values of the parameters of contact sub-models registered outside this
        class (:func:`demwarp.contact.register`), name -> value.
    """

    restitution: float = 0.5
    mu_s: float = 0.5
    mu_r: float = 0.1
    ced: float = 0.0
    cohesion: bool = True
    wall_friction: float = 1.0
    wall_ced: float = 0.0
    rolling_damping: float = 0.0
    cohesion_range: float = 0.0
    restitution_slope: float = 0.0
    surface_energy: float = 0.0
    wall_surface_energy: float = 0.0
    wall_restitution: float | None = None
    wall_mu_s: float | None = None
    wall_mu_r: float | None = None
    extra: dict = field(default_factory=dict, hash=False)

    def __post_init__(self):
        for name, parameter in PARAMETERS.items():
            if name not in BODY_PARAMETERS and not (name in WALL_PARAMETERS
                                                    and getattr(self, name) is None):
                parameter.check(getattr(self, name))
        if self.wall_friction != 1.0:
            both = [k for k in ("wall_mu_s", "wall_mu_r") if getattr(self, k) is not None]
            _check(not both, f"wall_friction {self.wall_friction!r} scales the tied "
                             f"particle-wall friction, but {', '.join(both)} is given: "
                             f"give one or the other")
        for name, value in self.extra.items():
            _check(not hasattr(self, name),
                   f"extra parameter {name!r} is a field of ContactLaw: set it directly")
            finite_number(name, value)

    def value(self, name: str) -> float:
        """The value of parameter ``name`` (a field or an ``extra`` entry); ValueError
        if this law has none."""
        if name in self.extra:
            return float(self.extra[name])
        if name == "extra" or not hasattr(self, name):
            raise ValueError(f"contact law has no parameter {name!r}")
        value = getattr(self, name)
        if value is None:           # a tied particle-wall value
            return float(getattr(self, WALL_PARAMETERS[name]))
        return float(value)

    @property
    def beta(self) -> float:
        return damping_beta(self.restitution)

    def restitution_at(self, speed: float) -> float:
        """The restitution at normal impact ``speed`` [m/s] (``restitution_slope``)."""
        return self.restitution / (1.0 + self.restitution_slope * speed)

    @property
    def extensions(self) -> dict:
        """The extension parameters that differ from their null values."""
        return {k: getattr(self, k) for k, null in EXTENSIONS.items()
                if getattr(self, k) != null}

    def with_(self, **changes) -> "ContactLaw":
        return replace(self, **changes)


def wall_law_from(particle_law: ContactLaw, cohesion: bool = False) -> ContactLaw:
    """The particle-wall law of a particle-particle law.

    Restitution, mu_s and mu_r are ``wall_restitution``, ``wall_mu_s`` and ``wall_mu_r``
    where given; else the particle-particle values (the reference twins' choice), the
    friction coefficients times ``wall_friction``.  Cohesion: SJKR at the wall with the
    particle ``ced`` if ``cohesion``, else with ``wall_ced`` (none by default); JKR with
    ``wall_surface_energy``.  Bridging is a particle-particle effect: off here."""
    law = particle_law
    f = law.wall_friction
    if cohesion:
        ced, on = law.ced, True
    else:
        ced, on = law.wall_ced, law.wall_ced > 0.0
    pick = lambda given, tied, scale=1.0: tied * scale if given is None else given  # noqa: E731
    return replace(law, restitution=pick(law.wall_restitution, law.restitution),
                   mu_s=pick(law.wall_mu_s, law.mu_s, f), mu_r=pick(law.wall_mu_r, law.mu_r, f),
                   ced=ced, cohesion=on, wall_friction=1.0, wall_ced=0.0, cohesion_range=0.0,
                   surface_energy=law.wall_surface_energy, wall_surface_energy=0.0,
                   wall_restitution=None, wall_mu_s=None, wall_mu_r=None)


# ----------------------------------------------------------------------------------
# Size distributions
# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SizeDistribution:
    """Discrete number distribution of sphere diameters [m]."""

    diameters: tuple
    fractions: tuple

    def __post_init__(self):
        d = np.asarray(self.diameters, dtype=float).ravel()
        p = np.asarray(self.fractions, dtype=float).ravel()
        _check(d.size > 0, "size distribution is empty: no diameter classes given")
        _check(d.size == p.size,
               f"size distribution has {d.size} diameters but {p.size} fractions")
        _check(bool(np.all(np.isfinite(d))) and bool(np.all(d > 0)),
               f"diameters must be finite and > 0 m, got {d.tolist()}")
        _check(bool(np.all(np.isfinite(p))) and bool(np.all(p >= 0)),
               f"number fractions must be finite and >= 0, got {p.tolist()}")
        _check(p.sum() > 0, f"number fractions sum to zero: {p.tolist()}")
        object.__setattr__(self, "diameters", tuple(d.tolist()))
        object.__setattr__(self, "fractions", tuple((p / p.sum()).tolist()))

    @classmethod
    def lognormal(cls, mode: float, sigma: float, d_min: float, d_max: float,
                  n_classes: int) -> "SizeDistribution":
        """Log-normal number distribution with the given mode [m] and log-sigma,
        discretised into ``n_classes`` equally spaced classes from d_min to d_max."""
        _check(n_classes >= 1, f"n_classes must be >= 1, got {n_classes!r}")
        _check(sigma > 0, f"sigma must be > 0, got {sigma!r}")
        _check(0 < d_min <= d_max, f"need 0 < d_min <= d_max, got {d_min!r}, {d_max!r}")
        d = np.linspace(d_min, d_max, n_classes)
        mu = math.log(mode) + sigma * sigma
        pdf = np.exp(-((np.log(d) - mu) ** 2) / (2 * sigma * sigma)) / d
        return cls(tuple(d), tuple(pdf))

    @property
    def d_min(self) -> float:
        return min(d for d, p in zip(self.diameters, self.fractions) if p > 0)

    @property
    def d_max(self) -> float:
        return max(d for d, p in zip(self.diameters, self.fractions) if p > 0)

    def mean(self) -> float:
        return float(np.dot(self.diameters, self.fractions))

    def volume_weighted_mean(self) -> float:
        """D[4,3]: sum p d^4 / sum p d^3."""
        d = np.asarray(self.diameters)
        p = np.asarray(self.fractions)
        return float((p * d**4).sum() / (p * d**3).sum())

    def mean_volume(self) -> float:
        d = np.asarray(self.diameters)
        return float(np.dot(self.fractions, math.pi / 6.0 * d**3))

    def scaled(self, k: float) -> "SizeDistribution":
        """Every diameter times ``k`` (> 0), the number fractions kept."""
        k = finite_number("size ratio", k)
        _check(k > 0, f"size ratio must be > 0, got {k!r}")
        return self if k == 1.0 else SizeDistribution(
            tuple((np.asarray(self.diameters) * k).tolist()), self.fractions)

    def widened(self, factor: float) -> "SizeDistribution":
        """The distribution with its spread in log-diameter times ``factor`` about the
        volume-weighted mean D[4,3], which is kept: every diameter d becomes
        k D43 (d / D43)^factor with k restoring D[4,3]; the number fractions stay.
        ``factor`` 1 gives back this distribution exactly (the null value of the
        size-distribution-width extension); 0 a monodisperse one of D[4,3]."""
        f = finite_number("psd_width", factor)
        _check(f >= 0.0, f"psd_width must be >= 0, got {factor!r}")
        if f == 1.0:
            return self
        d43 = self.volume_weighted_mean()
        d = d43 * (np.asarray(self.diameters) / d43) ** f
        p = np.asarray(self.fractions)
        d *= d43 / float((p * d**4).sum() / (p * d**3).sum())
        return SizeDistribution(tuple(d.tolist()), self.fractions)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n diameters drawn by number fraction (seeded generator)."""
        _check(n >= 0, f"particle count must be >= 0, got {n!r}")
        idx = rng.choice(len(self.diameters), size=n, p=np.asarray(self.fractions))
        return np.asarray(self.diameters)[idx]


def reference_medium_distribution() -> SizeDistribution:
    """The reference study's "medium" distribution: 16 classes 0.70-1.45 mm, log-normal
    with mode 1.0 mm, sigma chosen so that the volume-weighted mean is 1.10 mm."""
    from scipy.optimize import brentq

    def d43(s):
        return SizeDistribution.lognormal(1.0e-3, s, 0.70e-3, 1.45e-3, 16).volume_weighted_mean()

    s = brentq(lambda s: d43(s) - 1.10e-3, 0.02, 1.0)
    return SizeDistribution.lognormal(1.0e-3, s, 0.70e-3, 1.45e-3, 16)


# ----------------------------------------------------------------------------------
# Time step
# ----------------------------------------------------------------------------------
def rayleigh_time(radius_min: float, material: Material) -> float:
    """T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766)."""
    return (math.pi * radius_min * math.sqrt(material.density / material.shear_modulus)
            / (0.1631 * material.poisson + 0.8766))


def hertz_contact_time(m_eff: float, r_eff: float, y_eff: float, speed: float) -> float:
    """Elastic Hertz contact duration t_c = 2.87 (m*^2 / (R* Y*^2 v))^(1/5)."""
    return 2.87 * (m_eff**2 / (r_eff * y_eff**2 * speed)) ** 0.2


def hertz_max_overlap(m_eff: float, r_eff: float, y_eff: float, speed: float) -> float:
    """Elastic Hertz maximum overlap (15 m* v^2 / (16 Y* sqrt(R*)))^(2/5)."""
    return (15.0 * m_eff * speed**2 / (16.0 * y_eff * math.sqrt(r_eff))) ** 0.4


def jkr_bond_time(m_eff: float, r_eff: float, y_eff: float, surface_energy: float) -> float:
    """Half-period pi sqrt(m* / k0) of a JKR bond oscillating about zero load, where the
    JKR stiffness dF/d(delta) is k0 = 1.2 Y* a0 at the zero-load contact radius
    a0 = (1.5 R* sqrt(2 pi gamma / Y*))^(2/3) (inf without surface energy)."""
    if surface_energy <= 0.0:
        return math.inf
    a0 = (1.5 * r_eff * math.sqrt(2.0 * math.pi * surface_energy / y_eff)) ** (2.0 / 3.0)
    return math.pi * math.sqrt(m_eff / (1.2 * y_eff * a0))


@dataclass(frozen=True)
class TimeStepLimits:
    """The time-step bounds of a particle set.

    rayleigh: T_R of the smallest particle.
    contact: elastic Hertz contact time at ``impact_speed`` of the stiffest pair of
        smallest particles: two of them, or one against each wall material.
    restitution: the lowest restitution of the contact laws (at ``impact_speed``).
    bond: half-period of the stiffest JKR bond (:func:`jkr_bond_time`; inf without
        surface energy).
    damped: the bound of the damped tangential-rotational mode,
        0.6 (sqrt(1 + z^2) - z) T_R, z = sqrt(5/6) |beta| sqrt(7/2) its damping ratio
        (the tangential dashpot, sized on m*, acts on the effective mass 2/7 m* of a
        sliding-rolling pair of solid spheres).  The form is that of an explicit damped
        oscillator, omega dt < 2 (sqrt(1 + z^2) - z); the factor 0.6 is measured: heaps
        of the ``tiny`` preset with mu_s = 1 (the Coulomb cap rarely cuts the dashpot)
        ran stably at 0.26 T_R and blew up at 0.29 T_R with e = 0.1, blew up at
        0.38 T_R with e = 0.2 and ran at 0.38 T_R with e = 0.3 (z = 1.01, 0.78, 0.61).
        Above e of about 0.45 it does not bind.
    limit: the largest accepted step, min(0.5 T_R, 0.3 t_c, 0.3 t_bond, damped).  An
        undamped linear contact goes unstable at dt = 2 t_c / pi ~ 0.64 t_c with
        velocity Verlet, and damping lowers that, so 0.3 t_c keeps a factor of two (the
        same for the JKR bond's half-period); 0.5 T_R is the usual upper end of the
        Rayleigh criterion (0.2-0.4 T_R is common practice).
    default: 0.2 T_R (capped by the limit).
    """

    rayleigh: float
    contact: float
    impact_speed: float
    restitution: float = 1.0
    bond: float = math.inf
    damped: float = field(init=False)
    limit: float = field(init=False)
    default: float = field(init=False)

    def __post_init__(self):
        z = math.sqrt(5.0 / 6.0 * 3.5) * abs(damping_beta(self.restitution))
        object.__setattr__(self, "damped", 0.6 * (math.sqrt(1.0 + z * z) - z) * self.rayleigh)
        object.__setattr__(self, "limit", min(0.5 * self.rayleigh, 0.3 * self.contact,
                                              0.3 * self.bond, self.damped))
        object.__setattr__(self, "default", min(0.2 * self.rayleigh, self.limit))


def time_step_limits(radius_min: float, material: Material, impact_speed: float = 1.0,
                     restitution: float = 1.0, walls=(), surface_energy: float = 0.0,
                     wall_surface_energy: float = 0.0) -> TimeStepLimits:
    """The limits for particles of ``material`` down to ``radius_min``: pairs of them,
    and against each wall material of ``walls`` (Materials); the largest JKR surface
    energies between particles and against walls (walls of the particle material when
    none is given)."""
    _check(radius_min > 0, f"radius must be > 0 m, got {radius_min!r}")
    _check(impact_speed > 0, f"impact_speed must be > 0 m/s, got {impact_speed!r}")
    _check(0.0 < restitution <= 1.0, f"restitution must be in (0, 1], got {restitution!r}")
    m = material.density * 4.0 / 3.0 * math.pi * radius_min**3
    y_eff = effective_youngs(material, material)
    tc = hertz_contact_time(0.5 * m, 0.5 * radius_min, y_eff, impact_speed)
    bond = jkr_bond_time(0.5 * m, 0.5 * radius_min, y_eff, surface_energy)
    for wall in (list(walls) or [material]):
        y_wall = effective_youngs(material, wall)
        tc = min(tc, hertz_contact_time(m, radius_min, y_wall, impact_speed))
        bond = min(bond, jkr_bond_time(m, radius_min, y_wall, wall_surface_energy))
    return TimeStepLimits(rayleigh_time(radius_min, material), tc, impact_speed,
                          restitution, bond)


def stable_time_step(limits: TimeStepLimits, requested: float | None = None,
                     period: float | None = None, rung: float = 0.9) -> float:
    """The step to run at: ``requested`` (None: ``limits.default``) where it is within
    ``limits.limit``, else lowered to the first rung of the ladder requested x rung^k
    (k = 1, 2, ...) below the limit, and then rounded down to divide ``period`` [s] (a
    sampling period) a whole number of times.  The ladder loses at most 1 - rung of the
    speed and makes parameter sets whose limits differ a little (a continuous design over
    restitution) share a step, so that they can share one batched simulation."""
    if requested is None:
        return limits.default
    dt = float(requested)
    if dt <= limits.limit:
        return dt
    _check(0.0 < rung < 1.0, f"rung must be in (0, 1), got {rung!r}")
    while dt > limits.limit:
        dt *= rung
    if period is not None:
        dt = period / math.ceil(period / dt * (1.0 + 1e-12))
    return dt


def check_time_step(dt: float, limits: TimeStepLimits) -> float:
    dt = finite_number("dt", dt)
    _check(dt > 0, f"time step dt must be > 0 s, got {dt!r}")
    if dt > limits.limit:
        raise ValueError(
            f"time step dt = {dt:.3g} s is above the stability limit {limits.limit:.3g} s "
            f"(0.5 x Rayleigh time {limits.rayleigh:.3g} s, 0.3 x Hertz contact time "
            f"{limits.contact:.3g} s at {limits.impact_speed:g} m/s, damped mode "
            f"{limits.damped:.3g} s at e = {limits.restitution:.3g}"
            + (f", 0.3 x JKR bond half-period {limits.bond:.3g} s"
               if math.isfinite(limits.bond) else "") + "); "
            f"the default would be {limits.default:.3g} s")
    return dt
