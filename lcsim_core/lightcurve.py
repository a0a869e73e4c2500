"""One light-curve schema for simulated, stamp and measured curves: columns, flags, I/O and a plot.

A light curve is an astropy Table with one row per exposure, wrapped in :class:`LightCurve`. The columns
are named and typed once, here (:data:`COLUMNS`): a writer uses these names and units, the reader checks
them, and every consumer (the inversion, the albedo-area methods, the Qt app) reads the same names.

Required: ``time`` (astropy Time, UTC at mid-exposure), ``irradiance`` (W/m^2 at the aperture, outside
the atmosphere) and ``flags`` (:class:`Flag` bits). Everything else is optional, but when a column is
present it must have the listed unit and shape. The geometry columns make a curve usable without
propagating the orbit again:

- ``sun_gcrs``, ``obs_gcrs`` (n, 3): unit vectors from the object to the Sun and to the observer, GCRS
  axes; ``vel_gcrs`` (n, 3): the unit vector of the object's GCRS velocity (so an attitude that depends on
  the orbit, e.g. nadir pointing, can be applied to a measured curve later);
- ``sun_body``, ``obs_body`` (n, 3): the same two directions in the body frame, where the attitude is known
  (simulated curves, or a measured one with a user-given attitude); ``quaternion`` (n, 4): GCRS -> body,
  scalar last;
- ``range`` (m), ``f_sun`` (sunlit fraction, 1 outside the penumbra), ``phase_angle`` (deg), ``airmass``.

Metadata (``LightCurve.meta``): ``lcsim_schema`` (:data:`SCHEMA`), ``kind`` (simulated | stamp | measured),
``station``, ``satnum``, ``name``, ``element_epoch``, ``attitude``, ``attitude_epoch``, ``model``, ``brdf``,
``engine``, ``resolution``, ``seed``, ``exposure_s`` and ``flag_bits`` (bit -> meaning, written from
:class:`Flag`).

Files written by the landed ``lcsim night`` (simulated columns, the old meaning of the same bits) and
``lcsim photometry`` (``t_mid``, ``irradiance_w_m2``, ... and its own bits) before this schema are read and
converted (:func:`from_table`); anything else missing a required column is an InputError naming it.
"""
from __future__ import annotations

import enum
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import astropy.units as u
from astropy.table import Table
from astropy.time import Time

from .errors import InputError

__all__ = ["SCHEMA", "Flag", "Column", "COLUMNS", "REQUIRED", "LightCurve", "from_table", "read_lightcurve",
           "write_lightcurve", "plot_lightcurve", "validate", "NO_MEASUREMENT", "LEGACY_MEASURED_BITS"]

SCHEMA = "lcsim-lightcurve/1"


class Flag(enum.IntFlag):
    """The one flag registry of every light curve (simulated, stamp and measured): one bit per meaning.

    Bits 1-256 keep the values the night simulation wrote before this registry (its files stay readable
    with the same meaning); the photometry bits moved up to distinct bits (old measured files are
    converted on reading). The module's :data:`NO_MEASUREMENT` is the set that means "there is no usable value".
    """

    SATURATED = 1             #: a pixel in the aperture reached the full well / ADC maximum
    LOW_SNR = 2               #: (expected) SNR at or below the station limit; measured anyway
    NONPOSITIVE = 4           #: measured counts <= 0: magnitude undefined (NaN)
    NOT_OBSERVABLE = 8        #: no measurement at this time (NaN values); reason bits follow
    NO_ORBIT = 16             #: SGP4 failed for the object at this time
    NOT_DARK = 32             #: station not dark (Sun above the darkness limit)
    BELOW_LIMIT = 64          #: object below the elevation limit / horizon mask
    ECLIPSED = 128            #: object in the Earth's shadow
    MOON = 256                #: within the Moon exclusion angle
    EDGE = 512                #: aperture or annulus reaches outside the frame or onto masked pixels
    BLEND = 1024              #: another source inside the aperture
    COSMIC = 2048             #: a pixel sharper than the PSF allows (cosmic-ray-like)
    NO_MATCH = 4096           #: no detection consistent with the predicted object position
    LOW_CONFIDENCE = 8192     #: identified, but with confidence below the threshold
    BAD_FRAME = 16384         #: the frame could not be measured (the note says why)
    NO_CALIBRATION = 32768    #: neither catalogue stars nor a SINT: no irradiance / magnitude
    SINT_FALLBACK = 65536     #: irradiance from the instrument SINT, not from the frame's stars
    NO_PREDICTION = 131072    #: the object's position could not be predicted (no WCS / TLE)
    AMBIGUOUS = 262144        #: a second candidate of comparable likelihood was near the prediction
    FLUX_INCONSISTENT = 524288  #: measured flux outside the predicted brightness range
    DEBLENDED = 1048576       #: the source was split from a blend (deblended flux)
    INTERPOLATED = 2097152    #: brightness interpolated between rendered times (fidelity chosen from noise)

    @classmethod
    def meanings(cls) -> dict[int, str]:
        """bit value -> one-line meaning (written into every file's ``flag_bits``)."""
        return {int(f): _MEANINGS[f.name] for f in cls}

    @classmethod
    def describe(cls, value: int) -> str:
        """Comma-separated lower-case names of the bits set in ``value`` ('' for 0)."""
        v = int(value)
        return ",".join(f.name.lower() for f in cls if v & int(f))


