"""The discrepancy workflow (studies/discrepancy.py).

Two layers:
* the numerics on an analytic stand-in for a twin (instant): calibration recovers the
  parameters with honest uncertainties, named trade-offs, residual trend tests, and the
  ranking names each of three hidden mechanisms, and none in the null case;
* the spec's section 6 with the GranuHeap twin itself (``micro`` preset, 2 lift speeds,
  the second held out): "measured" data from the twin with a hidden extension switched
  on (mean of 3 seeds plus noise of studies.discrepancy.NOISE), then the workflow with
  the base model and mu_r free.  Two hidden mechanisms and a null case; what heap data
  can and cannot tell is in the test's docstring.  They share one simulation cache (the
  calibration design is the same), so they run in one xdist group.

The analytic cases pass for noise seed 0 (the test) and 22 of 24 (case, noise seed)
pairs over seeds 0-5: a statistical workflow, not an oracle.
"""

import json
import zlib

import numpy as np
import pytest

from studies import discrepancy
from studies.measured import Measured



# ----------------------------------------------------------------- analytic stand-in
class AnalyticForward:
    """A drum-like response over rpm with seed noise: angle and cohesive index as smooth
    functions of mu_r, mu_s and three extensions with distinct signatures."""

    def __init__(self, measured, fixed, noise=0.3):
        self.measured, self.fixed, self.noise = measured, dict(fixed), noise
        self.n_simulated = 0

    def parameters(self, s):
        p = dict(self.fixed)
        p.update(s)
        return p

    def response(self, p, c, angle):
        x = c / 30.0
        base = (30 + 40 * p["mu_r"] + 8 * p["mu_s"] * x) if angle else \
            (20 + 30 * p["mu_r"] - 6 * p["mu_s"])
        wf = p.get("wall_friction", 1.0)
        base += (-8 * (1 - wf) * x**2) if angle else (3 * (1 - wf))
        base += (2e-4 * p.get("wall_ced", 0.0) * np.exp(-2 * x)) if angle else \
            (-1e-4 * p.get("wall_ced", 0.0))
        base += (10 * p.get("air_drag", 0.0) / 20 * x**3) if angle else 0.0
        return base

    def __call__(self, sets, seeds):
        m = self.measured
        out = np.zeros((len(sets), len(seeds), len(m)))
        for i, s in enumerate(sets):
            p = self.parameters(s)
            for j, sd in enumerate(seeds):
                rng = np.random.default_rng([sd, zlib.crc32(json.dumps(p, sort_keys=True).encode())])
                for o in range(len(m)):
                    out[i, j, o] = self.response(p, m.condition_value[o],
                                                 m.measure[o] == "dynamic_angle_deg") + \
                        rng.normal(0, self.noise)
        self.n_simulated += len(sets) * len(seeds)
        return out


