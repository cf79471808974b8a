"""The discrepancy workflow (studies/discrepancy.py).

Two layers:
* the numerics on an analytic stand-in for a twin (instant): calibration recovers the
  parameters with honest uncertainties, named trade-offs, residual trend tests, and the
  ranking names each of three hidden mechanisms, and none in the null case;
* the spec's section 6 with the GranuHeap twin itself (``micro`` preset, 2 lift speeds,
  the second held out): "measured" data from the twin with a hidden extension switched
  on (mean of 3 seeds plus noise of studies.discrepancy.NOISE), then the workflow with
  the base model and mu_r free: cohesion range detected, rolling damping and particle
  shape absorbed by rolling friction, and a null case; what heap data can and cannot
  tell is in each test's docstring.  They share one simulation cache (the calibration
  design is the same), so they run in one xdist group.

The four cases of test_analytic_hidden_mechanism_is_named pass every assertion for noise
seed 0 (the test) and for 23 of the 24 (case, noise seed) pairs over seeds 0-5 (re-counted
2026-12-17). In the other one (wall friction, seed 2) wall cohesion ranks first by Delta
BIC, -101.4 against -80.8, and is rejected for its held-out prediction, so wall friction
is still the one chosen: a statistical workflow, not an oracle.
"""

import json
import zlib
from types import SimpleNamespace

import numpy as np
import pytest

from studies import discrepancy
from studies.measured import Measured



# ----------------------------------------------------------------- analytic stand-in
class AnalyticForward:
    """A drum-like response over rpm with seed noise: angle and cohesive index as smooth
    functions of mu_r, mu_s and three extensions with distinct signatures, and a fourth,
    rolling damping, that acts exactly like more rolling friction."""

    def __init__(self, measured, fixed, noise=0.3, resolution=1.0):
        self.measured, self.fixed, self.noise = measured, dict(fixed), noise
        self.resolution = resolution  # below 1: a coarse model, its speed dependence weak
        self.n_simulated = self.n_requested = 0

    def seconds_per_world(self, inst, sets, seeds):
        return 0.0                    # instant

    def at_presets(self, preset):
        return AnalyticForward(self.measured, self.fixed, self.noise, resolution=1.0)

    def parameters(self, s):
        p = dict(self.fixed)
        p.update(s)
        return p

    def for_observations(self, measured):
        return AnalyticForward(measured, self.fixed, self.noise, self.resolution)

    def response(self, p, c, angle):
        x = c / 30.0
        mu_r = p["mu_r"] + 0.2 * p.get("rolling_damping", 0.0)
        base = (30 + 40 * mu_r + 8 * p["mu_s"] * x) if angle else (20 + 30 * mu_r - 6 * p["mu_s"])
        wf = p.get("wall_friction", 1.0)
        base += (-8 * (1 - wf) * x**2) if angle else (3 * (1 - wf))
        base += (2e-4 * p.get("wall_ced", 0.0) * np.exp(-2 * x)) if angle else \
            (-1e-4 * p.get("wall_ced", 0.0))
        base += (10 * p.get("air_drag", 0.0) / 20 * x**3) if angle else 0.0
        base += (-6 * (1 - self.resolution) * x**2) if angle else 0.0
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
        self.n_requested += len(sets) * len(seeds)
        return out


