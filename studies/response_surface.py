"""Response-surface calibration as the EDEM studies do it (Design-Expert conventions).

The workflow of Xie et al. 2021 and Adilet et al. 2021 (``../shared/seeds``): screen many
factors with a Plackett-Burman design, run single-factor tests, walk a steepest-ascent
path towards the lab value, run a central composite or Box-Behnken design around the best
step, fit a quadratic model with ANOVA and lack of fit, reduce it, and optimise it to the
measured values.

Designs (coded levels from ``pyDOE3``, factors in actual units; every design is a
:class:`Design` holding both, the coding and the randomised run order with its seed):
:func:`plackett_burman`, :func:`two_level_factorial` (full or fractional),
:func:`central_composite` (rotatable, face-centred, inscribed), :func:`box_behnken`,
:func:`single_factor`, :func:`steepest_ascent`.

Analysis: :func:`fit_response` (ordinary least squares by ``statsmodels``; every term's
partial sum of squares, F and p, the model, residual, lack of fit, pure error from
replicated runs and the corrected total; R^2, adjusted and predicted R^2 (PRESS), adequate
precision, CV %, as Design-Expert reports them), :func:`reduce_model` (hierarchical
backward elimination), :func:`screening_effects` (Plackett-Burman main effects), and
:func:`optimise` (several distinct minima of the weighted squared relative distance to
target values, inside the coded design range).

Conventions, as Design-Expert's: terms are named ``A``, ``A:B`` and ``A^2`` with the
factors' own names; the sums of squares of the terms are partial (type III: each term
against the model without it), which for the seeds' orthogonal designs equal the
sequential ones; adequate precision is (max y_hat - min y_hat) / sqrt(p MSE / n), p the
number of model coefficients; CV is the residual standard deviation over the mean.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

MODELS = ("linear", "2fi", "quadratic")


# --------------------------------------------------------------------------------------
# Designs
# --------------------------------------------------------------------------------------
@dataclass
class Design:
    """A design: ``coded`` levels (runs x factors, -1/+1 at the factors' low/high),
    the factors' ``low`` and ``high`` actual values, ``kind``, the ``run_order`` (a
    permutation of the standard order, randomised with ``seed``; None: not randomised)
    and ``dummies`` (names of blank columns of a screening design)."""

    kind: str
    names: list
    coded: np.ndarray
    low: np.ndarray
    high: np.ndarray
    seed: int | None = None
    run_order: np.ndarray | None = None
    dummies: list = field(default_factory=list)

    @property
    def actual(self) -> np.ndarray:
        """The runs in actual units: centre + coded x half-range."""
        mid, half = (self.low + self.high) / 2.0, (self.high - self.low) / 2.0
        return mid + self.coded * half

    def runs(self) -> list[dict]:
        """The runs in run order, in actual units, as dicts (without dummy columns)."""
        order = np.arange(len(self.coded)) if self.run_order is None else self.run_order
        keep = [i for i, n in enumerate(self.names) if n not in self.dummies]
        act = self.actual
        return [{self.names[j]: float(act[i, j]) for j in keep} for i in order]

    def to_dataset(self):
        """The design as an xarray Dataset (dims ``run`` x ``factor``; coding kept)."""
        import xarray as xr

        order = np.arange(len(self.coded)) if self.run_order is None else self.run_order
        return xr.Dataset(
            {"coded": (("run", "factor"), self.coded, {"long_name": "coded level"}),
             "actual": (("run", "factor"), self.actual, {"long_name": "actual value"}),
             "low": (("factor",), self.low, {"long_name": "actual value coded -1"}),
             "high": (("factor",), self.high, {"long_name": "actual value coded +1"}),
             "run_order": (("run",), np.asarray(order, np.int64),
                           {"long_name": "standard-order index of each run, in run order"})},
            coords={"factor": list(self.names), "run": np.arange(len(self.coded))},
            attrs={"design": self.kind, "seed": -1 if self.seed is None else int(self.seed),
                   "dummies": ", ".join(self.dummies)})


def _factors(factors: Mapping) -> tuple[list, np.ndarray, np.ndarray]:
    if not factors:
        raise ValueError("a design needs at least one factor")
    names, low, high = [], [], []
    for name, bounds in factors.items():
        try:
            lo, hi = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"factor {name!r}: give (low, high), got {bounds!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"factor {name!r}: need finite low < high, got {bounds!r}")
        names.append(str(name))
        low.append(lo)
        high.append(hi)
    return names, np.array(low), np.array(high)


def _with_center(coded: np.ndarray, center: int) -> np.ndarray:
    if center < 0:
        raise ValueError(f"centre points must be >= 0, got {center}")
    return np.vstack([coded, np.zeros((int(center), coded.shape[1]))])


def _design(kind, names, coded, low, high, seed, dummies=()) -> Design:
    order = None if seed is None else np.random.default_rng(seed).permutation(len(coded))
    return Design(kind, names, np.asarray(coded, float), low, high, seed, order, list(dummies))


def plackett_burman(factors: Mapping, *, dummies: int = 0, center: int = 0,
                    seed: int | None = 0) -> Design:
    """Plackett-Burman screening design of the factors and ``dummies`` blank columns
    (named ``dummy1``...; their effects estimate the error), with centre points."""
    from pyDOE3 import pbdesign

    names, low, high = _factors(factors)
    blanks = [f"dummy{i + 1}" for i in range(int(dummies))]
    coded = pbdesign(len(names) + len(blanks))[:, : len(names) + len(blanks)]
    low = np.concatenate([low, -np.ones(len(blanks))])
    high = np.concatenate([high, np.ones(len(blanks))])
    return _design("plackett_burman", names + blanks, _with_center(coded, center), low, high,
                   seed, blanks)


def two_level_factorial(factors: Mapping, *, generators: str | None = None, center: int = 0,
                        seed: int | None = 0) -> Design:
    """Two-level full factorial, or fractional with pyDOE3 ``generators`` (one letter
    or product per factor, e.g. ``"a b c abc"``)."""
    from pyDOE3 import ff2n, fracfact

    names, low, high = _factors(factors)
    if generators is None:
        coded, kind = ff2n(len(names)), "full_factorial_2level"
    else:
        coded, kind = fracfact(generators), "fractional_factorial"
        if coded.shape[1] != len(names):
            raise ValueError(f"generators {generators!r} give {coded.shape[1]} columns for "
                             f"{len(names)} factors")
    return _design(kind, names, _with_center(coded, center), low, high, seed)


CCD_KINDS = {"rotatable": ("r", "ccc"), "face": ("r", "ccf"), "inscribed": ("r", "cci")}


def central_composite(factors: Mapping, *, kind: str = "rotatable", alpha: float | None = None,
                      center: tuple = (4, 4), seed: int | None = 0) -> Design:
    """Central composite design: ``rotatable`` (axial points at +-alpha beyond the
    factorial cube, alpha = (2^k)^(1/4) unless given), ``face`` (alpha 1) or
    ``inscribed`` (the axial points at the factors' low/high, the cube inside);
    ``center`` = (centre points among the factorial runs, among the axial runs)."""
    from pyDOE3 import ccdesign

    names, low, high = _factors(factors)
    if kind not in CCD_KINDS:
        raise ValueError(f"kind must be one of {', '.join(CCD_KINDS)}, got {kind!r}")
    a, face = CCD_KINDS[kind]
    coded = ccdesign(len(names), center=tuple(int(c) for c in center), alpha=a, face=face)
    if alpha is not None:
        if kind == "face":
            raise ValueError("a face-centred design has alpha 1")
        cube_alpha = np.abs(coded).max()
        axial = np.sum(coded != 0, axis=1) == 1
        if kind == "rotatable":
            coded[axial] *= float(alpha) / cube_alpha
        else:  # inscribed: axial at +-1, the cube at +-1/alpha
            coded[~axial] *= 1.0 / float(alpha) / np.abs(coded[~axial]).max(initial=1.0)
    return _design(f"central_composite_{kind}", names, coded, low, high, seed)


def box_behnken(factors: Mapping, *, center: int = 3, seed: int | None = 0) -> Design:
    """Box-Behnken design of 3 to 7 factors with ``center`` centre points."""
    from pyDOE3 import bbdesign

    names, low, high = _factors(factors)
    if not 3 <= len(names) <= 7:
        raise ValueError(f"a Box-Behnken design takes 3 to 7 factors, got {len(names)}")
    return _design("box_behnken", names, bbdesign(len(names), center=int(center)), low, high,
                   seed)


def single_factor(factors: Mapping, levels: int = 5, *, seed: int | None = None) -> Design:
    """One factor at a time over ``levels`` evenly spaced levels from low to high, the
    others at their centre."""
    names, low, high = _factors(factors)
    if int(levels) < 2:
        raise ValueError(f"levels must be >= 2, got {levels}")
    ticks = np.linspace(-1.0, 1.0, int(levels))
    rows = []
    for j in range(len(names)):
        for t in ticks:
            r = np.zeros(len(names))
            r[j] = t
            rows.append(r)
    return _design("single_factor", names, np.array(rows), low, high, seed)


def steepest_ascent(fit: "ResponseFit", step_factor: str, step: float, n_steps: int = 6, *,
                    maximise: bool = True) -> Design:
    """The path of steepest ascent (or descent) of a first-order ``fit`` from the design
    centre: each factor moves by its coefficient's share of ``step`` (coded units of
    ``step_factor`` per step), as Box and Wilson's path; ``n_steps`` steps, the centre
    first."""
    names = fit.names
    if step_factor not in names:
        raise ValueError(f"step factor {step_factor!r} is not one of {', '.join(names)}")
    b = np.array([fit.coefficients.get(n, 0.0) for n in names])
    j = names.index(step_factor)
    if b[j] == 0:
        raise ValueError(f"the coefficient of {step_factor!r} is 0: no path along it")
    direction = (b if maximise else -b) / abs(b[j])
    return path_design(dict(zip(names, zip(fit.low, fit.high))), direction, step, n_steps)


def path_design(factors: Mapping, direction, step: float, n_steps: int = 6) -> Design:
    """The runs k step direction (k = 0 .. n_steps - 1, coded units; the centre first) of
    a steepest-ascent path over ``factors`` (name -> (low, high), the coding)."""
    names, low, high = _factors(factors)
    try:
        d = np.asarray(direction, float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"direction must be {len(names)} numbers, got {direction!r}") from None
    if d.size != len(names) or not np.all(np.isfinite(d)) or not np.any(d):
        raise ValueError(f"direction must be {len(names)} finite numbers, not all 0, "
                         f"got {direction!r}")
    if not (math.isfinite(step) and step > 0 and int(n_steps) >= 2):
        raise ValueError(f"a path needs step > 0 and at least 2 steps, got {step!r}, {n_steps!r}")
    coded = np.array([k * float(step) * d for k in range(int(n_steps))])
    return _design("steepest_ascent", list(names), coded, low, high, None)


# --------------------------------------------------------------------------------------
# Models and ANOVA
# --------------------------------------------------------------------------------------
def model_terms(names: Sequence[str], model: str = "quadratic") -> list[str]:
    """Term names of a model: main effects, then two-factor interactions ``A:B`` (2fi,
    quadratic), then squares ``A^2`` (quadratic)."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    terms = list(names)
    if model in ("2fi", "quadratic"):
        terms += [f"{a}:{b}" for a, b in itertools.combinations(names, 2)]
    if model == "quadratic":
        terms += [f"{a}^2" for a in names]
    return terms


