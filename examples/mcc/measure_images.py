"""Derive the MCC measured-data file from the real GranuDrum images (not kept here).

    python examples/mcc/measure_images.py [--data ../shared/data/mcc] [--out examples/mcc]

Reads the MCC drum images and the Solidsizer size file of the data folder (see its
SOURCES.md; the files are GPL-3.0 data of the UoB Positron Imaging Centre and are not
copied into this repository), measures each image with the project's own image functions
(:func:`twins.measure.load_drum_image`, :func:`twins.measure.measure_drum`: Otsu
threshold, crop 0.10, chord D/5, clockwise) and writes ``mcc_drum.toml``: one dynamic
angle per image, its series, and the material facts (density 1580 kg/m^3, the size
distribution as 8 log-spaced classes of the measured particles).  Only these derived
numbers are kept.

Uncertainty: the images are single averaged frames, without repeats, so the spread of
repeats is not known.  The stated uncertainty is the RMS spread of the angle over
analysis variants (threshold Otsu -15/+15 grey levels, chord D/6 and D/4, crop 0.05 and
0.15) with a floor of 0.5 deg.  A cohesive index needs a series of single frames and
cannot be measured from an averaged image.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from twins import measure

IMAGES = {  # file -> (series, rpm); series named after the repository they come from
    "granudrum_mcc_10rpm_avg.jpg": ("coexsist", 10),
    "granudrum_mcc_30rpm_avg.jpg": ("coexsist", 30),
    "granudrum_mcc_60rpm_avg.jpg": ("coexsist", 60),
    "granudrum_mcc_10rpm_avg_gdnature.bmp": ("gdnature", 10),
    "granudrum_mcc_15rpm_avg_gdnature.bmp": ("gdnature", 15),
    "granudrum_mcc_30rpm_avg_gdnature.bmp": ("gdnature", 30),
    "granudrum_mcc_45rpm_avg_gdnature.bmp": ("gdnature", 45),
    "granudrum_mcc_45rpm.bmp": ("digitaltwins", 45),
}
DENSITY = 1580.0


def angle_with_variants(path: Path) -> tuple[float, float]:
    img = measure.load_drum_image(path)
    best = measure.measure_drum(img)["dynamic_angle_deg"]
    from PIL import Image

    with Image.open(path) as im:
        grey = np.asarray(im.convert("L"), float)
    h, w = grey.shape
    yy, xx = np.mgrid[0:h, 0:w]
    inside = np.hypot(yy + 0.5 - h / 2, xx + 0.5 - w / 2) <= min(h, w) / 2
    t0 = measure.otsu_threshold(grey[inside])
    variants = []
    for dt in (-15.0, 15.0):
        variants.append(measure.measure_drum(measure.load_drum_image(path, threshold=t0 + dt))
                        ["dynamic_angle_deg"])
    for chord in (1 / 6, 1 / 4):
        variants.append(measure.measure_drum(img, chord=chord)["dynamic_angle_deg"])
    for crop in (0.05, 0.15):
        variants.append(measure.measure_drum(img, crop=crop)["dynamic_angle_deg"])
    spread = math.sqrt(float(np.mean((np.array(variants) - best) ** 2)))
    return float(best), max(spread, 0.5)


def size_classes(csv_path: Path):
    """The Solidsizer file's 8 classes [um] with number fractions, D[4,3] [mm], count."""
    from studies.measured import d43_of, psd_classes, read_psd

    d = read_psd(csv_path)
    mids, frac = psd_classes(d)
    return mids * 1e6, frac, d43_of(d) * 1e3, len(d)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(Path(__file__).resolve().parents[3] / "shared" /
                                         "data" / "mcc"))
    p.add_argument("--out", default=str(Path(__file__).resolve().parent))
    a = p.parse_args(argv)
    data = Path(a.data)
    um, frac, d43, n = size_classes(data / "solidsizer_mcc_psd.csv")
    lines = ["# MCC (microcrystalline cellulose) in the GranuDrum, derived by",
             "# examples/mcc/measure_images.py from the images and size file of",
             "# ../shared/data/mcc (UoB Positron Imaging Centre, GPL-3.0; see its SOURCES.md).",
             "# Only these derived numbers are kept; the images are not.", "",
             "[material]", 'name = "MCC"', f"density_kg_m3 = {DENSITY}",
             f"d43_mm = {d43:.4f}",
             f'source = "Solidsizer file solidsizer_mcc_psd.csv, {n} particles, xFmax"',
             "psd_um = [" + ", ".join(f"{x:.1f}" for x in um) + "]",
             "psd_fractions = [" + ", ".join(f"{x:.5f}" for x in frac) + "]", ""]
    for name, (series, rpm) in IMAGES.items():
        angle, sigma = angle_with_variants(data / name)
        lines += ["[[observation]]", 'instrument = "drum"', 'measure = "dynamic_angle_deg"',
                  f"rpm = {rpm}", f"value = {angle:.3f}", f"uncertainty = {sigma:.3f}",
                  'units = "deg"', f'series = "{series}"', f'notes = "image {name}"', ""]
        print(f"{name:40s} {series:12s} {rpm:3d} rpm  {angle:6.2f} +- {sigma:.2f} deg")
    out = Path(a.out) / "mcc_drum.toml"
    out.write_text("\n".join(lines))
    print(out)


if __name__ == "__main__":
    main()