def drum_template(rpms=(10, 20, 30, 40, 50, 60)):
    rows = [(meas, r) for r in rpms for meas in ("dynamic_angle_deg", "cohesive_index")]
    n = len(rows)
    return Measured(np.array(["drum"] * n), np.array([a for a, _ in rows]),
                    np.array(["rpm"] * n), np.array([float(r) for _, r in rows]),
                    np.zeros(n), np.ones(n), np.array(["deg", "px800"] * (n // 2)),
                    np.array([""] * n), source="analytic")


def analytic_case(hidden, noise=0.3, seed=0, rpms=(10, 20, 30, 40, 50, 60)):
    m = drum_template(rpms)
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


class SaturatingForward:
    """Heap-like observations that saturate with mu_r, as the sphere heap's angle does
    above mu_r 0.3 (each rises as 1 - exp(-mu_r / 0.1)), with seed noise."""

    BASE = {"angle_of_repose_deg": (24.0, 25.0), "heap_height_mm": (6.0, 9.0),
            "heap_mass_g": (2.5, 3.5), "bulk_density_kg_m3": (560.0, -40.0)}

    def __init__(self, measured, noise=0.003):
        self.measured, self.noise = measured, noise
        self.n_simulated = 0

    def parameters(self, s):
        return {**discrepancy.DEFAULT_FIXED, **s}

    def mean(self, p):
        rise = 1 - np.exp(-p["mu_r"] / 0.1)
        return np.array([self.BASE[m][0] + self.BASE[m][1] * rise for m in self.measured.measure])

    def __call__(self, sets, seeds):
        out = []
        for s in sets:
            p = self.parameters(s)
            rows = []
            for sd in seeds:
                rng = np.random.default_rng(zlib.crc32(json.dumps([p, sd], sort_keys=True).encode()))
                rows.append(self.mean(p) * (1 + self.noise * rng.normal(size=len(self.measured))))
            out.append(rows)
        self.n_simulated += len(sets) * len(seeds)
        return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_calibration_finds_the_knee_of_a_saturating_response(seed):
    """A quadratic over mu_r 0.01-0.5 cannot follow a response that saturates, and its
    minimum can miss the knee at 0.3 (for design seed 0: 0.38 +- 0.09 with chi^2 15.5 on 6
    degrees of freedom before the fix, 0.299 +- 0.013 with chi^2 0.3 after); the simulated
    design point that fits best is then refined and confirmed too. Seen with the heap twin: a clump heap's effective mu_r came out 0.44
    in one of five replications, where direct simulation gives chi^2 5.6 at 0.25 against
    20.6 at 0.45."""
    m = discrepancy.heap_template()
    fwd = SaturatingForward(m)
    m.value = fwd.mean(fwd.parameters({"mu_r": 0.3}))
    m.uncertainty = 0.01 * np.abs(m.value)
    cal = discrepancy.calibrate(m, fwd, ["mu_r"], n_rep=3, seed=seed)
    assert abs(cal.estimate[0] - 0.3) < 3 * cal.stderr[0], (cal.estimate, cal.stderr)
    assert cal.p_value > 0.5       # the model is exact: chi^2 is the small seed noise only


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


class ShapelessForward(AnalyticForward):
    """The stand-in with a twin that cannot set up elongated particles (NaN, and why)."""

    def __call__(self, sets, seeds):
        out = super().__call__(sets, seeds)
        out[[self.parameters(s).get("aspect_ratio", 1.0) > 1.0 for s in sets]] = np.nan
        return out

    def failure(self, params, seeds):
        return "drum: could not place 278 particles" if params.get("aspect_ratio", 1) > 1 \
            else ""


def test_a_candidate_that_cannot_be_simulated_is_reported_not_ranked(tmp_path):
    """Its probe gave nothing, so it is listed as not tested, with the twin's reason, in
    the verdict and the report, instead of being ranked as a mechanism without effect;
    the diagnosis still names the hidden one."""
    m, _ = analytic_case({"wall_friction": 0.5})
    res = discrepancy.diagnose(m, ShapelessForward(m, discrepancy.DEFAULT_FIXED),
                               free=["mu_r", "mu_s"], n_rep=3)
    assert res["chosen"] == "wall friction"
    assert res["untested"] == [{"name": "particle shape (aspect ratio)",
                                "parameter": "aspect_ratio",
                                "reason": "drum: could not place 278 particles"}]
    assert "aspect_ratio" not in [c["parameter"] for c in res["candidates"]]
    assert len(res["candidates"]) == len(discrepancy.CANDIDATES) - 1
    assert "particle shape (aspect ratio) not tested (drum: could not place" in res["verdict"]
    discrepancy.write_report(m, res, tmp_path)
    assert "Not tested: particle shape (aspect ratio) (aspect_ratio): drum: could not " \
        "place 278 particles." in (tmp_path / "report.md").read_text()


def test_the_strong_evidence_edge_predicts_what_the_data_can_detect(tmp_path):
    """Each candidate row says how far from its null the mechanism would have to be for
    these data to give strong evidence.  From the null case's data: wall friction 1.3
    times that far is chosen with strong evidence, half as far is not strong (measured
    2026-12-24: edge 0.857 from the null 1; Delta BIC -2.9 at half, -6.6 at 0.8 times,
    -14.5 at 1.2 times)."""
    m, fwd = analytic_case({})
    res = discrepancy.diagnose(m, fwd, free=["mu_r", "mu_s"], n_rep=3)
    edge = {c["name"]: c["detectable_beyond"] for c in res["candidates"]}
    assert 0.5 < edge["wall friction"] < 1.0                     # below the null, 1
    assert edge["wall cohesion"] > 0 and edge["cohesion range"] > 0
    discrepancy.write_report(m, res, tmp_path)
    assert "strong evidence beyond" in (tmp_path / "report.md").read_text()
    t = edge["wall friction"]
    far = discrepancy.diagnose(*analytic_case({"wall_friction": 1 - 1.3 * (1 - t)}),
                               free=["mu_r", "mu_s"], n_rep=3)
    near = discrepancy.diagnose(*analytic_case({"wall_friction": 1 - 0.5 * (1 - t)}),
                                free=["mu_r", "mu_s"], n_rep=3)
    row = lambda r: next(c for c in r["candidates"] if c["name"] == "wall friction")  # noqa: E731
    assert far["chosen"] == "wall friction"
    assert row(far)["delta_bic"] < discrepancy.STRONG_DELTA_BIC < row(near)["delta_bic"]


def test_a_rival_within_2_is_named_however_weak():
    """Two candidates with almost the same small effect: neither has strong evidence, and
    the best names the other as indistinguishable all the same."""
    n = 8
    m = drum_template((10, 20, 30, 40))
    rng = np.random.default_rng(1)
    s1 = np.linspace(-1.0, 1.0, n) ** 2
    s2 = s1 + rng.normal(0, 0.02, n)
    cal = discrepancy.Calibration(
        dict(discrepancy.DEFAULT_FIXED), ["mu_r"], np.array([0.2]), np.array([0.01]),
        np.eye(1), np.zeros(n), np.zeros(n), np.ones(n), np.ones(n, bool), 0.0, n - 1, 0.5,
        jacobian=np.ones((n, 1)))
    m.value = 1.2 * (s1 - s1.mean()) + rng.normal(0, 0.3, n)
    cal.chi2 = float(np.sum(m.value ** 2))
    S = np.zeros((len(discrepancy.CANDIDATES), n))
    S[0], S[1] = s1 / 0.5, s2 / 0.5       # per unit of the probe step
    rows, chosen = discrepancy.rank_candidates(m, cal, S)
    assert chosen is None and -6 < rows[0]["delta_bic"] < 0
    names = {rows[0]["name"], *rows[0]["ambiguous_with"]}
    assert {"wall friction", "EPSD rolling damping"} <= names


def test_a_chosen_extension_names_the_rivals_it_does_not_exclude():
    """The chosen candidate's verdict names a rival within 2 as indistinguishable and one
    2 to 6 behind as not excluded (the size-distribution case at heap ``small``: shape
    chosen with the true width 3.1 behind); one 6 or more behind is not named."""
    rows = [{"name": "particle shape (aspect ratio)", "parameter": "aspect_ratio",
             "delta_bic": -13.2},
            {"name": "wall friction", "parameter": "wall_friction", "delta_bic": -11.5},
            {"name": "size distribution width", "parameter": "psd_width", "delta_bic": -10.1},
            {"name": "cohesion range", "parameter": "cohesion_range", "delta_bic": -3.6}]
    base = SimpleNamespace(p_value=6e-4)
    ext = SimpleNamespace(params={"aspect_ratio": 1.197}, stderr=np.array([0.01, 0.018]),
                          p_value=0.3, surface=None)
    text = discrepancy._verdict(rows, rows[0], [], base, ext, 0.01)
    assert text.startswith("particle shape (aspect ratio) (aspect_ratio = 1.197 +- 0.018 "
                           "after recalibration) explains the misfit best")
    assert "wall friction fit(s) the data almost as well" in text
    assert "size distribution width (3.1 behind) not excluded" in text
    assert "cohesion range" not in text


def test_an_extension_that_worsens_the_heldout_prediction_is_not_the_cause():
    """Air drag hidden, but the held-out 60 rpm angle is 15 deg lower than the truth (a
    faulty measurement): air drag still explains the calibration speeds, but recalibrated
    it predicts 60 rpm worse than the base model, so it is reported, and not as the
    cause."""
    m, fwd = analytic_case({"air_drag": 10.0})
    held = discrepancy.parse_holdout(m, ["rpm=60"])
    m.value[held & (m.measure == "dynamic_angle_deg")] -= 15.0
    res = discrepancy.diagnose(m, fwd, free=["mu_r", "mu_s"], n_rep=3, holdout=held)
    assert res["candidates"][0]["name"] == "air drag"
    rejected = {r["name"]: r for r in res["rejected"]}
    assert "air drag" in rejected and res["chosen"] != "air drag"
    assert rejected["air drag"]["heldout_error"] > rejected["air drag"]["heldout_error_base"]
    assert "air drag absorbs the calibration misfit" in res["verdict"]
    assert "not reported as the cause" in res["verdict"]


def test_a_parameter_that_absorbs_a_mechanism_is_called_effective():
    """Rolling damping moves the stand-in exactly as rolling friction does: hidden, it is
    absorbed into mu_r (fitted near 0.2 + 0.2 x 0.5 = 0.3), the fit looks fine, and the
    report calls mu_r effective, naming rolling damping, while mu_s stays measured."""
    m, fwd = analytic_case({"rolling_damping": 0.5})
    res = discrepancy.diagnose(m, fwd, free=["mu_r", "mu_s"], n_rep=3)
    assert res["p_value_base"] > 0.01 and res["chosen"] is None
    assert res["base"]["estimate"]["mu_r"] == pytest.approx(0.3, abs=0.03)
    eff = res["effective"]["parameters"]
    assert eff["mu_s"]["status"] == "measured" and eff["mu_r"]["status"] == "effective"
    alias = {a["name"]: a for a in eff["mu_r"]["aliases"]}["EPSD rolling damping"]
    assert alias["orthogonal_fraction"] < 0.1
    assert alias["shift"]["mu_r"] == pytest.approx(0.2 * 0.5, rel=0.1)  # per probe step 0.5
    note = discrepancy.effective_notes(res["effective"], res["base"]["parameters"])[0]
    assert note.startswith("mu_r = 0.3") and "effective value, not a measured one" in note


def test_the_suggested_measurement_names_the_hidden_mechanism():
    """Wall cohesion hidden, the drum measured at 20-50 rpm only: wall cohesion and wall
    friction fit these data equally well (Delta BIC within 2).  The plan ranks the drum's
    unmeasured speeds: the two lowest, 2 and 5 rpm (where the wall-cohesion term is
    largest), lead and tell them apart, which the data cannot; once the first suggestion
    is measured (the same truth, new noise), wall cohesion is named first and chosen, far
    ahead of wall friction.  (The two lead by near-equal scores, 67.1 and 66.0 with 10 rpm
    at 65.6, and which comes first has depended on the machine's floating-point paths: 2
    led on an Intel Xeon, 5 on an AMD EPYC with the same code; the test takes the
    suggestion as given.  Noise seed 0: the tie is this test's premise, and the seed 2
    used before 2026-12-17 no longer ties once the calibration refines its best simulated
    point too, which lowers the base chi^2 from 47.8 to 37.2 at seed 0 and from 45.9 to
    41.8 at seed 2.)"""
    hidden, rpms = {"wall_ced": 2e4}, (20, 25, 30, 40, 50)
    m, fwd = analytic_case(hidden, rpms=rpms, seed=0)
    res = discrepancy.diagnose(m, fwd, free=["mu_r", "mu_s"], n_rep=3,
                               holdout=np.zeros(len(m), bool))
    top = res["candidates"][0]
    assert {top["name"], *top["ambiguous_with"]} >= {"wall cohesion", "wall friction"}
    sug = discrepancy.suggest_measurements(m, fwd, res)
    assert [x["name"] for x in sug["models"]][:1] == ["base model"]
    assert {"wall cohesion", "wall friction"} <= {x["name"] for x in sug["models"]}
    opts = sug["options"]
    assert {o["value"] for o in opts} == {2.0, 5.0, 10.0, 15.0, 60.0}
    assert all(o["measurable"] for o in opts)
    keys = [(o["n_separated"], o["score"]) for o in opts]
    assert keys == sorted(keys, reverse=True)
    pair = lambda table: next(p for p in table if {p["a"], p["b"]} ==  # noqa: E731
                              {"wall cohesion", "wall friction"})
    first = opts[0]
    assert {o["value"] for o in opts[:2]} == {2.0, 5.0}
    assert all(pair(o["pairs"])["separated"] for o in opts[:2])
    assert not pair(sug["current"])["separated"]
    assert first["bench_minutes"] == 3.0 and first["simulations"] > 0
    assert sug["verdict"].startswith(f"measure drum at rpm = {first['value']:g} next: with it")
    extra, _ = analytic_case(hidden, seed=12, rpms=(first["value"],))
    both = m + extra
    res2 = discrepancy.diagnose(both, fwd.for_observations(both), free=["mu_r", "mu_s"],
                                n_rep=3, holdout=np.zeros(len(both), bool))
    assert res2["candidates"][0]["name"] == "wall cohesion" == res2["chosen"]
    rival = next(c for c in res2["candidates"] if c["name"] == "wall friction")
    assert rival["delta_bic"] - res2["candidates"][0]["delta_bic"] > 10


@pytest.mark.parametrize("resolution", [0.5, 1.0])
def test_resolution_check_names_the_coarse_model(resolution):
    """Data from the stand-in at full resolution, the model at ``resolution``: at 0.5 it
    lacks part of the speed dependence (as the coarse MCC drum does), the base model
    misfits and the rerun at the finer preset shrinks the misfit beyond the noise: the
    verdict is the coarse model.  At 1.0 the finer preset changes nothing."""
    m, _ = analytic_case({})
    fwd = AnalyticForward(m, discrepancy.DEFAULT_FIXED, 0.3, resolution=resolution)
    res = discrepancy.diagnose(m, fwd, free=["mu_r", "mu_s"], n_rep=3)
    chk = discrepancy.resolution_check(m, fwd, res, presets={"drum": "finer"})
    if resolution < 1:
        assert res["p_value_base"] < 0.01
        assert chk["coarse_model"] and chk["change_p_value"] < 0.01
        assert chk["chi2_fine"] < 0.2 * chk["chi2_coarse"]
        assert chk["verdict"].startswith("the coarse model")
        angle = next(t for t in chk["trends"] if t["measure"] == "dynamic_angle_deg")
        assert abs(angle["slope_fine"]) < abs(angle["slope_coarse"])
    else:
        assert not chk["coarse_model"] and chk["change_p_value"] > 0.01
        assert chk["verdict"].startswith("not the resolution")


def test_measurement_options_list_what_is_not_measured():
    """The plan's options: each instrument's planned condition values not yet measured,
    and one run of each instrument without a condition that the data lack, with the
    measures the data use (or all of the instrument's own)."""
    m = discrepancy.heap_template((40.0, 80.0))
    opts = discrepancy.measurement_options(m, ["heap", "bulk-box", "drum"])
    heap = [o for o in opts if o["instrument"] == "heap"]
    assert [o["value"] for o in heap] == [10.0, 20.0, 60.0, 120.0]
    assert set(heap[0]["measures"]) == {"angle_of_repose_deg", "heap_height_mm",
                                        "heap_mass_g", "bulk_density_kg_m3"}
    box = [o for o in opts if o["instrument"] == "bulk-box"]
    assert len(box) == 1 and box[0]["condition"] == "" and np.isnan(box[0]["value"])
    assert box[0]["measures"] == ["bulk_density_kg_m3"]
    assert [o["value"] for o in opts if o["instrument"] == "drum"] == \
        [2.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    with pytest.raises(ValueError, match="instrument 'granuflow' has no twin"):
        discrepancy.measurement_options(m, ["granuflow"])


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


def test_every_measure_has_a_stated_noise():
    """synthetic_measured adds NOISE to every measure a template names, so each measure
    of each twin needs an entry (the drum's bed_angle_deg once lacked one)."""
    from studies.measured import MEASURES
    missing = [(t, m) for t, table in MEASURES.items() for m in table
               if m not in discrepancy.NOISE]
    assert missing == []
    assert all(v > 0 for v in discrepancy.NOISE.values())


def test_holdout_parsing():
    m = drum_template()
    assert discrepancy.default_holdout(m).sum() == 2  # the highest rpm, both measures
    assert discrepancy.parse_holdout(m, ["rpm=10"]).sum() == 2
    with pytest.raises(ValueError, match="matches no observation"):
        discrepancy.parse_holdout(m, ["rpm=11"])


def test_a_copied_cache_is_found_whatever_the_last_bits(tmp_path):
    """A cache key rounds its floats to 10 significant digits: a preset whose values
    differ in their last bits (another machine's libraries computing a log-normal size
    distribution) finds the same simulations, a parameter that differs by 1e-6 does not,
    and rows written under the older exact keys are still read."""
    import dataclasses

    m = discrepancy.heap_template()
    params = dict(discrepancy.DEFAULT_FIXED, mu_r=0.15)
    here = discrepancy.TwinForward(m, "micro", fixed=params, cache=tmp_path)
    there = discrepancy.TwinForward(m, "micro", fixed=params)
    preset = there.presets["heap"]
    fractions = tuple(f * (1 + 2**-52) for f in preset.sizes.fractions)
    there.presets["heap"] = dataclasses.replace(
        preset, dt=preset.dt * (1 - 2**-52),
        sizes=dataclasses.replace(preset.sizes, fractions=fractions))
    assert there.presets["heap"] != preset
    key = here._pair_key("heap", params, 7)
    assert there._pair_key("heap", params, 7) == key
    assert here._pair_key("heap", dict(params, mu_r=0.15 * (1 + 1e-6)), 7) != key
    assert here._pair_key("heap", params, 8) != key
    legacy = discrepancy._legacy_key(here._pair("heap", params, 7))
    assert legacy != key
    row = {"key": legacy, "values": {"angle_of_repose_deg": [30.0, 31.0]},
           "instrument": "heap", "status": "ok", "wall_s": 2.0}
    (tmp_path / "simulations.jsonl").write_text(json.dumps(row) + "\n")
    again = discrepancy.TwinForward(m, "micro", fixed=params, cache=tmp_path)
    assert again._cached("heap", params, 7)["values"] == row["values"]
    assert again._cached("heap", params, 8) is None
    # the row read under its old key is now also under the rounded one: found elsewhere
    elsewhere = discrepancy.TwinForward(m, "micro", fixed=params, cache=tmp_path)
    elsewhere.presets["heap"] = there.presets["heap"]
    assert elsewhere._cached("heap", params, 7)["values"] == row["values"]
    assert len((tmp_path / "simulations.jsonl").read_text().splitlines()) == 2


def test_a_set_the_twin_cannot_set_up_fails_alone_and_its_batch_runs(monkeypatch, tmp_path):
    """A batch the twin refuses to set up (a ValueError, as the drum's "could not place
    278 particles" for elongated clumps at a coarse preset) is split until the refused
    set is alone: the other sets' pairs are simulated once each, the refused set's are
    NaN with its reason, and a rerun from the cache asks the twin for nothing."""
    import dataclasses

    calls = []

    def run_batch(sets, conditions=None, preset=None, seeds=0, device=None):
        refused = any(s.get("aspect_ratio", 1.0) > 1.0 for s in sets)
        calls.append((len(sets), refused))
        if refused:
            raise ValueError("could not place 278 particles without overlaps in the drum")
        return [{"status": "ok", "mu_r": s["mu_r"]} for s in sets]

    heap = discrepancy.TWINS["heap"]
    monkeypatch.setitem(discrepancy.TWINS, "heap", dataclasses.replace(
        heap, run_batch=run_batch, values=lambda r, m: [r["mu_r"]] * 2))
    m = discrepancy.heap_template()
    sets = [{"mu_r": 0.1}, {"mu_r": 0.2}, {"mu_r": 0.3, "aspect_ratio": 2.0}, {"mu_r": 0.4}]
    fwd = discrepancy.TwinForward(m, "micro", cache=tmp_path)
    Y = fwd(sets, [0, 1])
    assert np.isnan(Y[2]).all()
    np.testing.assert_array_equal(Y[[0, 1, 3]], np.array([0.1, 0.2, 0.4])[:, None, None]
                                  * np.ones((3, 2, len(m))))
    assert calls[0] == (8, True)
    assert sum(n for n, refused in calls if not refused) == 6   # each good pair once
    assert (2, True) in calls                       # the refused set alone, both seeds
    assert "could not place 278" in fwd.failure(sets[2], [0, 1])
    assert fwd.failure(sets[0], [0, 1]) == ""
    again = discrepancy.TwinForward(m, "micro", cache=tmp_path)
    n = len(calls)
    np.testing.assert_array_equal(again(sets, [0, 1]), Y)
    assert len(calls) == n and "heap: could not place" in again.failure(sets[2], [1])
    # a request of nothing but refused sets is the inputs' fault: said, and not cached;
    # beside cached sets that can be simulated (a resumed probe batch) it is not
    refused = {"mu_r": 0.5, "aspect_ratio": 2.0}
    with pytest.raises(ValueError, match="could not place 278"):
        again([refused], [0])
    assert again._cached("heap", again.parameters(refused), 0) is None
    assert np.isnan(again([{"mu_r": 0.1}, refused], [0])[1]).all()


def test_a_pair_asked_at_a_new_condition_is_simulated_there_only(monkeypatch, tmp_path):
    """A suggestion followed (a new lift speed added to the data) re-asks every pair at
    all speeds: only the new speed is simulated, the others come from the cache, the
    values are those of a run at all speeds, and a rerun from the cache asks for
    nothing; a set never seen is simulated at every speed."""
    import dataclasses

    calls = []

    def run_batch(sets, conditions=None, preset=None, seeds=0, device=None):
        speeds = list(conditions["lift_mm_s"])
        calls.append((len(sets), speeds))
        return [{"status": "ok", "v": [100 * s["mu_r"] + v + sd for v in speeds]}
                for s, sd in zip(sets, seeds)]

    heap = discrepancy.TWINS["heap"]
    monkeypatch.setitem(discrepancy.TWINS, "heap", dataclasses.replace(
        heap, run_batch=run_batch, values=lambda r, m: r["v"]))
    measures = ["angle_of_repose_deg", "heap_height_mm"]
    first = discrepancy.instrument_template("heap", [40.0, 80.0], measures)
    sets = [{"mu_r": 0.1}, {"mu_r": 0.2}]
    fwd = discrepancy.TwinForward(first, "micro", cache=tmp_path)
    fwd(sets, [0, 1])
    assert calls == [(4, [40.0, 80.0])]
    both = first + discrepancy.instrument_template("heap", [10.0], measures)
    then = fwd.for_observations(both)
    Y = then(sets + [{"mu_r": 0.3}], [0, 1])
    assert calls[1:] == [(4, [10.0]), (2, [10.0, 40.0, 80.0])]
    expect = (100 * np.array([0.1, 0.2, 0.3])[:, None, None] + both.condition_value
              + np.array([0, 1])[None, :, None])
    np.testing.assert_allclose(Y, expect, rtol=0, atol=1e-12)
    again = discrepancy.TwinForward(both, "micro", cache=tmp_path)
    np.testing.assert_array_equal(again(sets + [{"mu_r": 0.3}], [0, 1]), Y)
    assert len(calls) == 3
    assert 0 < again.seconds_per_world("heap", sets, [0, 1]) < 1
    # rows of an older cache (no set key) serve a new condition too, once read
    rows = [json.loads(line) for line in (tmp_path / "simulations.jsonl").read_text()
            .splitlines()]
    old = [{k: v for k, v in r.items() if k not in ("set_key", "run_conditions")}
           for r in rows if r["run_conditions"] == [40.0, 80.0]]
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "simulations.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in old))
    before = discrepancy.TwinForward(first, "micro", cache=tmp_path / "old")
    np.testing.assert_array_equal(before(sets, [0, 1]), Y[:2, :, :len(first)])
    np.testing.assert_array_equal(before.for_observations(both)(sets, [0, 1]), Y[:2])
    assert calls[3:] == [(4, [10.0])]


def test_the_real_drum_refuses_elongated_clumps_at_a_coarse_preset_alone():
    """Rigid clumps of aspect ratio 2 do not fit the drum's loose start at ``tiny:cg1.5``
    (6.75 mm spheres; measured 2026-12-24): the diagnosis's forward model gives their set
    NaN with the twin's one-line reason, naming world, seed and preset, and the spheres
    beside them in the same request their dynamic angle."""
    m = discrepancy.instrument_template("drum", [20.0], ["dynamic_angle_deg"])
    fwd = discrepancy.TwinForward(m, {"drum": "tiny:cg1.5"})
    Y = fwd([{}, {"aspect_ratio": 2.0}], [0])
    assert 20.0 < Y[0, 0, 0] < 80.0 and np.isnan(Y[1, 0, 0])
    assert fwd.failure({"aspect_ratio": 2.0}, [0]) == (
        "drum fill, world 0 (seed 0, aspect ratio 2) at preset tiny:cg1.5: could not place "
        "278 particles without overlaps in the drum (solid fraction too high)")


# ----------------------------------------------------------------- the twin itself
@pytest.fixture(scope="module")
def heap_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("discrepancy_cache")


TWIN_CASES = [
    # (hidden extension, fixed ced, the hidden mechanism)
    ({"cohesion_range": 0.03}, 5000.0, "cohesion range"),
    ({}, 0.0, None),  # the null case: no hidden extension
]
# The cohesive case (fixed ced 5e3) shares no simulation with the tests at ced 0, only
# with the measurement plan's test, which reads its cache: those two run in one group,
# the others in another, so that the two test processes share the work more evenly.
COHESIVE = pytest.mark.xdist_group("discrepancy-cohesive")
AT_CED_0 = pytest.mark.xdist_group("discrepancy")


@pytest.mark.parametrize("hidden, ced, name", [pytest.param(*TWIN_CASES[0], marks=COHESIVE),
                                                pytest.param(*TWIN_CASES[1], marks=AT_CED_0)])
def test_twin_hidden_extension_is_detected(hidden, ced, name, heap_cache, tmp_path):
    """What heap data alone support, asserted: the misfit is detected, the hidden
    mechanism's own simulated sensitivity explains most of it with strong evidence
    (Delta BIC < -6), an extension is chosen and it lowers the error on the held-out lift
    speed; with nothing hidden, nothing is claimed.  NOT asserted, because these data do
    not support it: that the hidden mechanism ranks first.  Four numbers per condition
    (angle, height, mass on the support, bulk density) leave wall friction and cohesion
    range nearly collinear once mu_r has absorbed its share (wall friction ranks first:
    Delta BIC -22.9 against -19.4, and its refit ends at its bound); naming the mechanism
    needs another measurement (test_twin_plan_separates_what_heap_data_cannot) or a
    second instrument, whose cost is beyond this suite's budget on two CPU cores:
    benchmarks/hidden_mechanisms.py runs the same cases with the drum twin added (see
    test_analytic_hidden_mechanism_is_named for the ranking itself).  Rolling damping
    hidden is test_twin_hidden_rolling_damping_is_absorbed_by_rolling_friction."""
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


@AT_CED_0
def test_twin_hidden_shape_is_absorbed_by_rolling_friction(heap_cache, tmp_path):
    """Elongated particles (AR 2 clumps, mu_r 0.15) measured, spheres as the base model,
    mu_r free, heap data alone (``micro``, lift 40 and 80 mm/s, 80 held out).  What these
    data support, asserted: nothing.  The spheres' rolling friction absorbs the shape
    (fitted 0.215 +- 0.014, 4.5 standard errors above the truth, p = 0.28; 0.32 +- 0.02
    on an Intel Xeon before 2026-12-17, where the chaotic heaps went elsewhere and the
    calibration, before it refined its best simulated point too, could end on the far
    side of the sphere heap's saturation; five replications with fresh seeds give
    0.215-0.239 in four, and 0.37 where the truth's heaps came out on the plateau:
    benchmarks/RESULTS.md), so the fit looks fine, no extension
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
    # only the shape candidate is probed: with the base misfit not significant nothing is
    # chosen whatever the candidates, and each candidate's evidence is its own
    shape_only = [c for c in discrepancy.CANDIDATES if c.name == "particle shape (aspect ratio)"]
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2,
                               candidates=shape_only)
    assert res["p_value_base"] > 0.01 and res["chosen"] is None, res["verdict"]
    mu_r = res["base"]["estimate"]["mu_r"]
    se = res["base"]["stderr"]["mu_r"]
    assert mu_r - 0.15 > 3.0 * se, (mu_r, se)
    shape, = res["candidates"]
    assert shape["name"] == "particle shape (aspect ratio)"
    assert not shape["delta_bic"] < -6.0



@AT_CED_0
def test_twin_hidden_rolling_damping_is_absorbed_by_rolling_friction(heap_cache):
    """EPSD rolling damping 0.5 hidden (mu_r 0.15), mu_r free, heap data alone
    (``micro``, lift 40 and 80 mm/s, 80 held out).  What these data support, asserted:
    the misfit is detected, but rolling friction takes the damping up: fitted 0.46 +-
    0.02, on the sphere heap's plateau (its angle saturates above 0.3) near the bound
    0.5, and no candidate explains what is left (the best Delta BIC is -0.1), so nothing
    is claimed.  Before 2026-12-17 the calibration stopped at 0.36 with chi^2 26 instead of
    15; candidates then explained its leftover (wall friction -21.6, rolling damping
    -18.3), and this case passed as 'detected'.  That was the calibration's misfit, not
    the data's (benchmarks/RESULTS.md)."""
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=0.0)
    m = discrepancy.synthetic_measured(dict(fixed, mu_r=0.15, rolling_damping=0.5),
                                       cache=heap_cache / "truth")
    fwd = discrepancy.TwinForward(m, "micro", fixed=fixed, cache=heap_cache)
    held = discrepancy.parse_holdout(m, ["lift_mm_s=80"])
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2)
    assert res["p_value_base"] < 0.01            # the misfit is detected
    assert res["base"]["estimate"]["mu_r"] > 0.4  # rolling friction took the damping up
    assert res["chosen"] is None and "no extension warranted" in res["verdict"], res["verdict"]
    assert all(not c["delta_bic"] < -6.0 for c in res["candidates"])


def _cohesion_range_case(heap_cache):
    """The cohesion-range case of test_twin_hidden_extension_is_detected, from its cache."""
    hidden, ced, _ = TWIN_CASES[0]
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=ced)
    m = discrepancy.synthetic_measured(dict(fixed, mu_r=0.15, **hidden), cache=heap_cache / "truth")
    fwd = discrepancy.TwinForward(m, "micro", fixed=fixed, cache=heap_cache)
    held = discrepancy.parse_holdout(m, ["lift_mm_s=80"])
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], holdout=held, n_rep=3, n_probe=2)
    return m, fwd, res, dict(fixed, mu_r=0.15, **hidden)