def _column(term: str, coded: np.ndarray, names: list) -> np.ndarray:
    if term.endswith("^2"):
        return coded[:, names.index(term[:-2])] ** 2
    if ":" in term:
        a, b = term.split(":")
        return coded[:, names.index(a)] * coded[:, names.index(b)]
    return coded[:, names.index(term)]


def _matrix(terms, coded, names) -> np.ndarray:
    return np.column_stack([np.ones(len(coded))] + [_column(t, coded, names) for t in terms])


def _factors_of(term: str) -> set:
    return {term[:-2]} if term.endswith("^2") else set(term.split(":"))


@dataclass
class ResponseFit:
    """A fitted response surface and its ANOVA (see the module docstring)."""

    response: str
    names: list
    terms: list
    coefficients: dict          # coded units, "Intercept" first
    actual_coefficients: dict   # actual units
    anova: dict                 # source -> {"ss", "df", "ms", "F", "p"}
    stats: dict                 # r2, adj_r2, pred_r2, adeq_precision, cv_percent, std, mean
    low: np.ndarray
    high: np.ndarray
    coded: np.ndarray
    y: np.ndarray

    def predict(self, coded: np.ndarray) -> np.ndarray:
        coded = np.atleast_2d(np.asarray(coded, float))
        X = _matrix(self.terms, coded, self.names)
        return X @ np.array([self.coefficients["Intercept"]] +
                            [self.coefficients[t] for t in self.terms])

    def to_json(self) -> dict:
        def clean(v):
            return None if v is None or not math.isfinite(v) else float(v)

        terms = {t: {"coefficient": clean(self.coefficients[t]),
                     **{k: clean(self.anova[t][k]) for k in ("ss", "df", "F", "p")}}
                 for t in self.terms}
        return {"model": {k: clean(self.anova["Model"][k]) for k in ("F", "p", "df")},
                "terms": terms, "intercept": clean(self.coefficients["Intercept"]),
                "actual_coefficients": {k: clean(v) for k, v in
                                        self.actual_coefficients.items()},
                "residual": {k: clean(self.anova["Residual"][k]) for k in ("ss", "df")},
                "lack_of_fit": {k: clean(self.anova["Lack of Fit"][k]) for k in ("F", "p", "df")},
                "pure_error": {k: clean(self.anova["Pure Error"][k]) for k in ("ss", "df")},
                **{k: clean(self.stats[k]) for k in ("r2", "adj_r2", "pred_r2",
                                                       "adeq_precision", "cv_percent")}}


