"""Digital twin of the Granutools GranuDrum (rotating drum), issue 5.

Procedure (every preset; ``paper`` uses the reference study's numbers)
----------------------------------------------------------------------
Geometry: a cylinder of inner diameter D = 84 mm and depth 20 mm, axis along y
(horizontal), centre on the origin, from y = 0 to y = 20 mm; gravity along -z. The hull and
both side walls are walls of the engine and rotate together about +y. The image plane is x-z,
seen along the axis with x to the right and z up; with ``rpm > 0`` about +y the left wall
(x < 0) moves up, i.e. the drum turns CLOCKWISE in the image and the bed is raised on the
LEFT, as in the real images and in the convention of :mod:`twins.measure`
(``rotation="clockwise"``). Walls share the particle parameters, without cohesion.

1. **Fill to 50 mL** ("pour and cut", the reference's beaker method done in the drum
   itself). The drum is used as the measuring vessel: a seeded loose gas of more particles
   than 50 mL can hold (:func:`pour_count`: 50 mL plus a band two largest diameters high,
   at a solid fraction of 0.64, above any poured bed's) is placed without overlaps anywhere
   in the static drum (:func:`loose_gas`), falls and settles until at rest (kinetic energy
   per particle below that of a mean particle at ``rest_speed``). Everything whose centre
   lies above the 50 mL level is then removed: the level ``z50`` is where the circular
   segment of the drum below it holds 50 mL (:func:`fill_level`, about 3.2 mm below the
   axis). The count that remains, and so the bulk density of the poured bed
   (``fill.bulk_density_kg_m3``), depends on the particle properties, as in the reference
   twins (about 30,000 MCC particles there). ``fill.excess_ok`` checks that the poured
   surface was above the level in every column before the cut.
2. **Spin-up until steady**, judged from the data. The cut bed is first turned rigidly by
   ``pretilt_deg`` (30 deg) about the axis in the drum's sense (:func:`tilt_bed`): the
   drum would carry it there in solid-body rotation anyway (a segment of the round drum
   still fits it exactly), and this saves that first part of the spin-up (0.5 s at
   10 rpm); a bed less stable than that slumps back at once. The drum then turns at each
   requested rpm (one world per rpm, all in one simulation). Every ``spinup_window_s``
   gives, per world, the means over ``spinup_samples`` frames of the surface's dynamic
   angle (line fit over the chord, less noisy than the chord's end points), of the bed's
   centre-of-mass angle about the axis (:func:`bed_angle_deg`) and of the kinetic energy
   per unit mass. A world is steady when none of the three drifts between the last two
   blocks of ``spinup_block`` windows (:func:`block_drift_ok`: block means within
   ``spinup_angle_tol_deg``, or ``spinup_energy_tol`` relative, plus twice their standard
   error, and neither block scattering more than twice the other, which rejects a block
   still holding the rise or the first collapse). The batch spins until every world is
   steady or ``spinup_max_s`` has passed (then ``steady`` is False for those that were not
   and the record's ``status`` is ``"unsteady"``); ``spinup_s`` is when each world first
   met the criterion, ``spinup_run_s`` how long the batch spun before recording.
3. **Recording**: ``n_images`` images ``image_interval_s`` apart (the instrument takes 50
   images 1 s apart). An image is the projected occupancy of the particle discs along the
   drum axis (:func:`twins.measure.drum_occupancy_image`, 400 x 400 px for the 84 mm
   diameter) averaged over ``exposure_frames`` frames spread over ``exposure_s`` (a few ms),
   then thresholded at 0.5 (:func:`twins.measure.binarise_occupancy`): powder is what is
   there for at least half of the exposure, so single fast particles above the surface
   blur away as on a camera.
4. **Measurements** (:func:`twins.measure.measure_drum`, crop 0.10 as the reference
   analysis, chord D/5 centred on the axis, clockwise): the dynamic angle of repose from the
   averaged interface, the cohesive index in the Granutools convention (px of an 800 px
   drum; ``cohesive_index``) and in mm, the cubic fit ``y = a x^3 + b x^2 + c x + d`` in px
   from the drum axis (``cubic_a`` ... ``cubic_d``, RMS ``cubic_rmse_px``) and the same in
   mm. Two measures a camera also gives whatever the surface does: ``bed_angle_deg``,
   the bed's centre-of-mass angle about the axis, and ``wall_coverage``
   (:func:`twins.measure.wall_coverage`), the powder fraction of the cropped outer ring:
   0.5-0.6 when the powder lies in the bed, near 1 when it sticks to the whole wall (wall
   adhesion; then the crop hides the surface's ends and the angle is NaN, while these
   two still measure the state).

Presets (:data:`PRESETS`; geometry, 50 mL fill and procedure are the same for all)
---------------------------------------------------------------------------------
* ``paper``: the reference medium size distribution (16 classes 0.70-1.45 mm, D43 1.1 mm;
  about 50,000 particles), density 1000 kg/m^3, Y 5 MPa, nu 0.3, dt = 1e-5 s (the
  reference's), 50 images 1 s apart (the instrument's), exposure 4 ms (5 frames),
  spin-up windows of 0.5 s in blocks of 4 (so at least 4 s), tolerance 0.5 deg and 5 %,
  at most 20 s. For GPUs.
* ``small``: diameters x 2 (D43 2.2 mm, 8x fewer particles, about 6,000), dt x 2 (the
  same fraction of the smallest particle's Rayleigh time), 20 images 0.5 s apart,
  windows 0.25 s in blocks of 4, tolerance 1 deg, at most 10 s.
* ``tiny``: diameters x 4.5 (D43 4.95 mm, 3.2-6.5 mm; about 420 particles, four across
  the depth), dt x 4.5 (4.5e-5 s), 6 images 0.15 s apart, windows 0.1 s in blocks of 4
  (so at least 0.8 s), tolerance 1.5 deg and 10 %, at most 2.5 s, fill at most 1.5 s.
  The default three speeds run together in about 40 s on one CPU core. Coarse: 25 px
  particles make the surface ragged, so the cohesive index holds a large
  particle-scale part (about 18-25 px800 without cohesion), the cubic fit's RMS is 4-7 px,
  the poured bed is loose near the walls (solid fraction about 0.47 against about 0.6 for
  fine powders) and 6 images are few for a standard deviation; cohesion acts somewhat more
  weakly (the SJKR Bond number of a resting contact scales as d^(-1/3): x 0.6 of paper's).
* ``tiny-long``: ``tiny`` with 24 images (3.6 s of record), about twice its cost. The
  seed-to-seed spread of the dynamic angle (4 seeds, mu_r 0.15, mu_s 0.5, e 0.5) falls
  from 2.5 to 1.6 deg at 10 rpm and from 2.0 to 0.7 deg at 40 rpm: the preset for
  comparisons across speeds (calibration, discrepancy; a diagnosis of one MCC series
  took 41-68 min on one CPU core).

Every record carries ``preset_changes`` (the fields that differ from ``paper``).

Public API
----------
:func:`run_drum` (one parameter set, several rpm), :func:`run_drum_batch` (several
parameter sets x several rpm as the worlds of one simulation), :func:`write_outputs`
(PNG figures), :func:`cli` (``demwarp twin drum ...``), :data:`PRESETS`,
:func:`get_preset`. Parameter checks, the preset base, the record, JSON and the common
CLI options are those of :mod:`twins.common`, shared with the other twins.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demwarp import clumps
from demwarp.materials import SizeDistribution, finite_number, reference_medium_distribution
from twins import common
from twins import measure
from twins.common import DEFAULT_PARAMETERS, to_jsonable  # noqa: F401  (public names)

__all__ = [
    "DRUM_DIAMETER_M", "DRUM_DEPTH_M", "FILL_VOLUME_M3", "DEFAULT_RPM", "DEFAULT_PARAMETERS",
    "DrumPreset", "PRESETS", "get_preset", "check_parameters", "check_rpm",
    "fill_level", "segment_area", "pour_count", "loose_gas", "drum_walls", "block_drift_ok",
    "run_drum", "run_drum_batch", "to_jsonable", "write_outputs", "build_parser", "cli",
]

DRUM_DIAMETER_M = 0.084
DRUM_DEPTH_M = 0.020
FILL_VOLUME_M3 = 50.0e-6
IMAGE_PX = 400
CROP = 0.10
CHORD = 0.2
ROTATION = "clockwise"  # rpm > 0 about +y, seen with x right and z up
DEFAULT_RPM = (10.0, 30.0, 50.0)
POUR_PACKING = 0.64  # solid fraction above that of any poured bed: the pour holds > 50 mL


# ----------------------------------------------------------------------------------
# Parameters and conditions (checked; bad values raise ValueError naming them)
# ----------------------------------------------------------------------------------
check_parameters = common.parse_parameters
"""A complete, checked parameter dict (:func:`twins.common.parse_parameters`)."""


def check_rpm(rpm) -> tuple:
    """Drum speeds as a tuple of positive floats (one number or a sequence)."""
    values = [rpm] if np.ndim(rpm) == 0 else list(rpm)
    if not values:
        raise ValueError("rpm: need at least one drum speed")
    out = []
    for v in values:
        x = finite_number("rpm", v)
        if x <= 0:
            raise ValueError(f"rpm must be > 0 (the drum turns clockwise in the image), got {v!r}")
        out.append(x)
    if len(set(out)) != len(out):
        raise ValueError(f"rpm values must be distinct, got {out}")
    return tuple(out)


# ----------------------------------------------------------------------------------
# Presets
# ----------------------------------------------------------------------------------
def scaled_distribution(sizes: SizeDistribution, factor: float) -> SizeDistribution:
    """The same number distribution with every diameter multiplied by ``factor``."""
    return SizeDistribution(tuple(d * factor for d in sizes.diameters), sizes.fractions)


@dataclass(frozen=True)
class DrumPreset(common.Preset):
    """Fidelity preset of the drum: the particles and numerics of
    :class:`twins.common.Preset` (``sizes``, ``density``, ``youngs``, ``poisson``, ``dt``,
    ``rest_speed``, ``check_s``) plus the procedure timings.

    Fill: ``fill_min_s``/``fill_max_s``; ``pretilt_deg``; spin-up: ``spinup_window_s``,
    ``spinup_samples``, ``spinup_block`` (windows per block), ``spinup_angle_tol_deg``,
    ``spinup_energy_tol`` (relative), ``spinup_max_s``; recording: ``n_images``,
    ``image_interval_s``, ``exposure_s``, ``exposure_frames``, ``px`` (image size for the
    drum diameter)."""

    fill_min_s: float = 0.15
    fill_max_s: float = 2.0
    pretilt_deg: float = 30.0
    spinup_window_s: float = 0.5
    spinup_samples: int = 5
    spinup_block: int = 4
    spinup_angle_tol_deg: float = 0.5
    spinup_energy_tol: float = 0.05
    spinup_max_s: float = 20.0
    n_images: int = 50
    image_interval_s: float = 1.0
    exposure_s: float = 0.004
    exposure_frames: int = 5
    px: int = IMAGE_PX


def _make_presets() -> dict:
    ref = reference_medium_distribution()
    paper = DrumPreset(
        "paper", "reference procedure: 1.1 mm medium distribution, dt 1e-5 s, 50 images 1 s "
        "apart (GPU)", ref)
    small = paper.with_(
        name="small", note="diameters x2 (8x fewer particles), dt x2, 20 images 0.5 s apart, "
        "shorter spin-up windows", sizes=scaled_distribution(ref, 2.0), dt=2.0e-5,
        spinup_window_s=0.25, spinup_block=4, spinup_angle_tol_deg=1.0, spinup_max_s=10.0,
        n_images=20, image_interval_s=0.5)
    tiny = paper.with_(
        name="tiny", note="diameters x4.5 (about 90x fewer particles), dt x4.5, 6 images "
        "0.15 s apart, spin-up windows 0.1 s up to 2.5 s: three speeds in under a minute on "
        "one CPU core",
        sizes=scaled_distribution(ref, 4.5), dt=4.5e-5, fill_max_s=1.5,
        spinup_window_s=0.1, spinup_block=4, spinup_angle_tol_deg=1.5,
        spinup_energy_tol=0.1, spinup_max_s=2.5, n_images=6, image_interval_s=0.15)
    tiny_long = tiny.with_(
        name="tiny-long", note="tiny's particles and spin-up, 24 images 0.15 s apart: "
        "about twice tiny's cost, a dynamic angle repeatable to 0.7-1.6 deg between seeds "
        "instead of 2.0-2.5 deg", n_images=24)
    return {p.name: p for p in (paper, small, tiny, tiny_long)}


PRESETS = _make_presets()


def get_preset(name) -> DrumPreset:
    """The preset called ``name`` (a :class:`DrumPreset` passes through)."""
    return common.get_preset(PRESETS, name, "drum")


# ----------------------------------------------------------------------------------
# Geometry and fill
# ----------------------------------------------------------------------------------
def segment_area(z: float, radius: float = DRUM_DIAMETER_M / 2) -> float:
    """Area [m^2] of the part of a circle of ``radius`` below the height ``z`` measured
    from its centre."""
    zc = min(max(float(z), -radius), radius)
    return radius**2 * math.acos(-zc / radius) + zc * math.sqrt(radius**2 - zc**2)


def fill_level(volume: float = FILL_VOLUME_M3, diameter: float = DRUM_DIAMETER_M,
               depth: float = DRUM_DEPTH_M) -> float:
    """Height z [m] (from the drum axis, up) below which a horizontal drum holds
    ``volume`` [m^3]."""
    from scipy.optimize import brentq

    radius = 0.5 * diameter
    target = volume / depth
    if not 0 < target < math.pi * radius**2:
        raise ValueError(f"fill volume {volume!r} m^3 does not fit a drum of "
                         f"{math.pi * radius**2 * depth:.4g} m^3")
    return float(brentq(lambda z: segment_area(z, radius) - target, -radius, radius,
                        xtol=1e-12))


def pour_count(sizes: SizeDistribution, volume: float = FILL_VOLUME_M3,
               diameter: float = DRUM_DIAMETER_M, depth: float = DRUM_DEPTH_M) -> int:
    """Particles poured before the cut: ``volume`` plus a band two largest diameters high
    across the drum at the fill level, at solid fraction :data:`POUR_PACKING` (above a
    poured bed's), so that the settled bed reaches above the 50 mL level."""
    radius = 0.5 * diameter
    z = fill_level(volume, diameter, depth)
    band = 2.0 * sizes.d_max
    extra = (segment_area(z + band, radius) - segment_area(z, radius)) * depth
    return int(math.ceil(POUR_PACKING * (volume + extra) / sizes.mean_volume()))


_GASES: dict = {}
"""The last gases made, by their inputs and the generator's state (:func:`loose_gas`)."""


def loose_gas(diameters, rng: np.random.Generator, *, diameter: float = DRUM_DIAMETER_M,
              depth: float = DRUM_DEPTH_M, gap: float = 0.02, max_iter: int = 2000):
    """Seeded random positions (n x 3) of spheres of the given diameters anywhere inside
    the drum, none overlapping another or a wall: uniform random centres, then overlapping
    pairs are pushed apart (half the overlap each, along the line of centres) and centres
    pulled back inside the walls, until no two spheres enlarged by ``gap`` (relative)
    overlap by more than half that gap. The loose start of the pour.

    The gas is a function of the inputs and of ``rng``'s state, so the last 64 are kept:
    the samples of a batch that share a seed and a size distribution (a study's, on
    common random numbers) get the same gas, and ``rng`` is left in the state the
    making of it would have left it in."""
    d = np.asarray(diameters, float)
    key = (d.tobytes(), repr(rng.bit_generator.state), diameter, depth, gap, max_iter)
    if key not in _GASES:
        p = _relaxed_gas(d, rng, diameter, depth, gap, max_iter)
        if len(_GASES) >= 64:
            _GASES.pop(next(iter(_GASES)))
        _GASES[key] = (p, rng.bit_generator.state)
    p, state = _GASES[key]
    rng.bit_generator.state = state
    return p.copy()


def _relaxed_gas(d: np.ndarray, rng: np.random.Generator, diameter: float, depth: float,
                 gap: float, max_iter: int) -> np.ndarray:
    from scipy.spatial import cKDTree

    n = d.size
    r = 0.5 * d * (1.0 + gap)
    room = 0.5 * diameter - r
    if np.any(room <= 0) or np.any(depth - 2 * r <= 0):
        raise ValueError("particles larger than the drum")
    rho = room * np.sqrt(rng.uniform(0.0, 1.0, n))
    th = rng.uniform(0.0, 2.0 * math.pi, n)
    p = np.column_stack([rho * np.cos(th), rng.uniform(r, depth - r), rho * np.sin(th)])
    reach = 2.0 * float(r.max())
    tol = 0.25 * gap
    for _ in range(max_iter):
        pairs = cKDTree(p).query_pairs(reach, output_type="ndarray")
        if len(pairs) == 0:
            return p
        i, j = pairs[:, 0], pairs[:, 1]
        sep = p[i] - p[j]
        dist = np.linalg.norm(sep, axis=1)
        over = r[i] + r[j] - dist
        bad = over > 0
        if not np.any(over > tol * (r[i] + r[j])):
            return p
        i, j, sep, dist, over = i[bad], j[bad], sep[bad], dist[bad], over[bad]
        unit = sep / np.maximum(dist, 1e-15)[:, None]
        push = np.zeros_like(p)
        np.add.at(push, i, (0.505 * over)[:, None] * unit)
        np.add.at(push, j, -(0.505 * over)[:, None] * unit)
        p += push
        p[:, 1] = np.clip(p[:, 1], r, depth - r)
        rad = np.hypot(p[:, 0], p[:, 2])
        f = np.minimum(1.0, room / np.maximum(rad, 1e-15))
        p[:, 0] *= f
        p[:, 2] *= f
    raise ValueError(f"could not place {n} particles without overlaps in the drum "
                     f"(solid fraction too high)")


ALONG_AXIS = np.array([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
"""The orientation that turns a clump's long (x) axis onto the drum axis (+y)."""


def clump_gas(diameters, shape, rng: np.random.Generator):
    """:func:`loose_gas` for particles of ``shape`` of volume-equivalent ``diameters``:
    (centres, orientations).  Clumps start aligned with the drum axis, as a gas of their
    bounding spheroids: spheres squeezed along the axis, placed, and stretched back (a
    random orientation would need the bounding sphere, and 50 mL with its excess would
    not fit).  Spheres: the gas of :func:`loose_gas` itself."""
    length, width = shape.bounding_spheroid()
    x = loose_gas(np.asarray(diameters, float) * width, rng,
                  depth=DRUM_DEPTH_M * width / length)
    x[:, 1] *= length / width
    return x, np.tile(ALONG_AXIS, (len(x), 1))


def tilt_bed(positions, angle_deg: float, orientations=None):
    """Positions turned rigidly by ``angle_deg`` about the drum axis (+y) in the drum's sense
    of rotation (the left side rises), as the drum would carry the bed in solid-body
    rotation; the 50 mL segment still fits the round drum exactly.  With
    ``orientations`` (n x 4, of clumps), returns (positions, orientations turned alike)."""
    a = math.radians(float(angle_deg))
    x = np.array(positions, float, copy=True)
    c, s = math.cos(a), math.sin(a)
    x0, z0 = x[:, 0].copy(), x[:, 2].copy()
    x[:, 0] = c * x0 + s * z0
    x[:, 2] = -s * x0 + c * z0
    if orientations is None:
        return x
    turn = np.array([0.0, math.sin(0.5 * a), 0.0, math.cos(0.5 * a)])
    return x, clumps.multiply(turn, orientations)


def drum_walls(rpm: float = 0.0, diameter: float = DRUM_DIAMETER_M,
               depth: float = DRUM_DEPTH_M, margin: float = 0.0):
    """The drum's walls: hull (cylinder about +y from y = 0 to ``depth``) and the two side
    discs (normal +y, radius a ``margin`` beyond the hull so that the corner is closed), all
    spinning at ``rpm`` about +y (positive: clockwise in the x-z image)."""
    from demwarp.model import Wall

    radius = 0.5 * diameter
    return [
        Wall.cylinder([0, 0, 0], [0, 1, 0], radius, depth, rpm=rpm, name="hull"),
        Wall.disc([0, 0, 0], [0, 1, 0], radius + margin, rpm=rpm, name="front"),
        Wall.disc([0, depth, 0], [0, 1, 0], radius + margin, rpm=rpm, name="back"),
    ]


def _sink_box(diameter: float = DRUM_DIAMETER_M, depth: float = DRUM_DEPTH_M):
    h = 0.5 * diameter + 0.01
    return ([-h, -0.01, -h], [h, depth + 0.01, h])


# ----------------------------------------------------------------------------------
# Record units
# ----------------------------------------------------------------------------------
RESULT_UNITS = {
    "rpm": "min-1", "spinup_s": "s", "dynamic_angle_deg": "deg", "dynamic_angle_fit_deg": "deg",
    "cohesive_index": "px (800 px drum diameter)", "cohesive_index_px800": "px (800 px drum)",
    "cohesive_index_px": "px", "cohesive_index_mm": "mm", "cubic_a": "px-2", "cubic_b": "px-1",
    "cubic_c": "1", "cubic_d": "px", "cubic_rmse_px": "px", "cubic_a_per_mm2": "mm-2",
    "cubic_b_per_mm": "mm-1", "cubic_d_mm": "mm", "cubic_rmse_mm": "mm",
    "image_times_s": "s", "x_px": "px", "interface_avg_px": "px", "interfaces_px": "px",
    "bed_centroid_x_mm": "mm", "bed_angle_deg": "deg", "energy_J_kg": "J kg-1",
    "wall_coverage": "1",
}
FILL_UNITS = {"level_m": "m", "volume_m3": "m3", "bulk_density_kg_m3": "kg m-3",
              "packing_fraction": "1", "settle_s": "s"}


MEASURE_UNITS = {**{f"results.{k}": v for k, v in RESULT_UNITS.items()},
                 **{f"fill.{k}": v for k, v in FILL_UNITS.items()}}
"""Units of the drum's own record keys (the shared ones come from
:func:`twins.common.make_record`)."""


# ----------------------------------------------------------------------------------
# Steadiness
# ----------------------------------------------------------------------------------
def block_drift_ok(values, block: int, tol: float, relative: bool = False) -> bool:
    """True when the last two blocks of ``block`` values show no drift.

    With ``a`` the earlier and ``b`` the later block and ``t = tol`` (times ``|mean(b)|``
    if ``relative``): the difference of the block means is at most ``t`` plus twice its
    standard error from the scatter within the blocks, and neither block scatters more than
    twice the other plus ``t`` (a block that still holds a transient, a rise or a collapse,
    scatters more than a stationary one, even when the two means happen to agree). False
    with fewer than ``2 * block`` values or a NaN among them.
    """
    v = np.asarray(values, float)
    if block < 2 or v.size < 2 * block:
        return False
    v = v[-2 * block:]
    if not np.all(np.isfinite(v)):
        return False
    a, b = v[:block], v[block:]
    t = tol * (abs(b.mean()) if relative else 1.0)
    sa, sb = a.std(ddof=1), b.std(ddof=1)
    se = math.sqrt((sa**2 + sb**2) / block)
    return bool(abs(b.mean() - a.mean()) <= t + 2.0 * se
                and sa <= 2.0 * sb + t and sb <= 2.0 * sa + t)


def bed_angle_deg(positions, radii) -> float:
    """Angle [deg] of the bed's centre of mass about the drum axis, from straight below,
    positive towards the left (x < 0): how far the drum has carried the bed up."""
    x = np.asarray(positions, float)
    w = np.asarray(radii, float) ** 3
    return float(_centroid_angle(np.average(x[:, 0], weights=w), np.average(x[:, 2], weights=w)))


def _centroid_angle(cx, cz):
    """:func:`bed_angle_deg` of a centroid (x, z) [m] (arrays too)."""
    return np.degrees(np.arctan2(-cx, -cz))


# ----------------------------------------------------------------------------------
# Simulation stages
# ----------------------------------------------------------------------------------
def _world_arrays(sim):
    """Positions and radii of the active particles (spheres, or clumps' members) of every
    world (lists)."""
    x = sim.positions()
    act = sim.active()
    r = sim.model.radius
    out = []
    for w in range(sim.model.n_worlds):
        sl = sim.model.world_slice(w)
        keep = act[sl]
        out.append((x[sl][keep], r[sl][keep]))
    return out


def _energy_per_mass(sim) -> np.ndarray:
    m = sim.model
    mass = np.bincount(m.world, np.where(sim.active(), m.mass, 0.0), minlength=m.n_worlds)
    return sim.kinetic_energy() / np.maximum(mass, 1e-300)


def _pour_and_cut(sets, seeds, preset: DrumPreset, device):
    """Stage 1: pour an excess into the static drum (one world per parameter set), settle
    until at rest (:func:`twins.common.settle_until_rest`), cut at the 50 mL level.
    Returns (list of (centres, radii, orientations) after the cut, fill info list, simulated s, the
    fill Simulation)."""
    from demwarp.model import ModelBuilder
    from demwarp.simulation import Simulation

    z50 = fill_level()
    b = ModelBuilder()
    for w, (params, seed) in enumerate(zip(sets, seeds)):
        rng = np.random.default_rng(seed)
        sizes = common.particle_sizes(preset, params)
        shape = common.particle_shape(params)
        d = sizes.sample(pour_count(sizes), rng)
        try:
            x, q = clump_gas(d, shape, rng)
        except ValueError as e:
            raise ValueError(f"drum fill, world {w} (seed {seed}, aspect ratio "
                             f"{params.get('aspect_ratio', 1.0):g}) at preset {preset.name}: "
                             f"{e}") from None
        b.add_world(x, 0.5 * d, material=common.particle_material(preset, params),
                    law=common.contact_law(params),
                    wall_law=common.wall_law(params), body=common.body_forces(params),
                    walls=drum_walls(0.0, margin=sizes.d_max * shape.extent),
                    box=_sink_box(), shape=shape, orientations=q)
    sim = Simulation(b.finalize(), dt=common.time_step_of(preset, sets[0]), device=device)
    rest = common.settle_until_rest(sim, preset.rest_energy(), preset.fill_max_s,
                               check_s=preset.check_s, min_time=preset.fill_min_s)
    at_rest, rest_time = rest.at_rest, rest.time_s
    beds, info = [], []
    for w, (x, r) in enumerate(_world_arrays(sim)):
        bodies = sim.bodies(w)
        keep = bodies["active"] & (bodies["positions"][:, 2] < z50)
        # the poured surface must lie above the level everywhere (else the count is short)
        img = measure.binarise_occupancy(measure.drum_occupancy_image(x[:, [0, 2]], r, DRUM_DIAMETER_M,
                                                          px=200))
        top = measure.interface(img, crop=0.2) * DRUM_DIAMETER_M / img.shape[0]
        excess_ok = bool(np.nanmin(top) > z50) if np.isfinite(top).any() else False
        kept_vol = float((4.0 / 3.0 * math.pi * bodies["radii"][keep] ** 3).sum())
        beds.append((bodies["positions"][keep], bodies["radii"][keep],
                     bodies["orientations"][keep]))
        info.append({
            "method": "pour-and-cut: excess poured into the static drum, settled, "
                      "everything with its centre above the 50 mL level removed",
            "n_poured": int(len(bodies["radii"])), "n_particles": int(keep.sum()),
            "level_m": z50,
            "volume_m3": FILL_VOLUME_M3,
            "packing_fraction": kept_vol / FILL_VOLUME_M3,
            "bulk_density_kg_m3": kept_vol * preset.density / FILL_VOLUME_M3,
            "settle_s": float(rest_time[w]) if at_rest[w] else float(sim.time),
            "at_rest": bool(at_rest[w]), "excess_ok": excess_ok,
        })
    return beds, info, sim.time, sim


class _Camera:
    """Exposures of every world of a rotating simulation (:class:`twins.measure.DrumCamera`,
    on the simulation's device)."""

    def __init__(self, sim, preset: DrumPreset):
        self.sim = sim
        self.preset = preset
        frames = max(1, int(preset.exposure_frames))
        self.frames = frames
        self.tick = max(1, int(round(preset.exposure_s / max(frames - 1, 1) / sim.dt)))
        self.device = measure.DrumCamera(sim, DRUM_DIAMETER_M, preset.px)

    def expose(self):
        """Step through one exposure; return its bool images, interfaces and powder
        pixels in the outer ring (one row per world)."""
        self.device.start()
        for k in range(self.frames):
            if k:
                self.sim.step(self.tick)
            self.device.frame()
        return (self.device.images(), self.device.interfaces(CROP),
                self.device.ring_powder(CROP))

    def snapshot(self):
        """The interfaces of one frame (no exposure), one row per world."""
        self.device.start()
        self.device.frame()
        return self.device.interfaces(CROP)

    @property
    def exposure_steps(self) -> int:
        return self.tick * (self.frames - 1)


def _bed_angles(sim) -> tuple:
    """Per world (arrays): the bed centroid's x [m] and :func:`bed_angle_deg`, for all
    worlds at once (NaN for a world with no active particle)."""
    m = sim.model
    x = sim.positions()
    w = m.radius**3 * sim.active()
    starts = m.world_start[:-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.add.reduceat(w, starts)
        cx = np.add.reduceat(w * x[:, 0], starts) / total
        cz = np.add.reduceat(w * x[:, 2], starts) / total
    return cx, _centroid_angle(cx, cz)


def _frame_angles(sim, cam: _Camera) -> tuple:
    """Per world: the dynamic angle (line fit over the chord) of one frame (no exposure)
    and the bed's centre-of-mass angle :func:`bed_angle_deg`."""
    surf = measure.fitted_angles(cam.snapshot(), chord=CHORD, rotation=ROTATION)
    return list(surf), list(_bed_angles(sim)[1])


def _spin_up(sim, cam: _Camera, preset: DrumPreset):
    """Stage 2: spin until every world is steady (or the time limit). Each window of
    ``spinup_window_s`` gives one value per world of the surface's dynamic angle, of the
    bed's centre-of-mass angle and of the kinetic energy per unit mass: the mean of
    ``spinup_samples`` frames spread over the window. A world is steady when none of the
    three drifts (:func:`block_drift_ok`)."""
    nw = sim.model.n_worlds
    t0 = sim.time
    ns = max(1, int(preset.spinup_samples))
    sub = max(1, int(round(preset.spinup_window_s / ns / sim.dt)))
    keys = ("angle_deg", "bed_angle_deg", "energy_J_kg")
    hist = {"time_s": []}
    hist.update({k: [[] for _ in range(nw)] for k in keys})
    steady = np.zeros(nw, bool)
    steady_at = np.full(nw, np.nan)
    while True:
        samples = {k: [] for k in keys}
        for _ in range(ns):
            sim.step(sub)
            surf, bed = _frame_angles(sim, cam)
            samples["angle_deg"].append(surf)
            samples["bed_angle_deg"].append(bed)
            samples["energy_J_kg"].append(_energy_per_mass(sim))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a world with no angle: NaN
            means = {k: np.nanmean(np.array(v, float), axis=0) for k, v in samples.items()}
        hist["time_s"].append(sim.time - t0)
        tol = {"angle_deg": (preset.spinup_angle_tol_deg, False),
               "bed_angle_deg": (preset.spinup_angle_tol_deg, False),
               "energy_J_kg": (preset.spinup_energy_tol, True)}
        for w in range(nw):
            for k in keys:
                hist[k][w].append(float(means[k][w]))
            if not steady[w] and all(block_drift_ok(hist[k][w], preset.spinup_block, *tol[k])
                                     for k in keys):
                steady[w] = True
                steady_at[w] = sim.time - t0
        if steady.all() or sim.time - t0 >= preset.spinup_max_s - 1e-9:
            break
    return steady, steady_at, hist


def _record(sim, cam: _Camera, preset: DrumPreset):
    """Stage 3: ``n_images`` exposures ``image_interval_s`` apart; per world a list of
    bool images and their interfaces, the images' start times, the bed centroid x and
    angle of each image's first frame, and the wall coverage of its images
    (:func:`twins.measure.wall_coverage`, counted on the device)."""
    nw = sim.model.n_worlds
    gap = max(0, int(round(preset.image_interval_s / sim.dt)) - cam.exposure_steps)
    images, interfaces = [[] for _ in range(nw)], [[] for _ in range(nw)]
    times, centroid = [], [[] for _ in range(nw)]
    powder = np.zeros(nw, dtype=np.int64)
    for k in range(int(preset.n_images)):
        if k:
            sim.step(gap)
        times.append(sim.time)
        for w, c in enumerate(zip(*_bed_angles(sim))):
            centroid[w].append((float(c[0]), float(c[1])))
        imgs, ifs, ring = cam.expose()
        powder += ring
        for w in range(nw):
            images[w].append(imgs[w])
            interfaces[w].append(ifs[w])
    ring_px = int(measure.outer_ring(preset.px, CROP).sum())
    coverage = powder / float(int(preset.n_images) * ring_px)
    return images, interfaces, times, centroid, coverage


def _result(rpm, images, interfaces, times, centroid, coverage, steady, steady_at, hist_w,
            t_spin):
    m = measure.measure_interfaces(np.stack(interfaces), diameter_m=DRUM_DIAMETER_M,
                                   chord=CHORD, rotation=ROTATION)
    return {
        "rpm": float(rpm),
        "steady": bool(steady), "spinup_s": float(steady_at), "spinup_run_s": float(t_spin),
        "dynamic_angle_deg": m["dynamic_angle_deg"],
        "dynamic_angle_fit_deg": m["dynamic_angle_fit_deg"],
        "cohesive_index": m["cohesive_index_px800"],
        "cohesive_index_px800": m["cohesive_index_px800"],
        "cohesive_index_px": m["cohesive_index_px"],
        "cohesive_index_mm": m["cohesive_index_mm"],
        "cubic_a": m["cubic_a_per_px2"], "cubic_b": m["cubic_b_per_px"], "cubic_c": m["cubic_c"],
        "cubic_d": m["cubic_d_px"], "cubic_rmse_px": m["cubic_rms_px"],
        "cubic_a_per_mm2": m["cubic_a_per_mm2"], "cubic_b_per_mm": m["cubic_b_per_mm"],
        "cubic_d_mm": m["cubic_d_mm"], "cubic_rmse_mm": m["cubic_rms_mm"],
        "n_images": m["n_images"], "px": m["px"], "mm_per_px": m["mm_per_px"],
        "image_times_s": list(times),
        "wall_coverage": float(coverage),
        "bed_centroid_x_mm": float(np.mean([c[0] for c in centroid])) * 1e3,
        "bed_angle_deg": float(np.mean([c[1] for c in centroid])),
        "x_px": m["x_px"], "interface_avg_px": m["interface_avg_px"],
        "interfaces_px": m["interfaces_px"],
        "spinup_history": {k: list(v) for k, v in hist_w.items()},
        "images": np.stack(images),
    }


def run_drum_batch(parameter_sets, rpm=DEFAULT_RPM, preset="tiny", seeds=0, *, device=None,
                   progress=None) -> list:
    """GranuDrum records of several parameter sets, each at every speed in ``rpm``.

    ``parameter_sets``: a sequence of mappings (restitution, mu_s, mu_r, ced; missing names
    take :data:`DEFAULT_PARAMETERS`). ``seeds``: one fill seed for all sets (common random
    numbers: the same poured gas) or one per set. The fill runs as one simulation with one
    world per set; the spin-up and the recording as one simulation with one world per
    (set, rpm). ``progress(message)`` is told each stage as it ends, if given.

    Returns one record per parameter set: ``twin``, ``status`` ("ok" or "unsteady"),
    ``parameters``, ``preset``, ``preset_changes``, ``seed``, ``n_particles``, ``rpm``,
    ``results`` (one dict per rpm, see the module docstring), ``fill``, ``simulated_s``,
    ``wall_s`` (the whole batch's, shared by its records), ``batch_worlds``, ``dt_s``,
    ``device``, ``units``. ``results[i]["images"]`` holds the bool images (not in JSON).
    """
    from demwarp.model import ModelBuilder
    from demwarp.simulation import Simulation

    t_wall = time.perf_counter()
    p = get_preset(preset)
    if isinstance(parameter_sets, Mapping):
        raise ValueError("parameter_sets must be a sequence of parameter mappings "
                         "(use run_drum for a single set)")
    sets = common.parameter_sets(parameter_sets, p)
    speeds = check_rpm(rpm)
    seed_values = common.seed_list(seeds, len(sets))
    grouped = common.split_by_time_step(run_drum_batch, p, sets, seed_values, rpm=speeds,
                                   device=device, progress=progress)
    if grouped is not None:
        return grouped

    beds, fill_info, t_fill, fill_sim = _pour_and_cut(sets, seed_values, p, device)
    if progress is not None:
        progress(f"fill done at t = {fill_sim.time:.3f} s")
    dev = str(fill_sim.device)
    del fill_sim

    b = ModelBuilder()
    for params, (x, r, q) in zip(sets, beds):
        x, q = tilt_bed(x, p.pretilt_deg, q)
        shape = common.particle_shape(params)
        for v in speeds:
            b.add_world(x, r, material=common.particle_material(p, params),
                        law=common.contact_law(params),
                        wall_law=common.wall_law(params), body=common.body_forces(params),
                        walls=drum_walls(v, margin=2.0 * float(r.max()) * shape.extent),
                        box=_sink_box(), shape=shape, orientations=q,
                        wall_overlap=0.25)  # a settled, loaded bed: its overlaps are real
    sim = Simulation(b.finalize(), dt=common.time_step_of(p, sets[0]), device=device)
    cam = _Camera(sim, p)
    steady, steady_at, hist = _spin_up(sim, cam, p)
    t_spin = sim.time
    if progress is not None:
        progress(f"spin-up done at t = {sim.time:.3f} s")
    images, interfaces, times, centroid, coverage = _record(sim, cam, p)
    t_rec = sim.time - t_spin
    if progress is not None:
        progress(f"record done at t = {sim.time:.3f} s")
    lost = np.bincount(sim.model.world[~sim.active()], minlength=sim.model.n_worlds).tolist()
    wall_s = time.perf_counter() - t_wall

    records = []
    base = PRESETS["paper"]
    for s_idx, params in enumerate(sets):
        results = []
        for k, v in enumerate(speeds):
            w = s_idx * len(speeds) + k
            hist_w = {k: (v if k == "time_s" else v[w]) for k, v in hist.items()}
            rec_times = [t - t_spin for t in times]
            res = _result(v, images[w], interfaces[w], rec_times, centroid[w], coverage[w],
                          steady[w], steady_at[w], hist_w, t_spin)
            res["lost_particles"] = lost[w]
            results.append(res)
        status = "ok" if all(r["steady"] for r in results) else "unsteady"
        records.append(common.make_record(
            "drum", p, params, seed_values[s_idx], simulated_s=t_fill + t_spin + t_rec,
            wall_s=wall_s, device=dev, n_particles=fill_info[s_idx]["n_particles"],
            status=status, base=base, units=MEASURE_UNITS,
            rpm=list(speeds), results=results, fill=fill_info[s_idx],
            fill_s=float(t_fill), spinup_run_s=float(t_spin), recording_s=float(t_rec),
            dt_s=sim.dt, batch_worlds=int(sim.model.n_worlds),
            batch_particles=int(sim.model.n_particles),
            drum={"diameter_m": DRUM_DIAMETER_M, "depth_m": DRUM_DEPTH_M,
                  "rotation": ROTATION, "crop": CROP, "chord": CHORD}))
    return records


def run_drum(parameters=None, rpm=DEFAULT_RPM, preset="tiny", seed=0, *, device=None,
             progress=None, **overrides) -> dict:
    """GranuDrum record of one parameter set at every speed in ``rpm`` (one simulation,
    one world per rpm). ``parameters``: a mapping; keyword overrides (``restitution=``,
    ``mu_s=``, ``mu_r=``, ``ced=``) win. See :func:`run_drum_batch` for the record."""
    params = common.parse_parameters(parameters, **overrides)
    return run_drum_batch([params], rpm, preset, seed, device=device, progress=progress)[0]


# ----------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------
def _without_images(record: dict) -> dict:
    """The record with its results' bool images left out (a shallow copy)."""
    rec = dict(record)
    rec["results"] = [{k: v for k, v in r.items() if k != "images"} for r in record["results"]]
    return rec


def json_record(record: dict) -> dict:
    """The record without the bool images, as plain JSON types."""
    return to_jsonable(_without_images(record))


def plot_result(result: dict, path, title: str = "") -> Path:
    """PNG of one rpm: the mean of the binarised images (grey: powder in some images),
    the crop circle, the averaged interface, the chord at the centre +/- D/10 and the cubic
    fit, in px from the drum axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    imgs = np.asarray(result["images"], float)
    n = imgs.shape[-1]
    mean = imgs.mean(axis=0)
    x = np.asarray(result["x_px"], float)
    y = np.asarray(result["interface_avg_px"], float)
    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=100)
    ax.imshow(1.0 - mean, cmap="gray", vmin=0, vmax=1, origin="upper",
              extent=(-n / 2, n / 2, -n / 2, n / 2))
    t = np.linspace(0, 2 * np.pi, 361)
    ax.plot(n / 2 * np.cos(t), n / 2 * np.sin(t), color="tab:red", lw=1)
    rc = (1 - CROP) * n / 2
    ax.plot(rc * np.cos(t), rc * np.sin(t), color="tab:red", lw=0.8, ls="--")
    ax.plot(x, y, color="tab:blue", lw=1.5, label="averaged interface")
    ok = np.isfinite(y)
    coef = [result["cubic_a"], result["cubic_b"], result["cubic_c"], result["cubic_d"]]
    if ok.any() and np.all(np.isfinite(coef)):
        xs = np.linspace(x[ok].min(), x[ok].max(), 200)
        ax.plot(xs, np.polyval(coef, xs), color="tab:orange", lw=1.2, ls="--",
                label=f"cubic (rms {result['cubic_rmse_px']:.2f} px)")
    h = CHORD * n / 2
    yl, yr = np.interp(-h, x, y), np.interp(h, x, y)
    if np.isfinite(yl) and np.isfinite(yr):
        ax.plot([-h, h], [yl, yr], color="tab:green", lw=2.0, marker="o", ms=4,
                label=f"chord: {result['dynamic_angle_deg']:.1f} deg")
    ax.set_xlim(-n / 2, n / 2)
    ax.set_ylim(-n / 2, n / 2)
    ax.set_xlabel("x [px from the axis]")
    ax.set_ylabel("y [px from the axis]")
    ax.set_title(title or f"{result['rpm']:g} rpm", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_outputs(record: dict, directory) -> list:
    """Write, per rpm, the overlay figure ``drum_<rpm>rpm.png`` and the binarised images
    ``drum_<rpm>rpm_imgNN.png``, plus ``drum_record.json``; returns the paths."""
    from PIL import Image

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    p = record["parameters"]
    for res in record["results"]:
        tag = f"drum_{res['rpm']:g}rpm"
        title = (f"{record['preset']}: {res['rpm']:g} rpm, e {p['restitution']:g}, "
                 f"mu_s {p['mu_s']:g}, mu_r {p['mu_r']:g}, CED {p['ced']:g}; "
                 f"CI {res['cohesive_index']:.2f}")
        paths.append(plot_result(res, out / f"{tag}.png", title))
        for k, img in enumerate(res["images"]):
            q = out / f"{tag}_img{k:02d}.png"
            Image.fromarray(np.where(img, 0, 255).astype(np.uint8)).save(q)
            paths.append(q)
    q = out / "drum_record.json"
    q.write_text(json.dumps(json_record(record), indent=1))
    paths.append(q)
    return paths


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = common.OneLineParser(
        prog="demwarp twin drum",
        description="GranuDrum digital twin: dynamic angle of repose, cohesive index and "
                    "cubic fit of the free surface at each drum speed")
    common.add_common_arguments(
        ap, PRESETS, default="paper",
        preset_help=f"fidelity preset (default: paper on a GPU, {common.CPU_PRESET} on a CPU; "
                    f"tiny runs in minutes on a CPU)",
        out_help="write the images with the interface, chord and cubic (PNG) to DIR")
    ap.add_argument("--rpm", type=float, nargs="+", default=list(DEFAULT_RPM), metavar="R",
                    help="drum speeds (default 10 30 50)")
    return ap


def _from_args(args) -> dict:
    params = common.parameters_from_args(args)
    record = run_drum(params, args.rpm, args.preset, args.seed, device=args.device,
                      progress=args.progress)
    if args.out:
        write_outputs(record, args.out)
    return _without_images(record)


def summary(record: dict) -> str:
    p = record["parameters"]
    lines = [f"GranuDrum twin, preset {record['preset']}, seed {record['seed']}: "
             f"e {p['restitution']:g}, mu_s {p['mu_s']:g}, mu_r {p['mu_r']:g}, "
             f"CED {p['ced']:g} J/m^3",
             f"  fill: {record['n_particles']} particles in 50 mL (bulk density "
             f"{record['fill']['bulk_density_kg_m3']:.0f} kg/m^3)",
             "    rpm  angle [deg]  CI [px800]  CI [mm]   cubic a [1/px2]  rms [px]  steady"]
    for r in record["results"]:
        lines.append(f"  {r['rpm']:5g}  {r['dynamic_angle_deg']:11.2f}  "
                     f"{r['cohesive_index']:10.3f}  {r['cohesive_index_mm']:7.3f}  "
                     f"{r['cubic_a']:15.3e}  {r['cubic_rmse_px']:8.2f}  "
                     f"{'yes' if r['steady'] else 'NO'} ({r['spinup_s']:.2f} s)")
    lines.append(f"  simulated {record['simulated_s']:.2f} s in {record['wall_s']:.1f} s "
                 f"on {record['device']}; status {record['status']}")
    return "\n".join(lines)


def cli(argv) -> int:
    """``demwarp twin drum [options]``: run the twin, print a summary or one JSON object,
    optionally write figures. Bad input: a message on stderr and exit code 2."""
    return common.run_cli(argv, build_parser, _from_args, summary)


# ----------------------------------------------------------------------------------
# The twin protocol
# ----------------------------------------------------------------------------------
MEASURES = ("dynamic_angle_deg", "cohesive_index", "cohesive_index_mm", "cubic_a",
            "cubic_b", "cubic_c", "cubic_d", "cubic_rmse_px", "spinup_s", "bed_angle_deg",
            "wall_coverage")
"""The per-speed measures a study dataset keeps."""


def run_batch(parameter_sets, *, conditions=None, preset="tiny", seeds=0, device=None,
              progress=None) -> list[dict]:
    """The protocol's batch: :func:`run_drum_batch` at ``conditions["rpm"]`` (None: the
    default speeds)."""
    rpm = None if conditions is None else conditions.get("rpm")
    return run_drum_batch(parameter_sets, DEFAULT_RPM if rpm is None else rpm, preset, seeds,
                          device=device, progress=progress)


def flatten(rec: dict) -> dict:
    """The per-speed measures along ``rpm``, and whether each speed reached a steady
    state (``steady``, the condition's flag: a speed that did is analysed even when
    another speed of the sample did not)."""
    res = rec.get("results") or []
    out = {k: ([r.get(k) for r in res], common.record_units(rec, f"results.{k}"), "rpm")
           for k in MEASURES}
    out["steady"] = ([float(bool(r.get("steady"))) for r in res], "1", "rpm")
    return out


def values(rec: dict, name: str) -> list:
    """Measure ``name`` at each speed."""
    return [r.get(name) for r in rec["results"]]


TWIN = common.Twin(
    name="drum", instrument="GranuDrum", presets=PRESETS,
    condition=common.Condition("rpm", "rpm", "drum speed",
                               plan=(2.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0),
                               flag="steady"),
    measures={"dynamic_angle_deg": "deg", "cohesive_index": "px800", "bed_angle_deg": "deg",
              "wall_coverage": "1"},
    run_batch=run_batch, flatten=flatten, values=values, cli=cli,
    bench_minutes=3.0)  # one speed of a series: settling, then 40 images 1 s apart
