"""Designs and study specifications (studies.designs)."""

import math

import numpy as np
import pytest

from studies.designs import (
    JENKINS2024_LEVELS,
    Parameter,
    StudySpec,
    builtin_spec,
    full_factorial,
    jenkins2024,
    jenkins2024_specs,
    latin_hypercube,
    level_marginals,
    sobol,
    space_filling_companion,
)

BOUNDS = {"restitution": (0.1, 0.9), "mu_s": (0.15, 1.0), "mu_r": (0.01, 0.7), "ced": (0.0, 7e4)}


# ------------------------------------------------------------------ plain designs

def test_full_factorial_size_order_and_values():
    X, names = full_factorial({"a": [1, 2, 3], "b": [10, 20]})
    assert names == ["a", "b"]
    assert X.shape == (6, 2)
    # last name varies fastest
    np.testing.assert_array_equal(X[:3], [[1, 10], [1, 20], [2, 10]])
    assert {tuple(r) for r in X} == {(a, b) for a in (1, 2, 3) for b in (10, 20)}


def test_full_factorial_rejects_bad_levels():
    with pytest.raises(ValueError, match="'b'"):
        full_factorial({"a": [1, 2], "b": []})
    with pytest.raises(ValueError, match="'a'"):
        full_factorial({"a": [1, float("nan")]})


@pytest.mark.parametrize("design", [sobol, latin_hypercube])
def test_random_designs_size_range_and_seed(design):
    X, names = design(BOUNDS, 500, seed=3)
    assert names == list(BOUNDS)
    assert X.shape == (500, 4)
    lo = np.array([b[0] for b in BOUNDS.values()])
    hi = np.array([b[1] for b in BOUNDS.values()])
    assert np.all(X >= lo) and np.all(X <= hi)
    # space filling: covers the range
    assert np.all(X.min(0) < lo + 0.01 * (hi - lo)) and np.all(X.max(0) > hi - 0.01 * (hi - lo))
    X2, _ = design(BOUNDS, 500, seed=3)
    np.testing.assert_array_equal(X, X2)
    X3, _ = design(BOUNDS, 500, seed=4)
    assert not np.allclose(X, X3)


def test_latin_hypercube_is_stratified():
    n = 200
    X, _ = latin_hypercube({"x": (0, 1), "y": (0, 1)}, n, seed=0)
    for j in range(2):
        strata = np.floor(X[:, j] * n).astype(int)
        assert sorted(strata) == list(range(n))


def test_sobol_non_power_of_two_is_quiet():
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        X, _ = sobol({"x": (0, 1), "y": (-1, 1)}, 756, seed=0)
    assert X.shape == (756, 2)


def test_bad_n_and_bounds():
    with pytest.raises(ValueError, match="n must be a positive integer"):
        sobol(BOUNDS, 0, 1)
    with pytest.raises(ValueError, match="'mu_s'"):
        latin_hypercube({"mu_s": (1.0, 0.1)}, 10, 1)


# ------------------------------------------------------------------ parameters

def test_parameter_defaults_and_checks():
    p = Parameter("ced", bounds=(0, 7e4))
    assert p.units == "J m-3" and "cohesive" in p.long_name
    q = Parameter("mu_r", levels=[0.7, 0.01, 0.1])
    assert q.bounds == (0.01, 0.7) and q.units == "1"
    assert Parameter("restitution", bounds=(0.5, 0.5)).is_fixed
    with pytest.raises(ValueError, match="units"):
        Parameter("youngs_modulus", bounds=(1e6, 1e7))
    assert Parameter("youngs_modulus", units="Pa", bounds=(1e6, 1e7)).units == "Pa"
    with pytest.raises(ValueError, match="bounds"):
        Parameter("mu_s", bounds=(1.0, 0.1))
    with pytest.raises(ValueError, match="outside"):
        Parameter("mu_s", bounds=(0.2, 0.5), levels=[0.1, 0.3])
    with pytest.raises(ValueError, match="bounds' or 'levels"):
        Parameter("mu_s")


# ------------------------------------------------------------------ jenkins2024

@pytest.mark.parametrize("twin", ["heap", "flow", "drum"])
def test_jenkins2024_grid(twin):
    spec = jenkins2024(twin)
    X, names = spec.sample()
    assert names == ["restitution", "mu_s", "mu_r", "ced"]
    assert X.shape == (756, 4) and spec.n_samples == 756 == 3 * 6 * 6 * 7
    assert len({tuple(r) for r in X}) == 756
    for j, name in enumerate(names):
        assert sorted(set(X[:, j])) == sorted(JENKINS2024_LEVELS[name])
    assert [p.units for p in spec.parameters] == ["1", "1", "1", "J m-3"]
    assert spec.twin == twin and spec.design == "full_factorial"


def test_jenkins2024_conditions():
    specs = jenkins2024_specs()
    assert specs["drum"].conditions == {"rpm": (10.0, 30.0, 50.0)}
    assert specs["flow"].conditions == {"orifice_mm": (2.0, 4.0, 8.0, 12.0, 18.0, 22.0, 28.0)}
    assert specs["heap"].conditions == {}
    assert specs["heap"].condition_grid() == [{}]
    assert specs["drum"].n_conditions == 3
    assert JENKINS2024_LEVELS["ced"] == (0.0, 1e4, 2e4, 3e4, 4e4, 5e4, 7e4)
    assert builtin_spec("jenkins2024", "flow") == specs["flow"]
    with pytest.raises(ValueError, match="unknown built-in"):
        builtin_spec("nope")


