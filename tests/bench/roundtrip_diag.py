"""Round-trip diagnostic: one simulated FITS frame (night.simulate_night, frames=1) measured by
lcsim_core.photometry.process_night, with every stage's number: expected e- (I SINT(X) dt), the header's
OBJCNT, the e- drawn in the frame (large aperture minus the annulus median), the measured flux x gain,
the calibration path / zero point (against 2.5 log10(BINT(X)/g)) / colour factor, the measured
irradiance against the truth, and the noiseless PSF clipped at the ADC (the fraction a saturated frame keeps).

    PYTHONPATH=$PWD python tests/bench/roundtrip_diag.py [start stop target satnum [brdf [min_zp_stars]]]
    e.g.  ... 2024-06-17T04:00:00 2024-06-17T04:03:00 "arktika-m 2" 58584
          ... 2024-06-17T04:00:00 2024-06-17T04:03:00 "goes 16" 41866 lambertian:C_d=0.05 1
"""
import sys, tempfile
from pathlib import Path
import numpy as np
from astropy.io import fits
from lcsim_core import night
from lcsim_core.lightcurve import read_lightcurve
from lcsim_core.photometry import process_night
from lcsim_core.ccd import Telescope, pickering_airmass
from lcsim_core.photometry.calibrate import colour_correction, I0_VEGA_W_M2
from tests.test_night_sim import TLE_FILE
from station_config import load_station
from lcsim_core.orbit import Catalog

start, stop, target, satnum = (sys.argv[1:5] + ["2024-06-17T04:00:00", "2024-06-17T04:03:00", "goes 16", "41866"][len(sys.argv) - 1:])[:4]
satnum = int(satnum)
station, catalog = load_station("pogs"), Catalog.from_file(TLE_FILE)
tmp = Path(tempfile.mkdtemp())
res = night.simulate_night(catalog, station, targets=[target], start=start, stop=stop, model="cube", frames=1, brdf=(sys.argv[5] if len(sys.argv) > 5 and sys.argv[5] != "-" else None),
                           rng=np.random.default_rng(4), seed=4, out_dir=tmp / "sim")
(frame,) = res.objects[0].paths["frames"]
from lcsim_core.photometry.pipeline import PhotometryConfig
nzp = int(sys.argv[6]) if len(sys.argv) > 6 else 3
process_night([frame], tmp / "measured.ecsv", tle=catalog, satnum=satnum, station=station, config=PhotometryConfig(min_zp_stars=nzp))
simfile = [p for p in (tmp / "sim").glob("*.ecsv") if p.name != "simulation.ecsv"][0]
sim, meas = read_lightcurve(simfile), read_lightcurve(tmp / "measured.ecsv")
k = int(np.argmin(np.abs((sim.time - meas.time[0]).to_value("s"))))
tab, mt = sim.table, meas.table
truth = float(tab["irradiance_true"][k])
with fits.open(frame) as hd:
    h = hd[0].header; data = hd[0].data.astype(float); stars = hd["STARS"].data
tel = Telescope.from_station(station)
g, dt, bias = h["GAIN"], h["EXPTIME"], h["PEDESTAL"]
X = h["AIRMASS"]
print(f"frame {frame.name}: airmass {X:.4f} el {float(tab['elevation'][k]):.3f} deg  EXPTIME {dt}  GAIN {g}  PEDESTAL {bias}  FWHM {h['FWHM']:.3f}\"  PIXSCALE {h['PIXSCALE']}")
print(f"truth irradiance_true            {truth:.5e} W/m2")
print(f"sim table counts / mean_counts   {[float(tab[c][k]) for c in tab.colnames if 'count' in c]}  cols {[c for c in tab.colnames if 'count' in c]}")
exp_e = truth * float(tel.sint_fast(np.array(X))) * dt
print(f"expected e- = I SINT_fast(X) dt  {exp_e:.5e}   (SINT exact {float(tel.sint(np.array(X))):.5e}, fast {float(tel.sint_fast(np.array(X))):.5e})")
print(f"header OBJCNT                    {h['OBJCNT']:.5e}")
ox, oy = h["OBJX"], h["OBJY"]
yy, xx = np.mgrid[:data.shape[0], :data.shape[1]]
rr = np.hypot(xx - ox, yy - oy)
sig = tel.sigma_pix()
for R in (10 * sig, 20 * sig):
    ann = (rr > 25 * sig) & (rr < 35 * sig)
    bkg = np.median(data[ann])
    drawn = (data[rr < R] - bkg).sum() * g
    print(f"drawn e- in r<{R:.1f}px minus bkg   {drawn:.5e}  ratio to OBJCNT {drawn / h['OBJCNT']:.4f}  (bkg {bkg:.2f} ADU, SKYLEVEL {h['SKYLEVEL']:.2f} e-)")
print(f"measured flux_adu*gain           {float(mt['flux_adu'][0]) * g:.5e} (counts col {float(mt['counts'][0]):.5e}); ratio to OBJCNT {float(mt['flux_adu'][0]) * g / h['OBJCNT']:.4f}")
print(f"calibration {mt['calibration'][0]}  n_zp_stars {mt['n_zp_stars'][0]}  zp {float(mt['zp'][0]):.4f} +- {float(mt['zp_err'][0]):.4f}  colour {float(mt['colour_factor'][0]):.4f}")
zp_expected = 2.5 * np.log10(float(tel.bint(np.array(X))) / g)
print(f"zp expected 2.5log10(BINT(X)/g)  {zp_expected:.4f}")
print(f"measured irradiance              {float(meas.irradiance[0]):.5e} +- {float(meas.irradiance_err[0]):.2e}  ratio {float(meas.irradiance[0]) / truth:.4f}  ({(float(meas.irradiance[0]) / truth - 1) / (float(meas.irradiance_err[0]) / truth):.1f} sigma)")
print(f"flags {meas.flags[0]}  {mt['flag_names'][0]}")
print(f"stars in frame {len(stars)}: G range {stars['mag'].min() if len(stars) else None}..{stars['mag'].max() if len(stars) else None}; saturated pixels {int((data >= h['SATURATE']).sum())}")
# independent: the noiseless stamp clipped at the ADC / well
from lcsim_core import ccd
cap = min(tel.full_well_e, (2 ** tel.adc_bits - 1 - bias) * g)
half = 20
fx, fy = ox - round(ox), oy - round(oy)
stamp = ccd.gaussian_stamp(np.array([fx]), np.array([fy]), sig, half)[0] * h["OBJCNT"]
sky = h["SKYLEVEL"] + tel.dark_current_e_per_s * dt
print(f"noiseless peak e- {stamp.max() + sky:.4e} vs cap {cap:.4e}; clipped fraction sum(min(psf+sky,cap)-sky)/N = {(np.minimum(stamp + sky, cap) - sky).sum() / h['OBJCNT']:.4f}")
print(f"sim flags at k: {int(tab['flags'][k])}; sim irradiance/truth {float(tab['irradiance'][k]) / truth:.4f}")
