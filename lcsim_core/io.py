"""Atomic file output: a result file is either complete or absent, never partial.

Every writer in the project goes through :func:`atomic_path`: it yields a
temporary path in the same directory, and only when the block finishes without
an exception is the temporary renamed over the target (``os.replace`` is atomic
on POSIX and Windows for a same-directory rename).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    ``suffix`` defaults to the target's own suffix so that writers that infer
    the format from the extension (astropy tables, matplotlib) keep working.
    On an exception the temporary is removed and the target is untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix if suffix is not None else target.suffix,
                               dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())   # mkstemp makes 0600; results get the usual file mode
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_table(table, path: str | os.PathLike, **kwargs) -> Path:
    """Write an astropy Table atomically; the format follows the extension (.ecsv, .csv, .fits)."""
    target = Path(path)
    fmt = kwargs.pop("format", None)
    if fmt is None:
        fmt = {".ecsv": "ascii.ecsv", ".csv": "ascii.csv", ".fits": "fits"}.get(target.suffix.lower(), None)
    with atomic_path(target) as tmp:
        table.write(tmp, format=fmt, overwrite=True, **kwargs)
    return target


def save_figure(fig, path: str | os.PathLike, **kwargs) -> Path:
    """Save a matplotlib figure atomically."""
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, **kwargs)
    return target
