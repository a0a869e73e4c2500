"""Write the thesis Appendix 5.2 tables into data/tables/ as small commented CSVs, with the
ERRATA repairs applied and recorded in each file's header.

The printed values are copied verbatim below (thesis 000_..., Appendix 5.2.0.1-5.2.3), so the
repairs can be audited against the source:

* 5.2.1 lunar phase factor: 0.077 at 120 deg breaks the monotonic fall; replaced by 0.027 (ERRATA).
* 5.2.2 Daniels moonlight table: the z_obs = 0 block lists 4 of 5 delta_az rows; at z_obs = 0 the
  azimuth difference is meaningless, so the row is repeated. The z_obs = 30 deg block lists 4 rows;
  the 4 printed rows continue the 20 deg -> 40 deg trend for delta_az = 0, 45, 90, 135 deg
  (the 135 deg row [22, 17, 12, 11] matches the 20/40 deg mean [22, 17, 13, 11.45] better than
  the 180 deg mean [22.5, 16.5, 13, 12]), so the lost row is delta_az = 180 deg, filled by
  linear interpolation between z_obs = 20 and 40 deg.
* 5.2.3 Roach zodiacal table: the beta = 70 and 80 deg rows have 19 of 20 values. Both rows show
  the same two dips as the 60 deg row (at lambda - lambda_sun = 65 and 35 deg, indices 6 and 12),
  so the values are aligned from the start and the lost value is the last one
  (lambda - lambda_sun = 0). It is filled with its neighbour at 5 deg (the rows are flat there:
  121, 121, 121 / 108, 108, 108).

Run:  .venv/bin/python scripts/build_thesis_tables.py
"""
from __future__ import annotations

import numpy as np

from lcsim_core.io import atomic_path
from lcsim_core.paths import TABLE_DIR

EXTINCTION = {"lambda": [0.0, 3.2e-07, 3.400000000000003e-07, 3.6e-07, 3.79999999999996e-07, 4e-07, 4.5e-07,
                         5e-07, 5.5e-07, 6e-07, 6.5e-07, 7e-07, 8e-07, 0.001],
              "extinction": [5.0, 0.96, 0.54, 0.42, 0.34, 0.27, 0.17, 0.13, 0.11, 0.11, 0.07, 0.05, 0.03, 0.0]}

PHASE = [1.00, 0.809, 0.685, 0.483, 0.377, 0.288, 0.225, 0.172, 0.127, 0.089,
         0.061, 0.041, 0.077, 0.017, 0.009, 0.004, 0.001, 0.0, 0.0]

MOON_Z_OBS_DEG = [0, 10, 20, 30, 40, 50, 60, 70, 80]
MOON_DAZ_DEG = [0, 45, 90, 135, 180]
MOON_Z_MOON_DEG = [0, 30, 60, 75]
MOON_PRINTED = [
    [[22.0, 19.0, 13.0, 10.0], [22.0, 19.0, 13.0, 10.0], [22.0, 19.0, 13.0, 10.0], [22.0, 19.0, 13.0, 10.0]],
    [[22.0, 21.0, 15.0, 11.0], [22.0, 20.0, 14.0, 11.0], [22.0, 19.0, 13.0, 10.0], [22.0, 18.0, 12.0, 9.7],
     [22.0, 18.0, 12.0, 9.6]],
    [[22.0, 23.0, 18.0, 13.0], [22.0, 22.0, 16.0, 12.0], [22.0, 19.0, 14.0, 10.0], [22.0, 17.0, 12.0, 9.9],
     [22.0, 17.0, 12.0, 10.0]],
    [[22.0, 25.0, 21.0, 16.0], [22.0, 23.0, 18.0, 14.0], [22.0, 20.0, 14.0, 11.0], [22.0, 17.0, 12.0, 11.0]],
    [[23.0, 28.0, 25.0, 20.0], [23.0, 25.0, 21.0, 17.0], [23.0, 21.0, 16.0, 12.0], [23.0, 17.0, 14.0, 13.0],
     [23.0, 16.0, 14.0, 14.0]],
    [[24.0, 31.0, 31.0, 25.0], [24.0, 28.0, 26.0, 20.0], [24.0, 22.0, 18.0, 15.0], [24.0, 18.0, 17.0, 16.0],
     [24.0, 18.0, 18.0, 18.0]],
    [[27.0, 37.0, 39.0, 33.0], [27.0, 33.0, 32.0, 26.0], [27.0, 25.0, 22.0, 18.0], [27.0, 22.0, 22.0, 21.0],
     [27.0, 22.0, 25.0, 26.0]],
    [[34.0, 47.0, 54.0, 48.0], [34.0, 41.0, 43.0, 37.0], [34.0, 33.0, 29.0, 25.0], [34.0, 30.0, 33.0, 32.0],
     [34.0, 31.0, 40.0, 40.0]],
    [[55.0, 72.0, 89.0, 82.0], [55.0, 65.0, 71.0, 63.0], [55.0, 54.0, 50.0, 43.0], [55.0, 54.0, 61.0, 58.0],
     [58.0, 58.0, 76.0, 75.0]]]

