"""Benchmark: sky background, stamp-mode light curves and full synthetic frames (issue 4 speed list).

1. Noisy light curve of 1,000 points in stamp mode (observe.simulate_light_curve, engine time not
   included): time, and the error = |std of the 1,000 counts / formula sigma - 1| for a constant
   source; reference in the same run: a per-point Python loop over single stamps.
2. Full 4096 x 4096 POGS frame with Gaia stars (rate-tracked, stars streak), object, sky and
   noise (and once more with synthetic faint stars to G = 16): time split into star/object stamping, noise and ADC; peak memory (tracemalloc) of the
   frame call; FITS write time. Reference in the same run: the same frame with ``rng.poisson`` on
   every pixel instead of the exact table sampler (error = relative difference of mean and
   variance of the blank sky to Poisson + read + rounding theory).
3. Background model for 1,000 pointings x 1,000 times at POGS: time split into Sun/Moon/frames
   (per time), geometry (per pointing) and the six terms; error = max relative difference of the
   moonlight and zodiacal terms against scipy RegularGridInterpolator on the original tables
   (the reference, 20,000 random lines of sight).

Usage: ``python tests/bench/bench_sky_ccd.py`` (writes tests/bench/results/sky_ccd.md). The machine
is shared and may be loaded: compare ratios from one run, not absolute times across runs.
"""
from __future__ import annotations

import math
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from lcsim_core import ccd, observe, sky, synth, starmap          # noqa: E402
from lcsim_core.io import atomic_path                              # noqa: E402


def _t(fn, *a, repeat=3, **kw):
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*a, **kw)
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench_light_curve(tel, rows):
    rng = np.random.default_rng(1)
    n = 1000
    irr = np.full(n, 2e-15)                                          # ~ magnitude 14.7
    dt, lc = _t(observe.simulate_light_curve, irr, tel, rng, background_e_per_pix_s=1.5, airmass=1.3)
    err = abs(np.std(lc.counts_e) / np.nanmean(lc.sigma_e) - 1)

    def loop():
        out = np.empty(n)
        for i in range(n):
            out[i] = observe.simulate_light_curve(irr[i:i + 1], tel, rng, background_e_per_pix_s=1.5,
                                                  airmass=1.3).counts_e[0]
        return out
    dt_loop, _ = _t(loop, repeat=1)
    rows.append(("stamp light curve, 1,000 points (vectorized)", f"{dt:.4f} s", "<= 0.2 s",
                 f"std/sigma - 1 = {err:.3f}", f"{dt_loop / dt:.0f}x faster than per-point loop ({dt_loop:.2f} s)"))


def bench_frame(tel, st, rows, notes):
    rng = np.random.default_rng(2)
    from astropy.coordinates import SkyCoord
    import astropy.units as u
    c = SkyCoord(l=30 * u.deg, b=2 * u.deg, frame="galactic").icrs
    kw = dict(ra_rad=c.ra.rad, dec_rad=c.dec.rad, t_start="2024-03-01T05:00:00", tracking="rate",
              object_e=2e5, object_rate_pix_s=(20.7, 3.1), background_e_per_pix=25.0, station=st, airmass=1.3)
    starmap.load_catalog()
    synth.synthesize_frame(tel, rng, **kw)                             # warm-up (imports, catalogue)
    dt, fr = _t(synth.synthesize_frame, tel, rng, repeat=2, **kw)
    # time split
    t0 = time.perf_counter()
    acc = np.zeros((tel.pixels[1], tel.pixels[0]))
    x, y = np.asarray(fr.stars["x"]), np.asarray(fr.stars["y"])
    idx, w = synth._stamp_sources(acc.shape, x, y, np.asarray(fr.stars["counts_e"]), tel.sigma_pix(),
                                  np.full(x.size, -20.7), np.full(x.size, -3.1), tel.integration_time_s)
    synth._add(acc, idx, w)
    t_stamp = time.perf_counter() - t0
    t0 = time.perf_counter()
    ccd.sample_pixels(acc, tel, rng, base_e=25.0 + 30.0)
    t_noise = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = acc + 55.0
    ccd.sample_pixels(ref, tel, rng)
    t_noise_ref = time.perf_counter() - t0
    del ref, acc
    tracemalloc.start()
    synth.synthesize_frame(tel, rng, **kw)
    peak = tracemalloc.get_traced_memory()[1] / 1e9
    tracemalloc.stop()
    with atomic_path(HERE / "results" / "_bench_frame.fits") as p:
        t0 = time.perf_counter()
        synth.write_fits(fr, p)
        t_write = time.perf_counter() - t0
    (HERE / "results" / "_bench_frame.fits").unlink()
    blank = fr.data[:200, :200].astype(float)
    blank = blank[np.abs(blank - np.median(blank)) < 50]
    mean_th = tel.bias_adu + 55.0
    var_th = 55.0 + tel.read_noise_e ** 2 + 1 / 12
    err = max(abs(blank.mean() - mean_th) / 55.0, abs(blank.var() / var_th - 1))
    rows.append(("full 4096x4096 frame, rate-tracked, stars streak + noise", f"{dt:.3f} s", "<= 3 s",
                 f"blank-sky mean/var vs theory {err:.4f}", f"peak {peak:.2f} GB (<= 1.5 GB)"))
    dt_f, fr_f = _t(synth.synthesize_frame, tel, rng, repeat=1, faint_stars_to_mag=16.0, **kw)
    tracemalloc.start()
    synth.synthesize_frame(tel, rng, faint_stars_to_mag=16.0, **kw)
    peak_f = tracemalloc.get_traced_memory()[1] / 1e9
    tracemalloc.stop()
    rows.append(("same + synthetic stars 10 < G <= 16 (Milky Way field)", f"{dt_f:.3f} s", "(no target)",
                 f"{fr_f.header['NFAINT']} synthetic stars", f"peak {peak_f:.2f} GB"))
    notes.append(f"Frame time split: star/object stamping {t_stamp:.3f} s ({int(fr.header['NSTARS'])} Gaia stars, "
                 f"streak {fr.header['STRKLEN']:.0f} px), noise + ADC {t_noise:.3f} s with the exact table Poisson "
                 f"sampler vs {t_noise_ref:.3f} s with rng.poisson on every pixel "
                 f"({t_noise_ref / t_noise:.1f}x), FITS write {t_write:.3f} s (not in the frame time).")