_MEANINGS = {
    "SATURATED": "saturated pixel in the aperture",
    "LOW_SNR": "expected SNR at or below the station limit (measured anyway)",
    "NONPOSITIVE": "measured counts <= 0 (magnitude NaN)",
    "NOT_OBSERVABLE": "not observable: no measurement (NaN); the reason bits follow",
    "NO_ORBIT": "SGP4 failed",
    "NOT_DARK": "station not dark",
    "BELOW_LIMIT": "below the elevation limit / horizon mask",
    "ECLIPSED": "in Earth shadow",
    "MOON": "within the Moon exclusion angle",
    "EDGE": "aperture or annulus reaches outside the frame or onto masked pixels",
    "BLEND": "another source inside the aperture",
    "COSMIC": "cosmic-ray-like pixel in the aperture",
    "NO_MATCH": "no detection consistent with the predicted position",
    "LOW_CONFIDENCE": "identification confidence below the threshold",
    "BAD_FRAME": "frame could not be measured (see note)",
    "NO_CALIBRATION": "no calibration: no irradiance or magnitude",
    "SINT_FALLBACK": "calibrated with the instrument SINT, not the frame's stars",
    "NO_PREDICTION": "object position could not be predicted",
    "AMBIGUOUS": "a second candidate of comparable likelihood",
    "FLUX_INCONSISTENT": "flux outside the predicted brightness range",
    "DEBLENDED": "flux from a deblended source",
    "INTERPOLATED": "brightness interpolated between rendered times",
}

#: the bits after which a point carries no usable value
NO_MEASUREMENT = (Flag.NOT_OBSERVABLE | Flag.NO_MATCH | Flag.BAD_FRAME | Flag.NO_CALIBRATION
                  | Flag.NO_PREDICTION)

#: the bits of ``lcsim photometry`` files written before this registry -> today's bits
LEGACY_MEASURED_BITS = {1: Flag.SATURATED, 2: Flag.EDGE, 4: Flag.BLEND, 8: Flag.COSMIC, 16: Flag.NO_MATCH,
                        32: Flag.LOW_CONFIDENCE, 64: Flag.BAD_FRAME, 128: Flag.NO_CALIBRATION,
                        256: Flag.SINT_FALLBACK, 512: Flag.NO_PREDICTION}


@dataclass(frozen=True)
class Column:
    """One column of the schema: unit (None: dimensionless number, "time": astropy Time, "str": text),
    trailing shape per row (() scalar, (3,) vector, (4,) quaternion), meaning."""

    unit: Any
    shape: tuple
    doc: str


