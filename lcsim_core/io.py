"""Atomic file output: a result file is either complete or absent, never partial.

Every writer in the project goes through :func:`atomic_path`: it yields a
temporary path in the same directory, and only when the block finishes without
an exception is the temporary renamed over the target (``os.replace`` is atomic
on POSIX and Windows for a same-directory rename).
"""
from __future__ import annotations

import contextlib
import errno as _errno
import os
import re
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import InputError

#: Table formats :func:`write_table` infers from the file extension.
TABLE_FORMATS = {".ecsv": "ascii.ecsv", ".csv": "ascii.csv", ".fits": "fits"}


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    ``suffix`` defaults to the target's own suffix so that writers that infer
    the format from the extension (astropy tables, matplotlib) keep working.
    On an exception the temporary is removed and the target is untouched. An ``OSError``
    (a full or read-only disk) is re-raised naming the target file, not the hidden temporary.
    """
    target = Path(path)
    tmp_path = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.",
                                   suffix=suffix if suffix is not None else target.suffix, dir=target.parent)
        os.close(fd)
        tmp_path = Path(tmp)
        os.chmod(tmp_path, 0o666 & ~_umask())   # mkstemp makes 0600; results get the usual file mode
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException as exc:
        if tmp_path is not None:
            with contextlib.suppress(OSError):
                tmp_path.unlink()
        if isinstance(exc, OSError) and not getattr(exc, "_lcsim_named", False):
            raise _named_os_error(exc, target) from exc
        raise


def _named_os_error(exc: OSError, target: Path) -> OSError:
    """``exc`` as an OSError of the same errno whose message names ``target`` (what the user asked for)."""
    code = exc.errno if exc.errno is not None else _errno.EIO
    new = OSError(code, f"cannot write {target}: {exc.strerror or exc}")
    new._lcsim_named = True
    return new


#: The hidden temporary :func:`atomic_path` makes for ``NAME``: ``.NAME.<8 random chars><suffix>``.
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]{8}(?P<suffix>\.[^.]*)?$")


def stale_temporaries(directory: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """The hidden temporaries :func:`atomic_path` leaves behind when a process is killed (SIGKILL,
    power loss) in ``directory`` (and below). Only call this while holding the directory's
    :func:`output_lock`: another run's live temporaries look the same."""
    d = Path(directory)
    if not d.is_dir():
        return []
    it = d.rglob(".*") if recursive else d.glob(".*")
    out = []
    for p in it:
        m = _TEMP_RE.match(p.name)
        if m and p.is_file() and (m.group("suffix") or "") == Path(m.group("name")).suffix:
            out.append(p)
    return sorted(out)


def remove_stale_temporaries(directory: str | os.PathLike, recursive: bool = True,
                             name: str | None = None) -> list[Path]:
    """Delete :func:`stale_temporaries` (only those of target file ``name`` if given); returns them."""
    removed = []
    for p in stale_temporaries(directory, recursive):
        if name is not None and _TEMP_RE.match(p.name).group("name") != name:
            continue
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
        removed.append(p)
    return removed


@contextlib.contextmanager
def output_lock(directory: str | os.PathLike, what: str = "output directory") -> Iterator[Path]:
    """Hold an exclusive advisory lock on ``directory`` (created if missing) for the block.

    A second run that asks for the same directory gets an :class:`InputError` at once instead of
    mixing its files with the first one's. The lock is ``flock`` on the directory itself (no lock
    file to go stale: the kernel drops it when the process dies, even by SIGKILL). Where ``fcntl``
    does not exist (Windows) the block runs unlocked.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield d
        return
    fd = os.open(d, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"{what} is in use by another lcsim run; wait for it to finish or choose "
                             "another directory", source=str(d)) from None
        try:
            yield d
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- memory estimates
#: Fraction of the machine's physical memory a single request may plan to use.
MEMORY_FRACTION = 0.5


def memory_budget_bytes() -> int:
    """Bytes a request may allocate: ``$LCSIM_MAX_MEMORY_GB`` if set, else half the physical memory."""
    env = os.environ.get("LCSIM_MAX_MEMORY_GB")
    if env:
        try:
            return int(float(env) * 1e9)
        except ValueError:
            raise InputError(f"must be a number of GB, got {env!r}", field="LCSIM_MAX_MEMORY_GB") from None
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        total = 8 * 1024 ** 3
    return int(total * MEMORY_FRACTION)


def format_bytes(n: float) -> str:
    """``n`` bytes as a short human figure (kB, MB, GB, TB; powers of 1000)."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def check_memory(need_bytes: float, what: str, *, field: str | None = None, hint: str = "") -> None:
    """Raise :class:`InputError` (with both figures) when ``need_bytes`` exceeds :func:`memory_budget_bytes`,
    before anything is allocated. ``what`` says what needs it, ``hint`` how to ask for less."""
    budget = memory_budget_bytes()
    if not need_bytes <= budget:
        why = ("$LCSIM_MAX_MEMORY_GB" if os.environ.get("LCSIM_MAX_MEMORY_GB")
               else "half the RAM; $LCSIM_MAX_MEMORY_GB sets it")
        raise InputError(f"{what} needs about {format_bytes(need_bytes)} of memory, more than the "
                         f"{format_bytes(budget)} allowed ({why})"
                         + (f"; {hint}" if hint else ""), field=field)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_table(table, path: str | os.PathLike, **kwargs) -> Path:
    """Write an astropy Table atomically; the format follows the extension (.ecsv, .csv, .fits).
    ECSV goes through :func:`_write_ecsv` (astropy's own ECSV writer with a faster value formatter,
    byte-identical output)."""
    target = Path(path)
    fmt = kwargs.pop("format", None)
    if fmt is None:
        fmt = table_format(target)
    with atomic_path(target) as tmp:
        if fmt == "ascii.ecsv" and not kwargs:
            _write_ecsv(table, tmp)
        else:
            table.write(tmp, format=fmt, overwrite=True, **kwargs)
    return target