def drum_template(rpms=(10, 20, 30, 40, 50, 60)):
    rows = [(meas, r) for r in rpms for meas in ("dynamic_angle_deg", "cohesive_index")]
    n = len(rows)
    return Measured(np.array(["drum"] * n), np.array([a for a, _ in rows]),
                    np.array(["rpm"] * n), np.array([float(r) for _, r in rows]),
                    np.zeros(n), np.ones(n), np.array(["deg", "px800"] * (n // 2)),
                    np.array([""] * n), source="analytic")


def analytic_case(hidden, noise=0.3, seed=0):
    m = drum_template()
    truth = AnalyticForward(m, dict(discrepancy.DEFAULT_FIXED, mu_r=0.2, mu_s=0.4, **hidden), noise)
    Y = truth([{}], [100, 101, 102])[0]
    rng = np.random.default_rng(seed)
    m.value = Y.mean(axis=0) + rng.normal(0, 0.3, len(m))
    m.uncertainty = np.full(len(m), np.sqrt(0.3**2 + noise**2 / 3))
    return m, AnalyticForward(m, discrepancy.DEFAULT_FIXED, noise)


def test_calibration_recovers_parameters_with_honest_uncertainty():
    m, fwd = analytic_case({})
    cal = discrepancy.calibrate(m, fwd, ["mu_r", "mu_s"], n_rep=3)
    est = dict(zip(cal.free, cal.estimate))
    se = dict(zip(cal.free, cal.stderr))
    assert abs(est["mu_r"] - 0.2) < 3 * se["mu_r"] and abs(est["mu_s"] - 0.4) < 3 * se["mu_s"]
    assert cal.p_value > 0.01 and cal.determined == {"mu_r": "well", "mu_s": "well"}
    assert cal.sim_std.min() > 0.1  # the seed-to-seed spread is estimated, not assumed


def test_trade_off_is_named():
    """With only the cohesive index (both parameters move it along one line), mu_r and
    mu_s are not separately determined: the calibration names the trade-off."""
    m, _ = analytic_case({})
    m = m.select(m.measure == "cohesive_index")
    cal = discrepancy.calibrate(m, AnalyticForward(m, discrepancy.DEFAULT_FIXED), ["mu_r", "mu_s"], n_rep=3)
    assert cal.tradeoffs and {cal.tradeoffs[0]["a"], cal.tradeoffs[0]["b"]} == {"mu_r", "mu_s"}
    assert cal.tradeoffs[0]["correlation"] > 0.8


@pytest.mark.parametrize("hidden, name", [
    ({"wall_friction": 0.5}, "wall friction"),
    ({"wall_ced": 3e4}, "wall cohesion"),
    ({"air_drag": 10.0}, "air drag"),
    ({}, None),
])
def test_analytic_hidden_mechanism_is_named(hidden, name):
    m, fwd = analytic_case(hidden)
    res = discrepancy.diagnose(m, fwd, free=["mu_r", "mu_s"], n_rep=3)
    assert res["chosen"] == name, res["verdict"]
    if name is None:
        assert "no extension warranted" in res["verdict"]
        return
    json.dumps(discrepancy.public(res), allow_nan=False)  # the --json output is strict JSON
    assert res["p_value_base"] < 0.01
    assert res["candidates"][0]["name"] == name
    assert res["p_value_extended"] > 0.01
    assert res["heldout_error_extended"] < res["heldout_error_base"]
    trend = [s for s in res["structure_base"] if s["trend"]]
    assert trend, "a missing mechanism leaves a trend along rpm"


def test_series_that_disagree_are_reported():
    m, fwd = analytic_case({})
    m2 = m.select(np.ones(len(m), bool))
    m2.value = m2.value + 6.0 * (m2.measure == "dynamic_angle_deg")
    both = Measured(*(np.concatenate([getattr(m, k), getattr(m2, k)]) for k in discrepancy.Measured.__dataclass_fields__
                      if k not in ("material", "source")), source="two series")
    both.series = np.array(["a"] * len(m) + ["b"] * len(m))
    cal = discrepancy.calibrate(both, AnalyticForward(both, discrepancy.DEFAULT_FIXED), ["mu_r", "mu_s"], n_rep=2)
    res = discrepancy.series_consistency(both, cal)
    assert res is not None and not res["consistent"]
    assert "cannot both be fitted" in res["verdict"]


def test_series_discrepancy_is_model_free():
    m, _ = analytic_case({})
    two = Measured(*(np.concatenate([getattr(m, k)[:2], getattr(m, k)[:2]])
                     for k in ("instrument", "measure", "condition", "condition_value", "value",
                               "uncertainty", "units", "series")), source="two")
    two.series = np.array(["a", "a", "b", "b"])
    assert discrepancy.series_discrepancy(two)["consistent"]
    two.value = two.value + np.array([0, 0, 10.0, 0])
    res = discrepancy.series_discrepancy(two)
    assert not res["consistent"] and res["pairs"][0]["z"] == pytest.approx(
        -10.0 / np.hypot(two.uncertainty[0], two.uncertainty[2]))


def test_an_extension_that_cannot_be_tested_is_not_chosen():
    """Three conditions and two free base parameters: an extension fits them exactly, no
    condition can be left out to test it, and the verdict says so instead of choosing."""
    m, _ = analytic_case({"air_drag": 30.0})
    m = m.select((m.measure == "dynamic_angle_deg") & np.isin(m.condition_value, [10, 40, 60]))
    res = discrepancy.diagnose(m, AnalyticForward(m, discrepancy.DEFAULT_FIXED), free=["mu_r", "mu_s"], n_rep=3,
                     holdout=np.zeros(len(m), bool))
    assert res["chosen"] is None and res["p_value_base"] < 0.01
    assert "leave no condition to test it" in res["verdict"]
    assert json.loads(json.dumps(discrepancy.public(res), allow_nan=False))["candidates"][0][
        "loco_error"] is None


def test_unmeasurable_observation_is_refused():
    m, fwd = analytic_case({})
    m.value[3] = np.nan
    with pytest.raises(ValueError, match=r"observation 3 \(drum cohesive_index rpm=20\)"):
        discrepancy.calibrate(m, fwd, ["mu_r"], n_rep=2)


def test_holdout_parsing():
    m = drum_template()
    assert discrepancy.default_holdout(m).sum() == 2  # the highest rpm, both measures
    assert discrepancy.parse_holdout(m, ["rpm=10"]).sum() == 2
    with pytest.raises(ValueError, match="matches no observation"):
        discrepancy.parse_holdout(m, ["rpm=11"])


# ----------------------------------------------------------------- the twin itself
@pytest.fixture(scope="module")
def heap_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("discrepancy_cache")


TWIN_CASES = [
    # (hidden extension, fixed ced, the hidden mechanism)
    ({"cohesion_range": 0.03}, 5000.0, "cohesion range"),
    ({"rolling_damping": 0.5}, 0.0, "EPSD rolling damping"),
    ({}, 0.0, None),  # the null case: no hidden extension
]


@pytest.mark.xdist_group("discrepancy")
@pytest.mark.parametrize("hidden, ced, name", TWIN_CASES)
def test_twin_hidden_extension_is_detected(hidden, ced, name, heap_cache, tmp_path):
    """What heap data alone support, asserted: the misfit is detected, the hidden
    mechanism's own simulated sensitivity explains most of it with strong evidence
    (Delta BIC < -6), an extension is chosen and it lowers the error on the held-out lift
    speed; with nothing hidden, nothing is claimed.  NOT asserted, because these data do
    not support it: that the hidden mechanism ranks first.  Four numbers per condition
    (angle, height, mass on the support, bulk density) leave wall friction, rolling
    damping and cohesion range nearly collinear once mu_r has absorbed its share (in the
    cohesion-range case wall friction ranks first: Delta BIC -22.9 against -19.4, and its
    refit ends at its bound); naming the mechanism needs a second instrument, whose cost
    is beyond this suite's budget on two CPU cores: benchmarks/hidden_mechanisms.py runs
    the same cases with the drum twin added (see test_analytic_hidden_mechanism_is_named
    for the ranking itself)."""
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=ced)
    m = discrepancy.synthetic_measured(dict(fixed, mu_r=0.15, **hidden), cache=heap_cache / "truth")
    assert np.all(np.isfinite(m.value))
    fwd = discrepancy.TwinForward(m, "micro", fixed=fixed, cache=heap_cache)
    held = discrepancy.parse_holdout(m, ["lift_mm_s=80"])
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2)
    paths = discrepancy.write_report(m, res, tmp_path)
    assert all(p.exists() for p in paths)
    if name is None:
        assert res["chosen"] is None and res["p_value_base"] > 0.01, res["verdict"]
        assert "no extension warranted" in res["verdict"]
        return
    assert res["p_value_base"] < 0.01  # the misfit is detected
    row = next(c for c in res["candidates"] if c["name"] == name)
    assert row["delta_bic"] < -6.0 and row["explained_share"] > 0.5, row
    assert res["chosen"] is not None
    assert res["heldout_error_extended"] < res["heldout_error_base"]