def _pair(table, a, b):
    return next(p for p in table if {p["a"], p["b"]} == {a, b})


@COHESIVE
def test_twin_plan_separates_what_heap_data_cannot(heap_cache, tmp_path):
    """The heap twin itself (``micro``, cohesion range 0.03 at CED 5e3 hidden, lift 40
    and 80 mm/s): wall friction and cohesion range both explain the misfit (Delta BIC
    -22.9 and -19.4, 3.5 apart, not strong).  The plan simulates the base model and both
    at their fitted values at the lift speeds not measured (10, 20, 60, 120 mm/s) and
    finds one that would separate the two (10 mm/s, expected |Delta BIC| 6.2), which the
    data cannot; the report says so, with the cost.  (What happens once that speed is
    measured: test_twin_plan_outcome, -m slow.)"""
    m, fwd, res, _ = _cohesion_range_case(heap_cache)
    names = [c["name"] for c in res["candidates"][:2]]
    assert set(names) == {"wall friction", "cohesion range"}, res["candidates"][:3]
    sug = discrepancy.suggest_measurements(m, fwd, res)
    assert {x["name"] for x in sug["models"]} >= {"base model", *names}
    assert not _pair(sug["current"], *names)["separated"]
    opts = sug["options"]
    assert {o["value"] for o in opts} == {10.0, 20.0, 60.0, 120.0}
    first = opts[0]
    assert first["measurable"] and _pair(first["pairs"], *names)["separated"]
    assert first["bench_minutes"] == 15.0 and first["simulation_s"] > 0
    res["suggestions"] = sug
    report = discrepancy.write_report(m, res, tmp_path)[-1].read_text()
    assert "## What to measure next" in report and first["label"] in report