_E = u.electron
COLUMNS: dict[str, Column] = {
    "time": Column("time", (), "UTC at mid-exposure"),
    "exposure_s": Column(u.s, (), "exposure time"),
    "counts": Column(_E, (), "measured object counts"),
    "counts_err": Column(_E, (), "1-sigma error of counts"),
    "mean_counts": Column(_E, (), "expected (noiseless) object counts"),
    "irradiance": Column(u.W / u.m ** 2, (), "at the aperture, outside the atmosphere"),
    "irradiance_err": Column(u.W / u.m ** 2, (), "1-sigma error of irradiance"),
    "irradiance_true": Column(u.W / u.m ** 2, (), "noiseless model irradiance (simulated curves)"),
    "magnitude": Column(u.mag, (), "apparent magnitude (IAU 2015 zero point)"),
    "magnitude_err": Column(u.mag, (), "1-sigma error of magnitude"),
    "magnitude_true": Column(u.mag, (), "noiseless model magnitude (simulated curves)"),
    "snr": Column(None, (), "signal-to-noise ratio (expected, for simulated curves)"),
    "flags": Column(None, (), "Flag bits"),
    "Ihat": Column(u.m ** 2, (), "normalized irradiance (thesis 2.109), before f_sun"),
    "f_sun": Column(None, (), "sunlit fraction of the solar disk (penumbra), 0..1"),
    "range": Column(u.m, (), "object-observer distance"),
    "phase_angle": Column(u.deg, (), "Sun-object-observer angle"),
    "airmass": Column(None, (), "airmass along the line of sight"),
    "elevation": Column(u.deg, (), "true topocentric elevation"),
    "azimuth": Column(u.deg, (), "azimuth from North through East"),
    "moon_sep": Column(u.deg, (), "angle between the object and the Moon as seen from the station"),
    "background": Column(_E, (), "sky background per pixel"),
    "window": Column(None, (), "observing window number"),
    "sun_gcrs": Column(None, (3,), "unit vector object -> Sun, GCRS axes"),
    "obs_gcrs": Column(None, (3,), "unit vector object -> observer, GCRS axes"),
    "vel_gcrs": Column(None, (3,), "unit vector of the object's GCRS velocity"),
    "sun_body": Column(None, (3,), "unit vector object -> Sun, body frame"),
    "obs_body": Column(None, (3,), "unit vector object -> observer, body frame"),
    "quaternion": Column(None, (4,), "GCRS -> body attitude quaternion, scalar last"),
    "frame": Column("str", (), "FITS frame the point was measured on"),
    "confidence": Column(None, (), "identification confidence 0..1"),
}
REQUIRED = ("time", "irradiance", "flags")
_UNIT_VECTORS = ("sun_gcrs", "obs_gcrs", "vel_gcrs", "sun_body", "obs_body")


class LightCurve:
    """A validated light curve: ``table`` (astropy Table in the schema) with typed accessors.

    Build one with :func:`from_table` or :func:`read_lightcurve`; the constructor validates.
    """

    def __init__(self, table: Table, *, source: str | None = None):
        validate(table, source=source)
        self.table = table
        self.source = source

    # ---------------------------------------------------------------- accessors (float arrays, SI)
    def __len__(self) -> int:
        return len(self.table)

    @property
    def meta(self) -> dict:
        return self.table.meta

    @property
    def kind(self) -> str:
        return str(self.table.meta.get("kind", "simulated"))

    @property
    def time(self) -> Time:
        return self.table["time"]

    def _values(self, name: str, unit=None) -> np.ndarray | None:
        if name not in self.table.colnames:
            return None
        col = self.table[name]
        cu = getattr(col, "unit", None)
        if unit is not None and cu is not None:
            return (np.asarray(col, dtype=np.float64) * u.Unit(cu)).to_value(unit)
        return np.asarray(col, dtype=np.float64)

    @property
    def irradiance(self) -> np.ndarray:
        """W/m^2 (NaN where there is no measurement)."""
        return self._values("irradiance", u.W / u.m ** 2)

    @property
    def irradiance_err(self) -> np.ndarray | None:
        """1-sigma W/m^2: the column, or derived from counts_err/counts, or None."""
        v = self._values("irradiance_err", u.W / u.m ** 2)
        if v is None and "counts_err" in self.table.colnames and "counts" in self.table.colnames:
            c, ce = self._values("counts"), self._values("counts_err")
            with np.errstate(invalid="ignore", divide="ignore"):
                v = np.abs(self.irradiance * ce / c)
        return v

    @property
    def flags(self) -> np.ndarray:
        return np.asarray(self.table["flags"], dtype=np.int64)

    sun_gcrs = property(lambda self: self._values("sun_gcrs"), doc="(n,3) object -> Sun, GCRS, or None")
    obs_gcrs = property(lambda self: self._values("obs_gcrs"), doc="(n,3) object -> observer, GCRS, or None")
    vel_gcrs = property(lambda self: self._values("vel_gcrs"), doc="(n,3) velocity direction, GCRS, or None")
    sun_body = property(lambda self: self._values("sun_body"), doc="(n,3) object -> Sun, body frame, or None")
    obs_body = property(lambda self: self._values("obs_body"), doc="(n,3) object -> observer, body, or None")
    quaternion = property(lambda self: self._values("quaternion"), doc="(n,4) GCRS -> body, or None")
    range_m = property(lambda self: self._values("range", u.m), doc="object-observer distance (m), or None")
    f_sun = property(lambda self: self._values("f_sun"), doc="sunlit fraction, or None")

    @property
    def observable(self) -> np.ndarray:
        """True where the point carries a usable irradiance (finite, no :data:`NO_MEASUREMENT` bit)."""
        return np.isfinite(self.irradiance) & ((self.flags & int(NO_MEASUREMENT)) == 0)

    def has_body_vectors(self) -> bool:
        return self.sun_body is not None and self.obs_body is not None

    def require(self, *names: str) -> None:
        """Raise InputError naming the first of ``names`` this curve lacks (e.g. 'sun_body')."""
        for n in names:
            if n not in self.table.colnames:
                raise InputError(f"the light curve has no '{n}' column ({COLUMNS[n].doc if n in COLUMNS else n}); "
                                 "it is needed here", source=self.source, field=n)

    def with_attitude(self, quaternion: np.ndarray) -> "LightCurve":
        """A copy with ``quaternion`` (n,4 GCRS -> body, scalar last) and the body-frame vectors from the
        GCRS ones (a user-given attitude for a measured curve)."""
        from .attitude import quat_to_dcm

        self.require("sun_gcrs", "obs_gcrs")
        q = np.asarray(quaternion, dtype=np.float64)
        if q.shape != (len(self), 4) or not np.all(np.isfinite(q)):
            raise InputError(f"attitude quaternions must be a finite ({len(self)}, 4) array, got {q.shape}",
                             field="quaternion")
        C = quat_to_dcm(q / np.linalg.norm(q, axis=1, keepdims=True))
        t = self.table.copy(copy_data=True)
        t["quaternion"] = q
        t["sun_body"] = np.einsum("nij,nj->ni", C, self.sun_gcrs)
        t["obs_body"] = np.einsum("nij,nj->ni", C, self.obs_gcrs)
        return LightCurve(t, source=self.source)

    def write(self, path) -> Path:
        return write_lightcurve(self, path)

    def plot(self, title: str = ""):
        return plot_lightcurve(self, title)


