"""RS-HDMR sensitivity indices (SALib 1.6), as xarray Datasets.

:func:`rs_hdmr` wraps ``SALib.analyze.hdmr.analyze`` (Li et al. 2010: cubic B-spline
component functions by backfitting, ANCOVA decomposition into structural ``Sa`` and
correlative ``Sb`` parts, bootstrap confidence intervals) and deals with its pitfalls:

- it refuses N < 300: we raise a plain ``ValueError`` saying so;
- Y must be 1-D and finite: checked;
- a constant input column divides by zero when SALib rescales each column by its own
  range: such columns are dropped, reported in the ``dropped`` attribute and warned about;
- its ``seed`` argument has no effect (the bootstrap draws from numpy's global
  generator): we seed the global generator around the call and restore its state;
- it decides whether a B-spline Gram matrix ``B^T B`` is singular by an exact-zero test
  on its singular values, and where it finds one its first-order fit uses a solve
  matrix it never filled (``np.empty``), giving garbage indices (1e150 or NaN). A
  column with fewer distinct values than the m + 3 basis functions (a 3-level grid
  column, for every m) makes the Gram matrix singular by construction; whether its
  computed singular values come out exactly 0 or at 1e-45 depends on the BLAS build,
  so the same inputs gave garbage on one machine and good indices on another. We make
  the outcome certain: during the call SALib's test is applied to the matrix SALib
  actually solves, ``B^T B + lambdax I``, whose singular values are those of ``B^T B``
  plus ``lambdax`` (it is symmetric positive semi-definite), so for ``lambdax > 0``
  SALib always takes its regularised (ridge) solve, on every platform. ``lambdax``
  must therefore be positive (SALib would also accept 0). On a rank-deficient column
  the ridge fit determines the component function at the column's levels only, which
  is all such a design can say; those columns are named in the ``rank_deficient``
  attribute (numerical rank of ``B`` below m + 3, decided with the tolerance of
  :func:`_rank_deficient_columns`);
- ``maxorder=3`` overfits and is not offered; the deprecation warning (``enhanced_hdmr``,
  whose max_order 1 and 3 are broken in 1.6) is silenced.

Choice of m (number of B-spline intervals; SALib's default is 2): **m = 4**. On the
Ishigami function (a = 7, b = 0.1; true S1, S2, S3, S13 = 0.3139, 0.4424, 0, 0.2437)
from 2000 scrambled Sobol points (``designs.sobol``, seed 1; bootstrap seed 0):

    m    S1      S2      S3      S13     S23 (true 0)
    2    0.313   0.341   0.002   0.239   0.009
    3    0.316   0.282   0.002   0.241   0.015
    4    0.317   0.435   0.002   0.240   0.018
    5    0.317   0.427   0.003   0.239   0.023
    6    0.317   0.435   0.003   0.239   0.032

m = 2 and 3 cannot follow sin^2 (two bumps over the range); above 4 nothing improves
while the spurious S23 grows (overfitting); a Latin hypercube gives the same picture
(m = 4: 0.304, 0.444, 0.006, 0.248). m = 4 is used for every design, coarse grids
included (the regularised solve above makes every m in 1..10 usable).

``alpha`` is used by SALib both as the F-test level and for the confidence intervals;
the ``*_conf`` variables are SALib's: ``z_{(1+alpha)/2}`` times the standard deviation
over the K bootstrap fits (each on R samples drawn without replacement), i.e. 95%
half-widths for alpha = 0.95.

Note: SALib rescales each input by its observed range, so ``bounds`` does not change
the indices; it is only checked against X and recorded.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import itertools
import threading
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr

__all__ = ["rs_hdmr", "analyze_dataset", "measure_dims", "compare_designs",
           "format_comparison", "MIN_SAMPLES", "DEFAULT_M"]

#: SALib's RS-HDMR refuses fewer samples than this.
MIN_SAMPLES = 300
#: Preferred number of B-spline intervals (see the module docstring).
DEFAULT_M = 4
_INDEX_VARS = ("S", "Sa", "Sb", "ST")


def _salib_version() -> str:
    try:
        return importlib.metadata.version("SALib")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _bootstrap_idx(N: int, K: int, R: int, seed: int) -> np.ndarray:
    """The bootstrap subsamples SALib 1.6 draws after ``np.random.seed(seed)``."""
    if K == 1:
        return np.arange(N).reshape(N, 1)
    state = np.random.get_state()
    try:
        np.random.seed(seed)
        return np.argsort(np.random.rand(N, K), axis=0)[:R]
    finally:
        np.random.set_state(state)


def _normalise(X: np.ndarray) -> np.ndarray:
    N = X.shape[0]
    return (X - np.tile(X.min(0), (N, 1))) / np.tile(X.max(0) - X.min(0), (N, 1))


def _rank_deficient_columns(Xn: np.ndarray, m: int, idx: np.ndarray) -> list[int]:
    """Columns whose cubic B-spline basis (m intervals, m + 3 functions, as SALib builds
    it) is rank-deficient on some bootstrap subsample.

    Numerical rank of ``B`` (R x p, p = m + 3) with the tolerance ``max(R, p) * eps *
    sigma_max``: the backward error of a computed SVD is of order ``max(R, p) * eps *
    ||B||``, so smaller singular values cannot be told from zero. The verdict does not
    depend on rounding: a column with L < p distinct values has rank <= L by
    construction (smallest singular values about 1e-16 sigma_max or below), while a
    basis on a column with p or more well-spread values has sigma_min / sigma_max above
    0.01 (400 uniform points, m = 1..10: 0.012 to 0.027), 11 orders above the tolerance.
    The rank of B is that of the Gram matrix B^T B SALib solves with, without squaring
    the condition number.
    """
    from SALib.analyze.hdmr import B_spline

    basis = B_spline(Xn, m, Xn.shape[1])
    deficient = []
    for j in range(Xn.shape[1]):
        for k in range(idx.shape[1]):
            Bj = basis[idx[:, k], :, j]
            s = np.linalg.svd(Bj, compute_uv=False)
            tol = max(Bj.shape) * np.finfo(float).eps * s[0]
            if np.sum(s > tol) < Bj.shape[1]:
                deficient.append(j)
                break
    return deficient


_SALIB_LOCK = threading.Lock()


@contextlib.contextmanager
def _regularised_solves(lambdax: float):
    """Within the block, SALib's RS-HDMR judges each Gram matrix G it would invert by
    the singular values of ``G + lambdax I``, the matrix it then solves (see the
    module docstring): its exact-zero test can no longer fire for lambdax > 0."""
    from SALib.analyze import hdmr

    if not callable(getattr(hdmr, "svd", None)):  # pragma: no cover - SALib changed
        raise RuntimeError(f"SALib {_salib_version()}: SALib.analyze.hdmr has no 'svd'; "
                           f"this wrapper supports SALib 1.5 and 1.6")
    original = hdmr.svd

    def shifted_svd(a, *args, **kwargs):
        u, s, vh = original(a, *args, **kwargs)
        return u, s + lambdax, vh

    with _SALIB_LOCK:
        hdmr.svd = shifted_svd
        try:
            yield
        finally:
            hdmr.svd = original


def rs_hdmr(
    X: np.ndarray,
    Y: np.ndarray,
    names: Sequence[str],
    bounds: Mapping[str, Sequence[float]] | Sequence[Sequence[float]] | None = None,
    *,
    maxorder: int = 2,
    m: int = DEFAULT_M,
    K: int = 20,
    R: int | None = None,
    alpha: float = 0.95,
    lambdax: float = 0.01,
    maxiter: int = 100,
    seed: int | None = 0,
) -> xr.Dataset:
    """RS-HDMR first- and second-order indices of ``Y`` on the inputs ``X`` (N x d).

    Returns a Dataset with dimension ``term`` (the parameter names, then ``'a/b'`` for
    each pair when ``maxorder=2``) and variables

    - ``S``, ``Sa``, ``Sb``: total, structural and correlative index of each term, as
      SALib computes them (Li et al. 2010): ``S = Cov(f_i, Y) / V(Y)``,
      ``Sa = V(f_i) / V(Y)``, ``Sb = Cov(f_i, f - f_i) / V(Y)`` with ``f_i`` the term's
      component function and ``f`` the emulator; ``S`` equals ``Sa + Sb`` up to the
      emulator's residual. ``ST``: total index of each parameter (its first-order term
      plus every pair containing it; NaN on pair terms). Each comes with ``*_conf``,
      the bootstrap half-width at level ``alpha`` as SALib gives it;
    - ``select``: in how many of the K bootstrap fits the F-test kept the term;
    - ``order``: 1 or 2.

    Attributes: ``N``, ``m``, ``K``, ``R``, ``alpha``, ``maxorder``, ``seed``, ``dropped``
    (constant input columns left out, comma-separated), ``rank_deficient`` (columns with
    fewer distinct values than the m + 3 spline functions, fitted at their levels by the
    ridge solve; see the module docstring), ``S_sum``, ``rmse`` (emulator RMS error, mean
    over the bootstrap fits), ``r2`` (1 - rmse^2 / var Y), ``salib_version``.

    ``seed`` seeds numpy's global generator for the bootstrap (restored afterwards);
    ``seed=None`` draws a seed and records it in the ``seed`` attribute. ``m`` is the
    number of B-spline intervals (4 by default, see the module docstring); ``lambdax``
    the ridge term, which must be positive.
    """
    from SALib.analyze import hdmr

    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    names = [str(n) for n in names]
    if X.ndim != 2:
        raise ValueError(f"X must be a 2-D array (N x d), got shape {X.shape}")
    N, d = X.shape
    if len(names) != d:
        raise ValueError(f"got {len(names)} names for {d} columns of X")
    if len(set(names)) != d:
        raise ValueError(f"names must be distinct, got {names}")
    if any("/" in n for n in names):
        raise ValueError(f"names may not contain '/', got {names}")
    if Y.ndim != 1:
        if Y.ndim == 2 and 1 in Y.shape:
            raise ValueError(f"Y must be 1-D (one output per sample), got shape {Y.shape}; "
                             f"pass Y.ravel() if that is what you mean")
        raise ValueError(f"Y must be 1-D (one output per sample), got shape {Y.shape}; "
                         f"analyse one output at a time (see analyze_dataset)")
    if Y.shape[0] != N:
        raise ValueError(f"X has {N} rows but Y has {Y.shape[0]} values")
    if N < MIN_SAMPLES:
        raise ValueError(f"RS-HDMR needs at least {MIN_SAMPLES} samples (SALib refuses fewer); "
                         f"got N = {N}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X has NaN or infinite values; drop those samples first")
    if not np.all(np.isfinite(Y)):
        raise ValueError("Y has NaN or infinite values; drop those samples first "
                         "(analyze_dataset does this)")
    if np.ptp(Y) == 0:
        raise ValueError("Y is constant: there is no variance to apportion")
    if maxorder not in (1, 2):
        raise ValueError(f"maxorder must be 1 or 2 (3 overfits and is not offered), got {maxorder}")
    if not (isinstance(K, (int, np.integer)) and 1 <= K <= 100):
        raise ValueError(f"K (number of bootstrap fits) must be an integer in 1..100, got {K!r}")
    if R is not None and not (isinstance(R, (int, np.integer)) and MIN_SAMPLES <= R <= N):
        raise ValueError(f"R (bootstrap sample size) must be an integer in {MIN_SAMPLES}..{N}, got {R!r}")
    if not 0.5 <= alpha < 1.0:
        raise ValueError(f"alpha must lie in [0.5, 1), got {alpha}")
    if not (isinstance(m, (int, np.integer)) and 1 <= m <= 10):
        raise ValueError(f"m must be an integer in 1..10, got {m!r}")
    if not (np.isfinite(lambdax) and 0 < lambdax <= 10):
        raise ValueError(f"lambdax must lie in (0, 10], got {lambdax!r}: the ridge term is "
                         f"what keeps the B-spline solves defined on coarse designs")

    if bounds is not None:
        if isinstance(bounds, Mapping):
            missing = [n for n in names if n not in bounds]
            if missing:
                raise ValueError(f"bounds has no entry for {missing}")
            b = np.array([bounds[n] for n in names], dtype=float)
        else:
            b = np.asarray(bounds, dtype=float)
        if b.shape != (d, 2):
            raise ValueError(f"bounds must give (lo, hi) for each of the {d} inputs")
        tol = 1e-9 * np.maximum(1.0, np.abs(b).max(axis=1))
        out = (X.min(0) < b[:, 0] - tol) | (X.max(0) > b[:, 1] + tol)
        if np.any(out):
            raise ValueError(f"X lies outside bounds for {[n for n, o in zip(names, out) if o]}")

    # Constant columns break SALib's per-column rescaling: drop and report them.
    const = np.ptp(X, axis=0) == 0
    dropped = [n for n, c in zip(names, const) if c]
    if dropped:
        warnings.warn(f"rs_hdmr: constant input column(s) {dropped} dropped", UserWarning,
                      stacklevel=2)
    keep = [n for n, c in zip(names, const) if not c]
    Xk = X[:, ~const]
    if len(keep) < 2:
        raise ValueError(f"RS-HDMR needs at least 2 varying inputs; varying: {keep}, "
                         f"constant (dropped): {dropped}")

    if seed is None:
        seed = int(np.random.SeedSequence().generate_state(1)[0])
    seed = int(seed)
    if not 0 <= seed < 2**32:
        raise ValueError(f"seed must be in 0..2**32-1, got {seed}")

    K = int(K)
    R_used = N if K == 1 else (N // 2 if R is None else int(R))
    idx = _bootstrap_idx(N, K, R_used, seed)
    m_used = int(m)
    deficient = [keep[j] for j in _rank_deficient_columns(_normalise(Xk), m_used, idx)]

    problem = {"num_vars": len(keep), "names": list(keep), "bounds": [[0.0, 1.0]] * len(keep)}
    state = np.random.get_state()
    try:
        np.random.seed(seed)
        with warnings.catch_warnings(), _regularised_solves(float(lambdax)):
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            warnings.filterwarnings("ignore", message=".*enhanced_hdmr.*")
            Si = hdmr.analyze(problem, Xk, Y, maxorder=maxorder, maxiter=maxiter, m=m_used,
                              K=K, R=R, alpha=alpha, lambdax=lambdax, seed=None)
    finally:
        np.random.set_state(state)

    if not np.array_equal(np.asarray(Si["idx"]), idx):  # pragma: no cover - SALib changed
        warnings.warn("rs_hdmr: SALib drew other bootstrap samples than expected; the "
                      "rank_deficient attribute may not describe its fits", RuntimeWarning,
                      stacklevel=2)
    terms = list(Si["Term"])
    n1 = len(keep)
    expected = keep + ["/".join(p) for p in itertools.combinations(keep, 2)] * (maxorder > 1)
    if terms != expected:  # pragma: no cover - guards against a SALib change
        raise RuntimeError(f"unexpected SALib term list {terms}")
    data = {}
    for v in _INDEX_VARS:
        data[v] = ("term", np.asarray(Si[v], dtype=float))
        data[f"{v}_conf"] = ("term", np.asarray(Si[f"{v}_conf"], dtype=float))
    sel = np.asarray(Si["Em"]["select"]).reshape(len(terms), K).sum(axis=1)
    data["select"] = ("term", sel.astype(np.int32))
    data["order"] = ("term", np.array([1] * n1 + [2] * (len(terms) - n1), dtype=np.int8))

    S = data["S"][1]
    if not np.all(np.isfinite(S)) or np.abs(S).sum() > 10:
        raise RuntimeError(f"SALib's RS-HDMR returned unusable indices {S} (m = {m_used}); "
                           f"try another m")

    rmse = float(np.mean(Si["Em"]["RMSE"]))
    var_y = float(np.var(Y))
    ds = xr.Dataset(data, coords={"term": np.array(terms, dtype=object)})
    ds["S"].attrs = {"long_name": "sensitivity index Cov(f_i, Y)/V(Y)", "units": "1"}
    ds["Sa"].attrs = {"long_name": "structural (uncorrelated) contribution", "units": "1"}
    ds["Sb"].attrs = {"long_name": "correlative contribution", "units": "1"}
    ds["ST"].attrs = {"long_name": "total index of the parameter (first order + its pairs)",
                      "units": "1"}
    for v in _INDEX_VARS:
        ds[f"{v}_conf"].attrs = {"long_name": f"half-width of the {alpha:.0%} bootstrap "
                                              f"interval of {v}", "units": "1"}
    ds["select"].attrs = {"long_name": f"number of the {K} bootstrap fits in which the "
                                       f"F-test kept the term"}
    ds["order"].attrs = {"long_name": "order of the term"}
    ds.attrs = {
        "method": "RS-HDMR (SALib.analyze.hdmr, Li et al. 2010)",
        "salib_version": _salib_version(),
        "N": N, "m": m_used, "K": K, "R": R_used,
        "alpha": float(alpha), "lambdax": float(lambdax), "maxorder": maxorder,
        "maxiter": maxiter, "seed": seed, "dropped": ", ".join(dropped),
        "rank_deficient": ", ".join(deficient),
        "S_sum": float(Si["S_sum"]), "rmse": rmse,
        "r2": float(1 - rmse**2 / var_y) if var_y > 0 else float("nan"),
    }
    return ds


# --------------------------------------------------------------------------------------
# Datasets of a study
# --------------------------------------------------------------------------------------

def _status_ok(status: xr.DataArray) -> xr.DataArray:
    """True where a ``status`` entry reads ``ok`` (str, bytes or object arrays)."""
    def ok(s: Any) -> bool:
        return (s.decode() if isinstance(s, bytes) else str(s)).strip() == "ok"
    vals = np.asarray(status.values)
    flags = np.array([ok(s) for s in vals.ravel()], dtype=bool).reshape(vals.shape)
    return xr.DataArray(flags, dims=status.dims, coords=status.coords)


def slice_flag(ds: xr.Dataset, measure: str) -> xr.DataArray | None:
    """The boolean flag that says where ``measure`` is usable, when the measure names one
    in its ``ancillary_variables`` attribute (a 0/1 variable along ``sample`` and some of
    the measure's dimensions); None otherwise."""
    name = ds[measure].attrs.get("ancillary_variables")
    if not name:
        return None
    if name not in ds.variables:
        raise ValueError(f"measure {measure!r} names the flag {name!r}, which the dataset "
                         f"does not hold")
    f = ds[name]
    if "sample" not in f.dims or not set(f.dims) <= set(ds[measure].dims):
        raise ValueError(f"flag {name!r} of measure {measure!r} has dims {f.dims}; allowed: "
                         f"'sample' and some of {ds[measure].dims}")
    return f.fillna(0) == 1


def analyze_dataset(
    ds: xr.Dataset,
    inputs: Sequence[str],
    measures: Sequence[str] | None = None,
    *,
    bounds: Mapping[str, Sequence[float]] | None = None,
    errors: str = "warn",
    **hdmr_kwargs: Any,
) -> xr.Dataset:
    """RS-HDMR of each measure of a study Dataset (dimension ``sample``).

    ``inputs`` are names of coordinates or variables along ``sample``; ``measures`` the
    data variables to analyse (default: every numeric data variable along ``sample``
    other than the inputs and ``status``). A measure with extra dimensions (``rpm``,
    ``orifice_mm``, ...) is analysed separately at each of their values and the result
    keeps those dimensions. Per measure and slice, samples whose ``status`` is not
    ``"ok"`` (a ``status`` variable along ``sample``, possibly with extra dimensions
    too) or whose value is NaN are dropped. A measure that names a flag variable in its
    ``ancillary_variables`` attribute (CF conventions; a 0/1 variable along ``sample`` and
    some of the measure's dimensions, such as the drum's ``steady`` along ``rpm``) is
    judged by that flag instead of ``status``: a sample counts at each slice where its
    flag is 1, so a drum sample unsteady at one speed is still used at the others. Flag
    variables (those with ``flag_values``) are not measures.

    Returns a Dataset with dims ``measure`` x ``term`` (x extra dims) holding the
    variables of :func:`rs_hdmr` (``S``, ``Sa``, ``Sb``, ``ST``, their ``*_conf``,
    ``select``, ``order``) plus, per measure and slice, ``n_used`` and ``n_dropped``
    (samples used / dropped), ``m`` (the m used, 0 if not analysed) and ``error``
    (empty when the analysis ran). A measure without one of the extra dimensions has its
    values repeated along it; the attribute ``dims_<measure>`` lists its own dims.
    Attributes ``n_dropped_<measure>`` give the total dropped per measure,
    ``units_<measure>`` / ``long_name_<measure>`` copy the measure's attributes, and
    ``dropped`` the constant inputs left out. Writable with ``to_netcdf``.

    ``errors="warn"`` leaves a failed slice (e.g. fewer than 300 usable samples) NaN with
    its message in ``error`` and a RuntimeWarning; ``errors="raise"`` raises. Other
    keyword arguments go to :func:`rs_hdmr` (``m``, ``K``, ``R``, ``alpha``, ``seed``...).
    """
    if "sample" not in ds.dims:
        raise ValueError(f"dataset has no 'sample' dimension (dims: {list(ds.dims)})")
    if errors not in ("warn", "raise"):
        raise ValueError(f"errors must be 'warn' or 'raise', got {errors!r}")
    inputs = [str(i) for i in inputs]
    for name in inputs:
        if name not in ds.variables:
            raise ValueError(f"input {name!r} is neither a coordinate nor a variable of the dataset")
        if ds[name].dims != ("sample",):
            raise ValueError(f"input {name!r} must lie along 'sample' only, has dims {ds[name].dims}")
    X_all = np.column_stack([np.asarray(ds[n].values, dtype=float) for n in inputs])

    if measures is None:
        measures = [v for v in ds.data_vars
                    if v not in inputs and v != "status" and "sample" in ds[v].dims
                    and ds[v].dtype.kind in "fiu" and "flag_values" not in ds[v].attrs]
    measures = [str(mm) for mm in measures]
    if not measures:
        raise ValueError("no measures to analyse")
    for mm in measures:
        if mm not in ds.data_vars:
            raise ValueError(f"measure {mm!r} is not a data variable of the dataset")
        if "sample" not in ds[mm].dims:
            raise ValueError(f"measure {mm!r} has no 'sample' dimension")
        if ds[mm].dtype.kind not in "fiub":
            raise ValueError(f"measure {mm!r} is not numeric (dtype {ds[mm].dtype})")
    status_ok = _status_ok(ds["status"]) if "status" in ds.variables else None

    extra: list[str] = []
    for mm in measures:
        extra += [d for d in ds[mm].dims if d != "sample" and d not in extra]
    if hdmr_kwargs.get("maxorder", 2) == 1:
        terms = list(inputs)
    else:
        terms = list(inputs) + ["/".join(p) for p in itertools.combinations(inputs, 2)]
    index_vars = [*_INDEX_VARS, *[f"{v}_conf" for v in _INDEX_VARS]]

    def coord(d: str) -> np.ndarray:
        return ds[d].values if d in ds.coords else np.arange(ds.sizes[d])

    per_measure = []
    attrs: dict[str, Any] = {}
    var_attrs: dict[str, dict] = {}
    run_attrs: dict[str, Any] | None = None
    dropped_inputs: set[str] = set()
    for mm in measures:
        da = ds[mm]
        own = [d for d in da.dims if d != "sample"]
        own_shape = tuple(ds.sizes[d] for d in own)
        arrays = {v: np.full((len(terms),) + own_shape, np.nan) for v in index_vars}
        sel_counts = np.full((len(terms),) + own_shape, -1, dtype=np.int32)
        n_used = np.zeros(own_shape, dtype=np.int64)
        n_drop = np.zeros(own_shape, dtype=np.int64)
        m_used = np.zeros(own_shape, dtype=np.int64)
        err = np.full(own_shape, "", dtype=object)
        flag = slice_flag(ds, mm)
        usable = status_ok if flag is None else flag
        for combo in itertools.product(*[range(n) for n in own_shape]):
            sel = dict(zip(own, combo))
            y = np.asarray(da.isel(sel).transpose("sample").values, dtype=float)
            good = np.isfinite(y) & np.all(np.isfinite(X_all), axis=1)
            if usable is not None:
                s = usable.isel({k: v for k, v in sel.items() if k in usable.dims})
                rest = [d for d in s.dims if d != "sample"]
                s = s.all(dim=rest) if rest else s
                good &= s.transpose("sample").values
            n_used[combo] = int(good.sum())
            n_drop[combo] = int((~good).sum())
            label = ", ".join(f"{k}={coord(k)[v]}" for k, v in sel.items())
            where = f"measure {mm!r}" + (f" at {label}" if label else "")
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    res = rs_hdmr(X_all[good], y[good], inputs, bounds, **hdmr_kwargs)
            except (ValueError, RuntimeError, np.linalg.LinAlgError) as e:
                if errors == "raise":
                    raise type(e)(f"{where}: {e}") from e
                warnings.warn(f"analyze_dataset: {where} not analysed: {e}", RuntimeWarning,
                              stacklevel=2)
                err[combo] = str(e)
                continue
            for w in caught:
                if not issubclass(w.category, DeprecationWarning):
                    warnings.warn(f"{where}: {w.message}", w.category, stacklevel=2)
            r = res.reindex(term=terms)
            for v in index_vars:
                arrays[v][(slice(None),) + combo] = r[v].values
            sel_counts[(slice(None),) + combo] = r["select"].fillna(-1).values.astype(np.int32)
            m_used[combo] = res.attrs["m"]
            dropped_inputs |= {c.strip() for c in res.attrs["dropped"].split(",") if c.strip()}
            if run_attrs is None:
                run_attrs = dict(res.attrs)
                var_attrs = {v: dict(res[v].attrs) for v in res.data_vars}
        tdims = ("term", *own)
        part = xr.Dataset({v: (tdims, a) for v, a in arrays.items()})
        part["select"] = (tdims, sel_counts)
        part["n_used"] = (tuple(own), n_used)
        part["n_dropped"] = (tuple(own), n_drop)
        part["m"] = (tuple(own), m_used)
        part["error"] = (tuple(own), err)
        part = part.assign_coords({d: coord(d) for d in own})
        missing = {d: coord(d) for d in extra if d not in own}
        if missing:
            part = part.expand_dims(missing)
        per_measure.append(part.transpose("term", *extra))
        attrs[f"dims_{mm}"] = ", ".join(["sample", *own])
        attrs[f"n_dropped_{mm}"] = int(n_drop.sum())
        for key in ("units", "long_name"):
            if key in da.attrs:
                attrs[f"{key}_{mm}"] = str(da.attrs[key])

    if run_attrs is None:
        raise ValueError("no measure could be analysed (see the warnings)")
    out = xr.concat(per_measure, dim="measure", data_vars="all", coords="minimal",
                    compat="override", join="outer")
    out = out.assign_coords(measure=np.array(measures, dtype=object),
                            term=np.array(terms, dtype=object))
    out = out.transpose("measure", "term", *extra)
    out["order"] = ("term", np.array([1 if "/" not in t else 2 for t in terms], dtype=np.int8))
    out["error"] = out["error"].astype(str).astype(object)
    for v, a in var_attrs.items():
        if v in out:
            out[v].attrs = a
    out["n_used"].attrs = {"long_name": "samples used (status ok and finite)"}
    out["n_dropped"].attrs = {"long_name": "samples dropped (failed status or NaN)"}
    out["m"].attrs = {"long_name": "number of B-spline intervals used (0: not analysed)"}
    out["error"].attrs = {"long_name": "why the analysis did not run (empty: it ran)"}
    head = {k: run_attrs[k] for k in ("method", "salib_version", "K", "alpha", "lambdax",
                                       "maxorder", "maxiter", "seed")}
    head["inputs"] = ", ".join(inputs)
    head["dropped"] = ", ".join(sorted(dropped_inputs))
    for name in inputs:
        u = ds[name].attrs.get("units")
        if u is not None:
            head[f"units_{name}"] = str(u)
    out.attrs = {**head, **attrs}
    return out


# --------------------------------------------------------------------------------------
# Grid versus space-filling design
# --------------------------------------------------------------------------------------

def measure_dims(sens: xr.Dataset, measure: str) -> list[str]:
    """A measure's own dims in the results (``sample`` first), as :func:`analyze_dataset`
    recorded them; the file's other extra dims only repeat its values."""
    return str(sens.attrs.get(f"dims_{measure}", "sample")).split(", ")


def compare_designs(ds_grid: xr.Dataset, ds_space: xr.Dataset, *, first_order_only: bool = True,
                    variable: str = "S", negligible: float = 0.02) -> xr.Dataset:
    """How far a grid design's indices are from a space-filling design's.

    Takes two outputs of :func:`rs_hdmr` or :func:`analyze_dataset` (same inputs and
    measures). Returns a Dataset over their common terms (first-order terms only by
    default) and any common ``measure`` / extra dimensions, with

    - ``S_grid``, ``S_space``: the indices (``variable``, default ``S``);
    - ``diff`` = grid - space and ``abs_diff``;
    - ``significant``: |diff| exceeds the combined half-width
      sqrt(conf_grid^2 + conf_space^2);
    - ``max_abs_diff`` and ``worst_term`` (per measure / slice): the largest |diff|;
    - ``same_ranking``: whether both designs order the terms alike, ignoring the order
      among terms below ``negligible`` in both designs (noise-level indices).
    """
    for name, d in (("ds_grid", ds_grid), ("ds_space", ds_space)):
        if variable not in d or "term" not in d.dims:
            raise ValueError(f"{name} is not an RS-HDMR result (needs {variable!r} along 'term')")
    g, s = xr.align(ds_grid, ds_space, join="inner")
    if g.sizes["term"] == 0:
        raise ValueError("the two results share no terms")
    if first_order_only:
        keep = [t for t in g["term"].values if "/" not in str(t)]
        g, s = g.sel(term=keep), s.sel(term=keep)
    Sg, Ss = g[variable], s[variable]
    diff = Sg - Ss
    conf_name = f"{variable}_conf"
    if conf_name in g and conf_name in s:
        half = np.sqrt(g[conf_name] ** 2 + s[conf_name] ** 2)
        significant = np.abs(diff) > half
    else:
        significant = xr.full_like(diff, False, dtype=bool)
    absd = np.abs(diff)
    max_abs = absd.max("term")
    worst = absd.fillna(-1).argmax("term")
    worst_term = xr.DataArray(np.asarray(g["term"].values, dtype=object)[worst.values],
                              dims=worst.dims, coords=worst.coords)

    def concordant(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        # a, b: (..., term). Pairs of terms where either is above `negligible` in either
        # design must be ordered alike.
        a = np.nan_to_num(a, nan=-np.inf)
        b = np.nan_to_num(b, nan=-np.inf)
        big = (a >= negligible) | (b >= negligible)
        da = np.sign(a[..., :, None] - a[..., None, :])
        db = np.sign(b[..., :, None] - b[..., None, :])
        relevant = big[..., :, None] | big[..., None, :]
        return np.all((da == db) | ~relevant, axis=(-1, -2))

    same = xr.apply_ufunc(concordant, Sg, Ss, input_core_dims=[["term"], ["term"]])
    out = xr.Dataset({
        "S_grid": Sg, "S_space": Ss, "diff": diff, "abs_diff": absd,
        "significant": significant, "max_abs_diff": max_abs, "worst_term": worst_term,
        "same_ranking": same,
    })
    out = out.drop_vars([c for c in out.coords if c not in out.dims and c != "term"], errors="ignore")
    out["diff"].attrs = {"long_name": f"{variable} of the grid minus {variable} of the "
                                      f"space-filling design", "units": "1"}
    out["significant"].attrs = {"long_name": "|diff| larger than the combined bootstrap half-width"}
    out.attrs = {"variable": variable, "negligible": negligible}
    for key, d in (("N_grid", ds_grid), ("N_space", ds_space)):
        if "N" in d.attrs:
            out.attrs[key] = d.attrs["N"]
    return out


def format_comparison(cmp: xr.Dataset, digits: int = 3) -> str:
    """A Markdown table of :func:`compare_designs` output (one row per term and slice)."""
    other = [d for d in cmp["diff"].dims if d != "term"]
    header = other + ["term", "grid", "space", "diff", "significant"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    stacked = cmp[["S_grid", "S_space", "diff", "significant"]]
    for combo in itertools.product(*[range(cmp.sizes[d]) for d in other]):
        sub = stacked.isel(dict(zip(other, combo)))
        lab = [str(cmp[d].values[c]) for d, c in zip(other, combo)]
        for t in sub["term"].values:
            r = sub.sel(term=t)
            lines.append("| " + " | ".join(lab + [str(t)] + [
                f"{float(r[v]):.{digits}f}" for v in ("S_grid", "S_space", "diff")]
                + ["yes" if bool(r["significant"]) else "no"]) + " |")
    return "\n".join(lines)