@pytest.mark.slow
@COHESIVE
def test_twin_plan_outcome(heap_cache):
    """The plan's first lift speed (10 mm/s) measured (the same truth, new noise) and the
    diagnosis rerun: cohesion range, the hidden mechanism, is named first and chosen
    (Delta BIC -66.3), and wall friction falls out of the tie (-61.6, 4.7 behind, less
    than the 6.2 the plan expected); rolling damping follows at -58.6 (measured
    2026-12-17, 14 min on one core for the rerun).  Heap data at three lift speeds name
    the mechanism here, but not by a strong margin."""
    m, fwd, res, truth = _cohesion_range_case(heap_cache)
    sug = discrepancy.suggest_measurements(m, fwd, res)
    first = sug["options"][0]
    t = discrepancy.heap_template((first["value"],))
    extra = discrepancy.synthetic_measured(truth, template=t.select(np.isin(t.measure, first["measures"])),
                                           cache=heap_cache / "truth-plan", noise_seed=5)
    both = m + extra
    res2 = discrepancy.diagnose(both, discrepancy.TwinForward(both, "micro", fixed=fwd.fixed, cache=heap_cache),
                                free=["mu_r"], holdout=discrepancy.parse_holdout(both, ["lift_mm_s=80"]),
                                n_rep=3, n_probe=2)
    bic = {c["name"]: c["delta_bic"] for c in res2["candidates"]}
    assert res2["candidates"][0]["name"] == "cohesion range" == res2["chosen"], bic
    assert bic["wall friction"] - bic["cohesion range"] > 2.0, bic


