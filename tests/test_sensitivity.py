"""RS-HDMR wrapper (studies.sensitivity), checked on the Ishigami function."""

import warnings

import numpy as np
import pytest
import xarray as xr

from studies.designs import full_factorial, jenkins2024, latin_hypercube, sobol
from studies.sensitivity import (_rank_deficient_columns, analyze_dataset, compare_designs,
                                 format_comparison, rs_hdmr)

PI = np.pi
ISHIGAMI_BOUNDS = {"x1": (-PI, PI), "x2": (-PI, PI), "x3": (-PI, PI)}
# a = 7, b = 0.1
TRUE = {"x1": 0.3139, "x2": 0.4424, "x3": 0.0, "x1/x3": 0.2437, "x1/x2": 0.0, "x2/x3": 0.0}


def ishigami(X, a=7.0, b=0.1):
    return np.sin(X[:, 0]) + a * np.sin(X[:, 1]) ** 2 + b * X[:, 2] ** 4 * np.sin(X[:, 0])


@pytest.fixture(scope="module", params=["sobol", "lhs"])
def ishigami_result(request):
    fn = sobol if request.param == "sobol" else latin_hypercube
    X, names = fn(ISHIGAMI_BOUNDS, 2000, seed=1)
    return rs_hdmr(X, ishigami(X), names, ISHIGAMI_BOUNDS, seed=0)


# ------------------------------------------------------------------ Ishigami

def test_ishigami_first_order(ishigami_result):
    r = ishigami_result
    assert r.attrs["m"] == 4 and r.attrs["N"] == 2000
    for t in ("x1", "x2", "x3"):
        assert abs(float(r.S.sel(term=t)) - TRUE[t]) < 0.03, (t, float(r.S.sel(term=t)))
    assert abs(float(r.S.sel(term="x1/x3")) - TRUE["x1/x3"]) < 0.03
    assert abs(float(r.S.sum()) - 1) < 0.05
    assert r.attrs["r2"] > 0.95


def test_result_layout(ishigami_result):
    r = ishigami_result
    assert list(r.term.values) == ["x1", "x2", "x3", "x1/x2", "x1/x3", "x2/x3"]
    for v in ("S", "Sa", "Sb", "ST"):
        assert v in r and f"{v}_conf" in r
        assert r[v].dims == ("term",)
    # S = Cov(f_i, Y)/V(Y); Sa + Sb = Cov(f_i, f)/V(Y) with f the emulator: equal up
    # to the emulator's residual
    np.testing.assert_allclose(r.S, r.Sa + r.Sb, atol=0.05)
    assert np.all(r.Sa >= 0) and np.all(r.S_conf >= 0)
    assert np.all(np.isnan(r.ST.sel(term=["x1/x2", "x1/x3", "x2/x3"])))
    # ST of x1 = S1 + S12 + S13 (true total index of x1: 0.5576)
    assert abs(float(r.ST.sel(term="x1")) - 0.5576) < 0.04
    assert list(r.order.values) == [1, 1, 1, 2, 2, 2]
    assert int(r.select.sel(term="x2")) == r.attrs["K"]


def test_seed_reproduces_and_global_state_restored():
    X, names = sobol(ISHIGAMI_BOUNDS, 400, seed=2)
    Y = ishigami(X)
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = rs_hdmr(X, Y, names, K=5, seed=5)
    after = np.random.get_state()[1]
    np.testing.assert_array_equal(before, after)
    b = rs_hdmr(X, Y, names, K=5, seed=5)
    xr.testing.assert_identical(a, b)
    c = rs_hdmr(X, Y, names, K=5, seed=6)
    assert not np.allclose(a.S_conf, c.S_conf)
    d = rs_hdmr(X, Y, names, K=5, seed=None)
    assert isinstance(d.attrs["seed"], int)
    xr.testing.assert_identical(d, rs_hdmr(X, Y, names, K=5, seed=d.attrs["seed"]))


# ------------------------------------------------------------------ pitfalls

def test_too_few_samples_is_a_plain_error():
    X, names = sobol(ISHIGAMI_BOUNDS, 299, seed=0)
    with pytest.raises(ValueError, match="at least 300 samples"):
        rs_hdmr(X, ishigami(X), names)