def _ols(X, y):
    import statsmodels.api as sm

    return sm.OLS(y, X).fit()


def fit_response(coded, y, names: Sequence[str], *, model: str = "quadratic",
                 terms: Sequence[str] | None = None, low=None, high=None,
                 response: str = "y") -> ResponseFit:
    """Fit ``y`` on the coded factor levels with the ``model``'s terms (or ``terms``)
    and build the Design-Expert ANOVA. ``low``/``high``: the actual values coded -1/+1
    (default -1/+1), for the coefficients in actual units."""
    coded = np.asarray(coded, float)
    y = np.asarray(y, float)
    names = [str(n) for n in names]
    if coded.ndim != 2 or coded.shape[1] != len(names):
        raise ValueError(f"coded must be runs x {len(names)} factors, got shape {coded.shape}")
    if y.shape != (coded.shape[0],):
        raise ValueError(f"{coded.shape[0]} runs but {y.size} responses")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"response {response!r} has missing or infinite values")
    terms = model_terms(names, model) if terms is None else list(terms)
    X = _matrix(terms, coded, names)
    n, p = X.shape
    if n <= p:
        raise ValueError(f"{n} runs cannot fit {p} coefficients ({model} model of "
                         f"{len(names)} factors): add runs or use a smaller model")
    full = _ols(X, y)
    sse, df_res = float(full.ssr), n - p
    mse = sse / df_res
    sst = float(((y - y.mean()) ** 2).sum())
    anova = {}
    for k, t in enumerate(terms):
        reduced = _ols(np.delete(X, k + 1, axis=1), y)
        ss = float(reduced.ssr) - sse
        F = ss / mse if mse > 0 else math.inf
        anova[t] = {"ss": ss, "df": 1, "ms": ss, "F": F,
                    "p": float(stats.f.sf(F, 1, df_res)) if mse > 0 else 0.0}
    ss_model = sst - sse
    F_model = (ss_model / (p - 1)) / mse if mse > 0 else math.inf
    anova["Model"] = {"ss": ss_model, "df": p - 1, "ms": ss_model / (p - 1), "F": F_model,
                      "p": float(stats.f.sf(F_model, p - 1, df_res)) if mse > 0 else 0.0}
    anova["Residual"] = {"ss": sse, "df": df_res, "ms": mse, "F": math.nan, "p": math.nan}
    # pure error from replicated runs (identical coded rows), lack of fit the rest
    groups = {}
    for i, row in enumerate(np.round(coded, 9)):
        groups.setdefault(tuple(row), []).append(i)
    ss_pe = float(sum(((y[g] - y[g].mean()) ** 2).sum() for g in groups.values()))
    df_pe = sum(len(g) - 1 for g in groups.values())
    ss_lof, df_lof = sse - ss_pe, df_res - df_pe
    if df_pe > 0 and df_lof > 0 and ss_pe > 0:
        F_lof = (ss_lof / df_lof) / (ss_pe / df_pe)
        p_lof = float(stats.f.sf(F_lof, df_lof, df_pe))
    else:
        F_lof = p_lof = math.nan
    anova["Lack of Fit"] = {"ss": ss_lof, "df": df_lof,
                            "ms": ss_lof / df_lof if df_lof else math.nan, "F": F_lof, "p": p_lof}
    anova["Pure Error"] = {"ss": ss_pe, "df": df_pe, "ms": ss_pe / df_pe if df_pe else math.nan,
                           "F": math.nan, "p": math.nan}
    anova["Cor Total"] = {"ss": sst, "df": n - 1, "ms": math.nan, "F": math.nan, "p": math.nan}
    yhat = full.fittedvalues
    h = full.get_influence().hat_matrix_diag
    press = float((((y - yhat) / (1.0 - h)) ** 2).sum()) if np.all(h < 1) else math.inf
    st = {"r2": 1 - sse / sst, "adj_r2": 1 - mse / (sst / (n - 1)),
          "pred_r2": 1 - press / sst,
          "adeq_precision": float((yhat.max() - yhat.min()) / math.sqrt(p * mse / n))
          if mse > 0 else math.inf,
          "cv_percent": 100.0 * math.sqrt(mse) / float(y.mean()), "std": math.sqrt(mse),
          "mean": float(y.mean()), "press": press, "n": n}
    low = -np.ones(len(names)) if low is None else np.asarray(low, float)
    high = np.ones(len(names)) if high is None else np.asarray(high, float)
    coefficients = dict(zip(["Intercept"] + terms, map(float, full.params)))
    return ResponseFit(response, names, terms, coefficients,
                       actual_coefficients(coefficients, names, low, high), anova, st, low,
                       high, coded, y)


