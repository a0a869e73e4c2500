"""Benchmark: photometry of a 4096 x 4096 POGS-like frame and of 1,000 object stamps, against photutils.

Run time against error. The frame (tests/photometry_truth.py) holds ~3,000
Gaussian stars (sigma 0.88 px, the POGS 1.5" seeing at 0.725"/px), ten
satellite streaks (5-50 px), a sloped and rippled sky, Poisson + read noise.

lcsim: estimate_background (64 px meshes) + detect_sources (matched filter,
cv2 components) + aperture_photometry of every detection (exact circles,
stadia for streaks, local annuli). photutils: Background2D (64 px, 3x3
median filter, sigma-clipped median) + detect_sources on the convolved image
+ SourceCatalog centroids + aperture_photometry(method="exact") with the same
circles and annulus medians (ApertureStats). Both run in this process, one
after the other, so their ratio is fair on a loaded machine; absolute times
are not. Flux errors are relative to the true flux inside the aperture, on
the stars both pipelines found.

Second part (issue 12): the project against SEP (``pip install .[bench]``: sep, photutils) on a crowded
4096 x 4096 frame, both deblending, timed alternately in one process; completeness, flux bias and
scatter against the known truth.

Usage: ``python tests/bench/bench_photometry.py`` (writes tests/bench/results/photometry.md).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent.parent))

import photometry_truth as pt  # noqa: E402

from lcsim_core.io import atomic_path  # noqa: E402
from lcsim_core.photometry import (aperture_photometry, detect_sources, enclosed_fraction_circle,  # noqa: E402
                                   estimate_background, windowed_centroid)

SIGMA = 0.88
SIGMA_EFF = float(np.sqrt(SIGMA ** 2 + 1 / 12))
FWHM = 2.3548 * SIGMA_EFF
R_AP, R_IN, R_OUT = 1.75 * FWHM, 3 * FWHM, 7 * FWHM
NOISE = pt.Noise(sky_e=150.0, dark_e=30.0, read_e=3.0, gain=1.0)


def make_frame(rng, n=4096, n_stars=3000):
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    sky = (NOISE.sky_e + 40 * np.sin(xx / 900.0) + 30 * yy / n).astype(np.float64)
    streaks = []
    for k in range(10):
        length = 5 + 5 * k
        ang = rng.uniform(0, np.pi)
        cx, cy = rng.uniform(200, n - 200, 2)
        dx, dy = 0.5 * length * np.cos(ang), 0.5 * length * np.sin(ang)
        streaks.append((cx - dx, cy - dy, cx + dx, cy + dy, 2e5))
    tf = pt.star_field((n, n), n_stars, (2e3, 5e5), SIGMA, NOISE, rng, min_sep=15.0, streaks=streaks,
                       sky_map_e=sky)
    return tf


def lcsim_pipeline(data, stages=None):
    """Background, detection, photometry of every detection; ``stages`` (dict) collects wall times."""
    t0 = time.perf_counter()
    bkg = estimate_background(data, box=64)
    t1 = time.perf_counter()
    src = detect_sources(data, bkg, SIGMA_EFF, saturation=65535)
    t2 = time.perf_counter()
    pts = ~src.is_streak
    exclude = src.labels > 0
    l2 = 0.5 * src.length
    x1 = np.where(pts, np.nan, src.x - l2 * np.cos(src.theta))
    y1 = np.where(pts, np.nan, src.y - l2 * np.sin(src.theta))
    x2 = np.where(pts, np.nan, src.x + l2 * np.cos(src.theta))
    y2 = np.where(pts, np.nan, src.y + l2 * np.sin(src.theta))
    iy = np.clip(np.rint(src.y).astype(int), 0, data.shape[0] - 1)
    ix = np.clip(np.rint(src.x).astype(int), 0, data.shape[1] - 1)
    ph = aperture_photometry(data, src.x, src.y, R_AP, R_IN, R_OUT, NOISE.gain, x1=x1, y1=y1, x2=x2, y2=y2,
                             saturation=65535, sigma_pix=bkg.rms[iy, ix], exclude=exclude, sigma_psf=SIGMA_EFF,
                             labels=src.labels, own_label=src.label)
    if stages is not None:
        for k, v in (("background", t1 - t0), ("detection", t2 - t1), ("photometry", time.perf_counter() - t2)):
            stages.setdefault(k, []).append(v)
    return src.x, src.y, ph.flux, src.is_streak


def photutils_pipeline(data):
    from astropy.convolution import Gaussian2DKernel, convolve
    from astropy.stats import SigmaClip
    from photutils.aperture import (ApertureStats, CircularAnnulus, CircularAperture,
                                    aperture_photometry as pu_phot)
    from photutils.background import Background2D, MedianBackground
    from photutils.segmentation import SourceCatalog, detect_sources as pu_detect
    b2 = Background2D(data, (64, 64), filter_size=(3, 3), sigma_clip=SigmaClip(sigma=3.0),
                      bkg_estimator=MedianBackground())
    sub = data - b2.background
    kern = Gaussian2DKernel(SIGMA_EFF, x_size=7, y_size=7)
    kern.normalize()
    conv = convolve(sub, kern)
    knorm = np.sqrt(np.sum(kern.array ** 2))
    seg = pu_detect(conv, 5.0 * b2.background_rms * knorm, npixels=5)
    cat = SourceCatalog(sub, seg, convolved_data=conv)
    pos = np.column_stack([cat.xcentroid, cat.ycentroid])
    ann = ApertureStats(data, CircularAnnulus(pos, R_IN, R_OUT), mask=seg.data > 0)
    t = pu_phot(data, CircularAperture(pos, r=R_AP), method="exact")
    flux = np.asarray(t["aperture_sum"]) - np.asarray(ann.median) * np.pi * R_AP ** 2
    return pos[:, 0], pos[:, 1], flux


def _errors(x, y, flux, tf):
    from scipy.spatial import cKDTree
    sx, sy, sf = tf.stars.T
    dist, j = cKDTree(np.column_stack([x, y])).query(np.column_stack([sx, sy]), distance_upper_bound=1.0)
    ok = np.isfinite(dist)
    frac = float(enclosed_fraction_circle(R_AP, SIGMA_EFF))
    rel = flux[j[ok]] / (sf[ok] / NOISE.gain * frac) - 1
    cen = np.hypot(x[j[ok]] - sx[ok], y[j[ok]] - sy[ok])
    return ok, rel, cen


def bench_stamps(rng, n=1000):
    size = 2 * int(np.ceil(R_OUT)) + 5
    c = (size - 1) / 2
    x = c + rng.uniform(-0.5, 0.5, n)
    y = c + rng.uniform(-0.5, 0.5, n)
    flux = 2e4
    mosaic = pt.point_stamps(x, y, flux, SIGMA, size, NOISE, rng).reshape(n * size, size)
    off = size * np.arange(n)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        bkg = np.median(mosaic)
        xc, yc, _ = windowed_centroid(mosaic - bkg, np.full(n, c), c + off, SIGMA_EFF)
        ph = aperture_photometry(mosaic, xc, yc, R_AP, R_IN, R_OUT, NOISE.gain)
        times.append(time.perf_counter() - t0)
    frac = float(enclosed_fraction_circle(R_AP, SIGMA_EFF))
    rel = ph.flux / (flux * frac) - 1
    cen = np.hypot(xc - x, yc - (y + off))
    return min(times), size, rel, cen, ph


def make_crowded(rng, n=4096, n_single=2300, n_pairs=100):
    """~2,500 stars: random positions (some merge by chance) plus close pairs 4-8 px apart, flux ratio 1-5."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    sky = (NOISE.sky_e + 40 * np.sin(xx / 900.0) + 30 * yy / n).astype(np.float64)
    p = rng.uniform(20, n - 20, (n_single + n_pairs, 2))
    sep_px = rng.uniform(4.0, 8.0, n_pairs)
    ang = rng.uniform(0, 2 * np.pi, n_pairs)
    comp = p[:n_pairs] + np.column_stack([sep_px * np.cos(ang), sep_px * np.sin(ang)])
    pos = np.vstack([p, comp])
    flux = np.exp(rng.uniform(np.log(2e3), np.log(5e5), len(pos)))
    flux[-n_pairs:] = flux[:n_pairs] / rng.uniform(1.0, 5.0, n_pairs)
    model = np.zeros((n, n))
    pt.add_points(model, pos[:, 0], pos[:, 1], flux, SIGMA)
    data = pt.expose(model, NOISE, rng, sky)
    return pt.TruthFrame(data, np.column_stack([pos, flux]), [], SIGMA, NOISE)


