"""Response-surface calibration (studies.response_surface) against the seeds' tables
(Xie et al. 2021: Tables 3, 6, 7, 8, 9 and Eqs. 10-11) and a synthetic surface."""

import json
from pathlib import Path

import numpy as np
import pytest

from studies import response_surface as rs

HERE = Path(__file__).resolve().parents[1]
XIE_BBD = HERE / "examples" / "response-surface" / "xie2021-box-behnken.csv"
XIE_FACTORS = {"E": (0.0, 0.1), "D": (0.2, 0.52), "I": (0.0, 0.016)}

# Xie 2021 Table 3 (Plackett-Burman, 11 columns A..K, J and K blank; run 13 the centre)
XIE_PB = np.array([
    [1, 1, -1, 1, 1, 1, -1, -1, -1, 1, -1, 43.72], [-1, 1, 1, -1, 1, 1, 1, -1, -1, -1, 1, 32.79],
    [1, -1, 1, 1, -1, 1, 1, 1, -1, -1, -1, 27.30], [-1, 1, -1, 1, 1, -1, 1, 1, 1, -1, -1, 47.71],
    [-1, -1, 1, -1, 1, 1, -1, 1, 1, 1, -1, 41.80], [-1, -1, -1, 1, -1, 1, 1, -1, 1, 1, 1, 31.08],
    [1, -1, -1, -1, 1, -1, 1, 1, -1, 1, 1, 35.75], [1, 1, -1, -1, -1, 1, -1, 1, 1, -1, 1, 25.47],
    [1, 1, 1, -1, -1, -1, 1, -1, 1, 1, -1, 25.40], [-1, 1, 1, 1, -1, -1, -1, 1, -1, 1, 1, 26.00],
    [1, -1, 1, 1, 1, -1, -1, -1, 1, -1, 1, 47.15], [-1] * 11 + [19.12], [0] * 11 + [37.80]])
# Table 7: effect, mean square, p of the nine real factors A..I
XIE_TABLE7 = {"A": (0.88, 2.34, 0.377), "B": (-0.35, 0.37, 0.699), "C": (-0.24, 0.17, 0.791),
              "D": (6.94, 144.49, 0.013), "E": (15.59, 729.46, 0.003), "F": (0.01, 0.01, 0.994),
              "G": (-0.37, 0.42, 0.681), "H": (0.96, 2.76, 0.345), "I": (5.82, 101.62, 0.018)}


@pytest.fixture(scope="module")
def xie_fit():
    coded, names, low, high, resp = rs.read_run_table(XIE_BBD, XIE_FACTORS)
    return rs.fit_response(coded, resp["angle_of_repose_deg"], names, low=low, high=high,
                           response="angle_of_repose_deg")


def test_box_behnken_reproduces_xie_eq10_and_table8(xie_fit):
    f = xie_fit
    eq10 = {"Intercept": 31.05, "E": 5.48, "D": 1.5, "I": 1.3, "E:D": -0.315, "E:I": -0.253,
            "D:I": -0.423, "E^2": -2.11, "D^2": -0.838, "I^2": -0.276}
    for term, c in eq10.items():       # the paper rounds to 3 significant figures
        assert f.coefficients[term] == pytest.approx(c, abs=0.006), term
    table8 = {"Model": (291.2, 9), "E": (240.1, 1), "D": (17.97, 1), "I": (13.52, 1),
              "E:D": (0.40, 1), "E:I": (0.26, 1), "D:I": (0.71, 1), "E^2": (16.49, 1),
              "D^2": (2.59, 1), "I^2": (0.28, 1), "Residual": (2.51, 5),
              "Lack of Fit": (2.12, 3), "Pure Error": (0.40, 2), "Cor Total": (293.7, 14)}
    for src, (ss, df) in table8.items():
        assert f.anova[src]["df"] == df, src
        assert f.anova[src]["ss"] == pytest.approx(ss, abs=0.01, rel=0.002), src
    p8 = {"E:D": 0.415, "E:I": 0.508, "D:I": 0.287, "D^2": 0.072, "I^2": 0.489,
          "Lack of Fit": 0.228, "D": 0.002, "I": 0.004, "E^2": 0.002}
    for src, p in p8.items():
        assert f.anova[src]["p"] == pytest.approx(p, abs=0.0006), src
    # Table 8 prints "1x10^-4" for both: 1.2e-4 and 3e-6
    assert f.anova["Model"]["p"] == pytest.approx(1e-4, abs=5e-5) and f.anova["E"]["p"] < 1e-4
    s = f.stats
    assert round(s["r2"], 3) == 0.991 and round(s["adj_r2"], 3) == 0.976
    assert round(s["cv_percent"], 2) == 2.42
    assert s["adeq_precision"] == pytest.approx(24.84, abs=0.01)