@pytest.mark.slow
def test_twin_resolution_check_heap(tmp_path):
    """Data from the heap twin at ``tiny`` (standing in for a finer reality), the model
    at ``micro`` (particles 1.33 times larger), mu_r free.  The coarse heap, steeper at
    the same mu_r, is calibrated to a smaller mu_r and fits (p 0.77 when this was
    written); rerun at ``tiny`` with that mu_r its angle falls by about 2.5 deg, but
    nearly all of that change lies along mu_r's own response, so the check says "not
    the resolution": on heap data alone the coarse preset's error is absorbed by mu_r
    (which is why mu_r is an effective value).  About 2.5 minutes on one core."""
    fixed = dict(discrepancy.DEFAULT_FIXED, ced=0.0)
    m = discrepancy.synthetic_measured(dict(fixed, mu_r=0.15), preset="tiny",
                                       cache=tmp_path / "truth")
    fwd = discrepancy.TwinForward(m, "micro", fixed=fixed, cache=tmp_path)
    res = discrepancy.diagnose(m, fwd, free=["mu_r"], n_rep=3, n_probe=2,
                               holdout=discrepancy.parse_holdout(m, ["lift_mm_s=80"]))
    assert res["p_value_base"] > 0.01 and res["base"]["estimate"]["mu_r"] < 0.15
    chk = discrepancy.resolution_check(m, fwd, res)
    assert chk["presets"] == {"heap": "tiny"}
    angle = m.measure == "angle_of_repose_deg"
    assert np.all(chk["simulated"][angle] < res["_base"].sim[angle] - 1.0)
    assert not chk["coarse_model"] and chk["verdict"].startswith("not the resolution")