def lcsim_deblend(data, stages=None):
    """Background, detection with deblending, global-background apertures of every detection."""
    t0 = time.perf_counter()
    bkg = estimate_background(data, box=64)
    t1 = time.perf_counter()
    src = detect_sources(data, bkg, SIGMA_EFF, saturation=65535, gain=NOISE.gain)
    t2 = time.perf_counter()
    iy = np.clip(np.rint(src.y).astype(int), 0, data.shape[0] - 1)
    ix = np.clip(np.rint(src.x).astype(int), 0, data.shape[1] - 1)
    ph = aperture_photometry(data, src.x, src.y, R_AP, R_IN, R_OUT, NOISE.gain, background=bkg.level,
                             sigma_pix=bkg.rms[iy, ix])
    if stages is not None:
        for k, v in (("background", t1 - t0), ("detection", t2 - t1), ("photometry", time.perf_counter() - t2)):
            stages.setdefault(k, []).append(v)
    return src.x, src.y, ph.flux


def sep_pipeline(data, stages=None):
    """SEP (Source Extractor as a library): Background, extract (matched filter, 32-level deblending, 0.005),
    sum_circle (exact) on the background-subtracted frame."""
    import sep
    t0 = time.perf_counter()
    d = np.ascontiguousarray(data, dtype=np.float32)
    bkg = sep.Background(d, bw=64, bh=64, fw=3, fh=3)
    back, rms = bkg.back(), bkg.rms()
    sub = d - back
    t1 = time.perf_counter()
    half = int(np.ceil(3 * SIGMA_EFF))
    g = np.exp(-0.5 * (np.arange(-half, half + 1) / SIGMA_EFF) ** 2)
    kern = np.outer(g, g).astype(np.float32)
    sep.set_extract_pixstack(5_000_000)
    obj = sep.extract(sub, 5.0, err=rms, minarea=5, filter_kernel=kern, deblend_nthresh=32, deblend_cont=0.005)
    t2 = time.perf_counter()
    flux, _, _ = sep.sum_circle(sub, obj["x"], obj["y"], R_AP, err=rms, gain=NOISE.gain, subpix=0)
    if stages is not None:
        for k, v in (("background", t1 - t0), ("detection", t2 - t1), ("photometry", time.perf_counter() - t2)):
            stages.setdefault(k, []).append(v)
    return obj["x"], obj["y"], flux