def test_reduced_model_reproduces_xie_eq11_and_table9(xie_fit):
    # Eq. 11 keeps D:I (p 0.29) and D^2 (p 0.07): the paper's reduction is backward
    # elimination at about alpha 0.3, not at 0.05 (which also drops D:I)
    r = rs.reduce_model(xie_fit, alpha=0.3)
    assert r.terms == ["E", "D", "I", "D:I", "E^2", "D^2"]
    eq11 = {"Intercept": 30.88, "E": 5.48, "D": 1.5, "I": 1.3, "D:I": -0.423, "E^2": -2.09,
            "D^2": -0.817}
    for term, c in eq11.items():
        assert r.coefficients[term] == pytest.approx(c, abs=0.006), term
    s = r.stats
    assert round(s["r2"], 3) == 0.988 and round(s["adj_r2"], 3) == 0.979  # paper: 0.980
    assert round(s["cv_percent"], 2) == 2.24 and round(s["adeq_precision"], 2) == 32.50
    assert rs.reduce_model(xie_fit, alpha=0.05).terms == ["E", "D", "I", "E^2", "D^2"]


def test_actual_units_polynomial_predicts_as_the_coded_one(xie_fit):
    a = xie_fit.actual_coefficients
    mid, half = np.array([0.05, 0.36, 0.008]), np.array([0.05, 0.16, 0.008])
    rng = np.random.default_rng(0)
    for x in rng.uniform(-1, 1, size=(5, 3)):
        E, D, I = mid + x * half
        actual = (a["Intercept"] + a["E"] * E + a["D"] * D + a["I"] * I + a["E:D"] * E * D
                  + a["E:I"] * E * I + a["D:I"] * D * I + a["E^2"] * E**2 + a["D^2"] * D**2
                  + a["I^2"] * I**2)
        assert actual == pytest.approx(float(xie_fit.predict(x)[0]), rel=1e-10)


def test_plackett_burman_reproduces_xie_table7():
    design = rs.Design("plackett_burman", list("ABCDEFGHIJK"), XIE_PB[:, :11], -np.ones(11),
                       np.ones(11), dummies=["J", "K"])
    eff = rs.screening_effects(design, XIE_PB[:, 11])
    # As printed, Table 3 gives every effect 0.16-0.17 away from Table 7: run 1's angle
    # reads 43.72 where 42.72 reproduces Table 7 exactly (one value off by 1.00 moves
    # each of the 9 effects by 1/6)
    for n, (effect, _, _) in XIE_TABLE7.items():
        assert abs(eff[n]["effect"] - effect) == pytest.approx(1.0 / 6.0, abs=0.012), n
    y = XIE_PB[:, 11].copy()
    y[0] = 42.72
    eff = rs.screening_effects(design, y)
    for n, (effect, ms, p) in XIE_TABLE7.items():
        assert eff[n]["effect"] == pytest.approx(effect, abs=0.006), n
        assert eff[n]["ss"] == pytest.approx(ms, abs=0.02, rel=0.002), n
        # Design-Expert's convention: the centre point carries curvature, the blank
        # columns are the error (2 df); p agrees to 0.0025 (B: 0.697 against 0.699, the
        # responses being printed to 0.01)
        assert eff[n]["p"] == pytest.approx(p, abs=0.0025), n
    significant = sorted((n for n in XIE_TABLE7 if eff[n]["p"] < 0.05),
                         key=lambda n: -abs(eff[n]["effect"]))
    assert significant == ["E", "D", "I"]
    pooled = rs.screening_effects(design, y, centre="error")
    assert "Curvature" not in pooled and pooled["E"]["p"] < 0.05