def test_y_must_be_1d_and_finite():
    X, names = sobol(ISHIGAMI_BOUNDS, 300, seed=0)
    Y = ishigami(X)
    with pytest.raises(ValueError, match="1-D"):
        rs_hdmr(X, Y[:, None], names)
    with pytest.raises(ValueError, match="1-D"):
        rs_hdmr(X, np.stack([Y, Y], axis=1), names)
    Y[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        rs_hdmr(X, Y, names)
    with pytest.raises(ValueError, match="names"):
        rs_hdmr(X, ishigami(X), names[:2])
    with pytest.raises(ValueError, match="outside bounds"):
        rs_hdmr(X, ishigami(X), names, {"x1": (0, 1), "x2": (-PI, PI), "x3": (-PI, PI)})


def test_constant_column_dropped_with_note():
    X, names = sobol(ISHIGAMI_BOUNDS, 600, seed=0)
    Y = ishigami(X)
    Xc = np.column_stack([X, np.full(len(X), 0.5)])
    with pytest.warns(UserWarning, match="constant input column.*'x4'"):
        r = rs_hdmr(Xc, Y, names + ["x4"], K=5, seed=0)
    assert r.attrs["dropped"] == "x4"
    assert "x4" not in list(r.term.values) and "x1/x4" not in list(r.term.values)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = rs_hdmr(X, Y, names, K=5, seed=0)
    xr.testing.assert_allclose(r.S, ref.S)
    with pytest.raises(ValueError, match="at least 2 varying inputs"), pytest.warns(UserWarning):
        rs_hdmr(np.column_stack([X[:, 0], np.ones(len(X))]), Y, ["x1", "c"])


def _coarse_grid():
    # 3 levels per column: 7 spline functions (m = 4) on 3 distinct values, so every
    # column's Gram matrix has rank 3 < 7 by construction, whatever the rounding.
    G, names = full_factorial({k: [-2 * PI / 3, 0.0, 2 * PI / 3] for k in ISHIGAMI_BOUNDS})
    return np.tile(G, (12, 1)), names


def test_rank_deficiency_is_decided_by_construction():
    G, _ = _coarse_grid()
    Xn = (G - G.min(0)) / np.ptp(G, axis=0)
    idx = np.arange(len(G)).reshape(-1, 1)
    for m in range(1, 11):          # 3 levels never carry m + 3 >= 4 functions
        assert _rank_deficient_columns(Xn, m, idx) == [0, 1, 2]
    X, _ = sobol(ISHIGAMI_BOUNDS, 400, seed=0)
    Xn = (X - X.min(0)) / np.ptp(X, axis=0)
    for m in range(1, 11):
        assert _rank_deficient_columns(Xn, m, np.arange(400).reshape(-1, 1)) == []


def test_coarse_grid_gives_the_same_indices_whether_or_not_blas_finds_exact_zeros(monkeypatch):
    # SALib 1.6 tests singularity by exact zeros and, where it finds one, uses a solve
    # matrix it never filled. Make the exact zeros certain (as some BLAS builds give
    # them) and check the wrapper's indices are those of the plain run.
    G, names = _coarse_grid()
    Y = ishigami(G)
    plain = rs_hdmr(G, Y, names, K=5, seed=0)
    assert plain.attrs["m"] == 4 and plain.attrs["rank_deficient"] == "x1, x2, x3"
    assert np.all(np.isfinite(plain.S)) and np.all(np.abs(plain.S) < 1.1)
    assert abs(float(plain.S.sum()) - 1) < 0.1

    from SALib.analyze import hdmr
    true_svd = hdmr.svd

    def zeroing_svd(a, *args, **kwargs):
        u, s, vh = true_svd(a, *args, **kwargs)
        return u, np.where(s < 1e-9 * s[0], 0.0, s), vh

    monkeypatch.setattr(hdmr, "svd", zeroing_svd)
    zeroed = rs_hdmr(G, Y, names, K=5, seed=0)
    xr.testing.assert_allclose(plain.S, zeroed.S, rtol=1e-6, atol=1e-9)
    xr.testing.assert_allclose(plain.S_conf, zeroed.S_conf, rtol=1e-6, atol=1e-9)
    assert hdmr.svd is zeroing_svd          # the wrapper restores what it found

    # (SALib alone would read its unfilled matrix here; what it then returns depends
    # on the memory's contents, so no test can assert it.)


def test_ridge_term_must_be_positive():
    X, names = sobol(ISHIGAMI_BOUNDS, 400, seed=0)
    for bad in (0.0, -1.0, float("nan"), 11.0):
        with pytest.raises(ValueError, match="lambdax must lie in"):
            rs_hdmr(X, ishigami(X), names, lambdax=bad)
    with pytest.raises(ValueError, match="m must be an integer"):
        rs_hdmr(X, ishigami(X), names, m=None)


# ------------------------------------------------------------------ grid bias

def _grid_and_space(levels):
    G, names = full_factorial({k: levels for k in ISHIGAMI_BOUNDS})
    G = np.tile(G, (12, 1))        # 27 points repeated to 324 >= 300
    S, _ = sobol(ISHIGAMI_BOUNDS, len(G), seed=3)
    return (rs_hdmr(G, ishigami(G), names, seed=0), rs_hdmr(S, ishigami(S), names, seed=0))


def test_three_level_factorial_bias_reported():
    # The plain 3-level factorial over the bounds, {-pi, 0, pi}, as in the spec:
    # S1 = 0.73 against the true 0.31 (the grid sees sin() only at its zeros, so the
    # output varies at rounding level only and x2 is invisible).
    grid, space = _grid_and_space([-PI, 0.0, PI])
    s1 = float(grid.S.sel(term="x1"))
    assert s1 > 0.6 and abs(s1 - 0.73) < 0.05
    assert abs(float(space.S.sel(term="x1")) - TRUE["x1"]) < 0.05
    cmp = compare_designs(grid, space)
    assert list(cmp.term.values) == ["x1", "x2", "x3"]
    assert float(cmp["diff"].sel(term="x1")) > 0.3
    assert bool(cmp.significant.sel(term="x1")) and bool(cmp.significant.sel(term="x2"))
    assert float(cmp.max_abs_diff) > 0.3
    assert str(cmp.worst_term.values) in ("x1", "x2")
    table = format_comparison(cmp)
    assert "| x1 |" in table and "yes" in table


def test_three_level_midpoint_factorial_bias():
    # Levels at the cell centres: S1 is about right but S2 is overestimated (about 0.67
    # against 0.44) and the x1/x3 interaction mostly missed.
    grid, space = _grid_and_space([-2 * PI / 3, 0.0, 2 * PI / 3])
    cmp = compare_designs(grid, space)
    assert float(cmp["diff"].sel(term="x2")) > 0.15
    assert str(cmp.worst_term.values) == "x2"
    pairs = compare_designs(grid, space, first_order_only=False)
    assert float(pairs["diff"].sel(term="x1/x3")) < -0.1


# ------------------------------------------------------------------ datasets

def _study_dataset(X, names, seed=0):
    rng = np.random.default_rng(seed)
    rpm = np.array([10.0, 30.0, 50.0])
    e, ms, mr, ced = X.T
    dar = np.stack([30 + 0.5 * e * r / 10 + 8 * np.log(ms) / (1 + r / 30) + 25 * np.sqrt(mr)
                    + ced / 5e3 + 0.1 * rng.normal(size=len(e)) for r in rpm], axis=1)
    aor = 25 + 20 * np.sqrt(mr) + ced / 4e3 + 0.2 * rng.normal(size=len(e))
    coords = {n: ("sample", X[:, i], {"units": u})
              for i, (n, u) in enumerate(zip(names, ["1", "1", "1", "J/m^3"]))}
    coords["rpm"] = rpm
    return xr.Dataset(
        {"dar": (("sample", "rpm"), dar, {"units": "deg", "long_name": "dynamic angle of repose"}),
         "aor": ("sample", aor, {"units": "deg", "long_name": "angle of repose"}),
         "status": ("sample", np.array(["ok"] * len(X), dtype=object))},
        coords=coords)


def test_analyze_dataset_with_rpm_and_failures(tmp_path):
    X, names = jenkins2024("drum").sample()
    ds = _study_dataset(X, names)
    ds["dar"][5, 0] = np.nan
    ds["status"][[10, 20, 30]] = "clogged"
    res = analyze_dataset(ds, names, ["dar", "aor"], K=5, seed=1)
    assert res.S.dims == ("measure", "term", "rpm")
    assert list(res.measure.values) == ["dar", "aor"]
    assert res.sizes["term"] == 10 and list(res.rpm.values) == [10.0, 30.0, 50.0]
    assert res.attrs["n_dropped_dar"] == 3 * 3 + 1 and res.attrs["n_dropped_aor"] == 3
    assert int(res.n_used.sel(measure="dar", rpm=10.0)) == 756 - 4
    assert int(res.n_used.sel(measure="dar", rpm=30.0)) == 756 - 3
    assert res.attrs["units_ced"] == "J/m^3" and res.attrs["units_dar"] == "deg"
    assert res.attrs["dims_aor"] == "sample"
    s = res.S.sel(measure="dar")
    # mu_s matters less at higher speed in this synthetic measure
    assert float(s.sel(term="mu_s", rpm=10.0)) > float(s.sel(term="mu_s", rpm=50.0))
    # a measure without rpm is repeated along it
    a = res.S.sel(measure="aor")
    np.testing.assert_allclose(a.sel(rpm=10.0), a.sel(rpm=50.0))
    assert float(a.sel(term="restitution", rpm=10.0)) < 0.01
    # and it matches rs_hdmr on the same samples
    ok = ds.status.values == "ok"
    ref = rs_hdmr(X[ok], ds.aor.values[ok], names, K=5, seed=1)
    np.testing.assert_allclose(a.sel(rpm=30.0).values, ref.S.values)
    path = tmp_path / "sens.nc"
    res.to_netcdf(path)
    back = xr.open_dataset(path)
    xr.testing.assert_allclose(back.S, res.S)
    assert list(back.term.values) == list(res.term.values)
    back.close()


def test_analyze_dataset_too_few_valid_samples():
    X, names = sobol({"restitution": (0.1, 0.9), "mu_s": (0.15, 1), "mu_r": (0.01, 0.7),
                      "ced": (0, 7e4)}, 400, seed=0)
    ds = _study_dataset(X, names)
    ds["aor"][:150] = np.nan
    with pytest.warns(RuntimeWarning, match="'aor'.*at least 300"):
        res = analyze_dataset(ds, names, K=5, seed=0)
    assert set(res.measure.values) == {"dar", "aor"}
    assert np.all(np.isnan(res.S.sel(measure="aor")))
    assert "at least 300" in str(res.error.sel(measure="aor", rpm=10.0).values)
    assert np.all(np.isfinite(res.S.sel(measure="dar")))
    with pytest.raises(ValueError, match="'aor'"):
        analyze_dataset(ds, names, errors="raise", K=5, seed=0)
    with pytest.raises(ValueError, match="'nope'"):
        analyze_dataset(ds, names + ["nope"])


def test_compare_datasets_and_save(tmp_path):
    grid_spec = jenkins2024("drum")
    X, names = grid_spec.sample()
    Xs, _ = sobol(grid_spec.bounds, len(X), seed=2)
    g = analyze_dataset(_study_dataset(X, names), names, K=5, seed=0)
    s = analyze_dataset(_study_dataset(Xs, names), names, K=5, seed=0)
    cmp = compare_designs(g, s)
    assert cmp["diff"].dims == ("measure", "term", "rpm")
    assert cmp.max_abs_diff.dims == ("measure", "rpm")
    # additive smooth measures: same ranking, indices within ~0.1 despite the grid
    assert bool(cmp.same_ranking.all())
    assert float(cmp.max_abs_diff.max()) < 0.15
    cmp.to_netcdf(tmp_path / "cmp.nc")
    assert "| dar | 10.0 | mu_r |" in format_comparison(cmp)


def test_drum_sample_unsteady_at_one_speed_is_still_analysed_at_the_others():
    """The drum's ``steady`` flag (its condition's flag) decides per speed: a sample
    unsteady at 10 rpm is dropped there only, and the flag is not itself a measure."""
    from studies.runner import _records_to_dataset
    from twins import TWINS

    X, names = sobol({"restitution": (0.1, 0.9), "mu_s": (0.15, 1), "mu_r": (0.01, 0.7),
                      "ced": (0, 7e4)}, 400, seed=2)
    rpm = [10.0, 30.0, 50.0]
    rng = np.random.default_rng(3)
    unsteady = X[:, 3] > 5.5e4     # the cohesive samples, as in a real run
    records = []
    for k, (e, ms, mr, ced) in enumerate(X):
        results = [{"rpm": r, "dynamic_angle_deg": 30 + 25 * np.sqrt(mr) + ced / 5e3
                    + 8 * np.log(ms) / (1 + r / 30) + 0.1 * rng.normal(),
                    "steady": not (unsteady[k] and r == 10.0)} for r in rpm]
        records.append({"status": "unsteady" if unsteady[k] else "ok", "results": results})
    ds = _records_to_dataset(records, np.arange(len(X)), X, names, np.zeros(len(X), int),
                             TWINS["drum"], {"rpm": rpm})
    assert ds["dynamic_angle_deg"].attrs["ancillary_variables"] == "steady"
    assert "flag_values" in ds["steady"].attrs
    n_unsteady = int(unsteady.sum())
    assert 40 < n_unsteady < 120
    from studies.report import measures_of
    assert "steady" not in measures_of(ds) and "dynamic_angle_deg" in measures_of(ds)
    res = analyze_dataset(ds, names, ["dynamic_angle_deg"], K=5, seed=0)
    used = res.n_used.sel(measure="dynamic_angle_deg")
    assert int(used.sel(rpm=10.0)) == 400 - n_unsteady
    assert int(used.sel(rpm=30.0)) == int(used.sel(rpm=50.0)) == 400
    # without the flag (status alone), every speed would lose the unsteady samples
    ds["dynamic_angle_deg"].attrs.pop("ancillary_variables")
    old = analyze_dataset(ds, names, ["dynamic_angle_deg"], K=5, seed=0)
    assert int(old.n_used.sel(measure="dynamic_angle_deg", rpm=50.0)) == 400 - n_unsteady
    # so cohesion's index at 50 rpm was biased by dropping the cohesive samples
    s_flag = float(res.S.sel(measure="dynamic_angle_deg", term="ced", rpm=50.0))
    s_status = float(old.S.sel(measure="dynamic_angle_deg", term="ced", rpm=50.0))
    assert s_flag > s_status