def actual_coefficients(coded_coefficients: Mapping, names, low, high) -> dict:
    """The polynomial in actual units: with x = (X - mid) / half, expand every coded
    term and collect the coefficients of 1, X_a, X_a X_b and X_a^2."""
    mid = {n: (lo + hi) / 2 for n, lo, hi in zip(names, low, high)}
    half = {n: (hi - lo) / 2 for n, lo, hi in zip(names, low, high)}
    out = {"Intercept": 0.0}

    def add(key, value):
        out[key] = out.get(key, 0.0) + value

    for term, c in coded_coefficients.items():
        if term == "Intercept":
            add("Intercept", c)
        elif term.endswith("^2"):
            a = term[:-2]
            s, m = 1 / half[a], -mid[a] / half[a]       # x = s X + m
            add(f"{a}^2", c * s * s)
            add(a, 2 * c * s * m)
            add("Intercept", c * m * m)
        elif ":" in term:
            a, b = term.split(":")
            sa, ma, sb, mb = 1 / half[a], -mid[a] / half[a], 1 / half[b], -mid[b] / half[b]
            add(term, c * sa * sb)
            add(a, c * sa * mb)
            add(b, c * sb * ma)
            add("Intercept", c * ma * mb)
        else:
            add(term, c / half[term])
            add("Intercept", -c * mid[term] / half[term])
    return out


