"""Measurements of the three Granutools instruments (GranuDrum, GranuHeap, GranuFlow).

Plain numpy functions: image and array processing only, no simulation. They work the same
on simulated data (particle positions, occupancy images, mass records of a twin) and on real
measured data (instrument images, weighed masses). Units are SI on input; returned keys name
their unit (``dynamic_angle_deg``, ``cohesive_index_mm``, ``mass_flow_rate_kg_s`` ...).

Malformed input (wrong shape, empty array, NaN where a number is needed, non-positive size)
raises ``ValueError`` naming the offending argument. A measurement that is impossible on
well-formed data (an interface that is NaN at the chord ends, fewer than three flowing
orifices) returns NaN with a flag or reason instead, so that one odd sample does not stop a
study.

GranuDrum
---------
Image conventions (every drum function):

* A drum image is a square 2-D array, row 0 at the top, whose full width and height span the
  drum's inner diameter D (84 mm). ``n`` is its size in pixels, so ``n`` px = D.
* Column ``j`` has its centre at ``x = j + 0.5 - n/2`` px (x to the right, 0 on the drum
  axis). The interface of a column is given as a height ``y`` in px ABOVE the drum axis
  (y up): ``y = n/2 - i`` where ``i`` is the row of the first powder pixel from the top, i.e.
  ``y`` is the upper edge of that pixel, the air/powder boundary. With pixel-centre sampling
  of a surface this estimate is unbiased (the pixel-centre height would be 0.5 px low).
* Crop (``crop=0.10``): following the reference analysis (granudrum_analysis, whose
  ``crop_image``/``crop_points`` keep a circle of diameter ``(1 - crop) * D``), only pixels
  inside the centred circle of radius ``(1 - crop) * n / 2`` are searched. A column that
  has powder already in its topmost in-circle pixel has its true surface in the cropped ring
  (powder stuck on or climbing the wall) and is NaN, as are columns outside the circle and
  columns without powder. (The reference code would report the crop circle itself there.)
  So ``crop=0.10`` removes a ring 0.05 D wide; for a ring 0.10 D wide pass ``crop=0.20``.
* Sign of the dynamic angle: ``rotation="clockwise"`` (the default) means the drum turns
  clockwise as seen in the image: the left wall moves up, the bed is raised on the LEFT and
  the surface layer flows down to the right, as in all the real MCC images. The angle is
  measured in the flowing direction and is positive for that normal state:
  ``atan((y(-D/10) - y(+D/10)) / (D/5))``. ``rotation="counterclockwise"`` mirrors it.
* Cohesive index: per column, the population standard deviation (ddof=0) over the images
  of the interface height, averaged over the columns that have an interface in every image.
  Reported in image px, in the Granutools convention (px of an 800 px drum diameter:
  ``px * 800 / n``) and in mm (``px * D_mm / n``).
* Cubic fit: ``y = a x^3 + b x^2 + c x + d`` on the averaged interface with x and y in px as
  above (origin on the drum axis); also converted to mm (``a_per_mm2`` ...), which makes
  images of different resolutions comparable (``a`` in px units scales with n^2).

Threshold of real images (``load_drum_image``): pixels whose chroma (max - min of R, G, B)
is at least 40 grey levels are the software's coloured overlays (red wall circle, interface
traces) and are never powder; the overlay mask grows into touching pixels of chroma >= 24
and is closed over 1-2 px holes, and the powder mask is opened (3 x 3) to drop the thin dark
rims JPEG coding leaves along the traces (see ``load_drum_image``). The grey level is the ITU-R 601 luma; the powder/air threshold
is Otsu's (maximum between-class variance of the 256-level histogram of the non-overlay
pixels inside the drum circle), taking the middle of the optimal plateau, so that a
binarised image (levels 20 and 248) is cut half-way. Dark = powder. On the averaged images
the Otsu level falls at about the middle of the grey blur band (about 130 of 255), i.e. at
the mean interface position.

Measured on the real MCC images of ../shared/data/mcc (see SOURCES.md there), with this
module's defaults (crop 0.10, chord D/5, Otsu threshold; one averaged image each, so no
cohesive index):

===================================== ===== ====== ======= ====== ======= ==========
image                                 px    thr    angle   fit    cubic   cubic a
                                            (grey) (deg)   (deg)  rms px  (1/mm^2)
===================================== ===== ====== ======= ====== ======= ==========
granudrum_mcc_10rpm_avg.jpg           808   133.5  26.14   26.65  1.20    1.28e-05
granudrum_mcc_30rpm_avg.jpg           808   133.5  37.34   37.47  1.76    1.43e-04
granudrum_mcc_30rpm_avg_cg-example    808   133.5  37.63   37.95  1.42    1.46e-04
granudrum_mcc_60rpm_avg.jpg           808   133.5  51.66   52.11  3.83    4.75e-04
granudrum_mcc_10rpm_avg_gdnature.bmp  406   136.5  37.85   37.69  1.08    7.51e-05
granudrum_mcc_15rpm_avg_gdnature.bmp  406   136.5  41.56   40.95  1.56    1.30e-04
granudrum_mcc_30rpm_avg_gdnature.bmp  406   136.5  48.57   49.08  2.49    3.06e-04
granudrum_mcc_45rpm_avg_gdnature.bmp  406   136.5  54.54   54.97  3.40    5.10e-04
granudrum_mcc_45rpm.bmp (binarised)   400   134.0  37.10   37.37  1.78    9.71e-05
===================================== ===== ====== ======= ====== ======= ==========

"angle" is ``dynamic_angle_deg`` (chord end points), "fit" ``dynamic_angle_fit_deg``. Both
series rise with speed (JPEGs 10 -> 30 -> 60 rpm; gdnature 10 -> 15 -> 30 -> 45 rpm); the
gdnature surfaces are steeper than the JPEGs' at the same speed, and the binarised 45 rpm
image is much flatter than the gdnature 45 rpm one (different experiments, see SOURCES.md).
The 10 rpm JPEG's edge is ragged at particle scale, so its chord angle moves by about 1 deg
with small changes of the binarisation (e.g. 27.2 deg without the opening step). Moving the
threshold from 80 to 190 grey levels moves the angles by 1 to 1.5 deg (10 rpm JPEG 25.9 to
26.9, 60 rpm JPEG 50.3 to 51.8, gdnature 45 rpm 54.1 to 55.0 deg).

(``tests/test_measure.py::test_real_images_report`` prints this table again.)

GranuHeap
---------
Spheres (x, y, z) with z = 0 on the support's top face and the heap axis at x = y = 0 are
projected orthographically along a horizontal direction; the silhouette is rasterised over
exactly the base width b (40 mm) and above z = 0. Default resolution 20 px/mm (0.05 mm
pixels; b = 800 px): about 20 px per 1 mm particle, so the edge quantisation of the area
averages out to far below 0.01 deg. The area-equivalent isosceles triangle of base b has
tan(alpha) = 4 A / b^2. The 16 views are spread over 180 deg (``k * pi / n_views``):
orthographic silhouettes from opposite sides are mirror images, so 180 deg gives 16 distinct
ones.

GranuFlow
---------
``mass_flow_rate`` takes the steadiest window (best linear correlation among all windows of
``window`` seconds, as the reference twin does) and decides whether the orifice flows; see its
docstring for the exact no-flow and clog criteria. ``beverloo_fit`` fits the Granutools form
W = C sqrt(g) (D - Dmin)^(5/2) by scipy ``curve_fit``; ``beverloo_classic`` fits
W = c rho sqrt(g) (D - k d)^(5/2) with a given (static bulk or flowing) density.

Measured MCC GranuFlow set B (SOURCES.md; 8 to 28 mm flowing, 2 and 4 mm not):
relative weighting (default) C = 452.4 +/- 8.9 kg/m^3, Dmin = 1.89 +/- 0.08 mm;
unweighted C = 487.0 +/- 9.3 kg/m^3, Dmin = 2.42 +/- 0.17 mm. The two disagree by more than
their uncertainties: the 5/2 law does not fit these five points exactly. With a bulk density
of 950 kg/m^3 (an assumption, about 0.6 x 1580, not a measurement) and d = 1.2 mm: c = 0.476,
k = 1.57 (relative) or c = 0.513, k = 2.02 (unweighted).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})  # forward only: no adjoint code to compile

__all__ = [
    "otsu_threshold",
    "load_drum_image",
    "drum_occupancy_image",
    "binarise_occupancy",
    "interface",
    "interface_x",
    "dynamic_angle",
    "fitted_angles",
    "cohesive_index",
    "cubic_fit",
    "measure_drum",
    "measure_interfaces",
    "wall_coverage",
    "DrumCamera",
    "heap_silhouette",
    "silhouette_profile",
    "gaussian_profile_angle",
    "flank_line_angle",
    "flank_line_angles",
    "edge_band_angle",
    "heap_angle",
    "mass_flow_rate",
    "beverloo_fit",
    "beverloo_classic",
    "flowing_density",
]

GRANUTOOLS_CI_PX = 800  # drum diameter in px of the Granutools cohesive-index convention
OVERLAY_CHROMA = 40  # grey levels of max-min(R,G,B) from which a pixel is a coloured overlay


# --------------------------------------------------------------------------- validation


def _positive(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _fraction(name, value, lo=0.0, hi=1.0, lo_open=False, hi_open=True):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    bad = (not math.isfinite(v)) or v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi)
    if bad:
        lb = "(" if lo_open else "["
        hb = ")" if hi_open else "]"
        raise ValueError(f"{name} must lie in {lb}{lo}, {hi}{hb}, got {value!r}")
    return v


def _finite_array(name, value, ndim=None, allow_nan=False, dtype=float):
    try:
        a = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name} is empty")
    if not allow_nan and not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def _bool_image(name, image):
    a = np.asarray(image)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D image, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name} is empty")
    if a.shape[0] != a.shape[1]:
        raise ValueError(f"{name} must be square (it spans the drum diameter), got shape {a.shape}")
    if a.dtype == bool:
        return a
    if np.issubdtype(a.dtype, np.integer) and np.all((a == 0) | (a == 1)):
        return a.astype(bool)
    raise ValueError(
        f"{name} must be a bool image (True = powder); threshold grey or occupancy images first "
        f"(dtype {a.dtype})"
    )


def _radii(name, radii, n):
    r = _finite_array(name, radii)
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {r.shape}")
    if np.any(r <= 0):
        raise ValueError(f"{name} must be positive")
    return r


# --------------------------------------------------------------------------- rasteriser


def _raster_discs(u, v, r, u0, du, nu, v_top, dv, nv):
    """Union of discs (centre u, v; radius r) sampled at pixel centres.

    Column j has centre u0 + (j + 0.5) du; row i (0 at the top) has centre
    v_top - (i + 0.5) dv. Returns a bool image (nv, nu). Each disc is cut into one vertical
    interval per column it covers; the intervals are painted with a difference array, so the
    cost is N x (columns per disc), not N x pixels per disc.
    """
    img = np.zeros((nv, nu), dtype=bool)
    if u.size == 0:
        return img
    k = int(np.ceil(2.0 * r.max() / du)) + 2
    chunk = max(1, 2_000_000 // k)
    diff = np.zeros((nv + 1) * nu, dtype=np.int32)
    offs = np.arange(k)
    for s in range(0, u.size, chunk):
        uu, vv, rr = u[s : s + chunk], v[s : s + chunk], r[s : s + chunk]
        j_lo = np.ceil((uu - rr - u0) / du - 0.5).astype(np.int64)
        j = j_lo[:, None] + offs[None, :]
        uc = u0 + (j + 0.5) * du
        h2 = rr[:, None] ** 2 - (uc - uu[:, None]) ** 2
        ok = (h2 > 0) & (j >= 0) & (j < nu)
        h = np.sqrt(np.where(ok, h2, 0.0))
        vc = vv[:, None]
        i_lo = np.ceil((v_top - vc - h) / dv - 0.5).astype(np.int64)
        i_hi = np.floor((v_top - vc + h) / dv - 0.5).astype(np.int64)
        i_lo = np.maximum(i_lo, 0)
        i_hi = np.minimum(i_hi, nv - 1)
        ok &= i_lo <= i_hi
        jj, lo, hi = j[ok], i_lo[ok], i_hi[ok]
        diff += np.bincount(lo * nu + jj, minlength=diff.size).astype(np.int32)
        diff -= np.bincount((hi + 1) * nu + jj, minlength=diff.size).astype(np.int32)
    img = np.cumsum(diff.reshape(nv + 1, nu), axis=0)[:nv] > 0
    return img


# --------------------------------------------------------------------------- GranuDrum


def otsu_threshold(values) -> float:
    """Otsu's threshold of 8-bit grey values: the dark class is ``values < threshold``.

    The between-class variance of the 256-bin histogram is maximised; where it has a plateau
    (an image with only two levels), the middle of the plateau is taken. Returns a level in
    grey units (a half-integer).
    """
    v = _finite_array("values", values).ravel()
    q = np.clip(np.rint(v), 0, 255).astype(np.int64)
    hist = np.bincount(q, minlength=256).astype(float)
    p = hist / hist.sum()
    w0 = np.cumsum(p)
    mu = np.cumsum(p * np.arange(256))
    mu_t = mu[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sb = (mu_t * w0 - mu) ** 2 / (w0 * (1.0 - w0))
    sb[~np.isfinite(sb)] = 0.0
    if sb.max() <= 0:
        raise ValueError("values have a single grey level; no threshold can separate powder from air")
    best = np.flatnonzero(sb >= sb.max() * (1.0 - 1e-9))
    return float(0.5 * (best[0] + best[-1])) + 0.5


def _overlay_mask(chroma, strong):
    """Coloured overlay pixels: chroma >= ``strong``, grown (hysteresis, 8-connected) into
    touching pixels of chroma >= 0.6 * strong, then morphologically closed (3 x 3). The weak
    level and the closing catch the dark, less saturated pixels inside the traces (e.g. RGB
    52, 25, 60 or 36, 28, 39) that JPEG coding leaves; far from the overlays the MCC images
    never reach chroma 25."""
    from scipy import ndimage

    strong = _positive("overlay_chroma", strong)
    seed = chroma >= strong
    weak = chroma >= 0.6 * strong
    lab, nlab = ndimage.label(weak, structure=np.ones((3, 3), bool))
    keep = np.zeros(nlab + 1, bool)
    keep[np.unique(lab[seed])] = True
    keep[0] = False
    mask = keep[lab]
    # close 1-2 px holes between overlay pixels (grey-looking JPEG pixels inside a trace)
    return mask | ndimage.binary_closing(mask, structure=np.ones((3, 3), bool))


def load_drum_image(path, threshold=None, overlay_chroma=OVERLAY_CHROMA, opening=1) -> np.ndarray:
    """Read a real GranuDrum image and return it as a bool array (True = powder).

    Greyscale or RGB. Powder is dark, air light, outside the drum white. Pixels whose chroma
    ``max(R,G,B) - min(R,G,B)`` is at least ``overlay_chroma`` (40 of 255) are the instrument
    software's coloured overlays (red wall circle; magenta, blue, green, yellow interface
    traces) and are classed as NOT powder, whatever their brightness. Genuine grey pixels of
    the MCC JPEGs have chroma below about 20, the overlays 60 to 220.

    ``threshold``: grey level (luma 0-255) below which a pixel is powder; None (default)
    takes Otsu's threshold of the non-overlay pixels inside the drum circle
    (:func:`otsu_threshold`).

    ``opening``: the powder mask is morphologically opened with a 3 x 3 square this many
    times (default 1; 0 disables). This removes dark structures thinner than 3 px that are
    not powder: the dark rims that JPEG coding leaves along the coloured traces (e.g. RGB
    19, 31, 31 just above a trace at 60 rpm) and isolated specks of dust. The bed, which is
    hundreds of px thick with a smooth edge, is unchanged by it.
    """
    from PIL import Image

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"path {str(path)!r} is not a file")
    with Image.open(p) as im:
        if im.mode in ("L", "I;16", "I", "F"):
            grey = np.asarray(im, dtype=float)
            if im.mode != "L" and grey.max() > 255:
                grey = grey * (255.0 / grey.max())
            chroma = None
        else:
            rgb = np.asarray(im.convert("RGB"), dtype=float)
            chroma = rgb.max(axis=2) - rgb.min(axis=2)
            grey = rgb @ np.array([0.299, 0.587, 0.114])
    if grey.ndim != 2 or grey.size == 0:
        raise ValueError(f"image {str(path)!r} has unusable shape {grey.shape}")
    overlay = np.zeros(grey.shape, bool) if chroma is None else _overlay_mask(chroma, overlay_chroma)
    if threshold is None:
        h, w = grey.shape
        yy, xx = np.mgrid[0:h, 0:w]
        r = np.hypot(yy + 0.5 - h / 2, xx + 0.5 - w / 2)
        sel = (r <= min(h, w) / 2) & ~overlay
        threshold = otsu_threshold(grey[sel])
    else:
        threshold = _fraction("threshold", threshold, 0.0, 256.0, lo_open=True, hi_open=False)
    powder = (grey < threshold) & ~overlay
    if opening:
        from scipy import ndimage

        powder = ndimage.binary_opening(powder, structure=np.ones((3, 3), bool), iterations=int(opening))
    return powder


def drum_occupancy_image(positions_xz, radii, diameter, px=400, supersample=1) -> np.ndarray:
    """Projected occupancy of particle discs in a drum image (one frame).

    ``positions_xz``: (N, 2) particle centres in metres relative to the drum centre, x to the
    right and z up, as seen along the drum axis (the image's view: for a drum turning
    clockwise in the image the bed is raised on the left). ``radii``: scalar or (N,) in m.
    ``diameter``: drum inner diameter (m), the image's width and height. ``px``: image size.

    Returns a float (px, px) image in [0, 1], row 0 at the top: the fraction of each pixel
    covered by at least one disc, sampled at ``supersample**2`` points per pixel (1: the pixel
    centre only, so 0 or 1). An exposure is the mean of several frames' images; threshold it
    with :func:`binarise_occupancy`.
    """
    xz = _finite_array("positions_xz", positions_xz, ndim=2)
    if xz.shape[1] != 2:
        raise ValueError(f"positions_xz must have shape (N, 2), got {xz.shape}")
    r = _radii("radii", radii, xz.shape[0])
    d = _positive("diameter", diameter)
    if int(px) != px or px < 8:
        raise ValueError(f"px must be an integer >= 8, got {px!r}")
    if int(supersample) != supersample or supersample < 1:
        raise ValueError(f"supersample must be an integer >= 1, got {supersample!r}")
    px, s = int(px), int(supersample)
    n = px * s
    step = d / n
    img = _raster_discs(xz[:, 0], xz[:, 1], r, -d / 2, step, n, d / 2, step, n)
    if s == 1:
        return img.astype(float)
    return img.reshape(px, s, px, s).mean(axis=(1, 3))


def binarise_occupancy(occupancy, threshold=0.5) -> np.ndarray:
    """Bool powder image from an occupancy image: ``occupancy >= threshold``.

    For an exposure averaged over frames, 0.5 means powder for at least half the exposure.
    """
    occ = _finite_array("occupancy", occupancy, ndim=2)
    t = _fraction("threshold", threshold, 0.0, 1.0, lo_open=True, hi_open=False)
    return occ >= t


def interface_x(n) -> np.ndarray:
    """Column positions (px, from the drum axis, x to the right) of an n-px drum image."""
    return np.arange(int(n)) + 0.5 - int(n) / 2.0


def interface(image_bool, crop=0.10) -> np.ndarray:
    """Powder/air interface of one bool drum image.

    For each pixel column, the first powder pixel from the top inside the crop circle of
    radius ``(1 - crop) * n / 2``, returned as a height in px above the drum axis
    (``n/2 - row``, the pixel's upper edge; see the module docstring). NaN for columns
    outside the crop circle, columns without powder, and columns whose topmost in-circle
    pixel is already powder (the surface lies in the cropped ring). Shape (n,).
    """
    img = _bool_image("image_bool", image_bool)
    c = _fraction("crop", crop, 0.0, 1.0)
    n = img.shape[0]
    x = interface_x(n)
    yc = n / 2.0 - (np.arange(n) + 0.5)
    rk = (1.0 - c) * n / 2.0
    inside = (x[None, :] ** 2 + yc[:, None] ** 2) <= rk**2
    pw = img & inside
    has = pw.any(axis=0)
    first = np.argmax(pw, axis=0)
    top = np.argmax(inside, axis=0)
    col_in = inside.any(axis=0)
    y = n / 2.0 - first.astype(float)
    y[~(has & col_in) | (first == top)] = np.nan
    return y


def _interp_at(y, xq):
    n = y.size
    pos = xq + n / 2.0 - 0.5
    j0 = int(np.floor(pos))
    w = pos - j0
    if j0 < 0 or j0 >= n or (w > 0 and j0 + 1 >= n):
        return np.nan
    if w == 0:
        return float(y[j0])
    return float((1 - w) * y[j0] + w * y[j0 + 1])


def dynamic_angle(interface_avg, chord=0.2, rotation="clockwise", method="chord") -> float:
    """Dynamic angle of repose (deg) from an (averaged) interface.

    ``interface_avg``: heights (px above the axis) per column of an n-px image, as from
    :func:`interface`. The chord joins the interface at ``x = -chord*n/2`` and ``+chord*n/2``
    (centre column +/- D/10 for the default chord D/5), linearly interpolated between
    columns. ``rotation``: the drum's sense of rotation as seen in the image; "clockwise"
    (bed raised on the left, flow to the right, as in the real images) gives
    ``atan((y_left - y_right) / (chord*n))``, "counterclockwise" the mirror. Positive when
    the surface descends in the flowing direction. NaN if an end of the chord has no
    interface.

    ``method="fit"`` instead takes the slope of a least-squares straight line through all
    interface points with ``|x| <= chord*n/2`` (NaN with fewer than half of them present):
    the same chord, less sensitive to a ragged edge at its two ends.
    """
    y = _finite_array("interface_avg", interface_avg, ndim=1, allow_nan=True)
    ch = _fraction("chord", chord, 0.0, 1.0, lo_open=True)
    if rotation not in ("clockwise", "counterclockwise"):
        raise ValueError(f"rotation must be 'clockwise' or 'counterclockwise', got {rotation!r}")
    if method not in ("chord", "fit"):
        raise ValueError(f"method must be 'chord' or 'fit', got {method!r}")
    n = y.size
    half = ch * n / 2.0
    sign = 1.0 if rotation == "clockwise" else -1.0
    if method == "fit":
        return float(fitted_angles(y[None, :], chord, rotation)[0])
    yl, yr = _interp_at(y, -half), _interp_at(y, +half)
    if not (np.isfinite(yl) and np.isfinite(yr)):
        return float("nan")
    return float(np.degrees(np.arctan2(sign * (yl - yr), 2.0 * half)))


def fitted_angles(interfaces, chord=0.2, rotation="clockwise") -> np.ndarray:
    """:func:`dynamic_angle` with ``method="fit"`` of each row of ``interfaces`` (k, n) at
    once (deg, NaN where fewer than half the chord's columns have an interface)."""
    y = _finite_array("interfaces", interfaces, ndim=2, allow_nan=True)
    ch = _fraction("chord", chord, 0.0, 1.0, lo_open=True)
    if rotation not in ("clockwise", "counterclockwise"):
        raise ValueError(f"rotation must be 'clockwise' or 'counterclockwise', got {rotation!r}")
    sign = 1.0 if rotation == "clockwise" else -1.0
    x = interface_x(y.shape[1])
    sel = np.abs(x) <= ch * y.shape[1] / 2.0
    ok = sel[None, :] & np.isfinite(y)
    count = ok.sum(axis=1)
    xs = np.where(ok, x[None, :], 0.0)
    ys = np.where(ok, y, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm = xs.sum(axis=1) / count
        ym = ys.sum(axis=1) / count
        dx = np.where(ok, x[None, :] - xm[:, None], 0.0)
        slope = (dx * (ys - ym[:, None])).sum(axis=1) / (dx**2).sum(axis=1)
    angle = np.degrees(np.arctan(-sign * slope))
    return np.where(count >= max(2, 0.5 * sel.sum()), angle, np.nan)


def cohesive_index(interfaces, diameter_m=0.084) -> dict:
    """Cohesive index from the interfaces of several images.

    ``interfaces``: (n_images, n) heights in px (rows from :func:`interface`), n_images >= 2.
    Per column the standard deviation over the images (ddof=0) of the height, averaged over
    the columns that have an interface in every image.

    Returns ``cohesive_index_px`` (image px), ``cohesive_index_px800`` (Granutools convention:
    px of an 800 px drum diameter), ``cohesive_index_mm``, ``n_columns`` (columns used; the
    values are NaN if none).
    """
    a = _finite_array("interfaces", interfaces, ndim=2, allow_nan=True)
    if a.shape[0] < 2:
        raise ValueError(f"interfaces must hold at least 2 images, got {a.shape[0]}")
    d = _positive("diameter_m", diameter_m)
    n = a.shape[1]
    cols = np.all(np.isfinite(a), axis=0)
    if not cols.any():
        ci = float("nan")
    else:
        ci = float(np.mean(np.std(a[:, cols], axis=0)))
    return {
        "cohesive_index_px": ci,
        "cohesive_index_px800": ci * GRANUTOOLS_CI_PX / n,
        "cohesive_index_mm": ci * d * 1e3 / n,
        "n_columns": int(cols.sum()),
    }


def cubic_fit(interface_avg, diameter_m=None) -> dict:
    """Least-squares cubic ``y = a x^3 + b x^2 + c x + d`` of an interface.

    x: column centres in px from the drum axis (:func:`interface_x`); y: heights in px above
    the axis. NaN columns are skipped. Returns ``a_per_px2``, ``b_per_px``, ``c``, ``d_px``,
    ``rms_px`` (RMS of the residuals) and ``n_points``; with ``diameter_m`` also the same
    curve in mm: ``a_per_mm2``, ``b_per_mm``, ``d_mm``, ``rms_mm`` (``c`` is unchanged).
    Coefficients are NaN with fewer than 5 interface points.
    """
    y = _finite_array("interface_avg", interface_avg, ndim=1, allow_nan=True)
    n = y.size
    x = interface_x(n)
    ok = np.isfinite(y)
    out = {"n_points": int(ok.sum())}
    if ok.sum() < 5:
        a = b = c = dd = rms = float("nan")
    else:
        coef = np.polyfit(x[ok], y[ok], 3)
        a, b, c, dd = (float(v) for v in coef)
        rms = float(np.sqrt(np.mean((np.polyval(coef, x[ok]) - y[ok]) ** 2)))
    out.update({"a_per_px2": a, "b_per_px": b, "c": c, "d_px": dd, "rms_px": rms})
    if diameter_m is not None:
        s = _positive("diameter_m", diameter_m) * 1e3 / n  # mm per px
        out.update({"a_per_mm2": a / s**2, "b_per_mm": b / s, "d_mm": dd * s, "rms_mm": rms * s})
    return out


def measure_drum(images, diameter_m=0.084, crop=0.10, chord=0.2, rotation="clockwise") -> dict:
    """All GranuDrum measures of a list of bool images (or one image, or an (k, n, n) array).

    Returns:

    * ``n_images``, ``px`` (image size n), ``mm_per_px``;
    * ``x_px`` (n,), ``interfaces_px`` (n_images, n), ``interface_avg_px`` (n,): column
      positions and heights (px, from the drum axis; see :func:`interface`); the average is
      the mean over the images that have an interface in that column;
    * ``dynamic_angle_deg`` (:func:`dynamic_angle` of the average, chord end points) and
      ``dynamic_angle_fit_deg`` (line fitted over the same chord, ``method="fit"``);
    * ``cohesive_index_px``, ``cohesive_index_px800``, ``cohesive_index_mm``,
      ``cohesive_columns`` (NaN / 0 with a single image);
    * ``cubic_a_per_px2``, ``cubic_b_per_px``, ``cubic_c``, ``cubic_d_px``, ``cubic_rms_px``,
      ``cubic_a_per_mm2``, ``cubic_b_per_mm``, ``cubic_d_mm``, ``cubic_rms_mm``,
      ``cubic_n_points`` (:func:`cubic_fit` of the average).
    """
    if isinstance(images, np.ndarray) and images.ndim == 2:
        images = [images]
    elif isinstance(images, np.ndarray) and images.ndim == 3:
        images = list(images)
    elif isinstance(images, np.ndarray):
        raise ValueError(f"images must be a 2-D image or a (k, n, n) stack, got shape {images.shape}")
    else:
        images = list(images)
    if len(images) == 0:
        raise ValueError("images is empty")
    shape = np.shape(images[0])
    for k, im in enumerate(images):
        if np.shape(im) != shape:
            raise ValueError(f"images[{k}] has shape {np.shape(im)}, images[0] has {shape}")
    ifs = np.stack([interface(_bool_image(f"images[{k}]", im), crop) for k, im in enumerate(images)])
    return measure_interfaces(ifs, diameter_m=diameter_m, chord=chord, rotation=rotation)


def wall_coverage(images, crop=0.10) -> float:
    """Fraction of the drum's outer ring (between the crop circle, radius
    ``(1 - crop) n / 2``, and the wall) that is powder, averaged over the bool images:
    about the filled fraction of the circumference (0.5 to 0.6 at half fill) when the
    powder only lies in the bed, near 1 when it sticks to the whole wall (wall adhesion),
    where the crop leaves no interface to read."""
    imgs = np.asarray(images, bool)
    if imgs.ndim == 2:
        imgs = imgs[None]
    if imgs.ndim != 3 or imgs.shape[1] != imgs.shape[2] or imgs.shape[0] == 0:
        raise ValueError(f"images must be square bool images (k, n, n), got shape {imgs.shape}")
    ring = outer_ring(imgs.shape[1], _fraction("crop", crop, 0.0, 1.0))
    return float(imgs[:, ring].mean())


def outer_ring(n: int, crop: float) -> np.ndarray:
    """(n, n) bool: the pixels of an n-px drum image between the crop circle (radius
    ``(1 - crop) n / 2``) and the wall, those :func:`wall_coverage` reads."""
    x = interface_x(n)
    rr = np.hypot(x[None, :], x[:, None])
    return (rr > (1.0 - crop) * n / 2.0) & (rr <= n / 2.0)


def measure_interfaces(interfaces, diameter_m=0.084, chord=0.2, rotation="clockwise") -> dict:
    """The measures of :func:`measure_drum` from the images' interfaces (k, n) (rows of
    :func:`interface`, e.g. from :class:`DrumCamera`)."""
    ifs = _finite_array("interfaces", interfaces, ndim=2, allow_nan=True)
    if ifs.shape[0] == 0:
        raise ValueError("interfaces is empty")
    d = _positive("diameter_m", diameter_m)
    n = ifs.shape[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        avg = np.nanmean(ifs, axis=0)
    out = {
        "n_images": ifs.shape[0],
        "px": n,
        "mm_per_px": d * 1e3 / n,
        "x_px": interface_x(n),
        "interfaces_px": ifs,
        "interface_avg_px": avg,
        "dynamic_angle_deg": dynamic_angle(avg, chord=chord, rotation=rotation),
        "dynamic_angle_fit_deg": dynamic_angle(avg, chord=chord, rotation=rotation, method="fit"),
    }
    if ifs.shape[0] >= 2:
        ci = cohesive_index(ifs, diameter_m=d)
    else:
        ci = {"cohesive_index_px": np.nan, "cohesive_index_px800": np.nan,
              "cohesive_index_mm": np.nan, "n_columns": 0}
    out["cohesive_index_px"] = ci["cohesive_index_px"]
    out["cohesive_index_px800"] = ci["cohesive_index_px800"]
    out["cohesive_index_mm"] = ci["cohesive_index_mm"]
    out["cohesive_columns"] = ci["n_columns"]
    for key, val in cubic_fit(avg, diameter_m=d).items():
        out["cubic_" + key] = val
    return out


# --------------------------------------------------------------------------- GranuDrum on the device


@wp.func
def _disc_rows(u: wp.float64, v: wp.float64, r: wp.float64, j: int, u0: wp.float64,
               du: wp.float64, v_top: wp.float64, dv: wp.float64, nv: int):
    # the rows [lo, hi] (none when lo > hi) of column j (centre u0 + (j + 0.5) du) that
    # the disc (u, v, r) covers, row i's centre at v_top - (i + 0.5) dv: the column
    # intervals and roundings of _raster_discs, in float64, so the images agree
    uc = u0 + (wp.float64(j) + wp.float64(0.5)) * du
    h2 = r * r - (uc - u) * (uc - u)
    if h2 <= wp.float64(0.0):
        return wp.vec2i(0, -1)
    h = wp.sqrt(h2)
    return wp.vec2i(wp.max(int(wp.ceil((v_top - v - h) / dv - wp.float64(0.5))), 0),
                    wp.min(int(wp.floor((v_top - v + h) / dv - wp.float64(0.5))), nv - 1))


@wp.kernel
def _paint_discs(x: wp.array(dtype=Any), radius: wp.array(dtype=wp.float64),
                 active: wp.array(dtype=int), world: wp.array(dtype=int),
                 diameter: wp.float64, stamp: int, mark: wp.array3d(dtype=int)):
    # one thread per particle: stamp every pixel whose centre its disc covers
    p = wp.tid()
    if active[p] == 0:
        return
    n = mark.shape[1]
    u = wp.float64(x[p][0])
    v = wp.float64(x[p][2])
    r = radius[p]
    half = diameter * wp.float64(0.5)
    du = diameter / wp.float64(n)
    j_lo = int(wp.ceil((u - r + half) / du - wp.float64(0.5)))
    span = int(wp.ceil(wp.float64(2.0) * r / du)) + 2
    w = world[p]
    for j in range(wp.max(j_lo, 0), wp.min(j_lo + span, n)):
        rows = _disc_rows(u, v, r, j, -half, du, half, du, n)
        for i in range(rows[0], rows[1] + 1):
            mark[w, i, j] = stamp


@wp.kernel
def _count_frame(mark: wp.array3d(dtype=int), stamp: int, count: wp.array3d(dtype=int)):
    w, i, j = wp.tid()
    if mark[w, i, j] == stamp:
        count[w, i, j] = count[w, i, j] + 1


@wp.kernel
def _threshold_counts(count: wp.array3d(dtype=int), need: int, image: wp.array3d(dtype=wp.uint8)):
    w, i, j = wp.tid()
    image[w, i, j] = wp.uint8(wp.where(count[w, i, j] >= need, 1, 0))


@wp.kernel
def _count_in_ring(count: wp.array3d(dtype=int), need: int, ring: wp.array2d(dtype=wp.uint8),
                   powder: wp.array(dtype=int)):
    # one thread per pixel: the powder pixels of the ring, an integer sum (any order)
    w, i, j = wp.tid()
    if ring[i, j] != wp.uint8(0) and count[w, i, j] >= need:
        wp.atomic_add(powder, w, 1)


@wp.kernel
def _column_interfaces(count: wp.array3d(dtype=int), need: int, crop: wp.float64,
                       out: wp.array2d(dtype=wp.float64)):
    # one thread per (world, column): interface() of the thresholded exposure
    w, j = wp.tid()
    n = count.shape[1]
    half_n = wp.float64(n) * wp.float64(0.5)
    x = wp.float64(j) + wp.float64(0.5) - half_n
    rk = (wp.float64(1.0) - crop) * half_n
    top = int(-1)
    first = int(-1)
    for i in range(n):
        yc = half_n - (wp.float64(i) + wp.float64(0.5))
        if x * x + yc * yc <= rk * rk:
            if top < 0:
                top = i
            if count[w, i, j] >= need:
                first = i
                break
    out[w, j] = wp.float64(wp.nan)
    if first >= 0 and first != top:
        out[w, j] = half_n - wp.float64(first)


class DrumCamera:
    """The drum images of every world of a :class:`demwarp.simulation.Simulation`, made on
    its device: :func:`drum_occupancy_image` (pixel centres, ``supersample`` 1) of each
    world's active particles (spheres, or clumps' member spheres) seen along the drum axis,
    summed over the frames of an exposure, then thresholded as :func:`binarise_occupancy`
    and read by :func:`interface` there. Only the interfaces (and, when asked, the bool
    images) are copied back. On the CPU in float64 the images are those of the host
    functions exactly.

    ``start()`` begins an exposure, ``frame()`` adds the particles as they are now,
    ``interfaces(crop)``, ``images()`` and ``ring_powder(crop)`` read the exposure so far
    (powder where the pixel was covered in at least half of its frames).
    """

    def __init__(self, sim, diameter: float, px: int):
        self.sim = sim
        self.diameter = _positive("diameter", diameter)
        if int(px) != px or px < 8:
            raise ValueError(f"px must be an integer >= 8, got {px!r}")
        self.px = int(px)
        dev = sim.device
        shape = (sim.model.n_worlds, self.px, self.px)
        self._radius = wp.array(np.asarray(sim.model.radius, np.float64), dtype=wp.float64,
                                device=dev)
        self._mark = wp.full(shape, -1, dtype=int, device=dev)
        self._count = wp.zeros(shape, dtype=int, device=dev)
        self._stamp = 0
        self.frames = 0
        self._ring = None   # (crop, device mask) of the last ring_powder

    def start(self):
        self._count.zero_()
        self.frames = 0

    def frame(self):
        st = self.sim.state
        wp.launch(_paint_discs, dim=st.n, device=self.sim.device,
                  inputs=[st.x, self._radius, st.active, st.world, wp.float64(self.diameter),
                          self._stamp, self._mark])
        wp.launch(_count_frame, dim=self._count.shape, device=self.sim.device,
                  inputs=[self._mark, self._stamp, self._count])
        self._stamp += 1
        self.frames += 1

    def _need(self) -> int:
        if self.frames == 0:
            raise ValueError("the exposure has no frame yet: call frame() first")
        return (self.frames + 1) // 2  # count / frames >= 0.5

    def interfaces(self, crop: float = 0.10) -> np.ndarray:
        """(n_worlds, px) interface heights [px above the axis] of the exposure."""
        c = _fraction("crop", crop, 0.0, 1.0)
        nw = self._count.shape[0]
        out = wp.empty((nw, self.px), dtype=wp.float64, device=self.sim.device)
        wp.launch(_column_interfaces, dim=(nw, self.px), device=self.sim.device,
                  inputs=[self._count, self._need(), wp.float64(c), out])
        return out.numpy()

    def images(self) -> np.ndarray:
        """(n_worlds, px, px) bool images of the exposure."""
        img = wp.empty(self._count.shape, dtype=wp.uint8, device=self.sim.device)
        wp.launch(_threshold_counts, dim=self._count.shape, device=self.sim.device,
                  inputs=[self._count, self._need(), img])
        return img.numpy().astype(bool)

    def ring_powder(self, crop: float = 0.10) -> np.ndarray:
        """(n_worlds,) powder pixels of the exposure in the outer ring of
        :func:`outer_ring` (of ``outer_ring(px, crop).sum()``): :func:`wall_coverage`
        without copying the images back."""
        c = _fraction("crop", crop, 0.0, 1.0)
        if self._ring is None or self._ring[0] != c:
            ring = outer_ring(self.px, c).astype(np.uint8)
            self._ring = (c, wp.array(ring, dtype=wp.uint8, device=self.sim.device))
        powder = wp.zeros(self._count.shape[0], dtype=int, device=self.sim.device)
        wp.launch(_count_in_ring, dim=self._count.shape, device=self.sim.device,
                  inputs=[self._count, self._need(), self._ring[1], powder])
        return powder.numpy()


# --------------------------------------------------------------------------- GranuHeap


def _heap_inputs(positions, radii):
    p = _finite_array("positions", positions, ndim=2)
    if p.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {p.shape}")
    return p, _radii("radii", radii, p.shape[0])


def heap_silhouette(positions, radii, view_angle, base_diameter=0.040, px_per_m=20000.0,
                    height=None) -> np.ndarray:
    """Side-view silhouette of a heap of spheres, above the support and within its width.

    ``positions``: (N, 3) sphere centres in m, z up, z = 0 on the support's top face, the
    support axis at x = y = 0. ``view_angle``: direction of view about the vertical axis in
    RADIANS (the camera looks along (cos a, sin a, 0)); the projection is orthographic.
    ``px_per_m``: resolution (default 20 px/mm). ``height``: image height in m (default: the
    top of the highest sphere).

    Returns a bool image, row 0 at the top: columns span exactly the base width
    (column j centre at ``u = -b/2 + (j + 0.5) b / ncols``), rows span z from ``nrows/px``
    down to 0 (row i centre at ``z = (nrows - i - 0.5) / px_per_m``). Only z >= 0 counts.
    """
    p, r = _heap_inputs(positions, radii)
    try:
        th = float(view_angle)
    except (TypeError, ValueError):
        raise ValueError(f"view_angle must be a number (radians), got {view_angle!r}") from None
    if not math.isfinite(th):
        raise ValueError(f"view_angle must be finite, got {view_angle!r}")
    b = _positive("base_diameter", base_diameter)
    res = _positive("px_per_m", px_per_m)
    nu = max(1, int(round(b * res)))
    du = b / nu
    dv = 1.0 / res
    top = float(np.max(p[:, 2] + r)) if height is None else _positive("height", height)
    nv = max(1, int(np.ceil(top / dv - 1e-9)))
    u = -p[:, 0] * np.sin(th) + p[:, 1] * np.cos(th)
    v = p[:, 2]
    keep = (v + r > 0) & (np.abs(u) - r < b / 2)
    return _raster_discs(u[keep], v[keep], r[keep], -b / 2, du, nu, nv * dv, dv, nv)


def heap_angle(positions, radii, n_views=16, base_diameter=0.040, px_per_m=20000.0) -> dict:
    """GranuHeap angle of repose: area-equivalent isosceles triangle over several views.

    For each of ``n_views`` views at ``k * pi / n_views`` rad, the silhouette area A above
    the support and within the base width b (:func:`heap_silhouette`) gives
    ``tan(alpha) = 4 A / b^2``. Returns ``angle_deg`` (mean over views), ``angle_std_deg``,
    ``angles_deg`` (n_views,), ``flank_angle_deg`` (a second definition: the mean over the
    views of :func:`flank_line_angle`, lines fitted to the silhouette's outline between 20
    and 80 % of its height; NaN views skipped), ``flank_angles_deg`` (n_views,),
    ``areas_m2`` (n_views,), ``view_angles_rad`` (n_views,),
    ``height_m`` (top of the highest sphere standing over the support, z + r), ``px_per_m``,
    ``base_diameter_m``.
    """
    p, r = _heap_inputs(positions, radii)
    if int(n_views) != n_views or n_views < 1:
        raise ValueError(f"n_views must be a positive integer, got {n_views!r}")
    b = _positive("base_diameter", base_diameter)
    res = _positive("px_per_m", px_per_m)
    nu = max(1, int(round(b * res)))
    pix_area = (b / nu) * (1.0 / res)
    views = np.arange(int(n_views)) * np.pi / int(n_views)
    rho = np.hypot(p[:, 0], p[:, 1])
    over = (rho - r < b / 2) & (p[:, 2] + r > 0)
    height = float(np.max(p[over, 2] + r[over])) if over.any() else 0.0
    areas = np.zeros(views.size)
    flanks = np.full(views.size, np.nan)
    for k, th in enumerate(views if height > 0 else ()):
        img = heap_silhouette(p[over], r[over], th, b, res, height=height)
        areas[k] = img.sum() * pix_area
        flanks[k] = flank_line_angles(*silhouette_profile(img, res, b))
    return _heap_result(areas, flanks, views, height, res, b)


def _heap_result(areas, flanks, views, height, res, b) -> dict:
    """heap_angle's record from the views' silhouette areas and flank angles."""
    angles = np.degrees(np.arctan(4.0 * areas / b**2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        flank = float(np.nanmean(flanks))
    return {
        "angle_deg": float(angles.mean()),
        "angle_std_deg": float(angles.std()),
        "angles_deg": angles,
        "flank_angle_deg": flank,
        "flank_angles_deg": flanks,
        "areas_m2": areas,
        "view_angles_rad": views,
        "height_m": height,
        "px_per_m": res,
        "base_diameter_m": b,
    }


@wp.kernel
def _paint_silhouettes(p: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64),
                       world: wp.array(dtype=int), sin_th: wp.float64, cos_th: wp.float64,
                       half_base: wp.float64, du: wp.float64, dv: wp.float64,
                       rows: wp.array(dtype=int), diff: wp.array3d(dtype=int)):
    # one thread per sphere: heap_silhouette's projection and keep rule, then each
    # column's interval added to a difference array (integer sums: in any order the same)
    q = wp.tid()
    x = p[q]
    r = radius[q]
    u = -x[0] * sin_th + x[1] * cos_th
    v = x[2]
    if not (v + r > wp.float64(0.0) and wp.abs(u) - r < half_base):
        return
    w = world[q]
    nu = diff.shape[2]
    nv = rows[w]
    v_top = wp.float64(nv) * dv
    j_lo = int(wp.ceil((u - r + half_base) / du - wp.float64(0.5)))
    span = int(wp.ceil(wp.float64(2.0) * r / du)) + 2
    for j in range(wp.max(j_lo, 0), wp.min(j_lo + span, nu)):
        rows_j = _disc_rows(u, v, r, j, -half_base, du, v_top, dv, nv)
        if rows_j[0] <= rows_j[1]:
            wp.atomic_add(diff, w, rows_j[0], j, 1)
            wp.atomic_add(diff, w, rows_j[1] + 1, j, -1)


@wp.kernel
def _silhouette_columns(diff: wp.array3d(dtype=int), rows: wp.array(dtype=int),
                        view: int, filled: wp.array3d(dtype=int), top: wp.array3d(dtype=int)):
    # one thread per (world, column): its filled pixels and its highest filled row
    w, j = wp.tid()
    n = int(0)
    first = int(-1)
    cover = int(0)
    for i in range(rows[w]):
        cover += diff[w, i, j]
        if cover > 0:
            n += 1
            if first < 0:
                first = i
    filled[w, view, j] = n
    top[w, view, j] = first


def heap_angles(heaps, n_views=16, base_diameter=0.040, px_per_m=20000.0,
                device=None) -> list[dict]:
    """:func:`heap_angle` of many heaps at once, the silhouettes painted on ``device``
    (one thread per sphere and view; only each column's filled pixels and top row come
    back; the images are difference arrays, an interval per column a sphere covers, as in
    :func:`_raster_discs`). ``heaps``: a list of (positions, radii) pairs. On the CPU the
    images are those of :func:`heap_silhouette` exactly, and so are the results."""
    if int(n_views) != n_views or n_views < 1:
        raise ValueError(f"n_views must be a positive integer, got {n_views!r}")
    b = _positive("base_diameter", base_diameter)
    res = _positive("px_per_m", px_per_m)
    nu = max(1, int(round(b * res)))
    du, dv = b / nu, 1.0 / res
    pix_area = du * dv
    views = np.arange(int(n_views)) * np.pi / int(n_views)
    kept, heights = [], np.zeros(len(heaps))
    for k, (positions, radii) in enumerate(heaps):
        p, r = _heap_inputs(positions, radii)
        over = (np.hypot(p[:, 0], p[:, 1]) - r < b / 2) & (p[:, 2] + r > 0)
        heights[k] = float(np.max(p[over, 2] + r[over])) if over.any() else 0.0
        kept.append((p[over], r[over]))
    rows = np.array([max(1, int(np.ceil(h / dv - 1e-9))) for h in heights], dtype=np.int32)
    filled = np.zeros((len(heaps), views.size, nu), np.int64)
    top = np.full((len(heaps), views.size, nu), -1, np.int64)
    # the heaps in groups whose difference images stay below about 256 MB
    start = 0
    while start < len(heaps):
        stop, tallest = start + 1, int(rows[start])
        while stop < len(heaps) and (stop + 1 - start) * (max(tallest, int(rows[stop])) + 1) \
                * nu * 4 <= 256 * 2**20:
            tallest = max(tallest, int(rows[stop]))
            stop += 1
        group = np.arange(start, stop)
        sizes = [kept[k][0].shape[0] for k in group]
        if sum(sizes):
            pg = np.concatenate([kept[k][0] for k in group])
            rg = np.concatenate([kept[k][1] for k in group])
            wg = np.repeat(np.arange(group.size, dtype=np.int32), sizes)
            rows_g = wp.array(rows[group], dtype=int, device=device)
            diff = wp.zeros((group.size, tallest + 1, nu), dtype=int, device=device)
            fill_g = wp.zeros((group.size, views.size, nu), dtype=int, device=device)
            top_g = wp.zeros((group.size, views.size, nu), dtype=int, device=device)
            args = [wp.array(pg, dtype=wp.vec3d, device=device),
                    wp.array(rg, dtype=wp.float64, device=device),
                    wp.array(wg, dtype=int, device=device)]
            for v, th in enumerate(views):
                diff.zero_()
                wp.launch(_paint_silhouettes, dim=pg.shape[0], device=device,
                          inputs=[*args, wp.float64(np.sin(th)), wp.float64(np.cos(th)),
                                  wp.float64(b / 2), wp.float64(du), wp.float64(dv), rows_g,
                                  diff])
                wp.launch(_silhouette_columns, dim=(group.size, nu), device=device,
                          inputs=[diff, rows_g, v, fill_g, top_g])
            filled[group] = fill_g.numpy()
            top[group] = top_g.numpy()
        start = stop
    u = -b / 2 + (np.arange(nu) + 0.5) * b / nu
    out = []
    for k in range(len(heaps)):
        areas = np.zeros(views.size)
        flanks = np.full(views.size, np.nan)
        if heights[k] > 0:
            areas = filled[k].sum(axis=1) * pix_area
            profile = np.where(top[k] >= 0, (rows[k] - top[k]) / res, 0.0)
            flanks = flank_line_angles(u, profile)
        out.append(_heap_result(areas, flanks, views, heights[k], res, b))
    return out


# --------------------------------------------------------------------------- GranuFlow


def _window_fit(tt, m, i: int, j: int, floor: float):
    """(correlation, slope) of the linear fit of m on t over samples i..j-1, or None if
    the mass does not rise there (or barely moves: below ``floor`` per sample)."""
    tw = tt[i:j] - tt[i:j].mean()
    mw = m[i:j] - m[i:j].mean()
    stt, smm, stm = tw @ tw, mw @ mw, tw @ mw
    if stm <= 0 or smm <= floor * (j - i):
        return None
    return stm / math.sqrt(stt * smm), stm / stt


def _steadiest_window(tt, m, w: float, eps: float):
    """(r, slope, i, j) of the window of ``w`` s starting at a sample (samples i..j-1) of
    the highest correlation with a rising mass, the first of equals; (-inf, 0, -1, -1)
    if none.  The correlations of every window are screened at once (as masked rows);
    those within 1e-9 of the best, or near a threshold, are then fitted one by one, in
    order, as :func:`_window_fit` does, so the choice is that of fitting each in turn
    (``eps``: the tolerance on times)."""
    ends = np.searchsorted(tt, tt + w + eps, side="right")
    floor = (1e-12 * max(float(np.ptp(m)), 1e-300)) ** 2
    short = np.flatnonzero(tt[ends - 1] < tt + w - eps)
    n_win = int(short[0]) if short.size else tt.size   # windows that fit in the record
    starts = np.arange(n_win)
    length = ends[:n_win] - starts
    best = (-np.inf, 0.0, -1, -1)
    if n_win == 0:
        return best
    cols = np.arange(int(length.max()))
    inside = cols[None, :] < length[:, None]
    idx = np.minimum(starts[:, None] + cols[None, :], tt.size - 1)
    tw = np.where(inside, tt[idx], 0.0)
    mw = np.where(inside, m[idx], 0.0)
    tw = np.where(inside, tw - (tw.sum(1) / length)[:, None], 0.0)
    mw = np.where(inside, mw - (mw.sum(1) / length)[:, None], 0.0)
    stt, smm, stm = (tw * tw).sum(1), (mw * mw).sum(1), (tw * mw).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rr = np.where((length >= 3) & (stm > 0) & (smm > floor * length),
                      stm / np.sqrt(stt * smm), -np.inf)
    near_threshold = (length >= 3) & ((np.abs(stm) <= 1e-9 * np.sqrt(stt * smm))
                                      | (np.abs(smm - floor * length) <= 1e-6 * smm))
    top = rr.max()
    if not np.isfinite(top) or top < 0.5:   # nothing clearly steady: fit each in turn
        check = np.flatnonzero(length >= 3)
    else:
        check = np.flatnonzero((rr >= top - 1e-9) | near_threshold)
    for i in check:
        fit = _window_fit(tt, m, int(i), int(ends[i]), floor)
        if fit is not None and fit[0] > best[0]:
            best = (fit[0], fit[1], int(i), int(ends[i]))
    return best


def mass_flow_rate(t, mass, window=0.5, min_mass=1e-3, r_min=0.98, stop_fraction=0.05,
                   fill_mass=None, empty_fraction=0.75) -> dict:
    """Mass flow rate through the orifice from a record of discharged mass.

    ``t`` (s, strictly increasing) and ``mass`` (kg, cumulative discharged mass) are 1-D of
    equal length. Every window of ``window`` s starting at a sample is fitted linearly; the
    steadiest window is the one with the highest correlation coefficient among those with a
    positive slope (the reference twin's rule). Its slope is the steady rate W*.

    Criteria (all explicit parameters):

    * no flow: less than ``min_mass`` kg discharged over the record (default 1 g), or no
      window with correlation >= ``r_min`` (default 0.98);
    * arrest: after the flow started, a sample from which the mass gained in the next
      tau = window/5 s is less than ``stop_fraction`` (5 %) of W* tau. Arrest and restart
      times are estimated to within about tau (pauses shorter than about tau are not seen);
    * clog: the record ends in an arrest (the curve is flat at the end) and the tube is not
      known to be empty. It counts as emptied only if ``fill_mass`` (kg in the tube) is given
      and at least ``empty_fraction`` of it was discharged (a flat-bottomed tube keeps a dead
      zone, so it never discharges all). Pass ``fill_mass`` whenever the record may outlast
      the powder; without it a final stop is reported as a clog.

    ``flowing`` is True when there is flow and no clog; then ``mass_flow_rate_kg_s`` is W*,
    otherwise it is 0.0 (never a fitted number). Returned keys: ``mass_flow_rate_kg_s``,
    ``flowing``, ``clogged``, ``stopped`` (an arrest after the start, restarted or not),
    ``emptied`` (None when ``fill_mass`` is not given), ``t_flow_start_s``, ``t_arrest_s``
    and ``t_restart_s`` (first arrest and restart after it, NaN if none), ``arrests_s`` and
    ``restarts_s`` (lists), ``window_start_s``, ``window_end_s`` and ``window_r`` (steadiest
    window, NaN when not flowing), ``discharged_mass_kg``, ``reason`` (str).
    """
    tt = _finite_array("t", t, ndim=1)
    m = _finite_array("mass", mass, ndim=1)
    if m.shape != tt.shape:
        raise ValueError(f"mass has shape {m.shape}, t has {tt.shape}")
    if tt.size < 3:
        raise ValueError(f"t must have at least 3 samples, got {tt.size}")
    if np.any(np.diff(tt) <= 0):
        raise ValueError("t must be strictly increasing")
    w = _positive("window", window)
    span = tt[-1] - tt[0]
    if w > span * (1 + 1e-9):
        raise ValueError(f"window ({w} s) is longer than the record ({span} s)")
    min_mass = float(min_mass)
    if not math.isfinite(min_mass) or min_mass < 0:
        raise ValueError(f"min_mass must be >= 0, got {min_mass!r}")
    r_min = _fraction("r_min", r_min, -1.0, 1.0, hi_open=False)
    stop_fraction = _fraction("stop_fraction", stop_fraction, 0.0, 1.0, lo_open=True)
    empty_fraction = _fraction("empty_fraction", empty_fraction, 0.0, 1.0, lo_open=True, hi_open=False)
    if fill_mass is not None:
        fill_mass = _positive("fill_mass", fill_mass)

    discharged = float(m[-1] - m[0])
    out = {
        "mass_flow_rate_kg_s": 0.0, "flowing": False, "clogged": False, "stopped": False,
        "emptied": None, "t_flow_start_s": float("nan"), "t_arrest_s": float("nan"),
        "t_restart_s": float("nan"), "arrests_s": [], "restarts_s": [],
        "window_start_s": float("nan"), "window_end_s": float("nan"), "window_r": float("nan"),
        "discharged_mass_kg": discharged, "reason": "",
    }

    eps = 1e-9 * max(w, span)
    r_best, rate, i0, j0 = _steadiest_window(tt, m, w, eps)

    if discharged < min_mass or discharged <= 0:
        out["reason"] = f"no flow: {discharged:.3g} kg discharged, less than min_mass {min_mass:.3g} kg"
        return out
    if i0 < 0 or r_best < r_min:
        out["reason"] = (f"no steady flow: best window correlation {r_best:.3f} below r_min {r_min}"
                         if i0 >= 0 else "no flow: no window with a rising mass")
        return out

    # arrests and restarts, from the mass gained over tau after each sample
    tau = w / 5.0
    ev = tt + tau <= tt[-1] + eps
    gain = np.interp(np.minimum(tt + tau, tt[-1]), tt, m) - m
    active = gain > stop_fraction * rate * tau
    active_ev = active[ev]
    t_ev = tt[ev]
    if not active_ev.any():
        out["reason"] = "no flow: the local rate never exceeds stop_fraction of the steady rate"
        return out
    k0 = int(np.argmax(active_ev))
    out["t_flow_start_s"] = float(tt[0] if k0 == 0 else t_ev[k0] + (1.0 - stop_fraction) * tau)
    arrests, restarts = [], []
    state = True
    for k in range(k0 + 1, active_ev.size):
        if state and not active_ev[k]:
            arrests.append(float(t_ev[k] + stop_fraction * tau))
            state = False
        elif not state and active_ev[k]:
            restarts.append(float(t_ev[k] + (1.0 - stop_fraction) * tau))
            state = True
    stopped_at_end = not state
    out["arrests_s"], out["restarts_s"] = arrests, restarts
    out["stopped"] = bool(arrests)
    if arrests:
        out["t_arrest_s"] = arrests[0]
        if restarts:
            out["t_restart_s"] = restarts[0]
    emptied = None
    if fill_mass is not None:
        emptied = bool(discharged >= empty_fraction * fill_mass)
    out["emptied"] = emptied
    out["clogged"] = bool(stopped_at_end and not emptied)
    if out["clogged"]:
        out["reason"] = f"clogged: flow stopped at {arrests[-1]:.3f} s and did not restart"
        return out
    out.update({
        "mass_flow_rate_kg_s": float(rate), "flowing": True,
        "window_start_s": float(tt[i0]), "window_end_s": float(tt[j0 - 1]), "window_r": float(r_best),
        "reason": "emptied" if stopped_at_end else ("restarted after arrest" if arrests else "steady"),
    })
    return out


_BEV_KEYS = ("ok", "C_kg_m3", "C_err_kg_m3", "Dmin_m", "Dmin_err_m", "n_flowing", "rms_residual_kg_s",
             "reason")
_BEV_UNITS = {"C_kg_m3": "kg m-3", "C_err_kg_m3": "kg m-3", "Dmin_m": "m", "Dmin_err_m": "m",
              "rms_residual_kg_s": "kg s-1", "c": "1", "c_err": "1", "k": "1", "k_err": "1"}


def _beverloo_1d(D, W, flowing, g, weighting):
    D = _finite_array("D", D, ndim=1)
    W = _finite_array("W", W, ndim=1, allow_nan=True)
    if W.shape != D.shape:
        raise ValueError(f"W has shape {W.shape}, D has {D.shape}")
    if np.any(D <= 0):
        raise ValueError("D (orifice diameters, m) must be positive")
    if flowing is None:
        if not np.all(np.isfinite(W)):
            raise ValueError("W contains NaN; pass flowing=False for orifices without a rate")
        fl = W > 0
    else:
        fl = np.asarray(flowing)
        if fl.shape != D.shape:
            raise ValueError(f"flowing has shape {fl.shape}, D has {D.shape}")
        fl = fl.astype(bool)
    if not np.all(np.isfinite(W[fl])):
        raise ValueError("W contains NaN or infinite values at flowing orifices")
    if np.any(W[fl] <= 0):
        raise ValueError("W must be positive at the orifices marked flowing")
    if np.any(W[np.isfinite(W)] < 0):
        raise ValueError("W (mass flow rates) must not be negative")
    nf = int(fl.sum())
    res = {"ok": False, "C_kg_m3": np.nan, "C_err_kg_m3": np.nan, "Dmin_m": np.nan,
           "Dmin_err_m": np.nan, "n_flowing": nf, "rms_residual_kg_s": np.nan, "reason": ""}
    if nf < 3:
        res["reason"] = f"only {nf} flowing orifice(s); a fit needs at least 3"
        return res
    if np.unique(D[fl]).size < 3:
        res["reason"] = "fewer than 3 distinct flowing orifice diameters"
        return res
    from scipy.optimize import curve_fit

    Df, Wf = D[fl], W[fl]
    sg = math.sqrt(g)

    def model(x, C, Dmin):
        return C * sg * np.clip(x - Dmin, 0.0, None) ** 2.5

    def jacobian(x, C, Dmin):   # analytic: half the model evaluations of finite differences
        u = np.clip(x - Dmin, 0.0, None)
        return np.stack([sg * u**2.5, -2.5 * C * sg * u**1.5], axis=1)

    s, i = np.polyfit(Df, Wf**0.4, 1)
    dmin0 = -i / s if s > 0 else 0.0
    dmin0 = min(dmin0, 0.9 * Df.min())
    c0 = max(s, 1e-12) ** 2.5 / sg
    sigma = Wf if weighting == "relative" else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            popt, pcov = curve_fit(model, Df, Wf, p0=[c0, dmin0], sigma=sigma, jac=jacobian,
                                   bounds=([0.0, -np.inf], [np.inf, Df.min()]), max_nfev=10000)
    except (RuntimeError, ValueError) as exc:
        res["reason"] = f"fit failed: {exc}"
        return res
    err = np.sqrt(np.diag(pcov)) if np.all(np.isfinite(pcov)) else np.array([np.nan, np.nan])
    res.update({
        "ok": True, "C_kg_m3": float(popt[0]), "C_err_kg_m3": float(err[0]), "Dmin_m": float(popt[1]),
        "Dmin_err_m": float(err[1]),
        "rms_residual_kg_s": float(np.sqrt(np.mean((model(Df, *popt) - Wf) ** 2))),
        "reason": "" if nf > 3 else "exactly 3 flowing orifices: 1 degree of freedom, uncertainties rough",
    })
    return res


def _is_dataarray(x):
    return type(x).__name__ == "DataArray" and hasattr(x, "dims")


def _orifice_dim(W, D, dim):
    if dim is not None:
        if dim not in W.dims:
            raise ValueError(f"dim {dim!r} is not a dimension of W {W.dims}")
        return dim
    if W.ndim == 1:
        return W.dims[0]
    if _is_dataarray(D) and D.ndim == 1 and D.dims[0] in W.dims:
        return D.dims[0]
    named = [d for d in W.dims if "orifice" in str(d)]
    if len(named) == 1:
        return named[0]
    nd = np.size(D)
    match = [d for d in W.dims if W.sizes[d] == nd]
    if len(match) == 1:
        return match[0]
    raise ValueError(f"cannot tell the orifice dimension of W {W.dims}; pass dim=")


def _apply_fit(fit1d, keys, D, W, others, dim):
    """Run a 1-D fit; for an N-D DataArray W, once per orifice series, into a Dataset."""
    if not _is_dataarray(W) or W.ndim == 1:
        vals = {k: (np.asarray(v) if v is not None else None) for k, v in others.items()}
        if not _is_dataarray(W) and np.ndim(W) > 1:
            raise ValueError(f"W must be 1-D (or an xarray DataArray with an orifice dimension), "
                             f"got shape {np.shape(W)}")
        return fit1d(np.asarray(D), np.asarray(W), **vals)
    import xarray as xr

    od = _orifice_dim(W, D, dim)
    Wt = W.transpose(..., od)
    rest = [d for d in Wt.dims if d != od]
    n = Wt.sizes[od]
    Dv = np.asarray(D.transpose(od).values if _is_dataarray(D) else D, dtype=float)
    if Dv.shape != (n,):
        raise ValueError(f"D must have {n} values along {od!r}, got shape {Dv.shape}")
    flat = Wt.values.reshape(-1, n)
    extra = {}
    for k, v in others.items():
        if v is None:
            extra[k] = [None] * flat.shape[0]
        elif _is_dataarray(v):
            vb = xr.broadcast(v, Wt)[0].transpose(*Wt.dims).values.reshape(-1, n)
            extra[k] = list(vb)
        else:
            a = np.asarray(v)
            extra[k] = list(np.broadcast_to(a, Wt.shape).reshape(-1, n))
    results = [fit1d(Dv, flat[s], **{k: extra[k][s] for k in extra}) for s in range(flat.shape[0])]
    shape = tuple(Wt.sizes[d] for d in rest)
    data = {}
    for k in keys:
        arr = np.array([r[k] for r in results]).reshape(shape)
        data[k] = (rest, arr, {"units": _BEV_UNITS[k]} if k in _BEV_UNITS else {})
    coords = {c: v for c, v in Wt.coords.items() if od not in v.dims}
    return xr.Dataset(data, coords=coords)


def beverloo_fit(D, W, flowing=None, g=9.81, weighting="relative", dim=None):
    """Granutools Beverloo fit W = C sqrt(g) (D - Dmin)^(5/2) over the flowing orifices.

    ``D``: orifice diameters (m); ``W``: mass flow rates (kg/s); ``flowing``: bool per orifice
    (default ``W > 0``; a non-flowing orifice may carry W = 0 or NaN). ``weighting``:
    "relative" (default: residuals divided by W, i.e. noise proportional to the rate, which
    suits rates that span a factor of 40 from 8 to 28 mm; every orifice counts alike) or
    "absolute" (ordinary least squares on W, for a constant noise in kg/s; it is governed by
    the largest orifices). Parameters from ``scipy.optimize.curve_fit`` with Dmin bounded
    below the smallest flowing D; standard uncertainties from its covariance, scaled by the
    residual variance. Each weighting's uncertainties are honest for its own noise model
    (checked by Monte Carlo in the tests); with the wrong one they are about 2x too small.

    Returns a dict ``ok``, ``C_kg_m3``, ``C_err_kg_m3``, ``Dmin_m``, ``Dmin_err_m``,
    ``n_flowing``, ``rms_residual_kg_s``, ``reason``. Fewer than three flowing orifices:
    ``ok`` False, values NaN, ``reason`` says why.

    Arrays may be numpy or xarray. For an xarray DataArray ``W`` with an orifice dimension
    (``dim``, default: its only dimension, the dimension of a 1-D DataArray ``D``, the one
    whose name contains "orifice", or the one of length ``len(D)``) and other dimensions
    (e.g. ``sample``), one fit is made per series and an ``xarray.Dataset`` of the same keys
    over the other dimensions is returned; a 1-D DataArray gives the plain dict.
    """
    gg = _positive("g", g)
    if weighting not in ("absolute", "relative"):
        raise ValueError(f"weighting must be 'absolute' or 'relative', got {weighting!r}")

    def fit1d(D, W, flowing=None):
        return _beverloo_1d(D, W, flowing, gg, weighting)

    return _apply_fit(fit1d, _BEV_KEYS, D, W, {"flowing": flowing}, dim)


_CLASSIC_KEYS = ("ok", "c", "c_err", "k", "k_err", "n_flowing", "reason")


def beverloo_classic(D, W, rho_b, d_particle, flowing=None, g=9.81, weighting="relative", dim=None):
    """Classic Beverloo fit W = c rho sqrt(g) (D - k d)^(5/2).

    ``rho_b`` (kg/m^3): the static bulk density (a scalar) or the flowing density per orifice
    (same shape as W, e.g. from :func:`flowing_density`); ``d_particle`` (m): the mean
    particle diameter. The fit is :func:`beverloo_fit` on W / rho, so c = C' and
    k = Dmin / d, with uncertainties ``c_err`` and ``k_err`` (rho and d taken as exact).
    Returns ``ok``, ``c``, ``c_err``, ``k``, ``k_err``, ``n_flowing``, ``reason``; xarray input
    as for :func:`beverloo_fit`.
    """
    gg = _positive("g", g)
    dp = _positive("d_particle", d_particle)
    if weighting not in ("absolute", "relative"):
        raise ValueError(f"weighting must be 'absolute' or 'relative', got {weighting!r}")

    def fit1d(D, W, flowing=None, rho=None):
        W = _finite_array("W", W, ndim=1, allow_nan=True)
        rho = np.broadcast_to(_finite_array("rho_b", rho, allow_nan=True), W.shape)
        fl = (np.isfinite(W) & (W > 0)) if flowing is None else np.asarray(flowing, bool)
        if fl.shape != W.shape:
            raise ValueError(f"flowing has shape {fl.shape}, W has {W.shape}")
        if not np.all(np.isfinite(rho[fl])) or np.any(rho[fl] <= 0):
            raise ValueError("rho_b must be positive and finite at the flowing orifices")
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(fl, W / np.where(fl, rho, 1.0), 0.0)
        r = _beverloo_1d(D, q, fl, gg, weighting)
        return {"ok": r["ok"], "c": r["C_kg_m3"], "c_err": r["C_err_kg_m3"], "k": r["Dmin_m"] / dp,
                "k_err": r["Dmin_err_m"] / dp, "n_flowing": r["n_flowing"], "reason": r["reason"]}

    return _apply_fit(fit1d, _CLASSIC_KEYS, D, W, {"flowing": flowing, "rho": rho_b}, dim)


def flowing_density(W, v_top, tube_diameter=0.0475):
    """Flowing bulk density rho_f = 4 W / (pi D_tube^2 v_top) in kg/m^3.

    ``W``: mass flow rate (kg/s), ``v_top``: descent speed of the powder's top surface in the
    tube (m/s), elementwise (numpy or xarray; the result has the type of the inputs). Where
    both are 0 (no flow) the density is NaN; W > 0 with v_top = 0 is an error.
    """
    Dt = _positive("tube_diameter", tube_diameter)
    w = _finite_array("W", W)
    v = _finite_array("v_top", v_top)
    if np.any(w < 0):
        raise ValueError("W must not be negative")
    if np.any(v < 0):
        raise ValueError("v_top must not be negative")
    wb, vb = np.broadcast_arrays(w, v)
    if np.any((wb > 0) & (vb == 0)):
        raise ValueError("v_top is 0 where W > 0")
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 4.0 * W / (np.pi * Dt**2 * v_top)
    if np.ndim(out) == 0 and not _is_dataarray(out):
        return float(out)
    return out


# ----------------------------------------------------------------------------------
# Heap profiles (the Xie 2021 funnel test)
# ----------------------------------------------------------------------------------
def silhouette_profile(image, px_per_m: float, base_diameter: float):
    """The outline of a side-view silhouette (:func:`heap_silhouette`): the lateral
    position u [m] of each column and the height [m] of its highest filled pixel (0
    where the column is empty)."""
    img = np.asarray(image, bool)
    if img.ndim != 2:
        raise ValueError(f"a silhouette is a 2-D image, got shape {img.shape}")
    res = _positive("px_per_m", px_per_m)
    b = _positive("base_diameter", base_diameter)
    nrows, ncols = img.shape
    filled = img.any(axis=0)
    top_row = np.argmax(img, axis=0)
    height = np.where(filled, (nrows - top_row) / res, 0.0)
    u = -b / 2 + (np.arange(ncols) + 0.5) * b / ncols
    return u, height


def gaussian_profile_angle(u, height) -> dict:
    """The angle of repose of Xie et al. 2021: a Gaussian y = y0 + A / (w sqrt(pi/2))
    exp(-2 (x - xc)^2 / w^2) fitted to the profile, and the angle of the tangent at its
    inflection points, arctan|4 A / (w^2 sqrt(2 e pi))| (their eq. 3).  Returns the
    angle [deg] and the fitted constants."""
    from scipy.optimize import curve_fit

    u = np.asarray(u, float)
    h = np.asarray(height, float)
    if not np.any(h > 0):
        raise ValueError("the profile is empty")
    # the heap: the run of filled columns around the apex (stray spheres apart)
    apex = int(np.argmax(h))
    filled = h > 0
    lo = apex - int(np.argmin(filled[apex::-1])) + 1 if not filled[:apex + 1].all() else 0
    hi = apex + int(np.argmin(filled[apex:])) if not filled[apex:].all() else len(h)
    u, h = u[lo:hi], h[lo:hi]
    if len(h) < 5:
        raise ValueError("the profile has fewer than 5 points to fit")

    def gauss(x, y0, a, w, xc):
        return y0 + a / (w * math.sqrt(math.pi / 2.0)) * np.exp(-2.0 * (x - xc) ** 2 / w**2)

    half = 0.5 * (u.max() - u.min())
    start = (0.0, h.max() * half, half, float(u[np.argmax(h)]))
    # bounded (a positive hump, centred on the profile, no narrower than two columns and
    # no wider than twice the profile): an unbounded fit of a flat, tray-wide heap can
    # run off to a vanishing width
    step = float(np.min(np.diff(u))) if len(u) > 1 else 1e-6
    lower = (-h.max(), 0.0, 2 * step, float(u.min()))
    upper = (h.max(), np.inf, 4 * half, float(u.max()))
    try:
        (y0, a, w, xc), _ = curve_fit(gauss, u, h, p0=start, bounds=(lower, upper),
                                      maxfev=20000)
    except RuntimeError:
        raise ValueError("the Gaussian fit of the profile did not converge") from None
    slope = abs(4.0 * a / (w * w * math.sqrt(2.0 * math.e * math.pi)))
    return {"angle_deg": math.degrees(math.atan(slope)), "y0": float(y0), "A": float(a),
            "w": float(abs(w)), "xc": float(xc)}


def flank_line_angles(u, heights, lo: float = 0.2, hi: float = 0.8) -> np.ndarray:
    """:func:`flank_line_angle` of many profiles at once: ``heights`` (..., n) over the
    same columns ``u`` (n); NaN where a profile is empty or has no flank points.  Each
    side's line is the least-squares fit in closed form (centred sums), which equals
    ``np.polyfit``'s to round-off."""
    u = np.asarray(u, float)
    h = np.asarray(heights, float)
    top = h.max(axis=-1, keepdims=True)
    apex = np.argmax(h, axis=-1)[..., None]
    column = np.arange(h.shape[-1])
    band = (h >= lo * top) & (h <= hi * top) & (top > 0)
    total = np.zeros(h.shape[:-1])
    sides = np.zeros(h.shape[:-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        for side in (column <= apex, column >= apex):
            pick = band & side
            n = pick.sum(axis=-1)
            du = np.where(pick, u - (np.where(pick, u, 0.0).sum(-1) / n)[..., None], 0.0)
            dh = np.where(pick, h - (np.where(pick, h, 0.0).sum(-1) / n)[..., None], 0.0)
            slope = np.abs((du * dh).sum(-1) / (du * du).sum(-1))
            fits = n >= 2
            total += np.where(fits, slope, 0.0)
            sides += fits
        return np.where(sides > 0, np.degrees(np.arctan(total / sides)), np.nan)


def flank_line_angle(u, height, lo: float = 0.2, hi: float = 0.8) -> float:
    """The angle [deg] of straight lines fitted to both flanks of a profile, where the
    height lies between ``lo`` and ``hi`` of its maximum (the mean of the two sides'
    |slope|)."""
    h = np.asarray(height, float)
    if not h.max() > 0:
        raise ValueError("the profile is empty")
    angle = float(flank_line_angles(u, h, lo, hi))
    if math.isnan(angle):
        raise ValueError("no flank points between the given fractions of the height")
    return angle


def edge_band_angle(u, height, half_base: float, near: float, far: float) -> float:
    """The angle [deg] of straight lines fitted to a profile's points that lie between
    ``near`` and ``far`` [m] in from the edges of its base (half width ``half_base``):
    the mean |slope| of the two sides' fits (a side with fewer than 2 filled points in
    its band is left out).  The sandglass's AoR (Adilet 2021: edge points up to 30 mm
    in from the inner vessel's edge, on each side of 4 views)."""
    u = np.asarray(u, float)
    h = np.asarray(height, float)
    b = _positive("half_base", half_base)
    if not 0 <= near < far:
        raise ValueError(f"the band needs 0 <= near < far, got {near!r}, {far!r}")
    inward = b - np.abs(u)
    band = (inward >= near) & (inward <= far) & (h > 0)
    slopes = []
    for side in (u < 0, u > 0):
        pick = band & side
        if pick.sum() >= 2:
            slopes.append(abs(np.polyfit(u[pick], h[pick], 1)[0]))
    if not slopes:
        raise ValueError("no profile points in the band from the edges")
    return math.degrees(math.atan(float(np.mean(slopes))))