@pytest.mark.xdist_group("discrepancy")
def test_twin_hidden_shape_is_absorbed_by_rolling_friction(heap_cache, tmp_path):
    """Elongated particles (AR 2 clumps, mu_r 0.15) measured, spheres as the base model,
    mu_r free, heap data alone (``micro``, lift 40 and 80 mm/s, 80 held out).  What these
    data support, asserted: nothing.  The spheres' rolling friction absorbs the shape
    (fitted 0.32 +- 0.02, twice the truth, p = 0.28), so the fit looks fine, no extension
    is warranted and the shape candidate explains none of the (noise-sized) residual.
    This is the reason rolling friction stands in for shape in DEM (Jenkins 2024, Sect.
    5.6.4) and why a calibrated mu_r is an effective value: telling shape from rolling
    friction needs a second instrument (benchmarks/hidden_mechanisms.py, case
    ``shape``)."""
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=0.0)
    m = discrepancy.synthetic_measured(dict(fixed, mu_r=0.15, aspect_ratio=2.0),
                                       cache=heap_cache / "truth-shape")
    fwd = discrepancy.TwinForward(m, "micro", fixed=fixed, cache=heap_cache)
    held = discrepancy.parse_holdout(m, ["lift_mm_s=80"])
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2)
    assert res["p_value_base"] > 0.01 and res["chosen"] is None, res["verdict"]
    mu_r = res["base"]["estimate"]["mu_r"]
    assert mu_r > 1.5 * 0.15, mu_r
    shape = next(c for c in res["candidates"] if c["name"] == "particle shape (aspect ratio)")
    assert not shape["delta_bic"] < -6.0