# ------------------------------------------------------------------------------------------ validation
def validate(table: Table, *, source: str | None = None) -> None:
    """Check a table against the schema: required columns present, units and shapes of the known columns.
    Raises InputError naming the column (and ``source``)."""
    for name in REQUIRED:
        if name not in table.colnames:
            raise InputError(f"not an lcsim light curve: required column '{name}' is missing "
                             f"(columns: {', '.join(table.colnames[:12])}{' ...' if len(table.colnames) > 12 else ''})",
                             source=source, field=name)
    n = len(table)
    for name, spec in COLUMNS.items():
        if name not in table.colnames:
            continue
        col = table[name]
        kind = spec.unit if isinstance(spec.unit, str) else None   # Unit == "time" would parse "time" (slow)
        if kind == "time":
            if not isinstance(col, Time):
                raise InputError("column 'time' must be an astropy Time (UTC)", source=source, field=name)
            continue
        if kind == "str":
            continue
        shape = tuple(np.shape(col))[1:]
        if shape != spec.shape:
            raise InputError(f"column '{name}' must have shape (n{''.join(', ' + str(s) for s in spec.shape)}), "
                             f"got (n{''.join(', ' + str(s) for s in shape)})", source=source, field=name)
        unit = getattr(col, "unit", None)
        if spec.unit is not None and unit is not None and not u.Unit(unit).is_equivalent(spec.unit):
            raise InputError(f"column '{name}' must be in {spec.unit}, got {unit}", source=source, field=name)
        if np.asarray(col).dtype.kind not in "biuf":
            raise InputError(f"column '{name}' must be numeric, got {np.asarray(col).dtype}", source=source,
                             field=name)
    flags = np.asarray(table["flags"])
    if n and (flags.dtype.kind not in "biu"):
        if not np.all(np.isfinite(flags)) or np.any(flags != np.round(flags)):
            raise InputError("column 'flags' must hold integers", source=source, field="flags")
    if n and np.any(np.asarray(flags) < 0):
        raise InputError("column 'flags' must be non-negative", source=source, field="flags")