def test_synthetic_surface_recovered_and_lack_of_fit_flagged():
    rng = np.random.default_rng(3)
    design = rs.central_composite({"a": (0.0, 1.0), "b": (10.0, 20.0)}, kind="rotatable",
                                  center=(3, 3), seed=1)
    x = design.coded
    truth = {"Intercept": 5.0, "a": 2.0, "b": -1.0, "a:b": 0.5, "a^2": -0.8, "b^2": 0.3}
    clean = (truth["Intercept"] + truth["a"] * x[:, 0] + truth["b"] * x[:, 1]
             + truth["a:b"] * x[:, 0] * x[:, 1] + truth["a^2"] * x[:, 0] ** 2
             + truth["b^2"] * x[:, 1] ** 2)
    inside = 0
    for trial in range(20):
        y = clean + rng.normal(0, 0.1, len(x))
        f = rs.fit_response(x, y, ["a", "b"])
        import statsmodels.api as sm

        ci = sm.OLS(y, rs._matrix(f.terms, x, f.names)).fit().conf_int(0.05)
        inside += sum(lo <= truth[t] <= hi for t, (lo, hi) in
                      zip(["Intercept"] + f.terms, ci))
    assert inside >= 0.9 * 20 * 6            # 95 % intervals cover the truth
    y = clean + 1.5 * x[:, 0] ** 3 + rng.normal(0, 0.05, len(x))
    lof = rs.fit_response(x, y, ["a", "b"]).anova["Lack of Fit"]
    assert lof["p"] < 0.01                   # a cubic term the quadratic cannot follow
    y = clean + rng.normal(0, 0.05, len(x))
    assert rs.fit_response(x, y, ["a", "b"]).anova["Lack of Fit"]["p"] > 0.01


def test_designs_have_their_shapes_coding_and_run_order():
    f3 = {"e": (0.1, 0.9), "mu_s": (0.2, 0.8), "mu_r": (0.0, 0.2)}
    pb = rs.plackett_burman({**f3, "ced": (0, 5e4)}, dummies=3, center=1, seed=4)
    assert pb.coded.shape == (9, 7) and pb.dummies == ["dummy1", "dummy2", "dummy3"]
    assert np.all(pb.coded[:8].sum(axis=0) == 0)          # balanced columns
    assert sorted(pb.run_order) == list(range(9))
    assert np.array_equal(pb.run_order, rs.plackett_burman({**f3, "ced": (0, 5e4)}, dummies=3,
                                                          center=1, seed=4).run_order)
    assert "dummy1" not in pb.runs()[0]
    bb = rs.box_behnken(f3, center=3)
    assert bb.coded.shape == (15, 3)
    np.testing.assert_allclose(bb.actual.min(axis=0), [0.1, 0.2, 0.0])
    np.testing.assert_allclose(bb.actual.max(axis=0), [0.9, 0.8, 0.2])
    ccd = rs.central_composite(f3, kind="rotatable", center=(2, 2))
    assert np.abs(ccd.coded).max() == pytest.approx(8 ** 0.25)
    assert np.abs(rs.central_composite(f3, kind="face").coded).max() == 1.0
    assert np.abs(rs.central_composite(f3, kind="inscribed").coded).max() == pytest.approx(1.0)
    assert np.abs(rs.central_composite(f3, alpha=1.5, center=(1, 1)).coded).max() == \
        pytest.approx(1.5)
    full = rs.two_level_factorial(f3, center=2)
    assert full.coded.shape == (10, 3)
    assert rs.two_level_factorial(f3, generators="a b ab").coded.shape == (4, 3)
    one = rs.single_factor(f3, levels=5)
    assert one.coded.shape == (15, 3) and np.count_nonzero(one.coded, axis=1).max() == 1
    ds = bb.to_dataset()
    assert ds.attrs["design"] == "box_behnken" and list(ds.factor.values) == list(f3)
    with pytest.raises(ValueError, match="3 to 7 factors"):
        rs.box_behnken({"a": (0, 1), "b": (0, 1)})
    with pytest.raises(ValueError, match="low < high"):
        rs.box_behnken({"a": (1, 0), "b": (0, 1), "c": (0, 1)})


