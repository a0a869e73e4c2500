"""Thesis Case 1 (2.6.1, Table 2.4): normalized light curve of a tumbling cube, end to end.

Object: the thesis cube (data/models/cube.obj, Phong C_d 0.7, C_s 0.3, n 5) on the orbit of
SATNUM 36411 (GOES 15, the element set of data/tle/goes15-history.tle nearest the date), torque-free tumble
q0 = [0, 0, 0, 1], w0 = [0.04082483, 0.08164966, 0.04082483] rad/s, J = diag(1, 2, 3) kg m²,
from 2023-03-26 05:00:00 UTC for 360 s at 0.1 s, seen from POGS (32.900 N, -105.533 E).

Chain: SGP4 (TLE history) -> GCRS; station -> GCRS; Sun from SPICE/DE421; analytic torque-free
attitude; body-frame Sun and observer unit vectors; convex engine (the cube cannot shadow
itself); irradiance and apparent magnitude. Writes to ``--out``:

- ``case1_attitude.png``: q(t), w(t), and the body-frame Sun and observer vectors (Fig 2.30)
- ``case1_lightcurve.png``: normalized irradiance and apparent magnitude (Fig 2.31)
- ``case1_lightcurve.ecsv``: the table behind the plots

Usage: ``python examples/case1_cube.py --out results/case1 [--duration 360] [--step 0.1]``
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import astropy.units as u
import numpy as np

from lcsim_core import models, units
from lcsim_core.attitude import quat_to_dcm, torque_free
from lcsim_core.ephemeris import sun_gcrs
from lcsim_core.frames import station_gcrs
from lcsim_core.io import save_figure, write_table
from lcsim_core.orbit import Catalog, propagate
from lcsim_core.paths import TLE_DIR
from lcsim_core.render import normalized_irradiance
from lcsim_core.time import as_time

#: Thesis Table 2.4
CASE1 = {
    "satnum": 36411,
    "q0": np.array([0.0, 0.0, 0.0, 1.0]),
    "w0_rad_s": np.array([0.04082483, 0.08164966, 0.04082483]),
    "J": np.diag([1.0, 2.0, 3.0]),
    "start": "2023-03-26 05:00:00",
    "step_s": 0.1,
    "duration_s": 360.0,
    "station": "pogs",
}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def simulate(duration_s: float = CASE1["duration_s"], step_s: float = CASE1["step_s"]) -> dict:
    """Run Case 1; return a dict of arrays (t_s, q, w, sun_body, obs_body, Ihat, range_m, I, mag)."""
    from station_config import load_station

    t_s = np.arange(0.0, duration_s + 0.5 * step_s, step_s)
    t = as_time(CASE1["start"]) + t_s * u.s
    cat = Catalog.from_file(TLE_DIR / "goes15-history.tle").select([CASE1["satnum"]])
    # The bundled history has sets 9 years apart (2015, 2024): interpolating states across
    # such a gap is meaningless (it puts GOES 15 at 32,000 km), so the set nearest the start
    # is propagated on its own (2024-06-17, 449 days later: SGP4 error of order 100 km,
    # negligible for the body-frame directions at 37,000 km range).
    tles = cat.objects[0].tles
    nearest = tles[int(np.argmin([abs(x.epoch.jd - t[0].jd) for x in tles]))]
    r_obj = propagate(Catalog([nearest]), t, with_velocity=False).r_gcrs_m[0]   # (n,3) m
    station = load_station(CASE1["station"])
    r_obs = station_gcrs(station.location, t)
    r_sun = sun_gcrs(t)
    q, w = torque_free(CASE1["q0"], CASE1["w0_rad_s"], CASE1["J"], t_s)
    C = quat_to_dcm(q)                                                    # inertial -> body
    sun_body = _unit(np.einsum("nij,nj->ni", C, _unit(r_sun - r_obj)))
    obs_body = _unit(np.einsum("nij,nj->ni", C, _unit(r_obs - r_obj)))
    cube = models.load_model("cube")
    res = normalized_irradiance(cube, sun_body, obs_body)
    rng_m = np.linalg.norm(r_obs - r_obj, axis=1)
    up = _unit(r_obs)                     # geocentric vertical: within 0.2° of the geodetic one
    el_deg = np.degrees(np.arcsin(np.einsum("ij,ij->i", _unit(r_obj - r_obs), up)))
    sun_au = np.linalg.norm(r_sun - r_obj, axis=1) / units.AU_M
    I = units.irradiance_from_normalized(res.Ihat, rng_m, sun_au)
    return {"t": t, "t_s": t_s, "tle_epoch": nearest.epoch, "q": q, "w": w, "sun_body": sun_body, "obs_body": obs_body,
            "Ihat": res.Ihat, "engine": res.engine, "range_m": rng_m, "I": I, "elevation_deg": el_deg,
            "mag": units.apparent_magnitude(I)}


def plot(out: dict, directory: Path) -> list[Path]:
    """Write the attitude and light curve figures and the table; return the paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from astropy.table import Table

    directory.mkdir(parents=True, exist_ok=True)
    t = out["t_s"]
    fig, ax = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    for k, lab in enumerate(["q1", "q2", "q3", "q4"]):
        ax[0].plot(t, out["q"][:, k], label=lab)
    for k, lab in enumerate(["w1", "w2", "w3"]):
        ax[1].plot(t, out["w"][:, k], label=lab)
    for k, lab in enumerate("xyz"):
        ax[2].plot(t, out["sun_body"][:, k], label=f"L_{lab}")
        ax[3].plot(t, out["obs_body"][:, k], label=f"O_{lab}")
    for a, yl in zip(ax, ["quaternion", "w [rad/s]", "Sun, body frame", "observer, body frame"]):
        a.set_ylabel(yl)
        a.legend(loc="upper right", ncol=4, fontsize=8)
        a.grid(alpha=0.3)
    ax[-1].set_xlabel(f"seconds after {out['t'][0].utc.iso[:19]} UTC")
    fig.suptitle("Case 1: torque-free cube, attitude (thesis Fig 2.30)")
    fig.tight_layout()
    p_att = save_figure(fig, directory / "case1_attitude.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t, out["Ihat"], lw=0.8)
    ax[0].set_ylabel("normalized irradiance Î [m²]")
    ax[1].plot(t, out["mag"], lw=0.8, color="C1")
    ax[1].invert_yaxis()
    ax[1].set_ylabel("apparent magnitude")
    ax[1].set_xlabel(f"seconds after {out['t'][0].utc.iso[:19]} UTC")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"Case 1: SATNUM {CASE1['satnum']} from POGS, {out['engine']} engine (thesis Fig 2.31)")
    fig.tight_layout()
    p_lc = save_figure(fig, directory / "case1_lightcurve.png", dpi=110)
    plt.close(fig)

    tab = Table({"t_utc": out["t"], "t_s": t, "Ihat_m2": out["Ihat"], "range_m": out["range_m"],
                 "elevation_deg": out["elevation_deg"],
                 "irradiance_W_m2": out["I"], "mag": out["mag"],
                 "q": out["q"], "w_rad_s": out["w"], "sun_body": out["sun_body"], "obs_body": out["obs_body"]})
    tab.meta["description"] = "thesis Case 1 (Table 2.4) reproduced by examples/case1_cube.py"
    p_tab = write_table(tab, directory / "case1_lightcurve.ecsv")
    return [p_att, p_lc, p_tab]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/case1"), help="output directory")
    ap.add_argument("--duration", type=float, default=CASE1["duration_s"], help="seconds (Table 2.4: 360)")
    ap.add_argument("--step", type=float, default=CASE1["step_s"], help="seconds (Table 2.4: 0.1)")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.step <= 0:
        print("case1_cube: --duration and --step must be > 0", file=sys.stderr)
        return 2
    out = simulate(args.duration, args.step)
    for p in plot(out, args.out):
        print(p)
    print(f"Î range {out['Ihat'].min():.4g} .. {out['Ihat'].max():.4g} m², magnitude "
          f"{np.nanmin(out['mag'][np.isfinite(out['mag'])]):.2f} .. "
          f"{np.nanmax(out['mag'][np.isfinite(out['mag'])]):.2f}, range {out['range_m'].mean() / 1e3:.0f} km, "
          f"elevation {out['elevation_deg'].mean():.1f}° (TLE epoch {out['tle_epoch'].utc.iso[:10]})")
    if out["elevation_deg"].max() < 0:
        print("note: with the bundled element set the object is below the POGS horizon; the normalized "
              "light curve is computed regardless, as in the thesis' Case 1 (no observer constraints)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