# ------------------------------------------------------------------------------------------ conversion
def _legacy_measured(table: Table) -> Table:
    """A table of the pre-schema ``lcsim photometry`` -> schema columns and bits (the old columns kept)."""
    t = table.copy(copy_data=True)
    times = [s for s in np.asarray(t["t_mid"], dtype=str)]
    ok = np.array([bool(s) and s.lower() not in ("", "nan", "--") for s in times])
    mjd = np.asarray(t["mjd_mid"], dtype=np.float64) if "mjd_mid" in t.colnames else np.full(len(t), np.nan)
    mjd = np.where(np.isfinite(mjd), mjd, 0.0)
    tt = Time(mjd, format="mjd", scale="utc")
    if ok.any() and not np.isfinite(np.asarray(t["mjd_mid"], float)[ok]).all():
        tt = Time([s if k else "2000-01-01T00:00:00" for s, k in zip(times, ok)], scale="utc")
    old = np.asarray(t["flags"], dtype=np.int64)
    new = np.zeros_like(old)
    for bit, flag in LEGACY_MEASURED_BITS.items():
        new[(old & bit) != 0] |= int(flag)
    new[~ok] |= int(Flag.NOT_OBSERVABLE)
    t.remove_column("flags")
    t["time"] = tt
    t["flags"] = new
    t["irradiance"] = np.asarray(t["irradiance_w_m2"], float) * (u.W / u.m ** 2)
    t["irradiance_err"] = np.asarray(t["irradiance_err_w_m2"], float) * (u.W / u.m ** 2)
    if "mag" in t.colnames:
        t["magnitude"] = np.asarray(t["mag"], float) * u.mag
        t["magnitude_err"] = np.asarray(t["mag_err"], float) * u.mag
    if "exposure_s" in t.colnames:
        t["exposure_s"] = np.asarray(t["exposure_s"], float) * u.s
    t.meta["kind"] = "measured"
    t.meta.setdefault("converted_from", "lcsim photometry file written before the light-curve schema")
    return t


def _legacy_stamp(table: Table) -> Table:
    """An :class:`~lcsim_core.observe.StampResult` table (counts_e, sigma_e, ...) -> schema column names."""
    t = table.copy(copy_data=True)
    for old, new in (("counts_e", "counts"), ("sigma_e", "counts_err"), ("mean_counts_e", "mean_counts"),
                     ("background_e_per_pix", "background")):
        if old in t.colnames and new not in t.colnames:
            t.rename_column(old, new)
    t.meta["kind"] = "stamp"
    return t


def from_table(table: Table, *, source: str | None = None, kind: str | None = None) -> LightCurve:
    """A :class:`LightCurve` from a Table in the schema, or from a pre-schema night / photometry / stamp
    table (converted, with ``meta['converted_from']``). InputError names what is missing."""
    if "time" not in table.colnames and {"t_mid", "irradiance_w_m2", "flags"} <= set(table.colnames):
        table = _legacy_measured(table)
    elif "counts_e" in table.colnames and "counts" not in table.colnames:
        table = _legacy_stamp(table)
    if kind is not None:
        table.meta["kind"] = kind
    table.meta.setdefault("kind", "simulated" if "irradiance_true" in table.colnames else "measured")
    return LightCurve(table, source=source)