def test_steepest_ascent_and_optimisation(xie_fit):
    first = rs.fit_response(xie_fit.coded, xie_fit.y, xie_fit.names, model="linear",
                            low=xie_fit.low, high=xie_fit.high)
    path = rs.steepest_ascent(first, "E", 0.5, n_steps=4)
    b = np.array([first.coefficients[n] for n in first.names])
    np.testing.assert_allclose(path.coded[2], 1.0 * b / b[0])   # 2 steps of 0.5 along E
    sols = rs.optimise({"aor": xie_fit}, {"aor": 32.05}, n_solutions=3)
    assert 1 <= len(sols) <= 3
    for s in sols:
        assert s["relative_error_percent"]["aor"] < 0.01
        assert 0 <= s["actual"]["E"] <= 0.1 and 0.2 <= s["actual"]["D"] <= 0.52
    with pytest.raises(ValueError, match="no fitted response 'x'"):
        rs.optimise({"aor": xie_fit}, {"x": 1.0})


def test_anova_command_json(tmp_path, capsys):
    from studies.cli import main

    argv = ["study", "anova", str(XIE_BBD), "--json", "--out", str(tmp_path / "o")]
    for name, (lo, hi) in XIE_FACTORS.items():
        argv += ["--factor", f"{name}={lo},{hi}"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    r = out["responses"]["angle_of_repose_deg"]
    assert set(r) >= {"model", "terms", "residual", "lack_of_fit", "pure_error", "r2",
                      "adj_r2", "pred_r2", "adeq_precision", "cv_percent"}
    assert r["model"]["df"] == 9 and r["terms"]["E"]["ss"] == pytest.approx(240.13, abs=0.01)
    assert r["lack_of_fit"]["p"] == pytest.approx(0.228, abs=0.001)
    assert (tmp_path / "o" / "anova.nc").exists() and (tmp_path / "o" / "report.md").exists()
    assert main(["study", "anova", str(XIE_BBD), "--factor", "E=0"]) == 2
    assert "NAME=LOW,HIGH" in capsys.readouterr().err
    # optimise reads the same run table with the same coding
    codings = [f"--factor={n}={lo},{hi}" for n, (lo, hi) in XIE_FACTORS.items()]
    assert main(["study", "optimise", str(XIE_BBD), "--target", "angle_of_repose_deg=32.05",
                 "--json", *codings]) == 0
    best = json.loads(capsys.readouterr().out)["solutions"][0]
    assert best["relative_error_percent"]["angle_of_repose_deg"] < 0.01
    assert 0 <= best["actual"]["E"] <= 0.1 and 0.2 <= best["actual"]["D"] <= 0.52
    assert main(["study", "optimise", str(XIE_BBD), "--target", "angle_of_repose_deg=32.05",
                 "--confirm", "2", *codings]) == 2
    assert "--confirm needs a study folder" in capsys.readouterr().err
    # a column of text (the runs' status, as adilet2021_runs.py writes) is no response
    # unless it is named, and then it is refused
    table = tmp_path / "with-status.csv"
    lines = XIE_BBD.read_text().splitlines()
    body = [ln for ln in lines if ln and not ln.startswith("#")]
    table.write_text("\n".join([body[0] + ",status"] + [ln + ",ok" for ln in body[1:]]))
    _, _, _, _, ys = rs.read_run_table(table, XIE_FACTORS)
    assert "status" not in ys and "angle_of_repose_deg" in ys
    with pytest.raises(ValueError, match="column 'status' has a non-number 'ok'"):
        rs.read_run_table(table, XIE_FACTORS, ["status"])


ADILET_CCD = HERE / "examples" / "response-surface" / "adilet2021-sandglass-ccd.csv"
# Adilet 2021 Table 5: (model mean square, F) of each response, and each source's mean
# square; the table's garbled adequate precision of the AOR ("21,175") is left out
ADILET_TABLE5 = {
    "DM": {"Model": (20993, 99.1), "A": 158100, "B": 21367, "C": 92.64, "A:B": 3196,
           "A^2": 4359.1, "B^2": 2386.29, "Residual": 211.85, "Lack of Fit": 356.47,
           "Pure Error": 67.23, "stats": (0.9889, 0.9789, 0.9198, 38.63, 1.23)},
    "DT": {"Model": (40.32, 5.61), "A": 66.18, "B": 82.81, "A:B": 47.82, "A^2": 113.09,
           "B^2": 68.62, "Residual": 7.19, "Lack of Fit": 14.19, "Pure Error": 0.19,
           "stats": (0.8346, 0.6858, -0.3387, 8.392, 21.26)},
    "AOR": {"Model": (44.02, 42.89), "A": 178.65, "B": 135.52, "C": 3.74, "A:B": 20.94,
            "A^2": 51.2, "B^2": 2.41, "Residual": 1.03, "Lack of Fit": 1.9, "Pure Error": 0.15,
            "stats": (0.9747, 0.952, 0.8109, None, 2.65)},
    "H": {"Model": (62.38, 33.83), "A": 268.88, "B": 240.98, "C": 9.96, "A:B": 6.71,
          "A^2": 27.57, "Residual": 1.84, "Lack of Fit": 3.56, "Pure Error": 0.13,
          "stats": (0.9682, 0.9396, 0.7511, 22.59, 4.42)},
}
# ... and the lack of fit's F and p (5 and 5 degrees of freedom)
ADILET_LACK_OF_FIT = {"DM": (5.3, 0.0455), "DT": (75.05, 0.0001), "AOR": (12.8, 0.0071),
                      "H": (26.8, 0.0013)}


def test_central_composite_reproduces_adilet_table5():
    """The seed's Table 4 (its garbled runs read back, see the CSV) gives its Table 5:
    mean squares to 0.5 % (the table's values are rounded to 3-4 figures), R^2 and the
    other statistics to their printed digits, and Eqs. 3-6's coded coefficients."""
    factors = {"A": (0.2, 0.4), "B": (0.1, 0.2), "C": (0.3, 0.5)}
    coded, names, low, high, resp = rs.read_run_table(ADILET_CCD, factors)
    assert np.allclose(np.unique(np.round(np.abs(coded), 9)), [0, 1, 2])      # alpha 2
    for response, table in ADILET_TABLE5.items():
        f = rs.fit_response(coded, resp[response], names, low=low, high=high,
                            response=response)
        ms, F = table["Model"]
        assert f.anova["Model"]["ms"] == pytest.approx(ms, rel=0.005), response
        assert f.anova["Model"]["F"] == pytest.approx(F, rel=0.005), response
        for src, value in table.items():
            if src not in ("Model", "stats"):
                assert f.anova[src]["ms"] == pytest.approx(value, rel=0.005, abs=0.006), \
                    (response, src)
        lof_f, lof_p = ADILET_LACK_OF_FIT[response]
        lof = f.anova["Lack of Fit"]
        assert lof["df"] == 5 and f.anova["Pure Error"]["df"] == 5
        assert lof["F"] == pytest.approx(lof_f, rel=0.01) and \
            lof["p"] == pytest.approx(lof_p, abs=0.0002), response
        r2, adj, pred, adeq, cv = table["stats"]
        s = f.stats
        assert s["r2"] == pytest.approx(r2, abs=6e-4) and s["adj_r2"] == pytest.approx(adj,
                                                                                    abs=6e-4)
        assert s["pred_r2"] == pytest.approx(pred, abs=6e-4)
        assert s["cv_percent"] == pytest.approx(cv, abs=0.006)
        if adeq is not None:
            assert s["adeq_precision"] == pytest.approx(adeq, abs=0.03)
    # Eqs. 3-6 (coded); Eq. 3 prints +12.17 A^2 where its own Table 5 (SS 4359.1) needs
    # +13.17
    eqs = {"DM": {"Intercept": 1162.11, "A": -99.39, "B": -36.54, "A:B": -19.99, "A^2": 13.17,
                  "B^2": 9.74},
           "DT": {"Intercept": 15.66, "A": 2.03, "B": 2.27, "A:B": 2.45, "A^2": -2.12,
                  "B^2": -1.65},
           "AOR": {"Intercept": 39.59, "A": 3.34, "B": 2.91, "A:B": 1.62, "A^2": -1.41},
           "H": {"Intercept": 31.47, "A": 4.1, "B": 3.88, "C": -0.79, "A^2": -1.05}}
    for response, eq in eqs.items():
        f = rs.fit_response(coded, resp[response], names, low=low, high=high,
                            response=response)
        for term, c in eq.items():
            assert f.coefficients[term] == pytest.approx(c, abs=0.02), (response, term)


def test_central_composite_reproduces_adilet_table9_collision_height():
    """The discharge-drop CCD (Table 8) gives Table 9's ANOVA of the collision height
    (its DT column does not reproduce Table 9's DT terms: see the CSV's note)."""
    factors = {"D": (0.2, 0.3), "E": (0.1, 0.2), "F": (0.4, 0.6)}
    path = HERE / "examples" / "response-surface" / "adilet2021-discharge-drop-ccd.csv"
    coded, names, low, high, resp = rs.read_run_table(path, factors)
    f = rs.fit_response(coded, resp["CH"], names, low=low, high=high, response="CH")
    table9 = {"Model": 21009, "D": 1.96, "E": 6.25, "F": 20221, "D:E": 2.42, "D:F": 0.32,
              "E:F": 2, "D^2": 15.91, "E^2": 21.3, "F^2": 610.98, "Residual": 105.04,
              "Lack of Fit": 97.68, "Pure Error": 7.36, "Cor Total": 21114}
    for src, ss in table9.items():
        assert f.anova[src]["ss"] == pytest.approx(ss, rel=0.002, abs=0.006), src
    assert f.anova["Model"]["F"] == pytest.approx(222.23, rel=0.002)
    assert f.anova["Lack of Fit"]["F"] == pytest.approx(13.27, rel=0.002)
    assert f.stats["adeq_precision"] == pytest.approx(62.04, abs=0.02)
    assert round(f.stats["cv_percent"], 2) == 1.34
    # Eq. 8: CH = 239.61 + 35.55 F + 4.93 F^2 (coded)
    for term, c in {"Intercept": 239.61, "F": 35.55, "F^2": 4.93}.items():
        assert f.coefficients[term] == pytest.approx(c, abs=0.02), term
    # the seed's PLA optimum (Table 10: D 0.294, E 0.099, F 0.491) predicts 236.4 mm, 1.4
    # mm above PLA's target of 235 mm (Table 7)
    row = np.array([[(0.294 - 0.25) / 0.05, (0.099 - 0.15) / 0.05, (0.491 - 0.5) / 0.1]])
    assert abs(float(f.predict(row)[0]) - 235.0) < 2.0


def test_the_xie_chain_driver_on_a_stand_in(tmp_path, monkeypatch, capsys):
    """examples/response-surface/xie2021_funnel_chain.py end to end, with an analytic
    stand-in for the funnel (its angle rises with mu_r, mu_s and gamma; a tray left
    empty where the wall's rolling friction is 0 and mu_s low): the screen, the path
    towards 32.05 deg, the Box-Behnken design around its nearest step, the optimum and
    five confirmations; a second call resumes from the files and simulates nothing."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "xie_chain", HERE / "examples" / "response-surface" / "xie2021_funnel_chain.py")
    chain = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(chain)
    calls = []

    def stand_in(sets, seeds, preset, device):
        calls.append(len(sets))
        out = []
        for s, seed in zip(sets, seeds):
            angle = (12 + 40 * s["mu_r"] + 15 * s["mu_s"] + 150 * s["surface_energy"]
                     + 0.2 * (-1) ** seed)
            empty = s["wall_mu_r"] == 0 and s["mu_s"] < 0.3 and s["mu_r"] == 0
            out.append({"status": "empty" if empty else "ok", "seed": seed,
                        "angle_of_repose_deg": None if empty else angle, "wall_s": 1.0,
                        "device": "stand-in"})
        return out

    monkeypatch.setattr(chain, "run_sets", stand_in)
    argv = ["--out", str(tmp_path), "--seeds", "2"]
    assert chain.main(argv) == 0
    assert calls == [26, 12, 30, 5]
    screen = json.loads((tmp_path / "screen.json").read_text())
    assert 0.0 in screen["means"]                   # the empty tray counts as 0 deg
    path = json.loads((tmp_path / "path.json").read_text())
    assert path["ascend"] and path["means"][0] < chain.TARGET_DEG < max(path["means"])
    bbd = json.loads((tmp_path / "box-behnken.json").read_text())
    k = bbd["nearest_step"]
    assert abs(path["means"][k] - chain.TARGET_DEG) == min(
        abs(m - chain.TARGET_DEG) for m in path["means"])
    assert bbd["optimum"]["predicted"] == pytest.approx(chain.TARGET_DEG, abs=0.01)
    confirm = json.loads((tmp_path / "confirm.json").read_text())
    assert len(confirm["values"]) == 5 and confirm["relative_error_percent"] < 2.0
    assert "5 confirmations" in (tmp_path / "summary.md").read_text()
    capsys.readouterr()
    assert chain.main(argv) == 0 and calls == [26, 12, 30, 5]
