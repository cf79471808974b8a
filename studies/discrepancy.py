"""From measured data to a better model: calibrate, show the misfit, name its cause,
extend the model and measure the gain (../shared/spec/discrepancy.md).

Pipeline (every simulation is a world of a batched twin run; results are cached in the
output folder, so an interrupted run repeats nothing that had finished):

1. **Calibrate the base model** (:func:`calibrate`): a space-filling design (scrambled
   Sobol, plus the centre) over the free base parameters is simulated as one batch; a
   quadratic response surface per observation is fitted to it; chi^2 =
   sum ((sim - meas) / sigma)^2 is minimised on the surface (several starts, bounds
   kept); a second, local design around that minimum refines the surface and the
   minimum; the optimum is then CONFIRMED by direct simulation with ``n_rep`` seeds.
   When a simulated design point fits better than the confirmed optimum (a quadratic
   cannot follow a saturating response), the local design and confirmation are repeated
   around that point and the lower confirmed chi^2 is kept.
   sigma^2 = (measurement uncertainty)^2 + (seed-to-seed standard deviation of the
   simulation, estimated from those repeats and pooled per measure)^2 / n_rep.
   Parameter uncertainties come from the linearised covariance (J^T W J)^-1 with J the
   surface's gradient, scaled by max(1, chi^2/dof); parameters whose estimates
   correlate beyond 0.8 are named as trading off.
2. **Show what it gets wrong** (:func:`residual_table`): residuals in units of sigma per
   observation; chi^2 per degree of freedom and its p-value; per (instrument, measure,
   series) a weighted linear trend of the residuals along the operating condition, its
   t statistic and p-value (a trend is the signature of missing physics).
3. **Name the cause** (:func:`rank_candidates`): every candidate of :data:`CANDIDATES`
   (a contact-law or size-distribution extension whose null value is the base model) is
   switched on at its probe value at the calibrated point and simulated (same seeds as
   the confirmation, so seed noise partly cancels); its sensitivity s = d sim / d theta.
   Evidence, in whitened units: the share of the residual left after projecting out the
   base parameters' directions that s explains; the linear refit of the extended model,
   its Delta chi^2, Delta AIC and Delta BIC; and the leave-one-condition-out prediction
   error (each operating condition left out in turn and predicted by a refit on the
   rest; with a single condition, each observation).  The candidates are ranked by
   Delta BIC; the best is chosen only when the base
   misfit is significant (p < ``alpha``), its Delta BIC is below -6 (strong evidence)
   and it lowers the leave-one-out error; otherwise "no extension warranted".  Others
   within 2 of its Delta BIC are named as indistinguishable by these data, however weak
   the best one's own evidence; a chosen one's verdict also names those within 6 as not
   excluded (the data favour the chosen one without strong evidence against them).
   Candidates that the free base parameters would absorb
   (their responses nearly along the parameters') make those parameters *effective*
   values, and the report says so (:func:`effective_parameters`).
4. **Extend and measure the gain** (:func:`diagnose`): the chosen extension and the base
   parameters are recalibrated together (a design over both, as in step 1), confirmed by
   direct simulation, saved as a model configuration, and compared with the base model:
   chi^2/dof, error per measure, and the error on held-out conditions that took no part
   in any fit (by default the highest condition of each instrument with three or more).
   An extension whose recalibration predicts the held-out observations worse than the
   base model is not reported as the cause; the next candidate is tried, if eligible.
5. **What to measure next** (:func:`suggest_measurements`, ``diagnose --suggest``): the
   measurements the twins can simulate and the data lack (other drum speeds, lift
   speeds, orifices, other instruments) ranked by how well each would tell the base
   model and the top candidates apart, with their simulation and bench cost.

Public API: :data:`CANDIDATES`, :class:`TwinForward`, :func:`calibrate`,
:func:`residual_table`, :func:`rank_candidates`, :func:`effective_parameters`,
:func:`diagnose`, :func:`measurement_options`, :func:`suggest_measurements`,
:func:`series_consistency`, :func:`series_discrepancy`, :func:`write_report`; for tests and demonstrations,
:func:`synthetic_measured` ("measured" data made by a twin with a hidden extension
switched on, plus stated noise) and :func:`heap_template`.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize, stats

from twins import TWINS
from twins.common import (DEFAULT_PARAMETERS, KEY_DIGITS, PARAMETER_NAMES, PARAMETERS,
                          to_jsonable)

from .measured import MEASURES, Measured, psd_classes

BASE_BOUNDS = {name: PARAMETERS[name].search for name in PARAMETER_NAMES}
"""Default calibration bounds of the base parameters (the catalogue's search bounds)."""
DEFAULT_FIXED = dict(DEFAULT_PARAMETERS)
"""Values of the base parameters that are not fitted (the catalogue's defaults)."""


@dataclass(frozen=True)
class Candidate:
    """A model extension: ``parameter`` of the twins' catalogue (its null value, the base
    model, and its bounds come from there), the ``probe`` value its sensitivity is
    measured at, and whether it may only move one way from the null value
    (``one_sided``)."""

    name: str
    parameter: str
    probe: float
    one_sided: bool
    mechanism: str

    @property
    def null(self) -> float:
        return PARAMETERS[self.parameter].null

    @property
    def bounds(self) -> tuple:
        return tuple(PARAMETERS[self.parameter].search)


CANDIDATES = (
    Candidate("wall friction", "wall_friction", 0.5, False,
              "particle-wall mu_s and mu_r as a multiple of the particle-particle ones"),
    Candidate("EPSD rolling damping", "rolling_damping", 0.5, True,
              "viscous rolling resistance (EPSD dashpot, Ai et al. 2011) on top of CDT"),
    Candidate("wall cohesion", "wall_ced", 2.0e4, True,
              "SJKR cohesion between particles and walls [J m-3]"),
    Candidate("cohesion range", "cohesion_range", 0.05, True,
              "cohesion across a gap up to this fraction of R* (bridging); needs ced > 0"),
    Candidate("size distribution width", "psd_width", 1.4, False,
              "spread of the size distribution in log-diameter (times the base one)"),
    Candidate("velocity-dependent restitution", "restitution_slope", 1.0, True,
              "e(v) = e / (1 + s |v_n|) [s m-1]"),
    Candidate("air drag", "air_drag", 20.0, True,
              "interstitial air drag, as a multiple of still air's (1 = real air)"),
    # probed at 1.5 (3 spheres a clump): a third of the cost of AR 2's 5 spheres
    Candidate("particle shape (aspect ratio)", "aspect_ratio", 1.5, True,
              "elongated particles: rigid clumps of spheres filling a prolate ellipsoid of "
              "this aspect ratio (1 = spheres)"),
)


# ------------------------------------------------------------------------ forward model
def _key(obj) -> str:
    """A pair's cache key: its inputs as JSON with floats to :data:`KEY_DIGITS` digits."""
    return hashlib.sha1(json.dumps(to_jsonable(obj, KEY_DIGITS),
                                   sort_keys=True).encode()).hexdigest()


def _legacy_key(obj) -> str:
    """The key of caches written before 2026-12-24 (floats as their exact repr): still
    read, so that those caches continue on the machine type that wrote them, and each row
    read so is appended under its rounded key (:meth:`TwinForward._cached`), after which
    the cache continues anywhere."""
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _failed(row) -> bool:
    """Whether a cached row is of a pair the twin refused to set up."""
    return str(row.get("status", "")).startswith("failed: ")


class TwinForward:
    """Simulated values of the observations of ``measured``: a call with parameter sets
    and seeds runs, per instrument, every (set, seed) as a world of ONE batched twin
    simulation, and returns an array (n_sets, n_seeds, n_obs).

    ``preset``: a preset name for every instrument or a mapping instrument -> preset
    (name or object); ``fixed``: parameter values for the parameters not given in a set
    (the base parameters not being fitted); the material facts of ``measured``
    (``density_kg_m3``, a size distribution's shape) are applied to each preset
    (:func:`apply_material`).  With ``cache`` (a folder) every finished batch is appended
    to ``cache/simulations.jsonl`` and reused on a rerun.  A row holds a (set, seed) pair
    at the condition values it was simulated at; a pair asked for at other values is
    simulated at the missing ones only, and its values assembled (a world at one
    condition value does not depend on the others simulated beside it: the twins'
    "batched equals alone")."""

    def __init__(self, measured: Measured, preset="micro", *, fixed=None, device=None,
                 cache=None, progress=None):
        self.measured = measured
        self.device = device
        self.fixed = dict(DEFAULT_FIXED if fixed is None else fixed)
        self.twins, self.presets, self._preset = {}, {}, preset
        for inst in sorted(set(measured.instrument.tolist())):
            twin = TWINS[inst]
            name = preset.get(inst, "micro") if isinstance(preset, dict) else preset
            self.twins[inst] = twin
            self.presets[inst] = apply_material(twin.get_preset(name), measured.material)
        self.cache_path = None if cache is None else Path(cache) / "simulations.jsonl"
        self._cache, self._parts, self._forms = {}, {}, {}
        if self.cache_path is not None and self.cache_path.exists():
            for line in self.cache_path.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by an interruption
                self._keep(row)
        self.progress = progress
        self.n_simulated = 0   # (set, seed) pairs simulated here, per instrument
        self.n_requested = 0   # (set, seed) pairs asked for, cached or not, all instruments
        self.wall_s = 0.0

    def parameters(self, s: dict) -> dict:
        p = dict(self.fixed)
        p.update(s)
        return p

    def at_presets(self, preset) -> "TwinForward":
        """The same forward model at other presets (a name, or instrument -> name)."""
        return TwinForward(self.measured, preset, fixed=self.fixed, device=self.device,
                           cache=None if self.cache_path is None else self.cache_path.parent,
                           progress=self.progress)

    def for_observations(self, measured: Measured) -> "TwinForward":
        """The same forward model (presets, fixed values, device, cache) for other
        observations, with this one's material facts."""
        other = measured.select(np.ones(len(measured), bool))
        other.material = {**other.material, **self.measured.material}
        return TwinForward(other, self._preset, fixed=self.fixed, device=self.device,
                           cache=None if self.cache_path is None else self.cache_path.parent,
                           progress=self.progress)

    def _run_instrument(self, inst: str, todo: list, run_conditions: list):
        """Rows of the (set, seed) pairs ``todo`` at ``run_conditions``, simulated as one
        batch.  A batch that the twin refuses to set up (a ValueError: particles that
        cannot be placed at this preset) is split in halves until the sets it refuses are
        alone; their rows hold NaN and ``status`` "failed: <the twin's reason>"."""
        twin, preset = self.twins[inst], self.presets[inst]
        sets = [p for p, _ in todo]
        seeds = [sd for _, sd in todo]
        t0 = time.perf_counter()
        conditions = None if twin.condition is None else {twin.condition.name: run_conditions}
        try:
            recs = twin.run_batch(sets, conditions=conditions, preset=preset, seeds=seeds,
                                  device=self.device)
        except ValueError as e:
            distinct = list(dict.fromkeys(_key(p) for p in sets))
            if len(distinct) > 1:
                first = set(distinct[:len(distinct) // 2])
                return [row for half in ([t for t in todo if _key(t[0]) in first],
                                         [t for t in todo if _key(t[0]) not in first])
                        for row in self._run_instrument(inst, half, run_conditions)]
            n = max(1, len(run_conditions))
            return [self._row(inst, p, sd, run_conditions, f"failed: {e}", None,
                              {m: [float("nan")] * n for m in MEASURES[inst]})
                    for p, sd in todo]
        vals = [{m: twin.values(r, m) for m in MEASURES[inst]} for r in recs]
        self.wall_s += time.perf_counter() - t0
        self.n_simulated += len(todo)
        share = (time.perf_counter() - t0) / len(todo)
        return [self._row(inst, p, sd, run_conditions, r.get("status", "ok"), share,
                          {m: [float("nan") if x is None else float(x) for x in xs]
                           for m, xs in v.items()})
                for (p, sd), v, r in zip(todo, vals, recs)]

    def _row(self, inst, params, seed, run_conditions, status, wall_s, values) -> dict:
        full = list(run_conditions) == self._run_conditions(inst)
        key = self._pair_key(inst, params, seed) if full else \
            _key([inst, self.presets[inst], params, int(seed), "at", list(run_conditions)])
        return {"key": key, "set_key": self._set_key(inst, params, seed),
                "run_conditions": list(run_conditions), "values": values,
                "status": status, "instrument": inst, "wall_s": wall_s}

    def _keep(self, row):
        """Index a row: under its key, and with its set's other rows by condition."""
        self._cache[row["key"]] = row
        if "set_key" in row:
            self._parts.setdefault(row["set_key"], []).append(row)

    def seconds_per_world(self, inst, sets, seeds) -> float:
        """Mean wall time of one world of ``inst`` in the batches that simulated these
        (set, seed) pairs (from the cache, so a rerun still knows it); NaN if unknown."""
        rows = (self._cached(inst, self.parameters(p), sd) for p in sets for sd in seeds)
        t = [row.get("wall_s") for row in rows if row is not None]
        t = [x for x in t if x is not None]
        n = max(1, len(self._run_conditions(inst)))
        return float(np.mean(t)) / n if t else float("nan")

    def failure(self, params: dict, seeds) -> str:
        """Why the twins could not simulate this set at these seeds ("" if they could,
        or have not been asked): the reason of its first failed pair."""
        p = self.parameters(params)
        for inst in self.twins:
            for sd in seeds:
                row = self._cached(inst, p, int(sd))
                if row is not None and _failed(row):
                    why = row["status"][len("failed: "):]
                    return why if why.startswith(inst) else f"{inst}: {why}"
        return ""

    def _run_conditions(self, inst):
        """The condition values to simulate: the observations'; for an optional
        condition (the heap's lift speed) with observations that give none, also None
        (the preset's own value), last."""
        m = self.measured
        values = list(m.condition_values(inst))
        if self.twins[inst].condition is not None and self.twins[inst].condition.optional and \
                np.any(~np.isfinite(m.condition_value[m.instrument == inst])):
            values.append(None)
        return values

    def _pair_key(self, inst, params, seed):
        return self._key_with_preset(inst, params, int(seed),
                                     self.measured.condition_values(inst))

    def _pair(self, inst, params, seed):
        """A pair's inputs as :func:`_legacy_key` hashed them (the preset object itself)."""
        return [inst, self.presets[inst], params, int(seed),
                self.measured.condition_values(inst)]

    def _set_key(self, inst, params, seed):
        return self._key_with_preset(inst, params, int(seed))

    def _key_with_preset(self, inst, *rest) -> str:
        """``_key([inst, preset, *rest])``, with the preset's JSON made once per preset
        object: the keys of every pair hash it, and a size distribution makes it long."""
        preset = self.presets[inst]
        if self._forms.get(inst, (None,))[0] is not preset:
            self._forms[inst] = (preset, json.dumps(to_jsonable(preset, KEY_DIGITS),
                                                    sort_keys=True))
        items = [json.dumps(inst), self._forms[inst][1]] + [
            json.dumps(to_jsonable(x, KEY_DIGITS), sort_keys=True) for x in rest]
        return hashlib.sha1(f"[{', '.join(items)}]".encode()).hexdigest()

    def _cached(self, inst, params, seed):
        """The cached row of a (set, seed) pair, or None: under its key, under the key
        of a cache written before keys were rounded, or assembled from the rows of the
        pair at other condition values (:meth:`_missing`)."""
        key = self._pair_key(inst, params, seed)
        row = self._cache.get(key)
        if row is None:
            row = self._cache.get(_legacy_key(self._pair(inst, params, seed)))
        want = self._run_conditions(inst)
        if row is not None and "set_key" not in row and \
                all(len(v) == max(1, len(want)) for v in row["values"].values()):
            # a row of an older cache: kept under its rounded key and with its set, so
            # that it is found anywhere and serves requests at other conditions too
            row = dict(row, key=key, set_key=self._set_key(inst, params, seed),
                       run_conditions=want)
            self._keep(row)
            self._append([row])
        if row is None and self.twins[inst].condition is not None and \
                want and not self._missing(inst, params, seed):
            set_key = self._set_key(inst, params, seed)
            used = [self._part(set_key, c) for c in want]
            bad = [r["status"] for r in used if _failed(r)]
            row = self._cache[key] = {   # assembled, so not indexed as a simulation
                "key": key, "set_key": set_key,
                "run_conditions": want, "instrument": inst,
                "status": bad[0] if bad else "ok",
                "values": {m: [r["values"][m][r["run_conditions"].index(c)]
                               for r, c in zip(used, want)] for m in MEASURES[inst]},
                "wall_s": None if any(r["wall_s"] is None for r in used) else
                sum(r["wall_s"] / len(r["run_conditions"]) for r in used)}
        return row

    def _part(self, set_key, condition):
        """The last row of a (set, seed) pair simulated at ``condition``, or None."""
        for row in reversed(self._parts.get(set_key, [])):
            if condition in row["run_conditions"]:
                return row
        return None

    def _missing(self, inst, params, seed) -> list:
        """The condition values this pair still needs; for an instrument without
        conditions (its rows found by key alone) an empty list."""
        if self.twins[inst].condition is None:
            return []
        set_key = self._set_key(inst, params, seed)
        return [c for c in self._run_conditions(inst) if self._part(set_key, c) is None]

    def _append(self, rows):
        if self.cache_path is not None:
            self.cache_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.cache_path, "a") as fh:
                for row in rows:
                    fh.write(json.dumps(row) + "\n")

    def __call__(self, sets, seeds) -> np.ndarray:
        sets = [self.parameters(s) for s in sets]
        seeds = [int(s) for s in seeds]
        m = self.measured
        out = np.full((len(sets), len(seeds), len(m)), np.nan)
        self.n_requested += len(sets) * len(seeds)
        for inst in self.twins:
            todo, seen, n_ok = {}, set(), 0   # missing condition values -> pairs
            for p in sets:
                for sd in seeds:
                    k = self._pair_key(inst, p, sd)
                    row = self._cached(inst, p, sd)
                    if row is not None:
                        n_ok += not _failed(row)
                    elif k not in seen:
                        todo.setdefault(tuple(self._missing(inst, p, sd) or
                                              self._run_conditions(inst)), []).append((p, sd))
                        seen.add(k)
            failed = []
            for conds, pairs in todo.items():
                if self.progress:
                    self.progress(f"simulating {len(pairs)} {inst} worlds x "
                                  f"{max(1, len(conds))} conditions")
                rows = self._run_instrument(inst, pairs, list(conds))
                done = [r for r in rows if not _failed(r)]
                failed += [r for r in rows if _failed(r)]
                n_ok += len(done)
                for row in done:      # kept at once: an interruption loses no batch
                    self._keep(row)
                self._append(done)
            if failed and not n_ok:   # nothing asked for can be set up: the inputs' fault,
                raise ValueError(failed[0]["status"][len("failed: "):])
            for row in failed:
                self._keep(row)
            self._append(failed)
            conds = m.condition_values(inst)
            for i, p in enumerate(sets):
                for j, sd in enumerate(seeds):
                    row = self._cached(inst, p, sd)
                    for o in np.flatnonzero(m.instrument == inst):
                        vals = row["values"][m.measure[o]]
                        cv = float(m.condition_value[o])
                        c = conds.index(cv) if math.isfinite(cv) else len(conds) \
                            if len(vals) > len(conds) else 0
                        out[i, j, o] = vals[c]
        return out


def apply_material(preset, material: dict):
    """The preset with the known material facts: ``density_kg_m3``; and a measured size
    distribution's shape (classes ``psd_um``/``psd_fractions``, or the diameters
    ``psd_diameters_m`` of a size file binned into 8 classes of equal log-width),
    coarse-grained: its diameters scaled so that its D[4,3] is the preset's (the preset's
    particle size is kept; only the width and shape are the material's), classes below
    half that D[4,3] dropped (a few per cent of the MCC particles by number, well under
    1 % by volume)."""
    from demwarp.materials import SizeDistribution

    changes = {}
    if "density_kg_m3" in material:
        changes["density"] = float(material["density_kg_m3"])
    shape = None
    if "psd_um" in material:
        shape = SizeDistribution(tuple(np.asarray(material["psd_um"]) * 1e-6),
                                 tuple(material["psd_fractions"]))
    elif len(material.get("psd_diameters_m", ())) > 1:
        mids, frac = psd_classes(material["psd_diameters_m"])
        shape = SizeDistribution(tuple(mids), tuple(frac))
    if shape is not None:  # scaled to the preset's D[4,3]; fines below half of it, which
        target = preset.sizes.volume_weighted_mean()  # would set the time step alone, out
        d = np.asarray(shape.diameters) * target / shape.volume_weighted_mean()
        keep = d >= 0.5 * target
        kept = SizeDistribution(tuple(d[keep]), tuple(np.asarray(shape.fractions)[keep]))
        changes["sizes"] = SizeDistribution(
            tuple(np.asarray(kept.diameters) * target / kept.volume_weighted_mean()),
            kept.fractions)
    if not changes:
        return preset
    changes["name"] = preset.name
    return preset.with_(**changes)


# ------------------------------------------------------------------------ surfaces
def _quad_features(u: np.ndarray) -> np.ndarray:
    """1, u_i, u_i u_j (i <= j) of points u (n x p) in [0, 1]^p."""
    u = np.atleast_2d(u)
    cols = [np.ones(len(u))]
    p = u.shape[1]
    cols += [u[:, i] for i in range(p)]
    cols += [u[:, i] * u[:, j] for i in range(p) for j in range(i, p)]
    return np.column_stack(cols)


@dataclass
class Surface:
    """Quadratic response surface per observation over the free parameters (scaled to
    [0, 1] by their bounds); ``rms`` its residual per observation."""

    names: list
    lo: np.ndarray
    hi: np.ndarray
    coef: np.ndarray  # (n_features, n_obs)
    rms: np.ndarray
    dof: int = 0      # degrees of freedom of ``rms``

    def scale(self, theta):
        return (np.atleast_2d(theta) - self.lo) / (self.hi - self.lo)

    def __call__(self, theta) -> np.ndarray:
        return _quad_features(self.scale(theta)) @ self.coef

    def jacobian(self, theta, h=1e-4) -> np.ndarray:
        """d surface / d theta (n_obs x p), physical units."""
        theta = np.asarray(theta, float)
        cols = []
        for k in range(len(theta)):
            step = h * (self.hi[k] - self.lo[k])
            a, b = theta.copy(), theta.copy()
            a[k] += step
            b[k] -= step
            cols.append((self(a)[0] - self(b)[0]) / (2 * step))
        return np.column_stack(cols)


def fit_surface(names, lo, hi, X, Y) -> Surface:
    """Least-squares quadratic surface of Y (n x n_obs) over X (n x p); NaN values are
    left out observation by observation."""
    u = (X - lo) / (hi - lo)
    F = _quad_features(u)
    coef = np.zeros((F.shape[1], Y.shape[1]))
    rms = np.zeros(Y.shape[1])
    for o in range(Y.shape[1]):
        ok = np.isfinite(Y[:, o])
        if ok.sum() < F.shape[1]:
            raise ValueError(f"observation {o}: only {int(ok.sum())} finite design values "
                             f"for {F.shape[1]} surface terms")
        c, *_ = np.linalg.lstsq(F[ok], Y[ok, o], rcond=None)
        coef[:, o] = c
        dof = max(int(ok.sum()) - F.shape[1], 1)
        rms[o] = math.sqrt(float(((F[ok] @ c - Y[ok, o]) ** 2).sum()) / dof)
    return Surface(list(names), np.asarray(lo, float), np.asarray(hi, float), coef, rms,
                   max(len(X) - F.shape[1], 0))


# ------------------------------------------------------------------------ calibration
@dataclass
class Calibration:
    """A confirmed fit.  ``params``: every parameter (free and fixed) of the optimum;
    ``free``, ``estimate``, ``stderr``, ``correlation``: the fitted ones; ``sim`` (mean
    over seeds) and ``sim_std`` (pooled seed-to-seed std per observation) of the
    confirming simulations; ``sigma`` the combined uncertainty; ``use``: observations
    that took part; ``chi2``, ``dof``, ``p_value``; ``tradeoffs``: named pairs;
    ``determined``: per free parameter, "well" or "poorly"."""

    params: dict
    free: list
    estimate: np.ndarray
    stderr: np.ndarray
    correlation: np.ndarray
    sim: np.ndarray
    sim_std: np.ndarray
    sigma: np.ndarray
    use: np.ndarray
    chi2: float
    dof: int
    p_value: float
    tradeoffs: list = field(default_factory=list)
    determined: dict = field(default_factory=dict)
    surface: Surface | None = None
    jacobian: np.ndarray | None = None
    design: tuple | None = None

    @property
    def chi2_per_dof(self) -> float:
        return self.chi2 / max(self.dof, 1)

    def residuals(self, measured: Measured) -> np.ndarray:
        return (measured.value - self.sim) / self.sigma


def pooled_sim_std(measured: Measured, Y: np.ndarray, surface: Surface | None = None
                   ) -> np.ndarray:
    """Seed-to-seed standard deviation per observation, pooled over the conditions of
    each (instrument, measure): Y is (n_seeds, n_obs) of repeats at one parameter set.
    With ``surface``, its residual variance (all design points share one seed, so what
    the quadratic cannot follow is the seed-to-seed scatter plus any lack of fit) is
    pooled in, weighted by its degrees of freedom."""
    n = Y.shape[0]
    var = np.nanvar(Y, axis=0, ddof=1) if n > 1 else np.zeros(Y.shape[1])
    out = np.zeros(Y.shape[1])
    for inst, meas in measured.groups():
        g = (measured.instrument == inst) & (measured.measure == meas)
        dof_r = (n - 1) * int(g.sum())
        num = dof_r * float(np.nanmean(var[g])) if dof_r else 0.0
        den = dof_r
        if surface is not None and surface.dof > 0:
            num += surface.dof * float(np.mean(surface.rms[g] ** 2))
            den += surface.dof
        out[g] = math.sqrt(num / den) if den else 0.0
    return out


def _chi2(r):
    return float(np.sum(r * r))


def _rows_chi2(measured: Measured, Y: np.ndarray, sig: np.ndarray, use: np.ndarray) -> list:
    """chi^2 of each simulated row of Y against the data (inf where a used value is
    missing)."""
    return [_chi2(((measured.value - y) / sig)[use]) if np.all(np.isfinite(y[use])) else np.inf
            for y in Y]


def _confirm(measured, forward, params, use, free, n_rep, surface=None):
    Y = forward([params], list(range(n_rep)))[0]
    sim = np.nanmean(Y, axis=0)
    sim_std = np.nan_to_num(pooled_sim_std(measured, Y, surface))
    sigma = np.sqrt(measured.uncertainty**2 + sim_std**2 / n_rep)
    r = np.where(np.isfinite(sim), (measured.value - sim) / sigma, 10.0)
    chi2 = _chi2(r[use])
    n_free = len(free)
    dof = max(int(use.sum()) - n_free, 1)
    J = None
    stderr = np.full(n_free, np.nan)
    corr = np.full((n_free, n_free), np.nan)
    if surface is not None and n_free:
        theta = np.array([params[k] for k in surface.names])
        J = np.nan_to_num(surface.jacobian(theta))
        Jw = J[use] / sigma[use, None]
        cov = np.linalg.pinv(Jw.T @ Jw) * max(1.0, chi2 / dof)
        stderr = np.sqrt(np.clip(np.diag(cov), 0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(stderr, stderr)
    return Y, sim, sim_std, sigma, chi2, dof, J, stderr, corr


def _assess(cal: Calibration, bounds: dict) -> None:
    names = cal.free
    for a in range(len(names)):
        lo, hi = bounds[names[a]]
        se = cal.stderr[a]
        cal.determined[names[a]] = "well" if np.isfinite(se) and 2 * se < 0.25 * (hi - lo) \
            else "poorly"
        for b in range(a + 1, len(names)):
            c = cal.correlation[a, b]
            if np.isfinite(c) and abs(c) > 0.8:
                cal.tradeoffs.append({"a": names[a], "b": names[b], "correlation": float(c),
                                      "note": f"{names[a]} and {names[b]} trade off "
                                              f"(correlation {c:+.2f}): the data fix a "
                                              "combination of them better than either"})


def design_points(bounds: dict, n: int, seed: int = 0) -> np.ndarray:
    """Scrambled Sobol points over ``bounds`` plus the centre (first row)."""
    from scipy.stats import qmc

    lo = np.array([b[0] for b in bounds.values()])
    hi = np.array([b[1] for b in bounds.values()])
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            u = qmc.Sobol(len(bounds), scramble=True, seed=seed).random(n - 1)
    return np.vstack([(lo + hi) / 2, lo + u * (hi - lo)])


def _minimise(fun, lo, hi, starts):
    best = None
    for x0 in starts:
        res = optimize.minimize(fun, x0, method="L-BFGS-B", bounds=list(zip(lo, hi)))
        if best is None or res.fun < best.fun:
            best = res
    return best.x


def calibrate(measured: Measured, forward: TwinForward, free=("restitution", "mu_s", "mu_r",
              "ced"), bounds=None, *, use=None, n_design=None, n_rep=3, seed=0,
              refine=True, progress=None) -> Calibration:
    """Base-model calibration (step 1 of the module doc).  ``use``: boolean mask of the
    observations that take part (default all); ``n_design``: design size (default
    3 x the quadratic surface's terms); ``refine``: a second, local design (the terms + 3
    points, a quarter of each range either side of the first minimum) and a surface
    over the points inside that box before the confirmation, repeated once around the
    best simulated design point when that point's chi^2 (one seed) is below the
    confirmed optimum's."""
    free = list(free)
    b = {}
    for k in free:
        if k not in (bounds or {}) and k not in BASE_BOUNDS:
            raise ValueError(f"free parameter {k!r} needs bounds (base parameters: "
                             f"{', '.join(BASE_BOUNDS)})")
        b[k] = tuple(map(float, (bounds or {}).get(k, BASE_BOUNDS.get(k))))
    for k, (lo, hi) in b.items():
        if not hi > lo:
            raise ValueError(f"bounds of {k} must have lo < hi, got {(lo, hi)}")
    use = np.ones(len(measured), bool) if use is None else np.asarray(use, bool)
    bad = np.flatnonzero(~(np.isfinite(measured.value) & (measured.uncertainty > 0)))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"observation {i} ({measured.labels()[i]}): value "
                         f"{measured.value[i]!r} and uncertainty {measured.uncertainty[i]!r} "
                         "must be finite and > 0")
    n_terms = 1 + len(free) + len(free) * (len(free) + 1) // 2
    n_design = 3 * n_terms if n_design is None else int(n_design)
    X = design_points(b, n_design, seed)
    if progress:
        progress(f"calibration design: {n_design} points over {', '.join(free)}")
    Y = forward([dict(zip(free, map(float, x))) for x in X], [0])[:, 0, :]
    lo = np.array([v[0] for v in b.values()])
    hi = np.array([v[1] for v in b.values()])
    surf = fit_surface(free, lo, hi, X, Y)
    sig = np.sqrt(measured.uncertainty**2 + surf.rms**2)

    def chi2(theta):
        return _chi2(((measured.value - surf(theta)[0]) / sig)[use])

    order = np.argsort(_rows_chi2(measured, Y, sig, use))
    theta = _minimise(chi2, lo, hi, [X[i] for i in order[:4]])

    def refine_and_confirm(start, k):
        Xs, Ys, surf_s, theta_s = X, Y, surf, start
        if refine:  # a second, local design: the surface over the whole range may not
            llo = np.maximum(lo, start - 0.25 * (hi - lo))  # follow the response near
            lhi = np.minimum(hi, start + 0.25 * (hi - lo))  # the minimum
            Xl = design_points(dict(zip(free, zip(llo, lhi))), n_terms + 3, seed + 7 + k)
            if progress:
                progress(f"local design: {len(Xl)} points around "
                         f"{'the first minimum' if k == 0 else 'the best simulated point'}")
            Yl = forward([dict(zip(free, map(float, x))) for x in Xl], [0])[:, 0, :]
            inside = np.all((X >= llo - 1e-12) & (X <= lhi + 1e-12), axis=1)
            Xs, Ys = np.vstack([X[inside], Xl]), np.vstack([Y[inside], Yl])
            surf_s = fit_surface(free, llo, lhi, Xs, Ys)
            sig_s = np.sqrt(measured.uncertainty**2 + surf_s.rms**2)
            theta_s = _minimise(lambda t: _chi2(((measured.value - surf_s(t)[0]) / sig_s)[use]),
                                llo, lhi, [start, (llo + lhi) / 2])
        params = forward.parameters(dict(zip(free, map(float, theta_s))))
        confirmed = _confirm(measured, forward, params, use, free, n_rep, surf_s)
        return theta_s, params, surf_s, Xs, Ys, confirmed

    fit = refine_and_confirm(theta, 0)
    if refine:
        # A quadratic cannot follow a saturating response (the heap's angle above mu_r
        # 0.3): its minimum can miss the best region. When a simulated design point (one
        # seed, so its chi^2 carries the full seed scatter) fits better than the
        # confirmed optimum, the refinement is repeated around it and the lower
        # confirmed chi^2 is kept.
        _, _, _, Xs, Ys, (_, _, sim_std, _, c2, *_) = fit
        Xall, Yall = np.vstack([X, Xs]), np.vstack([Y, Ys])
        direct = _rows_chi2(measured, Yall, np.sqrt(measured.uncertainty**2 + sim_std**2), use)
        i = int(np.argmin(direct))
        if direct[i] < c2:
            other = refine_and_confirm(Xall[i], 1)
            fit = min(fit, other, key=lambda f: f[5][4])   # f[5][4]: confirmed chi^2
    theta, params, surf, X, Y, confirmed = fit
    Yc, sim, sim_std, sigma, c2, dof, J, se, corr = confirmed
    cal = Calibration(params, free, np.asarray(theta), se, corr, sim, sim_std, sigma, use,
                      c2, dof, float(stats.chi2.sf(c2, dof)), surface=surf, jacobian=J,
                      design=(X, Y))
    _assess(cal, b)
    return cal


# ------------------------------------------------------------------------ residuals
def residual_table(measured: Measured, cal: Calibration) -> list[dict]:
    """Per observation: label, measured, simulated, sigma, residual (in sigma), used."""
    r = cal.residuals(measured)
    return [{"observation": lab, "measured": float(measured.value[i]),
             "simulated": float(cal.sim[i]), "sigma": float(cal.sigma[i]),
             "residual_sigma": float(r[i]), "used": bool(cal.use[i])}
            for i, lab in enumerate(measured.labels())]


def structure_tests(measured: Measured, r: np.ndarray, use: np.ndarray) -> list[dict]:
    """Trend of the residuals ``r`` along the operating condition per (instrument,
    measure, series) with 3 or more used conditions: slope per unit condition, its t and
    two-sided p (t distribution, n - 2 dof), and the mean residual."""
    out = []
    for inst, meas in measured.groups():
        for ser in measured.series_names():
            g = (measured.instrument == inst) & (measured.measure == meas) & \
                (measured.series == ser) & use & np.isfinite(measured.condition_value)
            if g.sum() < 3:
                continue
            c, y = measured.condition_value[g], r[g]
            A = np.column_stack([np.ones_like(c), c - c.mean()])
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            res = y - A @ coef
            n = len(y)
            s2 = float(res @ res) / max(n - 2, 1)
            se = math.sqrt(s2 / float(((c - c.mean()) ** 2).sum())) if s2 > 0 else 0.0
            t = coef[1] / se if se > 0 else (math.inf if coef[1] else 0.0)
            p = float(2 * stats.t.sf(abs(t), max(n - 2, 1))) if np.isfinite(t) else 0.0
            out.append({"instrument": inst, "measure": meas, "series": ser,
                        "condition": str(measured.condition[g][0]), "n": int(n),
                        "slope_sigma_per_unit": float(coef[1]), "t": float(t), "p_value": p,
                        "mean_residual_sigma": float(y.mean()),
                        "trend": bool(p < 0.05)})
    return out


# ------------------------------------------------------------------------ candidates
def candidate_sensitivities(measured, forward, cal: Calibration, candidates=CANDIDATES,
                            n_probe=1, progress=None) -> np.ndarray:
    """d sim / d theta of each candidate at the calibrated point (n_cand x n_obs), from
    one batch of probe simulations with the confirmation's first ``n_probe`` seeds."""
    sets = [dict(cal.params, **{c.parameter: c.probe}) for c in candidates]
    if progress:
        progress(f"probing {len(sets)} candidate extensions")
    Y = forward(sets, list(range(n_probe)))
    base = forward([cal.params], list(range(n_probe)))[0]
    with warnings.catch_warnings():   # a probe that gave nothing stays NaN (diagnose)
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.array([np.nanmean(Y[k] - base, axis=0) / (c.probe - c.null)
                         for k, c in enumerate(candidates)])


def _lsq(A, y):
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return coef


def _loco(measured, use, Jw, rw, extra=None):
    """Leave-one-condition-out RMS prediction error (whitened) of the linear model
    rw ~ Jw d (+ extra a): each (instrument, condition value) left out in turn."""
    A = Jw if extra is None else np.column_stack([Jw, extra])
    keys = [(measured.instrument[i], measured.condition_value[i]) for i in range(len(measured))]
    groups = sorted(set(k for k, u in zip(keys, use) if u), key=str)
    if len(groups) < 2:  # one condition only: leave one observation out instead
        keys = list(range(len(measured)))
        groups = [i for i in keys if use[i]]
    errs = []
    idx = np.flatnonzero(use)
    for g in groups:
        out_ = np.array([keys[i] == g for i in idx])
        if out_.all() or (~out_).sum() < A.shape[1]:
            continue
        coef = _lsq(A[~out_], rw[~out_])
        errs.append(rw[out_] - A[out_] @ coef)
    if not errs:
        return float("nan")
    e = np.concatenate(errs)
    return float(np.sqrt(np.mean(e * e)))


STRONG_DELTA_BIC = -6.0
"""Delta BIC below which a candidate's evidence counts as strong (Kass and Raftery)."""
AMBIGUOUS_DELTA_BIC = 2.0
"""Candidates whose Delta BIC lies within this of the best one's are named beside it as
indistinguishable by the data (Kass and Raftery: a difference under 2 is not worth more
than a bare mention), whatever the strength of the best."""


def _sigmas(x) -> str:
    return f"{x:.2f} sigma" if np.isfinite(x) else "n/a (too few conditions left to fit)"


def rank_candidates(measured: Measured, cal: Calibration, S: np.ndarray,
                    candidates=CANDIDATES, alpha=0.01) -> tuple[list[dict], dict | None]:
    """Evidence per candidate (module doc, step 3) and the chosen one (or None)."""
    use = cal.use
    sig = cal.sigma[use]
    rw = ((measured.value - cal.sim) / cal.sigma)[use]
    n = int(use.sum())
    Jw = cal.jacobian[use] / sig[:, None] if cal.jacobian is not None else np.zeros((n, 0))
    # scale columns for a well-conditioned projection
    Jn = Jw / np.maximum(np.linalg.norm(Jw, axis=0), 1e-300) if Jw.size else Jw
    Q = np.linalg.qr(Jn)[0] if Jn.size else np.zeros((n, 0))
    proj = lambda v: v - Q @ (Q.T @ v)  # noqa: E731
    r_perp = proj(rw)
    chi2 = _chi2(rw)
    loco_base = _loco(measured, use, Jw, rw)
    rows = []
    for k, c in enumerate(candidates):
        s = S[k][use] / sig
        s_perp = proj(np.nan_to_num(s))
        ss, sr = float(s_perp @ s_perp), float(s_perp @ r_perp)
        if ss <= 0:
            a = 0.0
        else:
            a = sr / ss
        theta = c.null + a
        lo, hi = c.bounds
        theta_c = min(max(theta, lo), hi)
        a = theta_c - c.null
        d_chi2 = 2 * a * sr - a * a * ss
        share = sr * sr / (ss * float(r_perp @ r_perp)) if ss > 0 and r_perp @ r_perp > 0 \
            else 0.0
        if c.one_sided and sr < 0:
            share = 0.0
        dof = max(n - Jw.shape[1] - 1, 1)
        se = math.sqrt(max(1.0, (chi2 - d_chi2) / dof) / ss) if ss > 0 else float("inf")
        loco = _loco(measured, use, Jw, rw, extra=np.nan_to_num(s))
        # the base parameters' linear refit beside it (parameter units: Jw = J / sigma)
        shift = _lsq(Jw, rw - a * np.nan_to_num(s)) if Jw.size else np.zeros(0)
        # how far from the null, on the probe's side, the mechanism would have to be for
        # these data to give strong evidence of it (linear in the probe's response, the
        # free parameters refitted, noise-free): a^2 ss = log n - STRONG_DELTA_BIC
        reach = math.sqrt((math.log(n) - STRONG_DELTA_BIC) / ss) if ss > 0 else math.inf
        edge = c.null + math.copysign(reach, c.probe - c.null)
        rows.append({"name": c.name, "parameter": c.parameter, "value": float(theta_c),
                     "base_shift": dict(zip(cal.free, map(float, shift))),
                     "stderr": float(se), "null": c.null, "mechanism": c.mechanism,
                     "explained_share": float(share), "delta_chi2": float(-d_chi2),
                     "delta_aic": float(2 - d_chi2), "delta_bic": float(math.log(n) - d_chi2),
                     "loco_error": loco, "loco_error_base": loco_base,
                     "detectable_beyond": float(edge) if lo <= edge <= hi else None,
                     "evidence": ""})
    rows.sort(key=lambda r: (r["delta_bic"], r["loco_error"]))
    p_base = float(stats.chi2.sf(chi2, max(cal.dof, 1)))
    for i, r in enumerate(rows):
        r["rank"] = i + 1
        r["evidence"] = (f"explains {100 * r['explained_share']:.0f}% of the residual the base "
                         f"parameters cannot absorb; refit Delta chi2 {r['delta_chi2']:+.1f}, "
                         f"Delta BIC {r['delta_bic']:+.1f}; leave-one-condition-out error "
                         f"{_sigmas(r['loco_error'])} (base {_sigmas(r['loco_error_base'])})")
    for r in rows:  # may be chosen (the recalibration's held-out test still to come)
        r["eligible"] = bool(p_base < alpha and r["delta_bic"] < STRONG_DELTA_BIC
                             and r["loco_error"] < r["loco_error_base"])
    best = rows[0] if rows else None
    if best is not None:  # mechanisms these data cannot tell apart from the best,
        best["ambiguous_with"] = [r["name"] for r in rows[1:]  # however weak the best is
                                  if r["delta_bic"] - best["delta_bic"] < AMBIGUOUS_DELTA_BIC]
    chosen = best if best is not None and best["eligible"] else None
    return rows, chosen


def _untestable(rows, base: Calibration) -> str:
    """The reason a candidate with strong Delta BIC was still not chosen, when it is that
    no condition can be left out to test it."""
    if not rows or rows[0]["delta_bic"] >= STRONG_DELTA_BIC or \
            np.isfinite(rows[0]["loco_error"]):
        return ""
    n = int(base.use.sum())
    return (f"; {rows[0]['name']} would absorb it (Delta BIC {rows[0]['delta_bic']:+.1f}), but "
            f"{n} calibration observations and {len(base.free)} free base parameters leave "
            "no condition to test it on when one is left out: add conditions, or fix a base "
            "parameter")


ALIAS_FRACTION = 0.3
"""A candidate whose response to the calibration observations lies within this fraction
of its length of the free parameters' responses acts like them on these data."""


def effective_parameters(measured: Measured, cal: Calibration, S: np.ndarray,
                         candidates=CANDIDATES) -> dict:
    """Which mechanisms these data cannot tell from each free base parameter.

    Each candidate's whitened response s (``S`` times its probe step, at the calibration
    observations) is split into its least-squares projection on the free parameters'
    responses (the columns of the whitened Jacobian, s ~ Jw b) and the rest.  A candidate
    aliases the free parameters when the rest is under :data:`ALIAS_FRACTION` of |s| and
    the data feel it (|s| > 1 sigma): a hidden amount of it would be absorbed by moving
    them, by ``shift`` = b for its probe step, and the fit would look fine.  It is
    attributed to the parameter it moves by most standard errors.  A free parameter with
    any alias is an *effective* value, not a measured one, until data that separate them
    are added (``suggest_measurements``).  Returns ``{"parameters": {name: {"status",
    "aliases": [...]}}, "insensitive": [candidates the data do not feel at the probe]}``."""
    use = cal.use
    free = list(cal.free)
    out = {"parameters": {k: {"status": "measured", "aliases": []} for k in free},
           "insensitive": []}
    if cal.jacobian is None or not free:
        return out
    sig = cal.sigma[use]
    Jw = cal.jacobian[use] / sig[:, None]
    se = np.where(np.isfinite(cal.stderr) & (cal.stderr > 0), cal.stderr,
                  [BASE_BOUNDS.get(k, (0.0, 1.0))[1] - BASE_BOUNDS.get(k, (0.0, 1.0))[0]
                   for k in free])
    for k, c in enumerate(candidates):
        step = c.probe - c.null
        v = np.nan_to_num(S[k][use] / sig) * step
        norm = float(np.linalg.norm(v))
        if norm < 1.0:
            out["insensitive"].append(c.name)
            continue
        b = _lsq(Jw, v)
        frac = float(np.linalg.norm(v - Jw @ b)) / norm
        if frac >= ALIAS_FRACTION:
            continue
        j = int(np.argmax(np.abs(b) / se))
        out["parameters"][free[j]]["aliases"].append({
            "name": c.name, "parameter": c.parameter, "probe": c.probe,
            "orthogonal_fraction": frac, "response_sigma": norm,
            "shift": dict(zip(free, map(float, b))),
            "shift_stderr": float(b[j] / se[j])})
    for k in free:
        if out["parameters"][k]["aliases"]:
            out["parameters"][k]["status"] = "effective"
    return out


def effective_notes(effective: dict, params: dict) -> list[str]:
    """One sentence per effective parameter, for the report and the command line."""
    notes = []
    for k, v in effective["parameters"].items():
        if v["status"] != "effective":
            continue
        parts = [f"{a['name']} ({100 * a['orthogonal_fraction']:.0f}% of its response off "
                 f"{k}'s; at {a['probe']:g} it would move {k} by {a['shift'][k]:+.3g}, "
                 f"{abs(a['shift_stderr']):.1f} standard errors)" for a in v["aliases"]]
        notes.append(f"{k} = {params[k]:.4g} is an effective value, not a measured one: on "
                     f"these data {'; '.join(parts)} act(s) like it, so it also absorbs "
                     "them; add a measurement that separates them (diagnose --suggest)")
    return notes


# ------------------------------------------------------------------------ extension
def refit_extended(measured: Measured, forward: TwinForward, cal: Calibration,
                   cand: Candidate, estimate: float, *, n_rep=3, bounds=None, seed=1,
                   progress=None) -> Calibration:
    """Recalibrate the base parameters together with ``cand``'s parameter, as the base
    model was (:func:`calibrate`: design of twice the surface's terms, quadratic surface,
    minimum, local refinement, confirmation), over the base parameters' bounds and, for
    the extension, a range from its null value to 3 times the step to ``estimate`` (the
    linear estimate of :func:`rank_candidates`), within the candidate's bounds: the
    extension's effect need not be linear, nor independent of the base parameters, so
    the linear estimate only places the design."""
    use = cal.use
    a = estimate - cand.null
    if abs(a) < 1e-12:
        a = cand.probe - cand.null
    lo_c, hi_c = cand.bounds
    if cand.one_sided:
        lo_e, hi_e = cand.null, min(hi_c, cand.null + 3.0 * abs(a))
    else:
        lo_e = max(lo_c, cand.null - 3.0 * abs(a) if a < 0 else cand.null - 0.5 * abs(a))
        hi_e = min(hi_c, cand.null + 3.0 * abs(a) if a > 0 else cand.null + 0.5 * abs(a))
    b = {k: tuple((bounds or {}).get(k, BASE_BOUNDS[k])) for k in cal.free}
    b[cand.parameter] = (lo_e, hi_e)
    n_terms = 1 + len(b) + len(b) * (len(b) + 1) // 2
    return calibrate(measured, forward, list(b), b, use=use, n_rep=n_rep, seed=seed,
                     n_design=2 * n_terms, progress=progress)


def default_holdout(measured: Measured) -> np.ndarray:
    """Held-out observations: per instrument with 3 or more conditions, its highest."""
    mask = np.zeros(len(measured), bool)
    for inst in sorted(set(measured.instrument.tolist())):
        conds = measured.condition_values(inst)
        if len(conds) >= 3:
            mask |= (measured.instrument == inst) & (measured.condition_value == conds[-1])
    return mask


def parse_holdout(measured: Measured, items) -> np.ndarray:
    """Held-out mask from ``["rpm=60", "orifice_mm=28", ...]`` (``none``: nothing)."""
    mask = np.zeros(len(measured), bool)
    for item in items:
        if item.strip().lower() == "none":
            continue
        if "=" not in item:
            raise ValueError(f"holdout {item!r} must look like rpm=60")
        name, val = item.split("=", 1)
        try:
            v = float(val)
        except ValueError:
            raise ValueError(f"holdout {item!r}: {val!r} is not a number") from None
        hit = (measured.condition == name.strip()) & np.isclose(measured.condition_value, v)
        if not hit.any():
            raise ValueError(f"holdout {item!r} matches no observation")
        mask |= hit
    return mask


def series_discrepancy(measured: Measured, alpha=0.01) -> dict | None:
    """Model-free check of measurement series against each other: where two series
    measured the same measure at the same condition, their difference against its
    combined uncertainty.  A simulation gives one value per condition, so a significant
    difference means no parameter set can fit both series.  None with fewer than two
    series or no common condition."""
    names = measured.series_names()
    if len(names) < 2:
        return None
    pairs = []
    for i in range(len(measured)):
        for j in range(i + 1, len(measured)):
            if measured.series[i] != measured.series[j] and \
                    measured.instrument[i] == measured.instrument[j] and \
                    measured.measure[i] == measured.measure[j] and \
                    (measured.condition_value[i] == measured.condition_value[j] or
                     (np.isnan(measured.condition_value[i]) and
                      np.isnan(measured.condition_value[j]))):
                d = measured.value[i] - measured.value[j]
                s = math.hypot(measured.uncertainty[i], measured.uncertainty[j])
                pairs.append({"a": measured.labels()[i], "b": measured.labels()[j],
                              "difference": float(d), "sigma": float(s),
                              "z": float(d / s)})
    if not pairs:
        return None
    chi2 = float(sum(p["z"] ** 2 for p in pairs))
    p = float(stats.chi2.sf(chi2, len(pairs)))
    return {"pairs": pairs, "chi2": chi2, "dof": len(pairs), "p_value": p,
            "consistent": bool(p >= alpha),
            "verdict": ("the series agree where they overlap" if p >= alpha else
                        f"the series disagree where they overlap (chi2 {chi2:.1f} on "
                        f"{len(pairs)} dof, p = {p:.2g}): no parameter set can fit both; "
                        "fit them separately or find what differed between them")}


def series_consistency(measured: Measured, cal: Calibration, alpha=0.01) -> dict | None:
    """Can the measurement series be fitted by one parameter set?  On the base surface:
    chi^2 of the joint fit minus the sum of the per-series fits, against chi^2 with
    (n_series - 1) x n_free degrees of freedom.  None with fewer than two series."""
    names = measured.series_names()
    if len(names) < 2 or cal.surface is None:
        return None
    surf = cal.surface
    sig = np.sqrt(measured.uncertainty**2 + surf.rms**2)
    offset = np.nan_to_num(cal.sim - surf(cal.estimate)[0])

    def best(mask):
        def chi2(th):
            return _chi2(((measured.value - surf(th)[0] - offset) / sig)[mask])
        x = _minimise(chi2, surf.lo, surf.hi, [cal.estimate, (surf.lo + surf.hi) / 2])
        return x, chi2(x)

    joint_x, joint = best(cal.use)
    per = {}
    for n in names:
        m = cal.use & (measured.series == n)
        if m.sum() == 0:
            continue
        x, c = best(m)
        per[n] = {"estimate": dict(zip(cal.free, map(float, x))), "chi2": float(c),
                  "n": int(m.sum())}
    delta = joint - sum(v["chi2"] for v in per.values())
    dof = max((len(per) - 1) * len(cal.free), 1)
    p = float(stats.chi2.sf(max(delta, 0.0), dof))
    return {"series": per, "joint_chi2": float(joint), "delta_chi2": float(delta),
            "dof": dof, "p_value": p, "consistent": bool(p >= alpha),
            "verdict": ("the series can be fitted by one parameter set" if p >= alpha else
                        "the series cannot both be fitted by one parameter set "
                        f"(Delta chi2 {delta:.1f} on {dof} dof, p = {p:.2g}); they are "
                        "reported separately, not averaged")}


def _rms(x):
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _errors(measured, cal, mask):
    """RMS residual in sigma over ``mask`` and absolute RMS error per measure."""
    r = cal.residuals(measured)
    per = {}
    for inst, meas in measured.groups():
        g = mask & (measured.instrument == inst) & (measured.measure == meas)
        if g.any():
            per[f"{inst}.{meas}"] = _rms(measured.value[g] - cal.sim[g])
    return _rms(r[mask]), per


def diagnose(measured: Measured, forward: TwinForward, *, free=("restitution", "mu_s",
             "mu_r", "ced"), bounds=None, holdout=None, candidates=CANDIDATES, n_rep=3,
             n_probe=2, n_design=None, alpha=0.01, max_refits=2, progress=None) -> dict:
    """The whole workflow (module doc): returns a JSON-able dict; the Calibration
    objects are under the keys ``_base`` and ``_extended``.  The eligible candidates are
    recalibrated in rank order, at most ``max_refits`` of them; one whose recalibration
    predicts the held-out observations worse than the base model is not reported as the
    cause (``rejected`` lists it) and the next is tried."""
    t0 = time.perf_counter()
    held = default_holdout(measured) if holdout is None else np.asarray(holdout, bool)
    use = ~held
    if use.sum() <= len(free):
        raise ValueError(f"{int(use.sum())} observations left for calibration: need more "
                         f"than the {len(free)} free parameters")
    base = calibrate(measured, forward, free, bounds, use=use, n_design=n_design,
                     n_rep=n_rep, progress=progress)
    r_base = base.residuals(measured)
    probe_seeds = range(min(n_rep, n_probe))
    S = candidate_sensitivities(measured, forward, base, candidates,
                                n_probe=len(probe_seeds), progress=progress)
    # a candidate whose probe gave nothing (its particles cannot be set up at this preset,
    # or nothing measurable came out) is not ranked as if it had no effect
    untested = []
    for k, c in enumerate(candidates):
        if not np.isfinite(S[k][use]).any():
            why = getattr(forward, "failure", lambda *a: "")(
                dict(base.params, **{c.parameter: c.probe}), probe_seeds)
            untested.append({"name": c.name, "parameter": c.parameter, "reason": why or
                             "its probe gave no measurable value at any calibration "
                             "observation"})
    gone = {u["name"] for u in untested}
    keep = [k for k, c in enumerate(candidates) if c.name not in gone]
    candidates, S = [candidates[k] for k in keep], S[keep]
    rows, chosen = rank_candidates(measured, base, S, candidates, alpha)
    hb, per_b = _errors(measured, base, held)
    ext, chosen, rejected = base, None, []
    for row in rows[:max_refits]:  # the best; the next only if the best was rejected
        if not row["eligible"]:
            break
        cand = next(c for c in candidates if c.name == row["name"])
        if progress:
            progress(f"recalibrating with {cand.name}")
        trial = refit_extended(measured, forward, base, cand, row["value"], n_rep=n_rep,
                               bounds=bounds, progress=progress)
        h_trial = _errors(measured, trial, held)[0]
        if held.any() and not h_trial <= hb:  # worse (or unmeasurable) where no fit looked
            rejected.append({"name": cand.name, "parameter": cand.parameter,
                             "value": float(trial.params[cand.parameter]),
                             "delta_bic": row["delta_bic"], "heldout_error": h_trial,
                             "heldout_error_base": hb})
            continue
        ext, chosen = trial, row
        break
    he, per_e = _errors(measured, ext, held)
    cb, per_cb = _errors(measured, base, use)
    ce, per_ce = _errors(measured, ext, use)
    out = {
        "n_observations": len(measured), "n_calibration": int(use.sum()),
        "heldout": [lab for lab, h in zip(measured.labels(), held) if h],
        "free": list(free),
        "base": calibration_summary(base),
        "chi2_per_dof_base": base.chi2_per_dof, "p_value_base": base.p_value,
        "residuals_base": residual_table(measured, base),
        "structure_base": structure_tests(measured, r_base, use),
        "series": series_consistency(measured, base, alpha),
        "series_overlap": series_discrepancy(measured, alpha),
        "candidates": rows,
        "rejected": rejected,
        "effective": effective_parameters(measured, base, S, candidates),
        "chosen": None if chosen is None else chosen["name"],
        "verdict": _verdict(rows, chosen, rejected, base, ext, alpha) + "".join(
            f"; {u['name']} not tested ({u['reason']})" for u in untested),
        "untested": untested,
        "extended": calibration_summary(ext) if chosen is not None else None,
        "chi2_per_dof_extended": ext.chi2_per_dof, "p_value_extended": ext.p_value,
        "residuals_extended": residual_table(measured, ext),
        "heldout_error_base": hb, "heldout_error_extended": he,
        "heldout_error_per_measure_base": per_b, "heldout_error_per_measure_extended": per_e,
        "calibration_error_per_measure_base": per_cb,
        "calibration_error_per_measure_extended": per_ce,
        "calibration_error_base": cb, "calibration_error_extended": ce,
        "n_simulated_worlds": forward.n_simulated,
        "n_requested_pairs": forward.n_requested,
        "wall_s": time.perf_counter() - t0,
        "_base": base, "_extended": ext, "_sensitivities": S, "_candidates": candidates,
    }
    return out


def _verdict(rows, chosen, rejected, base: Calibration, ext: Calibration, alpha) -> str:
    """The diagnosis in one sentence (module doc, steps 3 and 4)."""
    dropped = "; ".join(
        f"{r['name']} absorbs the calibration misfit (Delta BIC {r['delta_bic']:+.1f}) but, "
        f"recalibrated, predicts the held-out observations worse "
        f"({r['heldout_error_base']:.2f} -> {r['heldout_error']:.2f} sigma), so it is not "
        "reported as the cause" for r in rejected)
    if chosen is None:
        if base.p_value >= alpha:
            return ("no extension warranted: the base misfit is consistent with the noise "
                    f"(p = {base.p_value:.2g})")
        head = f"no extension warranted: the base model misfits (p = {base.p_value:.2g})"
        if rejected:
            return f"{head}; {dropped}"
        top = rows[0] if rows else None
        if top is not None and top["delta_bic"] < STRONG_DELTA_BIC and \
                np.isfinite(top["loco_error"]):
            return (f"{head}; {top['name']} would absorb it (Delta BIC "
                    f"{top['delta_bic']:+.1f}), but it predicts conditions left out of the "
                    f"fit worse than the base model does ({_sigmas(top['loco_error'])} "
                    f"against {_sigmas(top['loco_error_base'])}), so it is not chosen")
        return f"{head} but no candidate explains it with strong evidence" + \
            _untestable(rows, base)
    p = chosen["parameter"]
    out = (f"{chosen['name']} ({p} = {ext.params[p]:.4g} +- {ext.stderr[-1]:.2g} after "
           "recalibration) explains the misfit best")
    gone = {r["name"] for r in rejected}
    rivals = [r["name"] for r in rows if r["name"] != chosen["name"] and r["name"] not in gone
              and r["delta_bic"] - chosen["delta_bic"] < AMBIGUOUS_DELTA_BIC]
    if rivals:
        out += (f"; {', '.join(rivals)} fit(s) the data almost as well (Delta BIC within "
                f"{AMBIGUOUS_DELTA_BIC:g}): these data cannot tell them apart")
    behind = [(r["name"], r["delta_bic"] - chosen["delta_bic"]) for r in rows
              if r["name"] != chosen["name"] and r["name"] not in gone
              and AMBIGUOUS_DELTA_BIC <= r["delta_bic"] - chosen["delta_bic"]
              < -STRONG_DELTA_BIC]
    if behind:
        out += (f"; {', '.join(f'{n} ({gap:.1f} behind)' for n, gap in behind)} not "
                f"excluded: strong evidence against would take {-STRONG_DELTA_BIC:g}, so a "
                "measurement that separates them decides (diagnose --suggest)")
    if rejected:
        out += f"; {dropped}"
    if ext.p_value < alpha:
        out += (f"; but the extended model still misfits (p = {ext.p_value:.2g}): this "
                "mechanism is not the whole story")
    if _at_bound(ext):
        out += "; its fitted value is at the edge of the range searched"
    return out


def _at_bound(cal: Calibration) -> bool:
    """Whether the last free parameter (an extension) ended at its design range's edge."""
    if cal.surface is None:
        return False
    lo, hi, x = cal.surface.lo[-1], cal.surface.hi[-1], cal.estimate[-1]
    return bool(min(x - lo, hi - x) < 1e-3 * (hi - lo))


def calibration_summary(cal: Calibration) -> dict:
    """The JSON-able summary of a :class:`Calibration`."""
    return {"parameters": {k: float(v) for k, v in cal.params.items()},
            "free": list(cal.free),
            "estimate": dict(zip(cal.free, map(float, cal.estimate))),
            "stderr": dict(zip(cal.free, map(float, cal.stderr))),
            "determined": dict(cal.determined), "tradeoffs": list(cal.tradeoffs),
            "chi2": cal.chi2, "dof": cal.dof, "chi2_per_dof": cal.chi2_per_dof,
            "p_value": cal.p_value}


# ------------------------------------------------------------------------ what to measure next
def measurement_options(measured: Measured, instruments=None) -> list[dict]:
    """Measurements not yet in ``measured`` that the twins can simulate: for each
    instrument (those of the data, or ``instruments``), every value of its condition's
    ``plan`` not yet measured, or, for an instrument without a condition that is not in
    the data, one run of it.  Each option: ``instrument``, ``condition``, ``value`` (NaN:
    none) and ``measures`` (the instrument's measures in the data, or all of its own)."""
    names = sorted(set(measured.instrument.tolist())) if instruments is None else list(instruments)
    out = []
    for inst in names:
        if inst not in TWINS:
            raise ValueError(f"instrument {inst!r} has no twin (known: {', '.join(TWINS)})")
        twin = TWINS[inst]
        have = measured.instrument == inst
        measures = sorted(set(measured.measure[have].tolist())) or list(twin.measures)
        if twin.condition is None:
            if not have.any():
                out.append({"instrument": inst, "condition": "", "value": float("nan"),
                            "measures": measures})
            continue
        done = set(measured.condition_values(inst))
        for v in twin.condition.plan:
            if not any(math.isclose(v, d) for d in done):
                out.append({"instrument": inst, "condition": twin.condition.name,
                            "value": float(v), "measures": measures})
    return out


def _option_template(measured: Measured, opt: dict) -> Measured:
    inst = opt["instrument"]
    m = instrument_template(inst, [opt["value"]], opt["measures"])
    if TWINS[inst].condition is None:
        m.condition = np.array([""] * len(m))
    for k, meas in enumerate(m.measure):  # the data's uncertainty of this measure, if any
        g = (measured.instrument == inst) & (measured.measure == meas)
        m.uncertainty[k] = float(np.median(measured.uncertainty[g])) if g.any() else \
            NOISE.get(meas, 1.0)
    return m


def _separation(delta, cols):
    """|delta - cols b|^2 at the least-squares b: what refitting ``cols`` leaves of it."""
    if cols.shape[1] == 0:
        return float(delta @ delta)
    r = delta - cols @ _lsq(cols, delta)
    return float(r @ r)


DECISIVE_DELTA_CHI2 = 25.0
"""Expected Delta chi^2 past which a pair of models counts as decided (5 sigma)."""


def suggest_measurements(measured: Measured, forward, result: dict, *, options=None,
                         n_seeds=2, n_rep=3, max_candidates=3, progress=None) -> dict:
    """Rank extra measurements by how well each would tell apart the base model and the
    top candidates of a diagnosis (``result`` of :func:`diagnose`).

    The models: the base calibration and the best candidates (every one within
    :data:`AMBIGUOUS_DELTA_BIC` of the best, at least two, at most ``max_candidates``),
    each at its fitted value: the recalibrated one if it was chosen, else the linear
    refit of :func:`rank_candidates` (its value and the base parameters' shift beside
    it).  Every option (:func:`measurement_options`) is simulated for each model, and
    for the base with each free parameter stepped by a twentieth of its range, with
    ``n_seeds`` common seeds, as one batch per instrument.

    The criterion, for a pair of models: the evidence between them as it stands (the
    difference of their Delta BIC in the ranking) plus the Delta chi^2 the measurement is
    expected to add.  For A true and B refitted, the expected Delta chi^2 is
    |P (y_A - y_B)|^2 over the calibration and the new observations, whitened by their
    uncertainties (for a new one: the data's median uncertainty of that measure, or
    :data:`NOISE`, combined with the simulation's seed spread over ``n_rep``, the seeds
    of a confirming run), where P removes what refitting B's free parameters (the base
    ones and its extension) could absorb, linearised; both ways round for two
    candidates (the smaller counts), only the base refitted for the base and a candidate
    (a candidate contains the base).  What the measurement adds is that over the data and
    the new observations less that over the data alone, less the seed noise of the
    estimated difference (2 s^2 / ``n_seeds`` per new observation).  A pair counts as
    separated when the expected evidence passes the strong level, -:data:`STRONG_DELTA_BIC`.
    The options are ranked by the number of pairs they would separate, then by
    ``score``, the sum over the pairs of their expected evidence capped at
    :data:`DECISIVE_DELTA_CHI2` (past it, more separation decides nothing more).

    Returns ``{"models", "current" (the pairs on the data alone), "options" (ranked, each
    with its pairs, simulation cost and bench time), "verdict"}``."""
    base, ext = result["_base"], result["_extended"]
    S, cands = result["_sensitivities"], result["_candidates"]
    rows = result["candidates"]
    if not rows:
        raise ValueError("the diagnosis ranked no candidates: nothing to separate")
    best = rows[0]["delta_bic"]
    top = [r for r in rows if r["delta_bic"] - best < AMBIGUOUS_DELTA_BIC]
    top = (top if len(top) >= 2 else rows[:2])[:max_candidates]
    if result["chosen"] and result["chosen"] not in [r["name"] for r in top]:
        top = [next(r for r in rows if r["name"] == result["chosen"])] + top[:-1]
    free = list(base.free)
    use = base.use
    J_old = np.nan_to_num(base.jacobian[use]) if base.jacobian is not None else \
        np.zeros((int(use.sum()), 0))
    sig_old = base.sigma[use]
    models = [{"name": "base model", "parameter": None, "params": dict(base.params),
               "old": base.sim[use], "s_old": None, "step": 0.0, "delta_bic": 0.0}]
    for r in top:
        k = next(i for i, c in enumerate(cands) if c.name == r["name"])
        c = cands[k]
        if r["name"] == result["chosen"]:
            params = dict(ext.params)
            a = params[c.parameter] - c.null
            shift = np.array([params[f] - base.params[f] for f in free])
        else:
            a = r["value"] - c.null
            shift = np.array([r["base_shift"].get(f, 0.0) for f in free])
            params = dict(base.params, **{c.parameter: r["value"]})
            for f, d in zip(free, shift):
                lo, hi = BASE_BOUNDS.get(f, (-np.inf, np.inf))
                params[f] = float(min(max(base.params[f] + d, lo), hi))
        s_old = np.nan_to_num(S[k][use])
        old = ext.sim[use] if r["name"] == result["chosen"] else \
            base.sim[use] + J_old @ shift + a * s_old
        models.append({"name": r["name"], "parameter": c.parameter, "params": params,
                       "old": old, "s_old": s_old, "delta_bic": r["delta_bic"],
                       "step": a, "shift": shift})
    opts = measurement_options(measured) if options is None else list(options)
    if not opts:
        raise ValueError("no measurement left to suggest: every planned condition of these "
                         "instruments is already measured")
    new = _option_template(measured, opts[0])
    which = [0] * len(new)
    for i, o in enumerate(opts[1:], 1):
        t = _option_template(measured, o)
        new, which = new + t, which + [i] * len(t)
    which = np.array(which)
    steps = []
    for f in free:
        lo, hi = BASE_BOUNDS.get(f, (0.0, 1.0))
        h = (hi - lo) / 20.0
        steps.append(-h if base.params[f] + h > hi else h)
    sets = [m["params"] for m in models] + \
        [dict(base.params, **{f: base.params[f] + h}) for f, h in zip(free, steps)]
    fwd = forward.for_observations(new)
    if progress:
        progress(f"measurement plan: {len(opts)} options x {len(models)} models")
    t0 = time.perf_counter()
    before = fwd.n_simulated
    Y = fwd(sets, list(range(n_seeds)))          # (sets, seeds, new obs)
    wall = time.perf_counter() - t0
    pairs_run = fwd.n_simulated - before
    mean = np.nanmean(Y, axis=1)
    spread = np.nanstd(Y[: len(models)], axis=1, ddof=1).mean(axis=0) if n_seeds > 1 else \
        np.zeros(len(new))
    sig_new = np.sqrt(new.uncertainty ** 2 + spread ** 2 / n_rep)
    J_new = np.column_stack([(mean[len(models) + j] - mean[0]) / h
                             for j, h in enumerate(steps)]) if free else np.zeros((len(new), 0))
    for m in models[1:]:
        m["s_new"] = (mean[models.index(m)] - mean[0] - J_new @ m["shift"]) / m["step"] \
            if m["step"] else np.zeros(len(new))

    def expected(i, j, mask):
        """Expected Delta chi^2 between models i and j (one true, the other refitted)."""
        a, b = models[i], models[j]
        d = np.nan_to_num(np.concatenate([(a["old"] - b["old"]) / sig_old,
                                          ((mean[i] - mean[j]) / sig_new)[mask]]))
        cols = np.vstack([J_old / sig_old[:, None], (J_new / sig_new[:, None])[mask]])
        gains = []  # B fitted to A's truth, and the other way round; a candidate
        for fitted in (a, b):  # contains the base model: then only the base is fitted
            if fitted["s_old"] is not None and (a["s_old"] is None or b["s_old"] is None):
                continue
            c = cols
            if fitted["s_old"] is not None:
                c = np.column_stack([cols, np.nan_to_num(np.concatenate(
                    [fitted["s_old"] / sig_old, (fitted["s_new"] / sig_new)[mask]]))])
            gains.append(_separation(d, c))
        return min(gains)

    def pair_table(mask):
        noise = float(np.sum((2 * spread ** 2 / n_seeds / sig_new ** 2)[mask]))
        out = []
        for i in range(len(models)):
            for j in range(i + 1, len(models)):
                now = abs(models[i]["delta_bic"] - models[j]["delta_bic"])
                gain = max(expected(i, j, mask) - expected(i, j, np.zeros_like(mask)) - noise,
                           0.0) if mask.any() else 0.0
                out.append({"a": models[i]["name"], "b": models[j]["name"],
                            "evidence_now": now, "expected_gain": gain,
                            "expected_evidence": now + gain,
                            "separated": bool(now + gain > -STRONG_DELTA_BIC)})
        return out

    current = pair_table(np.zeros(len(new), bool))
    per_world = {inst: fwd.seconds_per_world(inst, sets, range(n_seeds))
                 for inst in {o["instrument"] for o in opts}}
    ranked = []
    for i, o in enumerate(opts):
        mask = which == i
        if not np.all(np.isfinite(mean[:, mask])):
            ranked.append(dict(o, measurable=False, pairs=[]))
            continue
        pairs = pair_table(mask)
        inst = o["instrument"]
        ranked.append(dict(
            o, measurable=True, pairs=pairs,
            score=sum(min(p["expected_evidence"], DECISIVE_DELTA_CHI2) for p in pairs),
            n_separated=sum(p["separated"] for p in pairs),
            simulations=int(result["n_requested_pairs"]),  # a world each, rediagnosing
            simulation_s=float(per_world[inst] * result["n_requested_pairs"]),
            bench_minutes=float(TWINS[inst].bench_minutes)))
    ranked.sort(key=lambda r: (not r["measurable"], -r.get("n_separated", 0),
                               -r.get("score", 0.0)))
    first = ranked[0] if ranked and ranked[0]["measurable"] else None
    label = lambda o: (f"{o['instrument']} at {o['condition']} = {o['value']:g}"  # noqa: E731
                       if o["condition"] else o["instrument"])
    if first is None:
        verdict = "no planned measurement could be simulated at this preset"
    else:
        weakest = min(first["pairs"], key=lambda p: p["expected_evidence"])
        now = sum(p["separated"] for p in current)
        verdict = (f"measure {label(first)} next: with it {first['n_separated']} of "
                   f"{len(first['pairs'])} pairs of models would be told apart ({now} with "
                   f"the data as they are); the hardest, {weakest['a']} / {weakest['b']}, "
                   f"by an expected |Delta BIC| of {weakest['expected_evidence']:.1f}")
    for o in ranked:
        o["label"] = label(o)
    return {"models": [{"name": m["name"], "parameter": m["parameter"],
                        "params": {k: float(v) for k, v in m["params"].items()}}
                       for m in models],
            "current": current, "options": ranked, "verdict": verdict,
            "n_simulated": pairs_run, "wall_s": wall}


# ------------------------------------------------------------------------ resolution
def finer_preset(instrument: str, preset) -> str | None:
    """The name of the instrument's next finer preset: of its presets with smaller
    particles (D[4,3]) than ``preset``'s, the one with the largest; None if none is.  A
    coarse-grained preset's (``NAME:cgK``, K > 1) is NAME itself."""
    twin = TWINS[instrument]
    chosen = twin.get_preset(preset)
    if chosen.coarse_grain > 1.0:
        return chosen.base_name
    d = chosen.sizes.volume_weighted_mean()
    finer = [(twin.presets[n].sizes.volume_weighted_mean(), n) for n in twin.presets
             if twin.presets[n].sizes.volume_weighted_mean() < d * (1 - 1e-9)]
    return max(finer)[1] if finer else None


def resolution_check(measured: Measured, forward, result: dict, *, presets=None, n_rep=3,
                     alpha=0.01, progress=None) -> dict:
    """Is the misfit the coarse model's?  The calibrated base model of ``result`` (from
    :func:`diagnose`) rerun at the next finer preset of each instrument (or ``presets``),
    with the confirmation's seeds 0..``n_rep``-1, every observation (held-out ones too).

    The free parameters were calibrated at the coarse preset, so a finer preset may
    move every value by what a small change of them would undo; what counts is the rest.
    Each comparison therefore takes out what a linear refit of the free parameters (the
    calibration's Jacobian) would absorb.  Reported: the change of the simulated values
    against the seed noise of both runs (chi^2 of d / se_d, se_d^2 = (s_coarse^2 +
    s_fine^2) / n_rep, on n - n_free degrees of freedom: did the finer preset change the
    prediction beyond the noise?); the unabsorbed misfit (chi^2 of the residuals) at both
    presets; and its trend along each condition (:func:`structure_tests`) at both.
    Verdict "the coarse model" when the prediction changed beyond the noise (p <
    ``alpha``) and the misfit shrank; otherwise the finer preset does not explain it (at
    this step of resolution)."""
    base = result["_base"]
    if presets is None:
        presets = {}
        for inst in forward.twins:
            nxt = finer_preset(inst, forward.presets[inst])
            if nxt is None:
                raise ValueError(f"the {inst}'s preset {forward.presets[inst].name!r} has "
                                 "no finer one to check the resolution with")
            presets[inst] = nxt
    fine = forward.at_presets(presets)
    if progress:
        progress(f"resolution check at {presets}")
    Y = fine([base.params], list(range(n_rep)))[0]
    sim = np.nanmean(Y, axis=0)
    std = np.nan_to_num(pooled_sim_std(measured, Y))
    sigma = np.sqrt(measured.uncertainty ** 2 + std ** 2 / n_rep)
    r_fine = (measured.value - sim) / sigma
    r_coarse = base.residuals(measured)
    se_d = np.sqrt((base.sim_std ** 2 + std ** 2) / n_rep)
    ok = np.isfinite(sim) & (se_d > 0)
    J = np.nan_to_num(base.jacobian) if base.jacobian is not None else \
        np.zeros((len(measured), 0))

    def unabsorbed(v, scale):
        """v less what a linear refit of the free parameters would absorb."""
        A = (J / scale[:, None])[ok]
        return v[ok] - A @ _lsq(A, v[ok]) if A.shape[1] else v[ok]

    z = unabsorbed(np.nan_to_num((sim - base.sim) / np.where(se_d > 0, se_d, 1.0)), se_d)
    dof = max(int(ok.sum()) - J.shape[1], 1)
    chi2_change = _chi2(z)
    p_change = float(stats.chi2.sf(chi2_change, dof))
    rc = unabsorbed(np.nan_to_num(r_coarse), base.sigma)
    rf = unabsorbed(np.nan_to_num(r_fine), sigma)
    chi2_c, chi2_f = _chi2(rc), _chi2(rf)
    full_c, full_f = (np.zeros(len(measured)) for _ in range(2))
    full_c[ok], full_f[ok] = rc, rf
    every = np.ones(len(measured), bool)
    trends = []
    for tc, tf in zip(structure_tests(measured, full_c, every),
                      structure_tests(measured, full_f, every)):
        trends.append({k: tc[k] for k in ("instrument", "measure", "series", "condition")} |
                      {"slope_coarse": tc["slope_sigma_per_unit"],
                       "slope_fine": tf["slope_sigma_per_unit"],
                       "p_coarse": tc["p_value"], "p_fine": tf["p_value"]})
    changed = p_change < alpha
    shrank = chi2_f < chi2_c
    names = ", ".join(f"{k} {v}" for k, v in presets.items())
    if changed and shrank:
        verdict = (f"the coarse model: at the finer preset ({names}) the prediction moves "
                   f"towards the data beyond the seed noise (change chi2 {chi2_change:.1f} on "
                   f"{dof} dof, p = {p_change:.2g}) and the misfit the free parameters cannot "
                   f"absorb shrinks from chi2 {chi2_c:.1f} to {chi2_f:.1f}: part of what the "
                   "base model gets wrong is its resolution, not a missing mechanism")
    elif changed:
        verdict = (f"the finer preset ({names}) changes the prediction beyond the seed noise "
                   f"(p = {p_change:.2g}) but not towards the data (chi2 {chi2_c:.1f} -> "
                   f"{chi2_f:.1f}): recalibrate at the finer preset before naming a mechanism")
    else:
        verdict = (f"not the resolution: the finer preset ({names}) changes the prediction "
                   f"by no more than the seed noise (p = {p_change:.2g}; chi2 {chi2_c:.1f} -> "
                   f"{chi2_f:.1f})")
    return {"presets": {k: str(v) for k, v in presets.items()}, "simulated": sim,
            "residuals_coarse": r_coarse, "residuals_fine": r_fine,
            "change_chi2": chi2_change, "change_p_value": p_change,
            "chi2_coarse": chi2_c, "chi2_fine": chi2_f, "trends": trends,
            "coarse_model": bool(changed and shrank), "verdict": verdict}


# ------------------------------------------------------------------------ outputs
def public(result: dict) -> dict:
    """The JSON-able part of a :func:`diagnose` result; a value that is not a finite number
    (a leave-one-out error with too few conditions) becomes null, so that strict JSON
    readers accept it."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (float, np.floating)):
            return float(v) if math.isfinite(v) else None
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.ndarray):
            return clean(v.tolist())
        return v

    return {k: clean(v) for k, v in result.items() if not k.startswith("_")}


def calibration_dataset(measured: Measured, cal: Calibration):
    """xarray Dataset of a calibration: per observation the measured value, sigma,
    simulated mean, seed std and residual; the estimates; the design."""
    import xarray as xr

    ds = xr.Dataset(
        {"measured": ("obs", measured.value), "sigma": ("obs", cal.sigma),
         "simulated": ("obs", cal.sim), "sim_std": ("obs", cal.sim_std),
         "residual_sigma": ("obs", cal.residuals(measured)), "used": ("obs", cal.use),
         "estimate": ("parameter", cal.estimate), "stderr": ("parameter", cal.stderr),
         "correlation": (("parameter", "parameter2"), cal.correlation)},
        coords={"obs": measured.labels(), "parameter": cal.free, "parameter2": cal.free},
        attrs={"chi2": cal.chi2, "dof": cal.dof, "p_value": cal.p_value,
               "parameters_json": json.dumps(cal.params), "source": measured.source})
    if cal.design is not None:
        X, Y = cal.design
        ds["design_inputs"] = (("design", "parameter"), X)
        ds["design_outputs"] = (("design", "obs"), Y)
    return ds


def diagnosis_dataset(measured: Measured, result: dict):
    import xarray as xr

    base, ext = result["_base"], result["_extended"]
    held = np.array([lab in result["heldout"] for lab in measured.labels()])
    cands = result["candidates"]
    ds = xr.Dataset(
        {"measured": ("obs", measured.value), "uncertainty": ("obs", measured.uncertainty),
         "sim_base": ("obs", base.sim), "sim_extended": ("obs", ext.sim),
         "residual_base": ("obs", base.residuals(measured)),
         "residual_extended": ("obs", ext.residuals(measured)), "heldout": ("obs", held),
         **{k: ("candidate", np.array([c[k] for c in cands], float))
            for k in ("value", "stderr", "explained_share", "delta_chi2", "delta_aic",
                      "delta_bic", "loco_error", "rank")}},
        coords={"obs": measured.labels(), "candidate": [c["name"] for c in cands],
                "parameter": ("candidate", [c["parameter"] for c in cands])},
        attrs={k: (v if v is not None else "none") for k, v in result.items()
               if isinstance(v, (int, float, str)) or v is None})
    return ds


def model_toml(result: dict) -> str:
    """The saved model configuration: base parameters and the chosen extension."""
    import tomli_w

    cal = result["extended"] or result["base"]
    doc = {"parameters": {k: float(v) for k, v in cal["parameters"].items()},
           "uncertainty": {k: float(v) for k, v in cal["stderr"].items() if np.isfinite(v)}}
    if result["chosen"]:
        best = next(c for c in result["candidates"] if c["name"] == result["chosen"])
        doc["extension"] = {"name": best["name"], "parameter": best["parameter"],
                            "value": float(cal["parameters"][best["parameter"]])}
    return (f"# demwarp model configuration written by `demwarp diagnose`\n"
            f"# verdict: {' '.join(str(result['verdict']).split())}\n\n" + tomli_w.dumps(doc))


def residual_figure(measured: Measured, result: dict, path) -> Path:
    """Residuals in sigma per observation, base and extended, held-out ones marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = measured.labels()
    rb = np.array([r["residual_sigma"] for r in result["residuals_base"]])
    re_ = np.array([r["residual_sigma"] for r in result["residuals_extended"]])
    held = np.array([lab in result["heldout"] for lab in labels])
    y = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(7.5, 0.32 * len(labels) + 1.6))
    ax.barh(y + 0.2, rb, 0.4, label=f"base (chi2/dof {result['chi2_per_dof_base']:.2f})",
            color="tab:red")
    ax.barh(y - 0.2, re_, 0.4, color="tab:blue",
            label=f"extended: {result['chosen'] or 'none'} "
                  f"(chi2/dof {result['chi2_per_dof_extended']:.2f})")
    for i in np.flatnonzero(held):
        ax.axhspan(i - 0.5, i + 0.5, color="0.9", zorder=0)
    ax.axvline(0, color="k", lw=0.8)
    for v in (-2, 2):
        ax.axvline(v, color="0.5", lw=0.6, ls="--")
    ax.set_yticks(y, [lab + ("  (held out)" if h else "") for lab, h in zip(labels, held)],
                  fontsize=7)
    ax.set_xlabel("residual (measured - simulated) / sigma")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _minutes(seconds: float) -> str:
    m = seconds / 60.0
    return f"{m:.1f} min" if m < 10 else f"{m:.0f} min"


def _md_table(header, rows) -> list[str]:
    """Markdown table lines."""
    return (["| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(map(str, r)) + " |" for r in rows])


def write_report(measured: Measured, result: dict, out) -> list[Path]:
    """diagnosis.json, diagnosis.nc, calibration.nc, model.toml, residuals.png and
    report.md in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pub = public(result)
    paths = [out / "diagnosis.json", out / "model.toml"]
    paths[0].write_text(json.dumps(pub, indent=1, default=float))
    paths[1].write_text(model_toml(result))
    paths.append(out / "diagnosis.nc")
    diagnosis_dataset(measured, result).to_netcdf(paths[-1])
    paths.append(out / "calibration.nc")
    calibration_dataset(measured, result["_base"]).to_netcdf(paths[-1])
    paths.append(residual_figure(measured, result, out / "residuals.png"))
    lines = [f"# Discrepancy report: {measured.source}", "",
             f"**Verdict:** {result['verdict']}.", "",
             f"Base model: chi2/dof {result['chi2_per_dof_base']:.2f} "
             f"(p = {result['p_value_base']:.2g}) on {result['n_calibration']} observations; "
             f"free parameters {', '.join(result['free'])}.", ""]
    b = result["base"]
    lines += _md_table(["parameter", "estimate", "stderr", "determined"],
                       [(k, f"{b['estimate'][k]:.4g}", f"{b['stderr'][k]:.2g}",
                         b["determined"][k]) for k in b["free"]])
    for t in b["tradeoffs"]:
        lines.append(f"\n- {t['note']}")
    notes = effective_notes(result["effective"], b["parameters"])
    if notes:
        lines += ["", "## Effective parameters", ""] + [f"- {n}." for n in notes]
    lines += ["", "## Residual structure along the conditions (base model)", ""]
    lines += _md_table(["instrument", "measure", "series", "n", "slope (sigma/unit)", "p",
                        "trend"],
                       [(s["instrument"], s["measure"], s["series"], s["n"],
                         f"{s['slope_sigma_per_unit']:+.3g}", f"{s['p_value']:.2g}",
                         "yes" if s["trend"] else "no") for s in result["structure_base"]])
    if result.get("series_overlap"):
        lines += ["", f"**Series where they overlap (model-free):** "
                      f"{result['series_overlap']['verdict']}."]
    if result["series"]:
        lines += ["", f"**Series (on the base model):** {result['series']['verdict']}."]
    lines += ["", "## Candidate extensions", ""]
    lines += _md_table(["rank", "candidate", "parameter", "fitted", "Delta BIC", "LOCO error",
                        "strong evidence beyond", "evidence"],
                       [(c["rank"], c["name"], c["parameter"],
                         f"{c['value']:.4g} +- {c['stderr']:.2g}", f"{c['delta_bic']:+.1f}",
                         f"{c['loco_error']:.2f}" if np.isfinite(c["loco_error"]) else "n/a",
                         "out of range" if c.get("detectable_beyond") is None
                         else f"{c['detectable_beyond']:.3g} (null {c['null']:g})",
                         c["evidence"])
                        for c in result["candidates"]])
    lines += ["", "*Strong evidence beyond*: how far from its null value, on its probe's "
              "side, each mechanism would have to be for these data to give Delta BIC < "
              f"{STRONG_DELTA_BIC:g} (linear in the probe's response, the free parameters "
              "refitted, without noise); a smaller amount is absorbed or lost in the noise."]
    for u in result.get("untested", []):
        lines.append(f"\n- Not tested: {u['name']} ({u['parameter']}): {u['reason']}.")
    for r in result["rejected"]:
        lines.append(f"\n- Not the cause: {r['name']} ({r['parameter']} = {r['value']:.4g} "
                     f"recalibrated) predicts the held-out observations worse, "
                     f"{r['heldout_error_base']:.2f} -> {r['heldout_error']:.2f} sigma.")
    lines += ["", "## Gain", "",
              "| | base | extended |", "|---|---|---|",
              f"| chi2/dof (calibration) | {result['chi2_per_dof_base']:.2f} | "
              f"{result['chi2_per_dof_extended']:.2f} |",
              f"| RMS residual, held out ({', '.join(result['heldout']) or 'none'}) [sigma] | "
              f"{result['heldout_error_base']:.2f} | {result['heldout_error_extended']:.2f} |"]
    for k, v in result["calibration_error_per_measure_base"].items():
        lines.append(f"| RMS error {k} (calibration) | {v:.3g} | "
                     f"{result['calibration_error_per_measure_extended'][k]:.3g} |")
    chk = result.get("resolution")
    if chk:
        lines += ["", "## Resolution", "", f"**{chk['verdict'][0].upper()}{chk['verdict'][1:]}.**",
                  "", "Residual trend along each condition the free parameters cannot "
                  "absorb, at the calibration's preset and the finer one:", ""]
        lines += _md_table(["instrument", "measure", "series", "slope coarse (sigma/unit)",
                            "p", "slope finer", "p"],
                           [(t["instrument"], t["measure"], t["series"],
                             f"{t['slope_coarse']:+.3g}", f"{t['p_coarse']:.2g}",
                             f"{t['slope_fine']:+.3g}", f"{t['p_fine']:.2g}")
                            for t in chk["trends"]])
    sug = result.get("suggestions")
    if sug:
        names = [m["name"] for m in sug["models"]]
        lines += ["", "## What to measure next", "", f"**{sug['verdict'][0].upper()}"
                  f"{sug['verdict'][1:]}.**", "",
                  f"Models told apart: {', '.join(names)}. Evidence between each pair "
                  "(|Delta BIC|) on the data as they are, and as expected with each "
                  "measurement added; * marks a pair separated with strong evidence "
                  f"(> {-STRONG_DELTA_BIC:g}).", ""]
        pair_names = [f"{p['a']} / {p['b']}" for p in sug["current"]]
        fmt = lambda p: f"{p['expected_evidence']:.1f}{' *' if p['separated'] else ''}"  # noqa: E731
        table = [("(data as they are)", *map(fmt, sug["current"]), "", "")]
        for o in sug["options"]:
            if not o["measurable"]:
                table.append((o["label"], *(["not measurable"] * len(pair_names)), "", ""))
                continue
            table.append((o["label"], *map(fmt, o["pairs"]),
                          f"{o['simulations']} worlds, about {_minutes(o['simulation_s'])}"
                          if np.isfinite(o["simulation_s"]) else f"{o['simulations']} worlds",
                          f"{o['bench_minutes']:.0f} min"))
        lines += _md_table(["measurement", *pair_names, "simulation cost", "bench time"],
                           table)
    lines += ["", "![residuals](residuals.png)", "",
              f"{result['n_simulated_worlds']} simulated (set, seed) pairs, "
              f"{result['wall_s']:.0f} s."]
    paths.append(out / "report.md")
    paths[-1].write_text("\n".join(lines) + "\n")
    return paths


# ------------------------------------------------------------------------ synthetic data
HEAP_MEASURES = ("angle_of_repose_deg", "heap_height_mm", "heap_mass_g")
NOISE = {"angle_of_repose_deg": 0.5, "angle_of_repose_flank_deg": 0.5,
         "angle_of_repose_line_deg": 0.5, "heap_height_mm": 0.3, "pile_height_mm": 0.3,
         "collision_height_mm": 0.3, "heap_mass_g": 0.05, "tube_retained_mass_g": 0.05,
         "discharge_mass_g": 0.05, "mass_flow_g_s": 0.05, "discharge_time_s": 0.05,
         "bulk_density_kg_m3": 4.0, "dynamic_angle_deg": 0.5, "bed_angle_deg": 0.5,
         "cohesive_index": 0.5, "wall_coverage": 0.01}
"""Stated size (one standard deviation) of the noise added to each measure, one entry for
every measure of every twin (tests/test_discrepancy.py checks that)."""


def instrument_template(instrument: str, condition_values, measures=None) -> Measured:
    """Observations of ``instrument`` (every measure of :data:`MEASURES`, or ``measures``)
    at each of ``condition_values`` of its condition; values still zero."""
    table = MEASURES[instrument]
    names = list(measures or table)
    rows = [(m, float(v)) for v in condition_values for m in names]
    n = len(rows)
    return Measured(
        instrument=np.array([instrument] * n), measure=np.array([m for m, _ in rows]),
        condition=np.array([table[m][1] for m, _ in rows]),
        condition_value=np.array([v for _, v in rows]), value=np.zeros(n),
        uncertainty=np.ones(n), units=np.array([table[m][0] for m, _ in rows]),
        series=np.array([""] * n), source="synthetic")


def heap_template(speeds=(40.0, 80.0)) -> Measured:
    """Heap observations at each lift speed [mm/s] (angle, height, mass on the support)
    and the fill's bulk density once (at the first speed); values still zero."""
    return (instrument_template("heap", speeds, HEAP_MEASURES)
            + instrument_template("heap", speeds[:1], ["bulk_density_kg_m3"]))


def synthetic_measured(truth: dict, *, preset="micro", seeds=(100, 101, 102), noise_seed=0,
                       template=None, cache=None, device=None) -> Measured:
    """The twin at ``truth`` (base parameters and any hidden extension), the mean of
    ``seeds`` plus Gaussian noise of :data:`NOISE`; the stated uncertainty combines the
    noise and the truth's own seed-to-seed spread of the mean (pooled per measure)."""
    m = template or heap_template()
    fwd = TwinForward(m, preset, fixed=truth, cache=cache, device=device)
    Y = fwd([{}], list(seeds))[0]
    n_ok = np.isfinite(Y).sum(axis=0)
    if np.any(n_ok < 2):
        bad = [lab for lab, k in zip(m.labels(), n_ok) if k < 2]
        raise ValueError(f"the truth {truth} gives fewer than 2 measurable seeds of "
                         f"{len(seeds)} for: {'; '.join(bad)}")
    rng = np.random.default_rng(noise_seed)
    noise = np.array([NOISE[k] for k in m.measure])
    var = np.nanvar(Y, axis=0, ddof=1)
    spread = np.zeros(len(m))
    for meas in set(m.measure.tolist()):
        g = m.measure == meas
        spread[g] = np.sqrt(np.mean(var[g]))
    out = m.select(np.ones(len(m), bool))
    out.value = np.nanmean(Y, axis=0) + rng.normal(0.0, noise)
    out.uncertainty = np.sqrt(noise**2 + spread**2 / n_ok)
    out.source = (f"synthetic: {' + '.join(sorted(fwd.twins))} twin ({preset}) at {truth}, "
                  f"seeds {list(seeds)}")
    return out