def read_lightcurve(path: str | os.PathLike) -> LightCurve:
    """Read and validate a light-curve file (ECSV, or any format astropy reads by extension)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("light-curve file not found" if not p.exists() else "not a file", source=str(p))
    try:
        t = Table.read(p, format="ascii.ecsv" if p.suffix.lower() == ".ecsv" else None)
    except Exception as exc:   # astropy raises many types for a file it cannot parse
        raise InputError(f"cannot read as a light-curve table: {type(exc).__name__}: {str(exc).splitlines()[0]}",
                         source=str(p)) from None
    if "time" in t.colnames and not isinstance(t["time"], Time):
        try:
            t["time"] = Time(np.asarray(t["time"], dtype=str), scale="utc")
        except Exception:
            raise InputError("column 'time' is not a time", source=str(p), field="time") from None
    return from_table(t, source=str(p))


def write_lightcurve(lc: LightCurve | Table, path: str | os.PathLike, **meta) -> Path:
    """Write a light curve atomically (ECSV by default; the format follows the extension), with the schema
    name, the flag meanings and ``meta`` added. Validates first: a bad table is never written."""
    from .io import write_table

    table = lc.table if isinstance(lc, LightCurve) else lc
    validate(table, source=str(path))
    out = table.copy(copy_data=False)
    out.meta.update(meta)
    out.meta["lcsim_schema"] = SCHEMA
    out.meta["flag_bits"] = Flag.meanings()
    return write_table(out, path)


# ------------------------------------------------------------------------------------------ plot
def _bars(ax, x, y, err, color, label):
    """Measured points with 1-sigma error bars, drawn as two artists (one line of NaT-separated vertical
    segments, one marker line) instead of ``errorbar``'s collection of one path per point: the same
    picture, but Agg draws it and the legend's "best" placement scores it in one vectorised pass
    (``errorbar`` on a 4,000-point night cost ~0.9 s per plot). The legend entry is an empty
    ``errorbar`` so it looks as before."""
    n = len(x)
    if n:
        xs = np.empty(3 * n, dtype=x.dtype)
        xs[0::3], xs[1::3], xs[2::3] = x, x, np.datetime64("NaT")
        ys = np.empty(3 * n)
        e = np.where(np.isfinite(err), err, 0.0)
        ys[0::3], ys[1::3], ys[2::3] = y - e, y + e, np.nan
        ax.plot(xs, ys, color=color, lw=0.5)
        ax.plot(x, y, ".", ms=3, color=color)
    ax.errorbar(x[:0], y[:0], yerr=err[:0], fmt=".", ms=3, lw=0.5, color=color, label=label)


def plot_lightcurve(lc: LightCurve | Table, title: str = ""):
    """Figure: measured magnitude against time with 1-sigma error bars (flagged measurements in orange),
    the noiseless model magnitude as a line (one per window) when present, unobservable exposures as grey
    ticks at the bottom. The magnitude axis spans the model and the 1st-99th percentile of the measurements
    (a few near-zero-count exposures would otherwise stretch it to hundreds of magnitudes). Returns a
    matplotlib Figure (no pyplot state)."""
    from matplotlib.figure import Figure
    import matplotlib.dates as mdates

    tab = lc.table if isinstance(lc, LightCurve) else lc
    fig = Figure(figsize=(10, 4.5))
    ax = fig.subplots()
    n = len(tab)
    x = tab["time"].utc.datetime64 if n else np.array([], dtype="datetime64[us]")
    mag = np.asarray(tab["magnitude"], float) if "magnitude" in tab.colnames else np.full(n, np.nan)
    err = np.asarray(tab["magnitude_err"], float) if "magnitude_err" in tab.colnames else np.full(n, np.nan)
    flags = np.asarray(tab["flags"], dtype=np.int64)
    shown = np.isfinite(mag)
    clean = shown & (flags == 0)
    flagged = shown & (flags != 0)
    nob = (flags & int(NO_MEASUREMENT)) != 0
    dark = ~nob & ~shown                                    # measured, counts <= 0: no magnitude
    model = np.asarray(tab["magnitude_true"], float) if "magnitude_true" in tab.colnames else np.full(n, np.nan)
    if np.isfinite(model).any():
        win = np.asarray(tab["window"]) if "window" in tab.colnames else np.zeros(n, int)
        for k, w in enumerate(np.unique(win)):              # one line per window: no line across the gaps
            sel = win == w
            ax.plot(x[sel], model[sel], color="0.2", lw=0.8, label="model (noiseless)" if k == 0 else None)
    _bars(ax, x[clean], mag[clean], err[clean], "tab:blue", f"measured ({int(clean.sum())})")
    if flagged.any():
        _bars(ax, x[flagged], mag[flagged], err[flagged], "tab:orange",
              f"measured, flagged low SNR/saturated ({int(flagged.sum())})"
              + (f"; {int(dark.sum())} more with counts <= 0" if dark.any() else ""))
    if nob.any():
        trans = ax.get_xaxis_transform()
        ax.plot(x[nob], np.full(nob.sum(), 0.02), "|", color="0.5", ms=6, transform=trans,
                label=f"not observable ({int(nob.sum())})")
    span = np.concatenate([np.nanpercentile(mag[shown], [1, 99]) if shown.any() else [],
                           model[np.isfinite(model)]])
    if span.size:
        lo, hi = span.min(), span.max()
        pad = 0.1 * max(hi - lo, 0.2)
        ax.set_ylim(hi + pad, lo - pad)
    else:
        ax.invert_yaxis()
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M"))
    if n:
        ax.set_xlabel(f"UTC (mid-exposure) on {tab['time'][0].utc.iso[:10]}")
    ax.set_ylabel("apparent magnitude")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
