"""Tests of twins.measure: the GranuDrum, GranuHeap and GranuFlow measurements.

Synthetic data with known answers, plus the real MCC measurements kept in
../shared/data/mcc (see SOURCES.md there); the real-image tests skip if that folder is
missing. Run with ``-s`` to see the numbers measured on the real data.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from twins import measure

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "mcc"


# --------------------------------------------------------------------------- helpers


def surface_image(n, height_fn):
    """Bool drum image: powder where the pixel centre lies below y = height_fn(x) (px above
    the drum axis, x in px from the axis) and inside the drum circle."""
    x = measure.interface_x(n)
    yc = n / 2.0 - (np.arange(n) + 0.5)
    X, Y = np.meshgrid(x, yc)
    return (Y < height_fn(X)) & (np.hypot(X, Y) <= n / 2.0)


def need(name):
    p = DATA / name
    if not p.is_file():
        pytest.skip(f"real data {p} not present")
    return p


JPEGS = {10: "granudrum_mcc_10rpm_avg.jpg", 30: "granudrum_mcc_30rpm_avg.jpg",
         60: "granudrum_mcc_60rpm_avg.jpg"}
GDNATURE = {10: "granudrum_mcc_10rpm_avg_gdnature.bmp", 15: "granudrum_mcc_15rpm_avg_gdnature.bmp",
            30: "granudrum_mcc_30rpm_avg_gdnature.bmp", 45: "granudrum_mcc_45rpm_avg_gdnature.bmp"}


def rgb_and_overlay(path):
    from PIL import Image

    a = np.asarray(Image.open(path).convert("RGB")).astype(int)
    chroma = a.max(axis=2) - a.min(axis=2)
    return a, chroma


# --------------------------------------------------------------------------- GranuDrum, synthetic


@pytest.mark.parametrize("angle", [12.0, 30.0, 41.0, 55.0])
def test_straight_surface_angle(angle):
    n = 400
    img = surface_image(n, lambda x: -np.tan(np.radians(angle)) * x + 6.3)
    r = measure.measure_drum([img])
    assert abs(r["dynamic_angle_deg"] - angle) < 0.5
    assert abs(r["dynamic_angle_fit_deg"] - angle) < 0.2
    # a bed raised on the right is a drum turning counterclockwise
    mirrored = measure.interface(img[:, ::-1])
    assert abs(measure.dynamic_angle(mirrored, rotation="counterclockwise") - angle) < 0.5
    assert measure.dynamic_angle(mirrored) < 0


def test_interface_convention_and_crop():
    n = 200
    img = surface_image(n, lambda x: 10.25 + 0 * x)
    y = measure.interface(img, crop=0.10)
    x = measure.interface_x(n)
    keep = np.abs(x) < 0.9 * n / 2 * 0.99
    # the upper edge of the first powder pixel: unbiased to within half a pixel
    assert np.all(np.abs(y[keep] - 10.25) <= 0.5)
    assert np.all(np.isnan(y[np.abs(x) > 0.9 * n / 2]))
    # powder up to the top of the crop circle: the surface is in the ring, so NaN
    full = surface_image(n, lambda x: 1e9 + 0 * x)
    assert np.all(np.isnan(measure.interface(full)))
    # no powder: NaN everywhere, and the angle cannot be measured
    empty = np.zeros((n, n), bool)
    assert np.all(np.isnan(measure.interface(empty)))
    assert math.isnan(measure.dynamic_angle(measure.interface(empty)))


def test_cubic_recovered():
    n = 400
    a, b, c, d = -1.5e-5, 4.0e-4, -0.25, 6.0
    img = surface_image(n, lambda x: a * x**3 + b * x**2 + c * x + d)
    r = measure.cubic_fit(measure.interface(img), diameter_m=0.084)
    assert r["a_per_px2"] == pytest.approx(a, rel=0.01)
    assert r["b_per_px"] == pytest.approx(b, rel=0.05)
    assert r["c"] == pytest.approx(c, abs=0.005)
    assert r["d_px"] == pytest.approx(d, abs=0.3)
    # only the pixel quantisation is left: uniform, 1/sqrt(12) = 0.29 px
    assert r["rms_px"] < 0.4
    s = 84.0 / n  # mm per px
    assert r["a_per_mm2"] == pytest.approx(r["a_per_px2"] / s**2)
    assert r["rms_mm"] == pytest.approx(r["rms_px"] * s)


def test_cohesive_index_recovered():
    n, k, sigma = 400, 50, 2.5
    rng = np.random.default_rng(7)
    offsets = rng.normal(0.0, sigma, k)
    imgs = [surface_image(n, lambda x, o=o: -0.6 * x + 3.3 + o) for o in offsets]
    r = measure.measure_drum(imgs, diameter_m=0.084)
    expected = np.std(offsets)
    assert r["cohesive_index_px"] == pytest.approx(expected, abs=0.15)
    assert r["cohesive_index_px800"] == pytest.approx(r["cohesive_index_px"] * 800 / n)
    assert r["cohesive_index_mm"] == pytest.approx(r["cohesive_index_px"] * 84.0 / n)
    assert r["cohesive_columns"] > 250
    # a still surface has a zero cohesive index; a single image has none
    still = measure.measure_drum([imgs[0]] * 5)
    assert still["cohesive_index_px"] == 0.0
    assert math.isnan(measure.measure_drum(imgs[0])["cohesive_index_mm"])


def test_occupancy_image_discs_and_exposure():
    D = 0.084
    # one disc: pixel area about pi r^2
    occ = measure.drum_occupancy_image([[0.003, -0.002]], 0.002, D, px=400, supersample=2)
    area_px = occ.sum() * (D / 400) ** 2
    assert area_px == pytest.approx(math.pi * 0.002**2, rel=0.02)
    assert occ.max() == 1.0 and occ.min() == 0.0
    # a packed bed of discs whose top is at z = 5 mm
    r = 0.0006
    xs = np.arange(-0.042, 0.042, r)
    zs = np.arange(-0.042, 0.005 - r + 1e-12, r)
    X, Z = np.meshgrid(xs, zs)
    pos = np.column_stack([X.ravel(), Z.ravel()])
    pos = pos[np.hypot(pos[:, 0], pos[:, 1]) < 0.042 - r]
    frames = [measure.drum_occupancy_image(pos + [0.0, dz], r, D, px=400) for dz in (-0.0004, 0.0, 0.0004)]
    img = measure.binarise_occupancy(np.mean(frames, axis=0))
    y = measure.interface(img)
    mid = np.isfinite(y)
    top_px = (0.005 + 0.0) / (D / 400)  # top of the middle frame, where 2 of 3 frames agree
    assert abs(np.nanmedian(y[mid]) - top_px) <= 1.0


def test_drum_bad_input():
    with pytest.raises(ValueError, match="square"):
        measure.interface(np.zeros((10, 12), bool))
    with pytest.raises(ValueError, match="bool"):
        measure.interface(np.full((10, 10), 0.5))
    with pytest.raises(ValueError, match="empty"):
        measure.interface(np.zeros((0, 0), bool))
    with pytest.raises(ValueError, match="crop"):
        measure.interface(np.zeros((10, 10), bool), crop=1.5)
    with pytest.raises(ValueError, match="positions_xz"):
        measure.drum_occupancy_image([[np.nan, 0.0]], 0.001, 0.084)
    with pytest.raises(ValueError, match="radii"):
        measure.drum_occupancy_image([[0.0, 0.0]], -0.001, 0.084)
    with pytest.raises(ValueError, match="diameter"):
        measure.drum_occupancy_image([[0.0, 0.0]], 0.001, 0.0)
    with pytest.raises(ValueError, match="images"):
        measure.measure_drum([])
    with pytest.raises(ValueError, match="images\\[1\\]"):
        measure.measure_drum([np.zeros((10, 10), bool), np.zeros((12, 12), bool)])
    with pytest.raises(ValueError, match="interfaces"):
        measure.cohesive_index(np.zeros((1, 10)))
    with pytest.raises(ValueError, match="rotation"):
        measure.dynamic_angle(np.zeros(10), rotation="up")


# --------------------------------------------------------------------------- GranuDrum, real images


@pytest.mark.parametrize("name", sorted(set(JPEGS.values()) | {"granudrum_mcc_30rpm_avg_cg-example.jpg"}))
def test_real_overlays_are_not_powder(name):
    path = need(name)
    img = measure.load_drum_image(path)
    a, chroma = rgb_and_overlay(path)
    red = (a[..., 0] > 150) & (a[..., 1] < 80) & (a[..., 2] < 80)
    assert red.sum() > 2000  # the wall circle
    assert not img[red].any()
    assert not img[chroma >= 40].any()
    # the powder is the big dark bed, about half of the drum
    assert 0.35 < img.mean() < 0.65


@pytest.mark.parametrize("name", sorted(set(JPEGS.values()) | {"granudrum_mcc_30rpm_avg_cg-example.jpg"}))
def test_real_interface_lies_below_the_traces(name):
    path = need(name)
    img = measure.load_drum_image(path)
    _, chroma = rgb_and_overlay(path)
    n = img.shape[0]
    y = measure.interface(img)
    rows = n / 2 - y  # row of the first powder pixel
    yc = n / 2 - (np.arange(n) + 0.5)
    xc = measure.interface_x(n)
    rr = np.hypot(*np.meshgrid(xc, yc))
    traces = (chroma >= 40) & (rr < 0.9 * n / 2)  # the coloured interface traces, not the wall circle
    checked = above = 0
    for j in np.flatnonzero(np.isfinite(rows)):
        t = np.flatnonzero(traces[:, j])
        if t.size:
            checked += 1
            above += t.max() < rows[j]
    assert checked > 0.8 * np.isfinite(rows).sum()
    assert above >= 0.99 * checked


def test_real_binarised_bmp_is_read_exactly():
    from PIL import Image

    path = need("granudrum_mcc_45rpm.bmp")
    img = measure.load_drum_image(path)
    grey = np.asarray(Image.open(path))
    assert np.mean(img == (grey == 20)) > 0.999


def _angles(names):
    out = {}
    for rpm, name in names.items():
        r = measure.measure_drum([measure.load_drum_image(need(name))])
        out[rpm] = r
    return out


def test_real_dynamic_angle_rises_with_speed():
    jp = _angles(JPEGS)
    gd = _angles(GDNATURE)
    a = [jp[k]["dynamic_angle_deg"] for k in sorted(jp)]
    b = [gd[k]["dynamic_angle_deg"] for k in sorted(gd)]
    assert all(np.isfinite(a)) and all(np.isfinite(b))
    assert a[0] < a[1] < a[2]
    assert b[0] < b[1] < b[2] < b[3]
    # the same with the line fitted over the chord
    af = [jp[k]["dynamic_angle_fit_deg"] for k in sorted(jp)]
    bf = [gd[k]["dynamic_angle_fit_deg"] for k in sorted(gd)]
    assert af[0] < af[1] < af[2] and bf[0] < bf[1] < bf[2] < bf[3]
    # the surfaces get more S-shaped with speed (cubic term and misfit of a straight line)
    assert jp[10]["cubic_a_per_mm2"] < jp[60]["cubic_a_per_mm2"]
    assert gd[10]["cubic_a_per_mm2"] < gd[45]["cubic_a_per_mm2"]


# Values quoted in the module docstring (measured with Pillow's JPEG decoder); a different
# decoder may move the ragged edges by a pixel, hence the 1 deg tolerance.
DOCUMENTED = {
    "granudrum_mcc_10rpm_avg.jpg": 26.14, "granudrum_mcc_30rpm_avg.jpg": 37.34,
    "granudrum_mcc_30rpm_avg_cg-example.jpg": 37.63, "granudrum_mcc_60rpm_avg.jpg": 51.66,
    "granudrum_mcc_10rpm_avg_gdnature.bmp": 37.85, "granudrum_mcc_15rpm_avg_gdnature.bmp": 41.56,
    "granudrum_mcc_30rpm_avg_gdnature.bmp": 48.57, "granudrum_mcc_45rpm_avg_gdnature.bmp": 54.54,
    "granudrum_mcc_45rpm.bmp": 37.10,
}


def test_real_images_report():
    if not DATA.is_dir():
        pytest.skip(f"real data {DATA} not present")
    print()
    print(f"{'image':40s} {'px':>4s} {'angle':>7s} {'fit':>7s} {'rms px':>7s} {'a 1/mm2':>10s}")
    for name, documented in DOCUMENTED.items():
        r = measure.measure_drum([measure.load_drum_image(need(name))])
        print(f"{name:40s} {r['px']:4d} {r['dynamic_angle_deg']:7.2f} {r['dynamic_angle_fit_deg']:7.2f} "
              f"{r['cubic_rms_px']:7.2f} {r['cubic_a_per_mm2']:10.3e}")
        assert abs(r["dynamic_angle_deg"] - documented) < 1.0
        assert np.isfinite(r["interface_avg_px"]).sum() > 0.6 * r["px"]


# --------------------------------------------------------------------------- GranuHeap


def cone_of_spheres(slope_deg, base=0.040, r=0.0005, spacing=None, offset=True, seed=0):
    """Spheres whose union has the outline of a cone of the given slope on the base.

    The silhouette of a sphere reaches r beyond its centre, so the outer spheres' centres
    are put on the cone surface moved inwards by r (perpendicular to it): then the union's
    envelope IS the cone, except a rounded apex (area about 0.05 r^2, nothing). Rings of
    centres are spaced r/2 along the slope and around, which leaves scallops r/32 deep.
    The shell continues a little below z = 0 so that the envelope meets the support at the
    base edge; the silhouette is cut at z = 0. The inside is filled with random spheres so
    that it is a cone of particles (the silhouette does not need them). With
    ``offset=False`` the centres lie on the cone surface itself: the naive construction,
    whose silhouette is too big by about r times the outline length.
    """
    rng = np.random.default_rng(seed)
    beta = math.radians(slope_deg)
    R = base / 2
    s = r / 2 if spacing is None else spacing
    back = r / math.sin(beta) if offset else 0.0  # inward offset measured horizontally
    R_in = R - back
    H_in = R_in * math.tan(beta)
    pts = []
    L = (R_in + r) / math.cos(beta)
    for t in np.arange(0.0, L, s):
        rho = t * math.cos(beta)  # from the axis
        z = H_in - rho * math.tan(beta)
        if z < -r:
            break
        m = max(1, int(math.ceil(2 * math.pi * rho / s)))
        ph = rng.uniform(0, 2 * math.pi) + np.arange(m) * 2 * math.pi / m
        pts.append(np.column_stack([rho * np.cos(ph), rho * np.sin(ph), np.full(m, z)]))
    shell = np.concatenate(pts)
    k = 4000
    u = rng.uniform(size=(k, 3))
    rho = R_in * np.sqrt(u[:, 0]) * 0.9
    z = (H_in - rho * math.tan(beta)) * u[:, 1]
    ph = 2 * math.pi * u[:, 2]
    inner = np.column_stack([rho * np.cos(ph), rho * np.sin(ph), z])
    return np.concatenate([shell, inner])


def test_heap_cone_30deg():
    pos = cone_of_spheres(30.0)
    r = measure.heap_angle(pos, 0.0005, n_views=16)
    # 30 deg within 1 deg is asked for; the construction above makes the bias tiny
    assert abs(r["angle_deg"] - 30.0) < 0.3
    assert r["angles_deg"].shape == (16,)
    assert r["angle_std_deg"] < 0.1
    assert r["height_m"] == pytest.approx(0.020 * math.tan(math.radians(30.0)), abs=0.0003)
    # the naive cone (outer centres on the surface) reads too steep by about a degree
    naive = measure.heap_angle(cone_of_spheres(30.0, offset=False), 0.0005, n_views=4)
    assert naive["angle_deg"] > r["angle_deg"] + 0.7
    # the second definition, lines fitted to each view's flanks, reads the cone too
    assert abs(r["flank_angle_deg"] - 30.0) < 0.5
    assert r["flank_angles_deg"].shape == (16,)


def test_heap_flank_angle_differs_from_the_triangle_on_a_rounded_heap():
    """A heap with a rounded top and a flat foot: the equal-area triangle and the flank
    fit disagree, and the flank fit is the steeper one where the flanks are steep and
    the top is flat (the area triangle averages the flat top in)."""
    rng = np.random.default_rng(0)
    b = 0.040
    u = rng.uniform(-b / 2, b / 2, size=(60000, 2))
    rho = np.hypot(u[:, 0], u[:, 1])
    top = np.minimum(0.008, np.maximum(0.0, (0.019 - rho) * math.tan(math.radians(40.0))))
    z = rng.uniform(0, 1, size=rho.size) * top
    keep = top > 0
    pos = np.column_stack([u[keep], z[keep]])
    res = measure.heap_angle(pos[::3], 0.0005, n_views=4)
    assert res["flank_angle_deg"] == pytest.approx(40.0, abs=2.5)
    assert res["flank_angle_deg"] > res["angle_deg"] + 5.0


def test_flank_line_angles_of_many_profiles_equal_line_fits_one_by_one():
    """The closed-form flank fits of many profiles at once equal np.polyfit lines fitted
    to each side's band of each profile in turn (to round-off), with NaN where a profile
    is empty or no side has two points in its band."""
    rng = np.random.default_rng(3)
    u = np.linspace(-0.02, 0.02, 81)
    apex = rng.uniform(-0.01, 0.01, (6, 5))
    slope = rng.uniform(0.2, 1.5, (6, 5, 1))
    h = np.clip(0.012 - slope * np.abs(u - apex[..., None]), 0, None)
    h += rng.normal(0, 2e-4, h.shape) * (h > 0)
    h[0, 0] = 0.0                                   # empty
    h[0, 1] = np.where(np.arange(81) == 40, 0.01, 0.0)  # one column: no flank
    h[0, 2] = np.where(u > 0, 0.01 * (1 - u / 0.02), 0.0)  # a one-sided ramp
    angles = measure.flank_line_angles(u, h)
    assert angles.shape == (6, 5) and np.isnan(angles[0, :2]).all()
    for idx in np.ndindex(6, 5):
        if idx in ((0, 0), (0, 1)):
            continue
        p = h[idx]
        top, peak = p.max(), int(np.argmax(p))
        slopes = []
        for side in (slice(0, peak + 1), slice(peak, len(p))):
            band = (p[side] >= 0.2 * top) & (p[side] <= 0.8 * top)
            if band.sum() >= 2:
                slopes.append(abs(np.polyfit(u[side][band], p[side][band], 1)[0]))
        expected = math.degrees(math.atan(np.mean(slopes)))
        assert angles[idx] == pytest.approx(expected, abs=1e-9)
        assert measure.flank_line_angle(u, p) == angles[idx]
    with pytest.raises(ValueError, match="empty"):
        measure.flank_line_angle(u, h[0, 0])
    with pytest.raises(ValueError, match="no flank points"):
        measure.flank_line_angle(u, h[0, 1])


def test_heap_silhouette_single_sphere():
    r = 0.003
    res = 20000.0
    sil = measure.heap_silhouette([[0.001, 0.002, 0.005]], r, 0.3, px_per_m=res)
    assert sil.sum() / res**2 == pytest.approx(math.pi * r**2, rel=0.01)
    # a sphere centred on the support's face shows only its upper half
    half = measure.heap_silhouette([[0.0, 0.0, 0.0]], r, 0.0, px_per_m=res)
    assert half.sum() / res**2 == pytest.approx(0.5 * math.pi * r**2, rel=0.01)
    # outside the base width (off the support) it does not count
    off = measure.heap_silhouette([[0.0, 0.030, 0.005]], r, 0.0, px_per_m=res)
    assert off.sum() == 0
    # view direction: seen along y, a sphere at y = 0.030 projects onto the axis
    along = measure.heap_silhouette([[0.0, 0.030, 0.005]], r, math.pi / 2, px_per_m=res)
    assert along.sum() > 0


def test_heap_angles_on_the_device_equal_the_host_function():
    """heap_angles paints every heap's silhouettes at once in Warp kernels; on the CPU in
    float64 its results are heap_angle's exactly, heap by heap (heaps of several sizes
    and slopes, spheres off the support and below its face, one heap with no sphere
    over the support)."""
    b, res = 0.040, 10000.0
    heaps = []
    for s in range(5):
        rng = np.random.default_rng(s)
        n = 300 + 60 * s
        rho, th = rng.uniform(0, 0.024, n), rng.uniform(0, 2 * math.pi, n)
        z = (np.maximum(0.02 - rho, 0) * math.tan(math.radians(30 + 3 * s))
             * rng.uniform(0, 1, n) - 0.0004 * (s == 2))
        heaps.append((np.column_stack([rho * np.cos(th), rho * np.sin(th), z]),
                      rng.uniform(2e-4, 4e-4, n)))
    heaps.append((np.array([[0.0, 0.0, -0.01]]), np.array([0.001])))
    got = measure.heap_angles(heaps, n_views=8, base_diameter=b, px_per_m=res, device="cpu")
    for (x, r), dev in zip(heaps, got):
        host = measure.heap_angle(x, r, n_views=8, base_diameter=b, px_per_m=res)
        assert host.keys() == dev.keys()
        for key in host:
            np.testing.assert_array_equal(np.asarray(dev[key]), np.asarray(host[key]),
                                          err_msg=key)
    assert got[0]["angle_deg"] > 5 and got[-1]["angle_deg"] == 0.0
    with pytest.raises(ValueError, match="n_views"):
        measure.heap_angles(heaps, n_views=0)


def test_heap_bad_input():
    with pytest.raises(ValueError, match="positions"):
        measure.heap_angle(np.zeros((5, 2)), 0.001)
    with pytest.raises(ValueError, match="positions"):
        measure.heap_angle(np.zeros((0, 3)), 0.001)
    with pytest.raises(ValueError, match="radii"):
        measure.heap_angle(np.zeros((2, 3)), [0.001, 0.0])
    with pytest.raises(ValueError, match="base_diameter"):
        measure.heap_angle(np.zeros((2, 3)), 0.001, base_diameter=-1)
    with pytest.raises(ValueError, match="view_angle"):
        measure.heap_silhouette(np.zeros((2, 3)), 0.001, float("nan"))


# --------------------------------------------------------------------------- GranuFlow: mass flow rate


def record(segments, dt=0.01, t_end=4.0, noise=0.0, seed=0):
    """Discharged mass (kg) at 1/dt Hz: ``segments`` is a list of (t_from, rate_kg_s)."""
    t = np.arange(0.0, t_end + dt / 2, dt)
    rate = np.zeros_like(t)
    for t0, w in segments:
        rate[t >= t0] = w
    m = np.concatenate([[0.0], np.cumsum(rate[:-1] * dt)])
    m += np.random.default_rng(seed).normal(0.0, noise, t.size) if noise else 0.0
    return t, m


def test_flow_rate_constant_slope():
    t, m = record([(0.4, 0.020)], noise=2e-5)
    r = measure.mass_flow_rate(t, m, window=0.5)
    assert r["flowing"] and not r["clogged"] and not r["stopped"]
    assert r["mass_flow_rate_kg_s"] == pytest.approx(0.020, rel=0.005)
    assert r["window_start_s"] >= 0.4 - 1e-9
    assert r["t_flow_start_s"] == pytest.approx(0.4, abs=0.11)
    assert r["window_r"] > 0.999


def test_flow_rate_clog_gives_zero():
    t, m = record([(0.3, 0.010), (1.1, 0.0)], noise=1e-5)
    r = measure.mass_flow_rate(t, m)
    assert r["flowing"] is False and r["clogged"] is True and r["stopped"] is True
    assert r["mass_flow_rate_kg_s"] == 0.0
    assert math.isnan(r["window_r"])
    assert r["t_arrest_s"] == pytest.approx(1.1, abs=0.1)
    assert math.isnan(r["t_restart_s"])
    assert "clog" in r["reason"]


def test_flow_rate_no_flow():
    t, m = record([(0.3, 0.0004), (1.0, 0.0)])  # a few particles, 0.28 g
    r = measure.mass_flow_rate(t, m)
    assert r["flowing"] is False and r["mass_flow_rate_kg_s"] == 0.0
    assert "no flow" in r["reason"]
    t, m = record([])
    assert measure.mass_flow_rate(t, m)["flowing"] is False


def test_flow_rate_arch_then_restart():
    t, m = record([(0.2, 0.015), (1.0, 0.0), (1.6, 0.015)], noise=1e-5)
    r = measure.mass_flow_rate(t, m)
    assert r["flowing"] and r["stopped"] and not r["clogged"]
    assert r["t_arrest_s"] == pytest.approx(1.0, abs=0.1)
    assert r["t_restart_s"] == pytest.approx(1.6, abs=0.1)
    assert r["mass_flow_rate_kg_s"] == pytest.approx(0.015, rel=0.01)


def test_flow_rate_tube_emptied():
    t, m = record([(0.3, 0.160), (1.3, 0.0)])  # 160 g discharged out of 199 g, then empty
    r = measure.mass_flow_rate(t, m, fill_mass=0.199)
    assert r["flowing"] and r["emptied"] and not r["clogged"]
    assert r["mass_flow_rate_kg_s"] == pytest.approx(0.160, rel=0.005)
    # without the fill mass a final stop cannot be told from a clog (documented)
    assert measure.mass_flow_rate(t, m)["clogged"] is True


@pytest.mark.parametrize("segments, noise, step", [
    ([(0.4, 0.020)], 2e-5, 0.0), ([(0.3, 0.010), (1.1, 0.0)], 1e-5, 0.0),
    ([(0.2, 0.015), (1.0, 0.0), (1.6, 0.015)], 0.0, 2e-5), ([(0.5, 0.03)], 0.0, 3e-4),
    ([(0.3, 0.0004), (1.0, 0.0)], 0.0, 0.0), ([], 0.0, 0.0), ([(0.1, 0.01)], 3e-3, 0.0)])
def test_steadiest_window_is_that_of_fitting_each_in_turn(segments, noise, step):
    """The screen of every window at once picks the window (and its fit) that fitting
    each window in order would: steady, clogged, restarting, quantised (whole
    particles), trickling, empty and noisy records."""
    t, m = record(segments, noise=noise)
    if step:
        m = np.floor(m / step) * step
    w, eps = 0.5, 1e-9 * 4.0
    ends = np.searchsorted(t, t + w + eps, side="right")
    floor = (1e-12 * max(float(np.ptp(m)), 1e-300)) ** 2
    best = (-np.inf, 0.0, -1, -1)
    for i in range(t.size):
        if t[ends[i] - 1] < t[i] + w - eps:
            break
        fit = measure._window_fit(t, m, i, int(ends[i]), floor) if ends[i] - i >= 3 else None
        if fit is not None and fit[0] > best[0]:
            best = (fit[0], fit[1], i, int(ends[i]))
    assert measure._steadiest_window(t, m, w, eps) == best


def test_flow_rate_bad_input():
    t, m = record([(0.3, 0.01)])
    with pytest.raises(ValueError, match="mass"):
        measure.mass_flow_rate(t, np.where(t > 1, np.nan, m))
    with pytest.raises(ValueError, match="t must be strictly increasing"):
        measure.mass_flow_rate(t[::-1], m)
    with pytest.raises(ValueError, match="window"):
        measure.mass_flow_rate(t, m, window=10.0)
    with pytest.raises(ValueError, match="window"):
        measure.mass_flow_rate(t, m, window=0.0)
    with pytest.raises(ValueError, match="mass has shape"):
        measure.mass_flow_rate(t, m[:-1])


# --------------------------------------------------------------------------- Beverloo

ORIFICES_MM = np.array([2, 4, 8, 12, 18, 22, 28], float)

# Measured GranuFlow mass flow rates of MCC (g/s), "set B" in ../shared/data/mcc/SOURCES.md:
# BenDJenkins/GranuFlowDigitalTwin, PostProcessMassFlowrateMCC.py line 157 at a620f671
# ("Added MCC version of post-processing script including comparison to real world data").
# 0 at 2 and 4 mm means the orifice does not flow.
MCC_B_G_S = np.array([0, 0, 4.19, 14.27, 46.13, 81.01, 159.94])


def beverloo(D, C, Dmin, g=9.81):
    return C * math.sqrt(g) * np.clip(D - Dmin, 0, None) ** 2.5


def test_beverloo_recovers_synthetic_parameters():
    C, Dmin = 600.0, 0.0025
    D = ORIFICES_MM / 1000
    clean = beverloo(D, C, Dmin)
    clean[:2] = 0.0  # not flowing
    rng = np.random.default_rng(3)
    est, err = [], []
    for _ in range(200):
        W = clean * (1 + 0.02 * rng.standard_normal(D.size))
        r = measure.beverloo_fit(D, W)
        assert r["ok"] and r["n_flowing"] == 5
        est.append([r["C_kg_m3"], r["Dmin_m"]])
        err.append([r["C_err_kg_m3"], r["Dmin_err_m"]])
    est, err = np.array(est), np.array(err)
    truth = np.array([C, Dmin])
    # unbiased to well within one standard uncertainty
    assert np.all(np.abs(est.mean(0) - truth) < 0.3 * err.mean(0))
    # the returned uncertainties describe the scatter: with 3 degrees of freedom the
    # estimated sigma is itself uncertain (mean of s below sigma), ratio about 1.15
    ratio = est.std(0) / err.mean(0)
    assert np.all((ratio > 0.8) & (ratio < 1.5))
    assert np.all(np.median(np.abs(est - truth) / err, axis=0) < 1.2)
    # one realisation: within 3 standard uncertainties
    W = clean * (1 + 0.02 * np.random.default_rng(11).standard_normal(D.size))
    r = measure.beverloo_fit(D, W)
    assert abs(r["C_kg_m3"] - C) < 3 * r["C_err_kg_m3"]
    assert abs(r["Dmin_m"] - Dmin) < 3 * r["Dmin_err_m"]


def test_beverloo_absolute_weighting_with_constant_noise():
    C, Dmin = 600.0, 0.0025
    D = ORIFICES_MM[2:] / 1000
    clean = beverloo(D, C, Dmin)
    rng = np.random.default_rng(5)
    est, err = [], []
    for _ in range(200):
        W = clean + 0.002 * clean.max() * rng.standard_normal(D.size)
        r = measure.beverloo_fit(D, W, weighting="absolute")
        est.append([r["C_kg_m3"], r["Dmin_m"]])
        err.append([r["C_err_kg_m3"], r["Dmin_err_m"]])
    est, err = np.array(est), np.array(err)
    assert np.all(np.abs(est.mean(0) - [C, Dmin]) < 0.3 * err.mean(0))
    ratio = est.std(0) / err.mean(0)
    assert np.all((ratio > 0.8) & (ratio < 1.5))


def test_beverloo_mcc_measured_set_b():
    D = ORIFICES_MM / 1000
    W = MCC_B_G_S / 1000
    r = measure.beverloo_fit(D, W)
    u = measure.beverloo_fit(D, W, weighting="absolute")
    print()
    for label, q in (("relative", r), ("unweighted", u)):
        print(f"MCC set B, {label}: C = {q['C_kg_m3']:.1f} +/- {q['C_err_kg_m3']:.1f} kg/m3, "
              f"Dmin = {1e3 * q['Dmin_m']:.2f} +/- {1e3 * q['Dmin_err_m']:.2f} mm")
        assert 300 < q["C_kg_m3"] < 900 and 0.0012 < q["Dmin_m"] < 0.0048
    assert r["ok"] and r["n_flowing"] == 5
    # a sensible Beverloo C (about c x rho_b, c 0.5-0.7, rho_b below 1580) and Dmin between
    # one and four particle diameters of 1.2 mm
    assert 300 < r["C_kg_m3"] < 900
    assert 0.0012 < r["Dmin_m"] < 0.0048
    assert r["C_err_kg_m3"] < 0.05 * r["C_kg_m3"]
    # the classic form with a bulk density: c = C / rho, k = Dmin / d
    cl = measure.beverloo_classic(D, W, rho_b=950.0, d_particle=0.0012)
    print(f"MCC set B, rho_b = 950 kg/m3 assumed, d = 1.2 mm: c = {cl['c']:.3f}, k = {cl['k']:.2f}")
    assert cl["c"] == pytest.approx(r["C_kg_m3"] / 950.0, rel=1e-6)
    assert cl["k"] == pytest.approx(r["Dmin_m"] / 0.0012, rel=1e-6)
    assert cl["c_err"] == pytest.approx(r["C_err_kg_m3"] / 950.0, rel=1e-6)


def test_beverloo_fewer_than_three_flowing():
    D = ORIFICES_MM / 1000
    W = np.array([0, 0, 0, 0, 0, 0.081, 0.160])
    r = measure.beverloo_fit(D, W)
    assert r["ok"] is False and r["n_flowing"] == 2
    assert math.isnan(r["C_kg_m3"]) and math.isnan(r["Dmin_m"]) and math.isnan(r["C_err_kg_m3"])
    assert "3" in r["reason"]
    # an explicit flowing mask wins over W > 0
    W2 = MCC_B_G_S / 1000
    fl = np.array([0, 0, 0, 0, 1, 1, 0], bool)
    assert measure.beverloo_fit(D, W2, flowing=fl)["ok"] is False
    assert measure.beverloo_classic(D, W, 950.0, 0.0012)["ok"] is False


def test_beverloo_xarray():
    xr = pytest.importorskip("xarray")
    D = ORIFICES_MM / 1000
    W1 = MCC_B_G_S / 1000
    W2 = beverloo(D, 500.0, 0.003)
    W2[:2] = 0
    W3 = np.array([0, 0, 0, 0, 0, 0.05, 0.1])
    da = xr.DataArray(np.stack([W1, W2, W3]), dims=("sample", "orifice_mm"),
                      coords={"sample": [0, 1, 2], "orifice_mm": ORIFICES_MM})
    ds = measure.beverloo_fit(D, da)
    assert isinstance(ds, xr.Dataset)
    assert ds["C_kg_m3"].dims == ("sample",)
    assert ds["C_kg_m3"].attrs["units"] == "kg m-3"
    ref = measure.beverloo_fit(D, W1)
    assert float(ds["C_kg_m3"][0]) == pytest.approx(ref["C_kg_m3"])
    assert float(ds["Dmin_m"][1]) == pytest.approx(0.003, rel=1e-4)
    assert bool(ds["ok"][2]) is False and np.isnan(float(ds["C_kg_m3"][2]))
    # a 1-D DataArray gives the plain dict; D may be a DataArray coordinate
    one = measure.beverloo_fit(da["orifice_mm"] / 1000, da.sel(sample=0))
    assert isinstance(one, dict) and one["C_kg_m3"] == pytest.approx(ref["C_kg_m3"])
    # classic form with a per-orifice flowing density
    rho = xr.full_like(da, 900.0)
    cl = measure.beverloo_classic(D, da, rho, 0.0012)
    assert float(cl["c"][0]) == pytest.approx(ref["C_kg_m3"] / 900.0, rel=1e-6)


def test_flowing_density():
    W, v = 0.046, 0.0276  # kg/s, m/s
    rho = measure.flowing_density(W, v)
    assert rho == pytest.approx(4 * W / (math.pi * 0.0475**2 * v))
    arr = measure.flowing_density(np.array([0.0, 0.01]), np.array([0.0, 0.01]))
    assert math.isnan(arr[0]) and arr[1] == pytest.approx(4 * 0.01 / (math.pi * 0.0475**2 * 0.01))
    with pytest.raises(ValueError, match="v_top"):
        measure.flowing_density(0.01, 0.0)
    with pytest.raises(ValueError, match="tube_diameter"):
        measure.flowing_density(0.01, 0.01, tube_diameter=0.0)
    with pytest.raises(ValueError, match="W"):
        measure.flowing_density(np.nan, 0.01)


def test_beverloo_bad_input():
    D = ORIFICES_MM / 1000
    with pytest.raises(ValueError, match="W has shape"):
        measure.beverloo_fit(D, np.ones(3))
    with pytest.raises(ValueError, match="D"):
        measure.beverloo_fit(-D, np.ones(7))
    with pytest.raises(ValueError, match="NaN"):
        measure.beverloo_fit(D, np.full(7, np.nan))
    with pytest.raises(ValueError, match="d_particle"):
        measure.beverloo_classic(D, np.ones(7), 900.0, 0.0)
    with pytest.raises(ValueError, match="D"):
        measure.beverloo_fit([], [])


def test_otsu_threshold_maximises_the_between_class_variance():
    """Against the definition (scikit-image's threshold_otsu is not a dependency): for
    every split of the 8-bit levels, the weighted variance between the two classes; our
    threshold lies on the best split."""
    rng = np.random.default_rng(3)
    for trial in range(5):
        dark = rng.normal(60 + 10 * trial, 12, 4000)
        light = rng.normal(180, 20, 2500 + 500 * trial)
        values = np.clip(np.concatenate([dark, light]), 0, 255)
        q = np.rint(values)
        best, best_split = -1.0, None
        for t in range(1, 256):
            lo, hi = q[q < t], q[q >= t]
            if len(lo) == 0 or len(hi) == 0:
                continue
            w0, w1 = len(lo) / len(q), len(hi) / len(q)
            between = w0 * w1 * (lo.mean() - hi.mean()) ** 2
            if between > best * (1 + 1e-12):
                best, best_split = between, t
        threshold = measure.otsu_threshold(values)
        lo, hi = q[q < threshold], q[q >= threshold]
        ours = len(lo) * len(hi) / len(q) ** 2 * (lo.mean() - hi.mean()) ** 2
        assert ours == pytest.approx(best, rel=1e-9), (trial, threshold, best_split)


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_device_drum_camera_matches_the_host_images(precision):
    """The drum twin's images are made on the simulation's device. On the CPU they must be
    the host rasteriser's exactly, world by world: each pixel, each interface column, and
    an exposure's half-the-frames threshold (a disc that moves between frames)."""
    from demwarp.materials import ContactLaw, Material
    from demwarp.model import ModelBuilder
    from demwarp.simulation import Simulation

    rng = np.random.default_rng(3)
    b = ModelBuilder()
    beds = []
    for _ in range(3):
        n = 60
        x = np.zeros((n, 3))
        x[:, 0] = np.linspace(-0.035, 0.035, n) + rng.uniform(-1e-4, 1e-4, n)
        x[:, 1] = np.where(np.arange(n) % 2, 0.01, 0.03)  # two layers, no overlaps
        x[:, 2] = rng.uniform(-0.03, 0.0, n)
        r = rng.uniform(0.0008, 0.0012, n)
        b.add_world(x, r, material=Material(density=1000.0, youngs=5e6, poisson=0.3),
                    law=ContactLaw(), box=([-0.05, -0.05, -0.05], [0.05, 0.05, 0.05]))
        beds.append((x, r))
    sim = Simulation(b.finalize(), dt=1e-5, device="cpu", precision=precision)
    cam = measure.DrumCamera(sim, 0.084, 200)
    cam.start()
    cam.frame()
    images = cam.images()
    interfaces = cam.interfaces(0.1)
    x_dev = sim.positions()
    for w, (_, r) in enumerate(beds):
        sl = sim.model.world_slice(w)
        ref = measure.binarise_occupancy(measure.drum_occupancy_image(x_dev[sl][:, [0, 2]], r, 0.084, px=200))
        assert ref.sum() > 1000
        assert np.array_equal(images[w], ref)
        assert np.array_equal(interfaces[w], measure.interface(ref, 0.1), equal_nan=True)
    # a three-frame exposure: powder where covered in at least two frames
    frames = []
    cam.start()
    for k in range(3):
        if k:
            sim.step(400)  # the spheres fall by several pixels
        cam.frame()
        frames.append([measure.drum_occupancy_image(sim.positions(w)[:, [0, 2]], beds[w][1], 0.084,
                                                    px=200) for w in range(3)])
    for w in range(3):
        ref = measure.binarise_occupancy(sum(f[w] for f in frames) / 3.0)
        assert not np.array_equal(ref, frames[0][w] > 0)  # the frames differ
        assert np.array_equal(cam.images()[w], ref)
        assert np.array_equal(cam.interfaces(0.1)[w], measure.interface(ref, 0.1),
                              equal_nan=True)
    # the outer ring's powder, counted on the device: wall_coverage's numerator
    ring = measure.outer_ring(200, 0.1)
    for crop in (0.1, 0.3):
        powder = cam.ring_powder(crop)
        for w, image in enumerate(cam.images()):
            assert powder[w] / measure.outer_ring(200, crop).sum() == \
                measure.wall_coverage(image, crop=crop)
    assert cam.ring_powder(0.1)[0] == (cam.images()[0] & ring).sum() > 0


def test_wall_coverage_of_a_half_bed_and_of_a_coated_wall():
    n = 200
    x = measure.interface_x(n)
    rr = np.hypot(x[None, :], x[:, None])
    drum = rr <= n / 2
    half = drum & (np.arange(n)[:, None] >= n / 2)  # the lower half filled
    assert measure.wall_coverage(half, crop=0.1) == pytest.approx(0.5, abs=0.01)
    coat = half | (drum & (rr > 0.93 * n / 2))  # and a coat all round the wall
    assert measure.wall_coverage(np.stack([coat, coat]), crop=0.1) > 0.8
    with pytest.raises(ValueError, match="square"):
        measure.wall_coverage(np.zeros((3, 4), bool))
