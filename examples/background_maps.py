"""Background signal sources over the local hemisphere at POGS (thesis Figures 2.17-2.26) in one figure.

Six polar maps (azimuth clockwise from North at the top, zenith at the centre, horizon at the rim)
of the mean electrons per pixel in one 10 s POGS exposure: airglow, light pollution, twilight,
integrated starlight, scattered moonlight and zodiacal light, plus their total. Twilight is shown
at an evening time (Sun about 8 deg below the horizon), the other sources at a moonlit night.

    .venv/bin/python examples/background_maps.py [--out results/examples/background_maps.png]
        [--night 2022-12-09T08:00:00] [--twilight 2022-12-09T00:45:00] [--station POGS]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lcsim_core import sky                   # noqa: E402
from lcsim_core.io import save_figure             # noqa: E402


def hemisphere(n_az: int = 181, n_z: int = 46):
    az = np.radians(np.linspace(0, 360, n_az))
    z = np.radians(np.linspace(0, 89.5, n_z))
    AZ, Z = np.meshgrid(az, z)
    return AZ, Z


def maps(station, t, AZ, Z):
    """Per-term electrons per pixel per exposure on the (az, zenith) grid at time t (no auto-skip)."""
    tel = station.telescope
    b = sky.background_counts(station, [t], AZ.reshape(-1, 1), (np.pi / 2 - Z).reshape(-1, 1), skip_fraction=0)
    c = b.counts(tel.integration_time_s)
    return {k: v.reshape(AZ.shape) for k, v in c.items()}, b.skipped


def main(argv=None) -> int:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from station_config import load_station

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--station", default="POGS")
    p.add_argument("--night", default="2022-12-09T08:00:00", help="UTC time for the night maps")
    p.add_argument("--twilight", default="2022-12-09T00:45:00", help="UTC time for the twilight map")
    p.add_argument("--out", default="results/examples/background_maps.png")
    a = p.parse_args(argv)
    st = load_station(a.station)
    AZ, Z = hemisphere()
    night, skipped = maps(st, a.night, AZ, Z)
    dusk, _ = maps(st, a.twilight, AZ, Z)
    panels = [("airglow", night, a.night), ("light_pollution", night, a.night), ("twilight", dusk, a.twilight),
              ("starlight", night, a.night), ("moonlight", night, a.night), ("zodiacal", night, a.night),
              ("total", night, a.night)]
    fig, axes = plt.subplots(2, 4, subplot_kw={"projection": "polar"}, figsize=(17, 9))
    for ax, (name, data, t) in zip(axes.ravel(), panels):
        v = data.get(name)
        ax.set_theta_zero_location("N")
        ax.set_theta_direction(-1)
        if v is None or not np.any(v > 0):
            ax.set_title(f"{name}\n{t} UTC: zero ({skipped.get(name, 'not present')})", fontsize=9)
            ax.set_yticklabels([])
            continue
        vmin = max(float(v[v > 0].min()), 1e-3)
        m = ax.pcolormesh(AZ, np.degrees(Z), np.maximum(v, vmin), norm=LogNorm(vmin=vmin, vmax=float(v.max())),
                          shading="auto", cmap="magma")
        ax.set_ylim(0, 90)
        ax.set_yticks([30, 60, 90])
        ax.set_yticklabels(["60", "30", "0"], fontsize=7)      # elevation labels
        ax.set_title(f"{name.replace('_', ' ')}\n{t} UTC", fontsize=9)
        fig.colorbar(m, ax=ax, shrink=0.7, pad=0.1, label="e-/pix per 10 s")
    axes.ravel()[-1].axis("off")
    fig.suptitle(f"Mean background signal on the local hemisphere, {st.name} "
                 f"({st.lat_deg:.3f} N, {st.lon_deg:.3f} E), thesis Figs 2.17-2.26", fontsize=12)
    fig.tight_layout()
    save_figure(fig, a.out, dpi=110)
    print(f"wrote {a.out}")
    for name, data, t in panels:
        v = data.get(name)
        if v is not None and np.any(v > 0):
            print(f"{name:16s} {t}: {v.min():10.3g} .. {v.max():10.3g} e-/pix per exposure")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