ZOD_BETA_DEG = [0, 10, 20, 30, 40, 50, 60, 70, 80]
ZOD_DLAMBDA_DEG = [180, 160, 140, 120, 100, 80, 65, 60, 55, 50, 45, 40, 35, 30, 25, 20, 15, 10, 5, 0]
ZOD_PRINTED = [
    [258.0, 211.0, 207.0, 239.0, 277.0, 365.0, 535.0, 630.0, 756.0, 939.0, 1190.0, 1490.0, 2010.0, 2940.0, 4660.0,
     7690.0, 15100.0, 36500.0, 176000.0, 163000000.0],
    [212.0, 194.0, 185.0, 217.0, 247.0, 312.0, 418.0, 455.0, 512.0, 603.0, 696.0, 825.0, 1150.0, 1550.0, 1820.0,
     2140.0, 2760.0, 2720.0, 5630.0, 19900.0],
    [183.0, 174.0, 168.0, 196.0, 220.0, 258.0, 330.0, 339.0, 358.0, 403.0, 442.0, 512.0, 635.0, 800.0, 932.0,
     1070.0, 1120.0, 1390.0, 1700.0, 2290.0],
    [159.0, 153.0, 152.0, 177.0, 196.0, 219.0, 258.0, 270.0, 282.0, 290.0, 304.0, 331.0, 363.0, 417.0, 491.0,
     542.0, 592.0, 655.0, 724.0, 794.0],
    [141.0, 137.0, 137.0, 161.0, 175.0, 190.0, 204.0, 212.0, 229.0, 227.0, 233.0, 240.0, 224.0, 241.0, 246.0,
     252.0, 265.0, 290.0, 315.0, 403.0],
    [127.0, 127.0, 128.0, 146.0, 156.0, 166.0, 165.0, 166.0, 183.0, 185.0, 189.0, 186.0, 171.0, 180.0, 183.0,
     186.0, 190.0, 199.0, 209.0, 252.0],
    [117.0, 120.0, 120.0, 132.0, 139.0, 146.0, 137.0, 137.0, 147.0, 149.0, 150.0, 149.0, 137.0, 141.0, 144.0,
     145.0, 145.0, 145.0, 146.0, 150.0],
    [110.0, 112.0, 112.0, 120.0, 123.0, 127.0, 118.0, 120.0, 124.0, 124.0, 124.0, 126.0, 118.0, 120.0, 121.0,
     121.0, 121.0, 121.0, 121.0],
    [103.0, 105.0, 105.0, 108.0, 111.0, 111.0, 106.0, 107.0, 107.0, 108.0, 107.0, 111.0, 107.0, 106.0, 108.0,
     108.0, 108.0, 108.0, 108.0]]


def repaired_phase():
    p = list(PHASE)
    assert p[12] == 0.077
    p[12] = 0.027
    return np.array(p)


def repaired_moon():
    blocks = [list(map(list, b)) for b in MOON_PRINTED]
    blocks[0].append(list(blocks[0][-1]))                      # z_obs = 0: delta_az irrelevant
    row180 = [0.5 * (a + b) for a, b in zip(blocks[2][4], blocks[4][4])]
    blocks[3].append(row180)                                    # z_obs = 30: lost delta_az = 180 row
    arr = np.array(blocks, dtype=float)
    assert arr.shape == (9, 5, 4)
    return arr