_ECSV_CLASS = None
#: how json writes the floats that repr() spells differently (json.encoder's floatstr)
_JSON_SPECIAL = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}


def _fast_ecsv_class():
    """astropy's ECSV writer with :meth:`EcsvData.str_vals` formatting plain (unmasked) numeric and
    boolean columns in one pass over ``ndarray.tolist()`` instead of one ``str(col[i])`` per value,
    and 2-d float columns as ``[a,b,c]`` rows of those strings (``json.dumps`` with astropy's
    separators writes exactly that, spelling NaN and infinities its own way) instead of a ``json.dumps`` (a new
    encoder) per row; deeper float columns with one reused ``json.JSONEncoder``. The strings are the same ones astropy makes (Python's
    shortest round-trip float repr is numpy's float64 ``str``; the JSON is the same encoder's
    output with the same separators), checked byte for byte against astropy's writer in
    tests/test_io.py; other columns (strings, masked, objects) are formatted by astropy itself.
    On a 4,344-row light curve with six vector columns: 0.35 s -> ~0.1 s per file. Hand-written
    because astropy offers no faster ECSV path (its C fast writer covers only plain CSV)."""
    global _ECSV_CLASS
    if _ECSV_CLASS is not None:
        return _ECSV_CLASS
    import json

    import numpy as np
    from astropy.io.ascii import ecsv

    enc = json.JSONEncoder(separators=(",", ":"))

    class _Data(ecsv.EcsvData):
        def str_vals(self):
            cols, rest = self.cols, []
            for col in cols:
                masked = hasattr(col, "mask") and np.any(getattr(col, "mask", False))
                kind = col.info.dtype.kind
                if masked or kind not in "fiub":
                    rest.append(col)
                    continue
                data = np.asarray(col)
                if data.ndim > 1:
                    if kind == "f" and data.dtype.itemsize == 8 and data.ndim == 2:
                        m = data.shape[1]
                        v = [_JSON_SPECIAL.get(x, x) for x in map(repr, data.ravel().tolist())]
                        col.str_vals = ["[" + ",".join(v[i:i + m]) + "]" for i in range(0, len(v), m)]
                    elif kind == "f" and data.dtype.itemsize == 8:
                        col.str_vals = [enc.encode(row) for row in data.tolist()]
                    else:
                        rest.append(col)
                elif kind == "f" and data.dtype.itemsize == 8:
                    col.str_vals = [repr(v) for v in data.tolist()]
                elif kind in "iub":
                    col.str_vals = [str(v) for v in data.tolist()]
                else:                                   # float32 and others: numpy's own str
                    rest.append(col)
            if rest:
                keep, self.cols = self.cols, rest
                try:
                    super().str_vals()
                finally:
                    self.cols = keep
            return [col.str_vals for col in cols]

    class _FastEcsv(ecsv.Ecsv):
        data_class = _Data

    _ECSV_CLASS = _FastEcsv
    return _FastEcsv


def _write_ecsv(table, path) -> None:
    """As ``table.write(path, format="ascii.ecsv")`` (astropy.io.ascii.write's steps for a
    non-C writer) with the formatter of :func:`_fast_ecsv_class`."""
    from astropy.io import ascii as _ascii
    from astropy.table import Table

    table = table.__class__(table, copy=False) if isinstance(table, Table) else Table(table, copy=False)
    writer = _ascii.get_writer(writer_cls=_fast_ecsv_class(), fast_writer=False)
    lines = writer.write(table)
    with open(path, "w", newline="") as fh:
        fh.write(os.linesep.join(lines))
        fh.write(os.linesep)


def table_format(path: str | os.PathLike, field: str | None = None) -> str:
    """The astropy format of a table file from its extension (:data:`TABLE_FORMATS`); InputError otherwise
    (also when ``path`` is an existing directory)."""
    target = Path(path)
    if target.is_dir():
        raise InputError("is a directory; expected a table file name ending in "
                         + ", ".join(TABLE_FORMATS), source=str(target), field=field)
    fmt = TABLE_FORMATS.get(target.suffix.lower())
    if fmt is None:
        raise InputError(f"unknown table format {target.suffix or '(no extension)'!r}; expected a file name "
                         "ending in " + ", ".join(TABLE_FORMATS), source=str(target), field=field)
    return fmt


def save_figure(fig, path: str | os.PathLike, **kwargs) -> Path:
    """Save a matplotlib figure atomically."""
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, **kwargs)
    return target
