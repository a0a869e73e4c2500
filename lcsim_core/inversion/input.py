"""Inversion input: body-frame Sun/observer unit vectors and the normalized irradiance Î.

Î from a measured irradiance (thesis 2.109 with the f_Sun of 2.102):
the convex model predicts I = I_s f_Sun Î / r² (I_s at the object's Sun distance), so
Î = r² I / (I_s f_Sun) (2.109 as printed omits f_Sun, i.e. assumes a fully lit object).
Dropped: points flagged not observable, points with f_Sun = 0, non-finite values, and by
default points under the SNR limit (thesis 2.102, 2.6.3: such points are not measured);
``keep_low_snr=True`` keeps them with weights 1/σ_Î instead.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lcsim_core.errors import InputError
from lcsim_core.units import normalized_from_irradiance

__all__ = ["InversionData", "prepare", "from_lightcurve", "from_table"]


@dataclass
class InversionData:
    """What the inversion fits: (n, 3) ``sun_body`` and ``obs_body`` unit vectors, (n,) ``ihat`` m²;
    ``weights`` (n,) row weights or None; ``sigma`` (n,) 1-σ of Î or None; ``n_input`` points
    before dropping and ``dropped`` reason -> count."""

    sun_body: np.ndarray
    obs_body: np.ndarray
    ihat: np.ndarray
    weights: np.ndarray | None = None
    sigma: np.ndarray | None = None
    n_input: int = 0
    dropped: dict = field(default_factory=dict)
    source: str = ""
    kept: np.ndarray | None = None          # indices into the input rows

    def __len__(self) -> int:
        return len(self.ihat)

    def subset(self, idx) -> "InversionData":
        idx = np.asarray(idx)
        w = None if self.weights is None else self.weights[idx]
        s = None if self.sigma is None else self.sigma[idx]
        kept = None if self.kept is None else self.kept[idx]
        return InversionData(self.sun_body[idx], self.obs_body[idx], self.ihat[idx], w, s, self.n_input,
                             dict(self.dropped), self.source, kept)

    @staticmethod
    def concatenate(parts) -> "InversionData":
        parts = list(parts)
        w = None if any(p.weights is None for p in parts) else np.concatenate([p.weights for p in parts])
        s = None if any(p.sigma is None for p in parts) else np.concatenate([p.sigma for p in parts])
        dropped: dict = {}
        for p in parts:
            for k, v in p.dropped.items():
                dropped[k] = dropped.get(k, 0) + v
        return InversionData(np.vstack([p.sun_body for p in parts]), np.vstack([p.obs_body for p in parts]),
                             np.concatenate([p.ihat for p in parts]), w, s, sum(p.n_input for p in parts),
                             dropped, "+".join(p.source for p in parts if p.source))


def _vectors(x, n, name, source):
    if x is None:
        raise InputError("missing body-frame unit vectors (give them, or an attitude to compute them)",
                         source=source, field=name)
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n, 3):
        raise InputError(f"shape {a.shape}, expected ({n}, 3)", source=source, field=name)
    return a


def prepare(sun_body, obs_body, *, ihat=None, irradiance=None, range_m=None, f_sun=None, sun_distance_au=1.0,
            observable=None, snr=None, snr_limit: float | None = None, keep_low_snr: bool = False,
            ihat_err=None, irradiance_err=None, source: str = "") -> InversionData:
    """Build :class:`InversionData` from arrays; either ``ihat`` (m²) or ``irradiance`` (W/m²) with
    ``range_m`` (observer-object, m) and optionally ``f_sun`` (sunlit fraction, 1 default)."""
    if ihat is None and irradiance is None:
        raise InputError("need the normalized irradiance or the irradiance", source=source, field="irradiance")
    y = np.asarray(ihat if ihat is not None else irradiance, dtype=np.float64).reshape(-1)
    n = len(y)
    if n == 0:
        raise InputError("the light curve is empty", source=source, field="irradiance")
    L = _vectors(sun_body, n, "sun_body", source)
    O = _vectors(obs_body, n, "obs_body", source)
    dropped: dict = {}
    keep = np.ones(n, dtype=bool)

    def drop(mask, reason):
        mask = np.asarray(mask, dtype=bool) & keep
        c = int(mask.sum())
        if c:
            dropped[reason] = dropped.get(reason, 0) + c
            keep[mask] = False

    if observable is not None:
        drop(~np.asarray(observable, dtype=bool), "not_observable")
    fs = np.ones(n) if f_sun is None else np.asarray(f_sun, dtype=np.float64).reshape(-1)
    if fs.shape != (n,):
        raise InputError(f"shape {fs.shape}, expected ({n},)", source=source, field="f_sun")
    drop(~np.isfinite(fs) | (fs <= 0), "unlit")
    drop(~np.isfinite(y), "nan_value")
    drop(~np.all(np.isfinite(L), axis=1) | ~np.all(np.isfinite(O), axis=1), "nan_geometry")
    err = ihat_err if ihat is not None else irradiance_err
    sig = None if err is None else np.asarray(err, dtype=np.float64).reshape(-1)
    weights = None
    if snr is not None and snr_limit is not None:
        low = ~(np.asarray(snr, dtype=np.float64) >= snr_limit)
        if not keep_low_snr:
            drop(low, "below_snr_limit")
    if ihat is None:
        r = np.asarray(range_m if range_m is not None else np.nan, dtype=np.float64) * np.ones(n)
        drop(~np.isfinite(r) | (r <= 0), "no_range")
        y2 = np.full(n, np.nan)
        s2 = None if sig is None else np.full(n, np.nan)
        k = keep
        sd = np.broadcast_to(np.asarray(sun_distance_au, dtype=np.float64), (n,))
        if k.any():
            yk = np.maximum(y[k], 0.0)          # negative measured irradiance: noise around 0
            y2[k] = normalized_from_irradiance(yk, r[k], sd[k]) / fs[k]
            if sig is not None:
                s2[k] = normalized_from_irradiance(np.abs(sig[k]), r[k], sd[k]) / fs[k]
        y, sig = y2, s2
    else:
        y = np.where(keep, y / np.where(keep, fs, 1.0), np.nan)
        if sig is not None:
            sig = np.where(keep, sig / np.where(keep, fs, 1.0), np.nan)
    if not keep.any():
        raise InputError(f"no usable points ({', '.join(f'{k}: {v}' for k, v in dropped.items())})",
                         source=source, field="irradiance")
    L, O = L[keep], O[keep]
    for name, a in (("sun_body", L), ("obs_body", O)):
        norm = np.linalg.norm(a, axis=1)
        if np.any(np.abs(norm - 1.0) > 1e-3):
            raise InputError("vectors must be unit vectors", source=source, field=name)
    y = y[keep]
    if sig is not None:
        sig = sig[keep]
        if keep_low_snr:
            good = np.isfinite(sig) & (sig > 0)
            if not good.all():
                raise InputError("keep_low_snr needs a finite, positive error for every point",
                                 source=source, field="irradiance_err")
            weights = 1.0 / sig
            weights = weights / np.median(weights)
    elif keep_low_snr and snr is not None:
        s = np.asarray(snr, dtype=np.float64)[keep]
        weights = np.clip(s, 1e-3, None) / np.maximum(y, 1e-300)     # 1/σ with σ = Î/SNR
        weights = weights / np.median(weights)
    return InversionData(L / np.linalg.norm(L, axis=1)[:, None], O / np.linalg.norm(O, axis=1)[:, None], y,
                         weights, sig, n, dropped, source, np.flatnonzero(keep))


def from_table(table, *, attitude=None, snr_limit: float | None = None, keep_low_snr: bool = False,
               source: str = "") -> InversionData:
    """From a light-curve table (the project schema's column names).

    Uses ``irradiance`` with ``range`` and ``f_sun`` (a night file's ``Ihat`` is the noise-free truth and
    is used only when there is no irradiance column); ``sun_body`` /
    ``obs_body``, or ``sun_gcrs`` / ``obs_gcrs`` rotated by ``quaternion`` (GCRS->body, scalar
    last) or by ``attitude`` (a callable t_s -> q (n, 4), or q (n, 4)); ``flags`` bit 8 (not
    observable) drops points; ``snr`` against ``snr_limit`` (default: table meta
    ``snr_limit`` if any, else no SNR cut).
    """
    cols = set(table.colnames)
    meta = getattr(table, "meta", {}) or {}

    def col(name):
        c = table[name]
        v = getattr(c, "value", c)
        v = np.asarray(v, dtype=np.float64)
        if hasattr(c, "mask") and np.ma.isMaskedArray(c):
            v = np.where(np.ma.getmaskarray(c), np.nan, v)
        return v

    n = len(table)
    L = O = None
    if "sun_body" in cols and "obs_body" in cols:
        L, O = col("sun_body"), col("obs_body")
    elif "sun_gcrs" in cols and "obs_gcrs" in cols:
        from lcsim_core.attitude import quat_rotate
        if "quaternion" in cols and attitude is None:
            q = col("quaternion")
        elif attitude is not None:
            if callable(attitude):
                t = table["time"]
                t_s = (t - t[0]).sec if hasattr(t, "jd") else np.asarray(t, float) - float(np.asarray(t, float)[0])
                q = np.asarray(attitude(np.asarray(t_s)), dtype=np.float64)
            else:
                q = np.asarray(attitude, dtype=np.float64)
            if q.shape != (n, 4):
                raise InputError(f"attitude gives shape {q.shape}, expected ({n}, 4)", source=source,
                                 field="attitude")
        else:
            raise InputError("the light curve has no body-frame vectors (sun_body/obs_body) and no attitude "
                             "(quaternion column or an attitude spec)", source=source, field="sun_body")
        L, O = quat_rotate(q, col("sun_gcrs")), quat_rotate(q, col("obs_gcrs"))
    else:
        raise InputError("missing columns sun_body/obs_body (or sun_gcrs/obs_gcrs with an attitude)",
                         source=source, field="sun_body")
    observable = None
    if "flags" in cols:
        try:                                   # the project's flag registry: bits meaning "no value"
            from lcsim_core.lightcurve import NO_MEASUREMENT
            bad = int(NO_MEASUREMENT)
        except ImportError:                    # pragma: no cover - before the schema module
            bad = 8
        observable = (np.asarray(table["flags"]).astype(np.int64) & bad) == 0
    f_sun = col("f_sun") if "f_sun" in cols else None
    snr = col("snr") if "snr" in cols else None
    if snr_limit is None and "snr_limit" in meta:
        snr_limit = float(meta["snr_limit"])
    if "irradiance" in cols:
        # the measured (or noisy simulated) irradiance; a night file's Ihat column is the noise-free
        # rendered truth and must not be fitted in its place
        if "range" not in cols:
            raise InputError("missing column range (observer-object distance) for Î = r² I / (I_s f_Sun)",
                             source=source, field="range")
        return prepare(L, O, irradiance=col("irradiance"), range_m=col("range"), f_sun=f_sun,
                       observable=observable, snr=snr, snr_limit=snr_limit, keep_low_snr=keep_low_snr,
                       irradiance_err=col("irradiance_err") if "irradiance_err" in cols else None,
                       source=source)
    if "Ihat" in cols:
        return prepare(L, O, ihat=col("Ihat"), f_sun=None, observable=observable, snr=snr,
                       snr_limit=snr_limit, keep_low_snr=keep_low_snr,
                       ihat_err=col("Ihat_err") if "Ihat_err" in cols else None, source=source)
    raise InputError("missing column irradiance (or Ihat)", source=source, field="irradiance")


def from_lightcurve(lc, *, attitude=None, snr_limit: float | None = None, keep_low_snr: bool = False) -> InversionData:
    """From a :class:`lcsim_core.lightcurve.LightCurve` (or anything with its properties)."""
    table = getattr(lc, "table", None)
    src = str(getattr(lc, "meta", {}).get("source", "")) if hasattr(lc, "meta") else ""
    if table is not None and attitude is None:
        return from_table(table, snr_limit=snr_limit, keep_low_snr=keep_low_snr, source=src)
    L, O = getattr(lc, "sun_body", None), getattr(lc, "obs_body", None)
    if (L is None or O is None) and table is not None:
        return from_table(table, attitude=attitude, snr_limit=snr_limit, keep_low_snr=keep_low_snr, source=src)
    obs = getattr(lc, "observable", None)
    return prepare(L, O, irradiance=lc.irradiance, range_m=lc.range_m, f_sun=getattr(lc, "f_sun", None),
                   observable=obs, snr=getattr(lc, "snr", None), snr_limit=snr_limit,
                   keep_low_snr=keep_low_snr, irradiance_err=getattr(lc, "irradiance_err", None), source=src)