def repaired_zodiacal():
    rows = [list(r) for r in ZOD_PRINTED]
    for i in (7, 8):
        assert len(rows[i]) == 19
        rows[i].append(rows[i][-1])
    arr = np.array(rows, dtype=float)
    assert arr.shape == (9, 20)
    return arr


def _write(name, header_lines, columns, rows, fmt="{:.6g}"):
    with atomic_path(TABLE_DIR / name) as tmp:
        with open(tmp, "w") as f:
            for h in header_lines:
                f.write("# " + h + "\n")
            f.write(",".join(columns) + "\n")
            for r in rows:
                f.write(",".join(fmt.format(v) for v in r) + "\n")


def main() -> None:
    lam = np.array(EXTINCTION["lambda"]) * 1e9
    _write("atmospheric_extinction.csv",
           ["Atmospheric extinction coefficient k(lambda) [mag per airmass], from Krag (2003) as printed in",
            "the thesis Appendix 5.2.0.1 (wavelength converted m -> nm). Transmission ATM = 10^(-0.4 k X).",
            "The 0 nm (k = 5) and 1e6 nm (k = 0) rows are the thesis's end sentinels; interpolate linearly."],
           ["wavelength_nm", "k_mag_per_airmass"], zip(lam, EXTINCTION["extinction"]))
    ph = repaired_phase()
    _write("lunar_phase_factor.csv",
           ["Lunar phase factor f(theta): fraction of full-Moon brightness at Sun-Moon-observer angle theta.",
            "Daniels (1977) Table 3 as printed in thesis Appendix 5.2.1. REPAIR (ERRATA 5.2.1): the printed",
            "0.077 at 120 deg breaks the monotonic fall and is replaced by 0.027."],
           ["phase_angle_deg", "phase_factor"], zip(np.arange(0, 181, 10), ph))
    moon = repaired_moon()
    rows = [[zo, da, *moon[i, j]] for i, zo in enumerate(MOON_Z_OBS_DEG) for j, da in enumerate(MOON_DAZ_DEG)]
    _write("daniels_moonlight.csv",
           ["Rayleigh-scattered moonlight spectral radiance at 550 nm for a full Moon, in",
            "1e-10 W cm^-2 um^-1 sr^-1 (= W m^-2 m^-1 sr^-1). Daniels (1977) Table 4, as printed in thesis",
            "Appendix 5.2.2. Axes: z_obs (line-of-sight zenith angle), delta_az (|az_los - az_moon|),",
            "z_moon (Moon zenith angle) in degrees. REPAIRS (ERRATA 5.2.2): z_obs = 0 block had 4 of 5",
            "delta_az rows -> the row is repeated (azimuth is meaningless at the zenith); z_obs = 30 block",
            "lost its delta_az = 180 row -> filled by linear interpolation between z_obs = 20 and 40 deg",
            "(see scripts/build_thesis_tables.py for why 180 and not 135)."],
           ["z_obs_deg", "delta_az_deg", "z_moon_0", "z_moon_30", "z_moon_60", "z_moon_75"], rows)
    zod = repaired_zodiacal()
    rows = [[b, *zod[i]] for i, b in enumerate(ZOD_BETA_DEG)]
    _write("roach_zodiacal.csv",
           ["Zodiacal light surface brightness in S10 (10th-magnitude stars per square degree), Roach (1972)",
            "Table 1 as printed in thesis Appendix 5.2.3. Rows: |ecliptic latitude| beta [deg]; columns:",
            "|ecliptic longitude - solar longitude| [deg]. REPAIR (ERRATA 5.2.3): the beta = 70 and 80 rows",
            "had 19 of 20 values; the dips at 65 and 35 deg align with the beta = 60 row, so the lost value",
            "is the last one (0 deg) and is filled with its 5 deg neighbour (rows are flat there)."],
           ["beta_deg"] + [f"dlon_{d}" for d in ZOD_DLAMBDA_DEG], rows)


if __name__ == "__main__":
    main()