@pytest.mark.parametrize("kind", ["sobol", "latin_hypercube"])
def test_space_filling_companion(kind):
    grid = jenkins2024("drum")
    comp = space_filling_companion(grid, kind, seed=5)
    X, names = comp.sample()
    assert X.shape == (756, 4) and names == grid.names
    assert comp.design == kind and comp.conditions == grid.conditions
    for j, p in enumerate(grid.parameters):
        lo, hi = p.bounds
        assert X[:, j].min() >= lo and X[:, j].max() <= hi
        assert len(np.unique(X[:, j])) == 756          # no grid levels
    X2, _ = space_filling_companion(grid, kind, seed=5).sample()
    np.testing.assert_array_equal(X, X2)


def test_level_marginals_follow_the_levels():
    grid = jenkins2024("heap")
    comp = space_filling_companion(grid, "sobol", seed=1, marginals="levels")
    X, names = comp.sample()
    j = names.index("mu_r")
    lv = JENKINS2024_LEVELS["mu_r"]
    # each gap between consecutive levels holds about 1/5 of the points
    counts = np.histogram(X[:, j], bins=lv)[0] / len(X)
    np.testing.assert_allclose(counts, 0.2, atol=0.02)
    # identity on uniform levels
    U = np.linspace(0, 1, 11)[:, None]
    np.testing.assert_allclose(level_marginals(U, ["x"], {"x": (0, 1)}, {"x": [0, 0.5, 1]}), U)
    with pytest.raises(ValueError, match="marginals"):
        StudySpec("s", "heap", (Parameter("mu_s", bounds=(0.1, 1)),), design="sobol",
                  n_samples=8, marginals="levels")


# ------------------------------------------------------------------ TOML

def test_toml_round_trip(tmp_path):
    specs = list(jenkins2024_specs().values())
    specs.append(space_filling_companion(specs[2], "latin_hypercube", seed=9))
    specs.append(space_filling_companion(specs[1], "sobol", seed=2, marginals="levels"))
    specs.append(StudySpec("custom", "drum", (Parameter("mu_r", bounds=(0.0, 0.5)),
                                              Parameter("wall_mu", units="1", bounds=(0, 1),
                                                        long_name='wall "friction"')),
                           design="sobol", n_samples=64, design_seed=3, seeds=(1, 2, 3),
                           conditions={"rpm": [15]}, preset="tiny"))
    for spec in specs:
        path = tmp_path / f"{spec.name}.toml"
        spec.to_toml(path)
        back = StudySpec.from_toml(path)
        assert back == spec
        np.testing.assert_array_equal(back.sample()[0], spec.sample()[0])


def test_toml_hand_written(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("""
name = "drum-lhs"
twin = "drum"
seeds = [0, 1]

[design]
kind = "latin_hypercube"
n = 300
seed = 7

[conditions]
rpm = [10, 50]

[[parameters]]
name = "mu_r"
bounds = [0.01, 0.7]

[[parameters]]
name = "ced"
bounds = [0, 70000]
""")
    spec = StudySpec.from_toml(path)
    assert spec.preset == "paper" and spec.seeds == (0, 1) and spec.n_conditions == 2
    X, names = spec.sample()
    assert X.shape == (300, 2) and names == ["mu_r", "ced"]
    assert spec.parameters[1].units == "J m-3"


GOOD = """
name = "x"
twin = "drum"
[design]
kind = "sobol"
n = 32
[[parameters]]
name = "mu_r"
bounds = [0.01, 0.7]
"""


@pytest.mark.parametrize("text, match", [
    ("name = ", "not valid TOML"),
    (GOOD.replace('twin = "drum"', 'twin = "drum"\ncolour = "red"'), "colour"),
    (GOOD.replace('"drum"', '"mixer"'), "twin.*mixer"),
    (GOOD.replace('kind = "sobol"', 'kind = "taguchi"'), "kind.*taguchi"),
    (GOOD.replace("n = 32", ""), "'n'"),
    (GOOD.replace("n = 32", "n = -3"), "'n'"),
    (GOOD.replace('bounds = [0.01, 0.7]', 'bounds = [0.7, 0.01]'), "mu_r.*bounds"),
    (GOOD.replace('bounds = [0.01, 0.7]', 'bounds = [0.01, 0.7]\nstep = 2'), "step"),
    (GOOD.replace('bounds = [0.01, 0.7]', 'bounds = [0.01, "a"]'), "mu_r.*bounds"),
    (GOOD.replace('name = "mu_r"', 'name = "stiffness"'), "units"),
    (GOOD + '[conditions]\norifice_mm = [4]\n', "orifice_mm.*drum"),
    (GOOD + '[conditions]\nrpm = [-10]\n', "rpm.*positive"),
    (GOOD.replace('twin = "drum"', 'twin = "drum"\nseeds = [-1]'), "seeds"),
    (GOOD.replace('kind = "sobol"\nn = 32', 'kind = "full_factorial"'), "levels"),
    (GOOD.replace('[[parameters]]\nname = "mu_r"\nbounds = [0.01, 0.7]', ''), "parameters"),
    (GOOD.replace('n = 32', 'n = 32\nmarginals = "normal"'), "marginals.*normal"),
    ('twin = "drum"\n', "name"),
])
def test_toml_bad_files(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        StudySpec.from_toml(path)


def test_factorial_n_mismatch():
    params = (Parameter("mu_s", levels=[0.1, 0.2]), Parameter("mu_r", levels=[0.1, 0.2, 0.3]))
    assert StudySpec("f", "heap", params).n_samples == 6
    with pytest.raises(ValueError, match="full factorial size 6"):
        StudySpec("f", "heap", params, n_samples=7)
    assert math.prod(len(p.levels) for p in params) == 6