def compare_sep(rng, repeats=3):
    """The project against SEP on one crowded frame, timed alternately in one process (best of ``repeats``)."""
    tf = make_crowded(rng)
    data = tf.data.astype(np.float32)
    res = {}
    for name, fn in (("lcsim", lcsim_deblend), ("sep", sep_pipeline)):
        res[name] = {"t": [], "stages": {}}
    for _ in range(repeats):
        for name, fn in (("lcsim", lcsim_deblend), ("sep", sep_pipeline)):
            t0 = time.perf_counter()
            out = fn(data, res[name]["stages"])
            res[name]["t"].append(time.perf_counter() - t0)
            res[name]["out"] = out
    from scipy.spatial import cKDTree
    sx, sy, sf = tf.stars.T
    frac = float(enclosed_fraction_circle(R_AP, SIGMA_EFF))
    tree_t = cKDTree(tf.stars[:, :2])
    # isolated stars (no other star within 3 apertures): the flux comparison is about the photometry
    dn, _ = tree_t.query(tf.stars[:, :2], k=2)
    isolated = dn[:, 1] > 3 * R_AP
    found = {}
    for name in res:
        x, y, f = res[name]["out"]
        d, j = cKDTree(np.column_stack([x, y])).query(tf.stars[:, :2], distance_upper_bound=1.0)
        ok = np.isfinite(d)
        res[name]["completeness"] = float(ok.mean())
        pairs = np.arange(len(sf)) >= len(sf) - 100
        res[name]["pair_completeness"] = float(ok[pairs].mean())
        rel = np.full(len(sf), np.nan)
        rel[ok] = f[j[ok]] / (sf[ok] / NOISE.gain * frac) - 1
        found[name] = rel
    both = np.isfinite(found["lcsim"]) & np.isfinite(found["sep"]) & isolated
    bright = both & (sf > 2e4) & (sf < 3e5)
    for name in res:
        r = found[name]
        res[name]["bias"] = float(np.median(r[both]))
        res[name]["scatter"] = float(1.4826 * np.median(np.abs(r[bright] - np.median(r[bright]))))
        res[name]["rms_bright"] = float(np.sqrt(np.mean(r[bright] ** 2)))
        res[name]["n"] = len(res[name]["out"][0])
    return tf, res, int(both.sum()), int(bright.sum())


