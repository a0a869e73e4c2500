"""Thesis Case 2 (2.6.3, Table 2.5): a realistic noisy light curve of a box-wing GEO satellite at POGS.

Substitutions (the thesis's goes17.obj and SATNUM 32711 are not bundled): the object is the
seed 002 box-wing of :func:`lcsim_core.models.box_wing` (wings fixed at the seed's 10 deg, Phong
materials of the model), in the orbit of GOES 17 (NORAD 43226) from the bundled 2024-06-17 weather
element sets, propagated back 1.5 years: a valid GEO geometry over POGS, not GOES 17's 2022 slot. Everything else follows Table 2.5: start
2022-12-09 08:00 UTC, 10 s exposures, torque-free tumbling from q0 = [0, 0, 0, 1],
w0 = [0.00707107, 0, 0.00707107] rad/s, J = diag(1, 2, 2) kg m^2, POGS (Table 5.1), SNR >= 3,
Moon exclusion 30 deg, elevation >= 15 deg. The thesis's "n_obs 180" is read as 180 exposures;
the table's times are mid-exposure (as in ``lcsim night``).

Pipeline: SGP4 -> GCRS (lcsim_core.orbit) -> constraints with the SNR hook
(lcsim_core.constraints + observe.make_snr_fn using the rendered irradiance) -> body-frame Sun
and observer vectors -> shadowed render (lcsim_core.render) -> irradiance (units) -> sky
background along the line of sight (lcsim_core.sky) -> stamp-mode noisy measurements
(lcsim_core.observe) -> ECSV + PNG.

    .venv/bin/python examples/case2_boxwing.py [--out results/examples/case2] [--n 180] [--scale 1]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import astropy.units as u
    from astropy.time import Time

    from lcsim_core import attitude, constraints, models, observe, orbit, render, units
    from lcsim_core.io import save_figure, write_table
    from lcsim_core.paths import TLE_DIR
    from station_config import load_station

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/examples/case2")
    p.add_argument("--n", type=int, default=180, help="number of 10 s exposures")
    p.add_argument("--scale", type=float, default=1.0,
                   help="object size scale (the thesis used 1/10 to exaggerate the noise)")
    p.add_argument("--seed", type=int, default=2022)
    a = p.parse_args(argv)
    out = Path(a.out)
    rng = np.random.default_rng(a.seed)

    st = load_station("POGS")
    tel = st.telescope
    dt = tel.integration_time_s
    t_start = Time("2022-12-09T08:00:00", scale="utc") + np.arange(a.n) * dt * u.s
    t = t_start + 0.5 * dt * u.s                                          # everything at mid-exposure
    full = orbit.Catalog.from_file(TLE_DIR / "celestrak-weather-2024-06-17.tle")
    cat = orbit.Catalog([tle for o in full.objects if o.satnum == 43226 for tle in o.tles])
    states = orbit.propagate(cat, t)
    r_obj = states.r_gcrs_m[0]                                            # (n, 3)
    frame = constraints.station_frame(t, st)

    # attitude (Table 2.5) and body-frame unit vectors to the Sun and the observer
    q, w = attitude.torque_free(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.00707107, 0.0, 0.00707107]),
                                np.diag([1.0, 2.0, 2.0]), (t - t[0]).to_value(u.s))
    C = attitude.quat_to_dcm(q)                                           # inertial -> body
    to_sun = frame.r_sun_m - r_obj
    to_obs = frame.r_obs_m - r_obj
    rng_m = np.linalg.norm(to_obs, axis=1)
    sun_b = np.einsum("nij,nj->ni", C, to_sun / np.linalg.norm(to_sun, axis=1)[:, None])
    obs_b = np.einsum("nij,nj->ni", C, to_obs / rng_m[:, None])
    shape = models.box_wing(grid=2, tracking="fixed")
    res = render.normalized_irradiance(shape, sun_b, obs_b)
    f_sun = constraints.penumbra_fraction(r_obj, frame.r_sun_m)
    # I = I_sun(at the object's distance from the Sun) f_Sun Ihat / d^2 (Earth at 0.985 AU in December)
    irr = units.irradiance_from_normalized(res.Ihat * a.scale ** 2 * f_sun, rng_m,
                                           sun_distance_au=np.linalg.norm(to_sun, axis=1) / units.AU_M)

    # constraints, with the SNR hook fed by this rendered irradiance
    snr_fn = observe.make_snr_fn(st, telescope=tel, irradiance_fn=lambda objs, tt, g: irr[None, :])
    cres = constraints.evaluate(states, t, st, frame=frame, objects=cat.objects, snr_fn=snr_fn)
    geo = cres.geometry
    el, az = geo.el_rad[0], geo.az_rad[0]
    meas, bg = observe.station_light_curve(st, t, az, el, irr, rng, valid=cres.observable[0], telescope=tel)

    tab = meas.to_table(t)
    tab["irradiance_true"] = irr * u.W / u.m ** 2
    tab["elevation_deg"] = np.degrees(el) * u.deg
    tab["moon_sep_deg"] = np.degrees(geo.moon_sep_rad[0]) * u.deg
    tab.meta.update({"object": "box-wing (seed 002) in the orbit of GOES 17 (43226)", "station": st.name,
                     "engine": res.engine, "resolution": res.resolution, "exposure_s": dt, "scale": a.scale,
                     "background_terms": ", ".join(bg.terms), "background_skipped": str(bg.skipped)})
    write_table(tab, out / "case2_lightcurve.ecsv")

    ok = meas.flags == 0
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    tm = (t - t_start[0]).to_value(u.min)
    ax[0].plot(tm, observe.magnitude_from_irradiance(irr), "k-", lw=1, label="mean (rendered)")
    ax[0].errorbar(tm[ok], meas.magnitude[ok], yerr=1.0857 / meas.snr[ok], fmt=".", ms=3, label="measured")
    ax[0].invert_yaxis()
    ax[0].set_ylabel("magnitude")
    ax[0].legend()
    ax[1].plot(tm, meas.snr, ".", ms=3)
    ax[1].axhline(st.constraints.snr_limit, color="r", lw=0.8)
    ax[1].set_yscale("log")
    ax[1].set_ylabel("SNR")
    for k, v in bg.terms.items():
        ax[2].plot(tm, v[0] * dt, label=k)
    ax[2].set_yscale("log")
    ax[2].set_ylabel("background e-/pix per exposure")
    ax[2].set_xlabel(f"minutes after {t_start[0].isot} UTC (mid-exposure times)")
    ax[2].legend(fontsize=7)
    fig.suptitle(f"Case 2: box-wing in the GOES 17 orbit from {st.name} ({res.engine} engine)")
    fig.tight_layout()
    save_figure(fig, out / "case2_lightcurve.png", dpi=110)
    n_ok = int(ok.sum())
    print(f"wrote {out / 'case2_lightcurve.ecsv'} and .png: {n_ok}/{a.n} exposures measured; "
          f"magnitude {np.nanmin(meas.magnitude):.2f}..{np.nanmax(meas.magnitude):.2f}, "
          f"median SNR {np.nanmedian(meas.snr):.1f}, median |measured - mean| "
          f"{np.nanmedian(np.abs(meas.magnitude - observe.magnitude_from_irradiance(irr))):.3f} mag; "
          f"background {np.nanmedian(bg.total[0] * dt):.0f} e-/pix ({', '.join(bg.terms)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