def bench_background(st, tel, rows, notes):
    from astropy.time import Time
    import astropy.units as u
    from scipy.interpolate import RegularGridInterpolator
    rng = np.random.default_rng(3)
    t = Time("2022-12-09T04:00:00") + np.linspace(0, 8, 1000) * u.hour
    az = rng.uniform(0, 2 * np.pi, (1000, 1000))
    el = np.arcsin(rng.uniform(math.sin(math.radians(15)), 1, (1000, 1000)))
    sky.background_counts(st, t[:10], az[:, :10], el[:, :10])          # warm-up
    dt_all, b = _t(sky.background_counts, st, t, az, el, repeat=2)
    from lcsim_core import ephemeris, frames
    t0 = time.perf_counter()
    loc = st.location
    g2i = frames.gcrs_to_itrs_matrix(t)
    g2e = frames.enu_matrix(loc.lat.to_value("rad"), loc.lon.to_value("rad"))[None] @ g2i
    r_obs = np.einsum("nji,j->ni", g2i, np.asarray(frames.station_itrs(loc), float).reshape(3))
    sun, moon = ephemeris.sun_gcrs(t), ephemeris.moon_gcrs(t)
    t_eph = time.perf_counter() - t0
    t0 = time.perf_counter()
    geo = sky.geometry_from_azel(az, el, g2e, sun - r_obs, moon - r_obs, moon, sun)
    t_geo = time.perf_counter() - t0
    model = sky.SkyModel.for_station(st, telescope=tel)
    t_model, bb = _t(model.rates, geo, repeat=2)
    # accuracy of the fast table lookups against scipy on the original tables
    k = rng.integers(0, 1000, (2, 20000))
    zo, da, zm, cube = sky._moon_table()
    ref_m = RegularGridInterpolator((zo, da, zm), cube)
    g = geo
    pts = np.stack([np.clip(g.z_obs_rad[k[0], k[1]], 0, zo[-1]),
                    np.abs(np.mod(g.az_obs_rad[k[0], k[1]] - g.moon_az_rad[k[1]] + np.pi, 2 * np.pi) - np.pi),
                    np.clip(g.moon_zenith_rad[k[1]], 0, zm[-1])], axis=-1)
    fast_m = sky.daniels_rayleigh(pts[:, 0], pts[:, 1], pts[:, 2])
    err_m = np.max(np.abs(fast_m / ref_m(pts) - 1))
    beta, dlon, logv = sky._zodi_table()
    ref_z = RegularGridInterpolator((beta, dlon), logv)
    bz = np.minimum(np.abs(g.ecl_lat_rad[k[0], k[1]]), beta[-1])
    dz = np.abs(np.mod(g.dlon_sun_rad[k[0], k[1]] + np.pi, 2 * np.pi) - np.pi)
    err_z = np.max(np.abs(sky.zodiacal_s10(bz, dz) / 10 ** ref_z(np.stack([bz, dz], -1)) - 1))
    rows.append(("background, 1,000 pointings x 1,000 times (all terms)", f"{dt_all:.3f} s", "<= 1 s",
                 f"tables vs scipy: moon {err_m:.1e}, zodi {err_z:.1e}",
                 f"Sun/Moon/frames {t_eph:.3f} s, geometry {t_geo:.3f} s, terms {t_model:.3f} s"))
    notes.append("Background terms computed: " + ", ".join(b.terms) + "; skipped: "
                 + (", ".join(f"{k} ({v})" for k, v in b.skipped.items()) or "none") + ".")


def main() -> None:
    from station_config import load_station
    st = load_station("POGS")
    tel = st.telescope
    rows, notes = [], []
    bench_light_curve(tel, rows)
    bench_frame(tel, st, rows, notes)
    bench_background(st, tel, rows, notes)
    head = ("case", "time", "target", "error", "notes")
    lines = ["# Sky background, stamp light curves and synthetic frames (tests/bench/bench_sky_ccd.py)", "",
             "Shared, loaded machine: compare ratios within this run.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    lines += [""] + [f"- {n}" for n in notes]
    text = "\n".join(lines) + "\n"
    print(text)
    out = HERE / "results" / "sky_ccd.md"
    with atomic_path(out) as p:
        p.write_text(text)


if __name__ == "__main__":
    main()