def reduce_model(fit: ResponseFit, alpha: float = 0.05) -> ResponseFit:
    """Backward elimination, keeping the model hierarchical: while some term has p >
    alpha, drop the one with the largest p among those no remaining higher-order term
    contains (a main effect stays while its interaction or square does), and refit."""
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    current = fit
    while True:
        removable = []
        for t in current.terms:
            main = ":" not in t and not t.endswith("^2")
            needed = main and any(u != t and t in _factors_of(u) for u in current.terms)
            if not needed and current.anova[t]["p"] > alpha:
                removable.append(t)
        if not removable or len(current.terms) == 1:
            return current
        worst = max(removable, key=lambda t: current.anova[t]["p"])
        current = fit_response(current.coded, current.y, current.names,
                               terms=[t for t in current.terms if t != worst], low=current.low,
                               high=current.high, response=current.response)


def screening_effects(design: Design, y, *, centre: str = "curvature") -> dict:
    """Main effects of a two-level screening design (mean response at +1 minus at -1,
    factorial runs only), with each factor's sum of squares, F and p against the error
    of the main-effects model: the dummy columns, and replicated centre points.

    ``centre="curvature"`` (Design-Expert's convention) gives the centre points a
    curvature term of their own, so that a single centre point does not enter the error;
    ``"error"`` pools them into it.  The result has an entry ``Curvature`` where the
    design has centre points and ``centre`` is "curvature"."""
    if centre not in ("curvature", "error"):
        raise ValueError(f"centre must be 'curvature' or 'error', got {centre!r}")
    y = np.asarray(y, float)
    real = [n for n in design.names if n not in design.dummies]
    coded = design.coded[:, [design.names.index(n) for n in real]]
    is_centre = np.all(design.coded == 0, axis=1)
    names = list(real)
    if centre == "curvature" and is_centre.any():
        coded = np.column_stack([coded, is_centre.astype(float)])
        names.append("Curvature")
    fit = fit_response(coded, y, names, model="linear", response="screening")
    corner = ~is_centre
    out = {}
    for j, n in enumerate(names):
        a = fit.anova[n]
        row = {"ss": a["ss"], "F": a["F"], "p": a["p"]}
        if n != "Curvature":
            col = coded[:, j]
            row["effect"] = float(y[corner & (col > 0)].mean() - y[corner & (col < 0)].mean())
        out[n] = row
    return out


# --------------------------------------------------------------------------------------
# Optimisation
# --------------------------------------------------------------------------------------
def optimise(fits: Mapping[str, ResponseFit], targets: Mapping[str, float],
             weights: Mapping[str, float] | None = None, *, n_solutions: int = 5,
             n_starts: int = 64, seed: int = 0, distinct: float = 0.1) -> list[dict]:
    """Factor settings whose predicted responses come nearest the ``targets``: minima of
    sum w (y_hat / target - 1)^2 inside the coded range [-1, 1] (the design's cube),
    from ``n_starts`` seeded starts; up to ``n_solutions`` solutions at least
    ``distinct`` (coded) apart, best first, in actual and coded units with each
    response's prediction and relative error."""
    if not targets:
        raise ValueError("give at least one target MEASURE=VALUE")
    for name, t in targets.items():
        if name not in fits:
            raise ValueError(f"no fitted response {name!r}; fitted: {', '.join(fits)}")
        if not (math.isfinite(t) and t != 0):
            raise ValueError(f"target {name}={t!r} must be finite and non-zero")
    weights = dict(weights or {})
    first = next(iter(fits.values()))
    k = len(first.names)

    def loss(x):
        return sum(weights.get(n, 1.0) * (float(fits[n].predict(x)[0]) / t - 1.0) ** 2
                   for n, t in targets.items())

    rng = np.random.default_rng(seed)
    starts = np.vstack([np.zeros(k), rng.uniform(-1, 1, size=(int(n_starts), k))])
    found = []
    for x0 in starts:
        r = optimize.minimize(loss, x0, method="L-BFGS-B", bounds=[(-1, 1)] * k)
        found.append((float(r.fun), np.clip(r.x, -1, 1)))
    found.sort(key=lambda f: f[0])
    out = []
    for value, x in found:
        if any(np.max(np.abs(x - s["coded"])) < distinct for s in out):
            continue
        pred = {n: float(fits[n].predict(x)[0]) for n in targets}
        out.append({"loss": value, "coded": x,
                    "actual": {n: float((lo + hi) / 2 + xi * (hi - lo) / 2)
                               for n, xi, lo, hi in zip(first.names, x, first.low, first.high)},
                    "predicted": pred,
                    "relative_error_percent": {n: 100 * abs(pred[n] - t) / abs(t)
                                               for n, t in targets.items()}})
        if len(out) == n_solutions:
            break
    return out