def main() -> None:
    rng = np.random.default_rng(2026)
    tf = make_frame(rng)
    data = tf.data
    t_ours, c_ours, stages = [], [], {}
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        x, y, f, streak = lcsim_pipeline(data, stages)
        t_ours.append(time.perf_counter() - t0)
        c_ours.append(time.process_time() - c0)
    t0, c0 = time.perf_counter(), time.process_time()
    px, py, pf = photutils_pipeline(data)
    t_pu, c_pu = time.perf_counter() - t0, time.process_time() - c0
    ok_o, rel_o, cen_o = _errors(x, y, f, tf)
    ok_p, rel_p, cen_p = _errors(px, py, pf, tf)
    both = ok_o & ok_p
    ok_idx_o = np.cumsum(ok_o) - 1
    ok_idx_p = np.cumsum(ok_p) - 1
    ro, rp = rel_o[ok_idx_o[both]], rel_p[ok_idx_p[both]]
    co, cp = cen_o[ok_idx_o[both]], cen_p[ok_idx_p[both]]
    bright = (tf.stars[both, 2] > 2e4) & (tf.stars[both, 2] < 3e5)      # bright, not saturated (peak < 65535)
    st_time, st_size, st_rel, st_cen, st_ph = bench_stamps(rng)
    best = min(t_ours)
    tf2, sr, n_both, n_bright = compare_sep(np.random.default_rng(7))
    lo, se = sr["lcsim"], sr["sep"]
    sep_lines = [
        "## Against SEP on a crowded frame (issue 12 targets)",
        "",
        f"4096 x 4096, {len(tf2.stars)} stars (100 close pairs 4-8 px apart, flux ratio 1-5), both with "
        "deblending (32 levels, min. contrast 0.005), 64 px meshes, 3x3 mesh filter, 5 sigma matched filter, "
        f"exact circular apertures r = {R_AP:.2f} px on the global background map. Library calls only (no file "
        "reads), the two alternated in one process, best of 3. SEP is single-threaded; lcsim may use both cores "
        "(numpy/BLAS).",
        "",
        "| pipeline | wall (s) | background | detection | photometry | detections | completeness | pairs found "
        "| flux bias (isolated) | robust scatter (2e4-3e5 e-) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in (("lcsim", lo), ("SEP", se)):
        st = r["stages"]
        sep_lines.append(f"| {name} | {min(r['t']):.3f} | {min(st['background']):.3f} | {min(st['detection']):.3f} | "
                         f"{min(st['photometry']):.3f} | {r['n']} | {r['completeness']:.4f} | "
                         f"{r['pair_completeness']:.3f} | {r['bias']:+.5f} | {r['scatter']:.5f} |")
    sep_lines += [
        "",
        f"Time lcsim / SEP: **{min(lo['t']) / min(se['t']):.2f}** (target <= 1); completeness "
        f"{lo['completeness']:.4f} vs {se['completeness']:.4f} (target >=); flux bias difference "
        f"{(lo['bias'] - se['bias']) * 100:+.3f} % (target within 0.05 %); scatter ratio "
        f"{lo['scatter'] / se['scatter']:.3f} (target <= 1.05). Flux statistics over {n_both} isolated stars "
        f"found by both ({n_bright} bright).",
        "",
    ]
    lines = [
        "# Photometry benchmark",
        "",
        f"Frame 4096 x 4096, {len(tf.stars)} stars + 10 streaks; cores available: {os.cpu_count()}; "
        "both pipelines timed in the same run (machine shared with other jobs: compare the ratio).",
        "",
        "| pipeline | wall time (s) | CPU time (s) | detections | stars found | flux error RMS (all) | flux error RMS (2e4-3e5 e-) "
        "| median flux error | centroid RMS (px, 2e4-3e5 e-) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        f"| lcsim (best of 5) | {best:.3f} | {min(c_ours):.3f} | {x.size} | {ok_o.sum()} | {np.sqrt(np.mean(ro ** 2)):.4f} | "
        f"{np.sqrt(np.mean(ro[bright] ** 2)):.4f} | {np.median(ro):+.4f} | {np.sqrt(np.mean(co[bright] ** 2)):.4f} |",
        f"| photutils | {t_pu:.3f} | {c_pu:.3f} | {px.size} | {ok_p.sum()} | {np.sqrt(np.mean(rp ** 2)):.4f} | "
        f"{np.sqrt(np.mean(rp[bright] ** 2)):.4f} | {np.median(rp):+.4f} | {np.sqrt(np.mean(cp[bright] ** 2)):.4f} |",
        "",
        f"Speed-up lcsim / photutils: **{t_pu / best:.1f}x** wall, {c_pu / min(c_ours):.1f}x CPU (target >= 5x); "
        f"lcsim frame time {best:.3f} s wall (target <= 1.5 s on 2 cores; median of 5 runs "
        f"{np.median(t_ours):.3f} s). Stages (best of 5): " +
        ", ".join(f"{k} {min(v):.3f} s" for k, v in stages.items()) + ".",
        f"Load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.",
        "",
        f"1,000 object stamps ({st_size} x {st_size} px; windowed centroid + exact aperture + annulus + errors): "
        f"**{st_time:.3f} s** (target <= 0.5 s); flux error RMS {np.sqrt(np.mean(st_rel ** 2)):.4f} vs "
        f"reported {np.median(st_ph.flux_err / st_ph.flux):.4f}; centroid RMS {np.sqrt(np.mean(st_cen ** 2)):.4f} px.",
        "",
    ] + sep_lines
    text = "\n".join(lines)
    print(text)
    out = HERE / "results" / "photometry.md"
    with atomic_path(out) as tmp:
        tmp.write_text(text)


if __name__ == "__main__":
    main()