# --------------------------------------------------------------------------------------
# Run tables and reports
# --------------------------------------------------------------------------------------
def read_run_table(path, factors: Mapping | None = None, responses: Sequence[str] | None = None):
    """A CSV run table (a header, one column per factor and per response) as (coded
    runs, factor names, low, high, {response: values}).  ``factors``: name -> (actual
    value coded -1, coded +1); without it every column that is not a response is a
    factor already in coded units.  Without ``responses``, every other column of numbers
    is one; a column of text (a run's status, say) is a response only when named."""
    import csv
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"run table {p} not found")
    with open(p, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    if len(rows) < 2:
        raise ValueError(f"{p}: need a header and at least one run")
    header = [h.strip() for h in rows[0]]
    text = {h: [r[j] if j < len(r) else "" for r in rows[1:]] for j, h in enumerate(header)}

    def numbers(name):
        bad = next((v for v in text[name] if not _is_float(v)), None)
        if bad is not None:
            raise ValueError(f"{p}: column {name!r} has a non-number {bad or '(missing)'!r}")
        return np.array([float(v) for v in text[name]])

    factors = dict(factors or {})
    for name in list(factors) + list(responses or []):
        if name not in text:
            raise ValueError(f"{p}: no column {name!r}; the columns are {', '.join(header)}")
    if responses:
        resp = list(responses)
    elif factors:
        resp = [h for h in header if h not in factors and all(map(_is_float, text[h]))]
    else:
        raise ValueError("give the factors (--factor NAME=LOW,HIGH) or the responses "
                         "(--response NAME)")
    names = list(factors) if factors else [h for h in header if h not in resp]
    if not names or not resp:
        raise ValueError(f"{p}: need at least one factor and one response column")
    data = {h: numbers(h) for h in names + resp}
    if factors:
        _, low, high = _factors(factors)
        coded = np.column_stack([(data[n] - (lo + hi) / 2) / ((hi - lo) / 2)
                                 for n, lo, hi in zip(names, low, high)])
    else:
        low, high = -np.ones(len(names)), np.ones(len(names))
        coded = np.column_stack([data[n] for n in names])
    return coded, names, low, high, {r: data[r] for r in resp}


def _is_float(text) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def anova_table_markdown(fit: ResponseFit) -> str:
    """The ANOVA table and fit statistics of ``fit`` as markdown."""
    def num(v, fmt="{:.4g}"):
        return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    lines = [f"### {fit.response}", "", "| source | SS | df | MS | F | p |",
             "|---|---|---|---|---|---|"]
    for src in ["Model", *fit.terms, "Residual", "Lack of Fit", "Pure Error", "Cor Total"]:
        a = fit.anova[src]
        lines.append(f"| {src} | {num(a['ss'])} | {a['df']} | {num(a['ms'])} | {num(a['F'])} | "
                     f"{num(a['p'], '{:.3g}')} |")
    s = fit.stats
    lines += ["", f"R^2 {s['r2']:.4f}, adjusted R^2 {s['adj_r2']:.4f}, predicted R^2 "
              f"{s['pred_r2']:.4f}, adequate precision {s['adeq_precision']:.2f}, CV "
              f"{s['cv_percent']:.2f} %, std {s['std']:.4g}, mean {s['mean']:.4g}", "",
              "Coded: " + " ".join(f"{v:+.4g} {'' if t == 'Intercept' else t}".strip()
                                   for t, v in fit.coefficients.items()),
              "", "Actual: " + " ".join(f"{v:+.4g} {'' if t == 'Intercept' else t}".strip()
                                         for t, v in fit.actual_coefficients.items()), ""]
    return "\n".join(lines)


def write_anova(fits: Sequence[ResponseFit], out_dir) -> list:
    """``anova.nc`` (dims response x source), ``report.md`` and ``figures/`` (predicted
    against actual, normal plot of the residuals, effect and interaction plots, contour
    and 3-D surface: :func:`response_figures`) in ``out_dir``; returns the paths."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import xarray as xr

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    sources = sorted({s for f in fits for s in f.anova}, key=lambda s: (s in (
        "Residual", "Lack of Fit", "Pure Error", "Cor Total"), s))
    arr = {k: np.full((len(fits), len(sources)), np.nan) for k in ("ss", "df", "ms", "F", "p")}
    for i, f in enumerate(fits):
        for j, src in enumerate(sources):
            if src in f.anova:
                for k in arr:
                    arr[k][i, j] = f.anova[src][k]
    ds = xr.Dataset({k: (("response", "source"), v) for k, v in arr.items()},
                    coords={"response": [f.response for f in fits], "source": sources})
    for key in ("r2", "adj_r2", "pred_r2", "adeq_precision", "cv_percent", "std", "mean"):
        ds[key] = (("response",), np.array([f.stats[key] for f in fits]))
    ds.attrs["conventions"] = "Design-Expert: partial (type III) SS of terms"
    paths = [out / "anova.nc"]
    ds.to_netcdf(paths[0])
    text = ["# Response-surface ANOVA", ""] + [anova_table_markdown(f) for f in fits]
    for f in fits:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 4))
        pred = f.predict(f.coded)
        a1.scatter(f.y, pred)
        lim = [min(f.y.min(), pred.min()), max(f.y.max(), pred.max())]
        a1.plot(lim, lim, "k--", lw=1)
        a1.set_xlabel(f"actual {f.response}")
        a1.set_ylabel(f"predicted {f.response}")
        resid = f.y - pred
        osm, osr = stats.probplot(resid, dist="norm", fit=False)
        a2.scatter(osr, osm)
        a2.set_xlabel("residual")
        a2.set_ylabel("normal quantile")
        fig.tight_layout()
        fp = out / "figures" / f"{f.response}_diagnostics.png"
        fig.savefig(fp, dpi=100)
        plt.close(fig)
        paths.append(fp)
        text.append(f"![{f.response}](figures/{fp.name})\n")
        for fp in response_figures(f, out / "figures"):
            paths.append(fp)
            text.append(f"![{fp.stem}](figures/{fp.name})\n")
    (out / "report.md").write_text("\n".join(text))
    paths.append(out / "report.md")
    return paths


def run_table_from_study(run_dir, responses: Sequence[str] | None = None):
    """The run table of a study folder with a response-surface design: (names, low,
    high, {response: (coded runs, values)}) from ``study.toml`` and ``results.nc``.
    Samples whose status is not "ok" or whose value is missing are left out of that
    response; a measure along a condition gives one response per condition value,
    named ``measure@condition=value``."""
    from pathlib import Path

    import xarray as xr

    from .designs import RESPONSE_SURFACE_KINDS, StudySpec

    run = Path(run_dir)
    if not (run / "results.nc").exists() or not (run / "study.toml").exists():
        raise ValueError(f"{run} has no results.nc and study.toml: run the study first "
                         f"(demwarp study run)")
    spec = StudySpec.from_toml(run / "study.toml")
    if spec.design not in RESPONSE_SURFACE_KINDS:
        raise ValueError(f"{run} holds a {spec.design!r} design; an ANOVA needs one of "
                         f"{', '.join(RESPONSE_SURFACE_KINDS)}")
    factors = [p for p in spec.parameters if not p.is_fixed]     # held ones are no factor
    names = [p.name for p in factors]
    low = np.array([p.bounds[0] for p in factors])
    high = np.array([p.bounds[1] for p in factors])
    with xr.open_dataset(run / "results.nc") as ds:
        ds = ds.load()
    ok = ds["status"].values.astype(str) == "ok"
    actual = np.column_stack([ds[n].values for n in names])
    coded = (actual - (low + high) / 2) / ((high - low) / 2)
    table = {}
    for var in ds.data_vars:
        da = ds[var]
        if var in ("status", "message", "n_particles") or "sample" not in da.dims:
            continue
        if not np.issubdtype(da.dtype, np.number):
            continue
        extra = [d for d in da.dims if d != "sample"]
        if len(extra) > 1:
            continue
        if not extra:
            columns = {var: da.values}
        else:
            dim = extra[0]
            columns = {f"{var}@{dim}={float(c):g}": da.sel({dim: c}).values
                       for c in ds[dim].values} if dim in ds.coords else {}
        for name, y in columns.items():
            y = np.asarray(y, float)
            use = ok & np.isfinite(y)
            if use.sum() > 0 and np.ptp(y[use]) > 0:
                table[name] = (coded[use], y[use])
    if responses:
        missing = [r for r in responses if r not in table]
        if missing:
            raise ValueError(f"no response {missing[0]!r} in {run}; responses: "
                             f"{', '.join(table)}")
        table = {r: table[r] for r in responses}
    if not table:
        raise ValueError(f"{run}: no response with usable values")
    return spec, names, low, high, table


# --------------------------------------------------------------------------------------
# Screening and figures
# --------------------------------------------------------------------------------------
def screening_from_study(run_dir, responses: Sequence[str] | None = None) -> dict:
    """Main effects (:func:`screening_effects`) of every scalar response of a study
    folder whose design is a Plackett-Burman or two-level factorial screen: the design's
    runs (dummy columns included, each run once per seed) against the samples that
    finished.  Returns {response: effects}."""
    from pathlib import Path

    import xarray as xr

    from .designs import StudySpec

    run = Path(run_dir)
    spec = StudySpec.from_toml(run / "study.toml")
    if spec.design not in ("plackett_burman", "two_level_factorial"):
        raise ValueError(f"{run} holds a {spec.design!r} design, not a two-level screen")
    design = spec.response_surface_design()
    per_row = len(spec.seeds)
    with xr.open_dataset(run / "results.nc") as ds:
        ds = ds.load()
    ok = ds["status"].values.astype(str) == "ok"
    rows = np.arange(ds.sizes["sample"]) // per_row
    out = {}
    for var in ds.data_vars:
        if var in ("status", "message", "n_particles") or ds[var].dims != ("sample",):
            continue
        if responses and var not in responses:
            continue
        y = np.asarray(ds[var].values, float)
        use = ok & np.isfinite(y)
        if use.sum() <= len(design.names) or np.ptp(y[use]) == 0:
            continue
        sub = Design(design.kind, design.names, design.coded[rows[use]], design.low,
                     design.high, dummies=list(design.dummies))
        out[var] = screening_effects(sub, y[use])
    if responses:
        missing = [r for r in responses if r not in out]
        if missing:
            raise ValueError(f"no usable response {missing[0]!r} in {run}")
    if not out:
        raise ValueError(f"{run}: no response with usable values")
    return out


def screening_markdown(response: str, effects: Mapping) -> str:
    """The main-effects table of a screen, largest effect first (Pareto order)."""
    rows = sorted(((n, e) for n, e in effects.items() if "effect" in e),
                  key=lambda item: -abs(item[1]["effect"]))
    lines = [f"### {response}: main effects (Pareto order)", "",
             "| factor | effect | SS | F | p | significant (p < 0.05) |", "|---|---|---|---|---|---|"]
    for n, e in rows:
        lines.append(f"| {n} | {e['effect']:+.4g} | {e['ss']:.4g} | {e['F']:.3g} | "
                     f"{e['p']:.3g} | {'yes' if e['p'] < 0.05 else ''} |")
    if "Curvature" in effects:
        c = effects["Curvature"]
        lines.append(f"| (curvature) | | {c['ss']:.4g} | {c['F']:.3g} | {c['p']:.3g} | |")
    return "\n".join(lines) + "\n"


def pareto_figure(response: str, effects: Mapping, path):
    """Pareto chart of a screen: |effect| of each factor, largest first, the significant
    ones (p < 0.05) dark."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(((n, e) for n, e in effects.items() if "effect" in e),
                  key=lambda item: abs(item[1]["effect"]))
    fig, ax = plt.subplots(figsize=(6, 0.35 * len(rows) + 1.2))
    ax.barh([n for n, _ in rows], [abs(e["effect"]) for _, e in rows],
            color=["tab:blue" if e["p"] < 0.05 else "lightgrey" for _, e in rows])
    for k, (_, e) in enumerate(rows):
        ax.text(abs(e["effect"]), k, f"  p {e['p']:.2g}", va="center", fontsize=7)
    ax.set_xlabel(f"|main effect| on {response}")
    ax.set_title("Pareto chart (dark: p < 0.05)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def response_figures(fit: ResponseFit, out_dir) -> list:
    """Effect plots (each factor across its range, the others at their centre), the
    interaction plot of the largest two-factor interaction, and the contour and 3-D
    surface of the two factors with the largest main coefficients; in actual units."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    names, k = fit.names, len(fit.names)
    mid, half = (fit.low + fit.high) / 2.0, (fit.high - fit.low) / 2.0
    t = np.linspace(-1, 1, 41)
    paths = []
    fig, axes = plt.subplots(1, k, figsize=(3 * k, 2.8), squeeze=False, sharey=True)
    for j, (ax, n) in enumerate(zip(axes[0], names)):
        coded = np.zeros((len(t), k))
        coded[:, j] = t
        ax.plot(mid[j] + t * half[j], fit.predict(coded))
        ax.set_xlabel(n)
    axes[0, 0].set_ylabel(fit.response)
    fig.suptitle("effects (the other factors at their centre)", fontsize=9)
    fig.tight_layout()
    paths.append(out / f"{fit.response}_effects.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    if k < 2:
        return paths
    pairs = [term for term in fit.terms if ":" in term]
    if pairs:
        a, b = max(pairs, key=lambda term: abs(fit.coefficients.get(term, 0.0))).split(":")
    else:
        a, b = sorted(names, key=lambda n: -abs(fit.coefficients.get(n, 0.0)))[:2]
    ia, ib = names.index(a), names.index(b)
    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    for level in (-1.0, 1.0):
        coded = np.zeros((len(t), k))
        coded[:, ia] = t
        coded[:, ib] = level
        ax.plot(mid[ia] + t * half[ia], fit.predict(coded),
                label=f"{b} = {mid[ib] + level * half[ib]:g}")
    ax.set_xlabel(a)
    ax.set_ylabel(fit.response)
    ax.legend(fontsize=7)
    ax.set_title(f"interaction {a}:{b}", fontsize=9)
    fig.tight_layout()
    paths.append(out / f"{fit.response}_interaction.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    # the surface: over the two factors with the largest main coefficients
    a, b = sorted(names, key=lambda n: -abs(fit.coefficients.get(n, 0.0)))[:2]
    ia, ib = names.index(a), names.index(b)
    ga, gb = np.meshgrid(t, t)
    coded = np.zeros((ga.size, k))
    coded[:, ia], coded[:, ib] = ga.ravel(), gb.ravel()
    z = fit.predict(coded).reshape(ga.shape)
    xa, xb = mid[ia] + ga * half[ia], mid[ib] + gb * half[ib]
    fig = plt.figure(figsize=(10, 4))
    ax1 = fig.add_subplot(1, 2, 1)
    cs = ax1.contourf(xa, xb, z, levels=14)
    fig.colorbar(cs, ax=ax1, label=fit.response)
    ax1.set_xlabel(a)
    ax1.set_ylabel(b)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    ax2.plot_surface(xa, xb, z, cmap="viridis")
    ax2.set_xlabel(a)
    ax2.set_ylabel(b)
    ax2.set_zlabel(fit.response)
    fig.suptitle(f"{fit.response} over {a} and {b} (others at their centre)", fontsize=9)
    fig.tight_layout()
    paths.append(out / f"{fit.response}_surface.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths
