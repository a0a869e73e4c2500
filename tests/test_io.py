"""Atomic output: complete or absent, never partial; normal file permissions."""
import os
import stat

import pytest
from astropy.table import Table

from lcsim_core.io import atomic_path, write_table


def test_failed_write_leaves_target_untouched_and_no_temporaries(tmp_path):
    target = tmp_path / "lc.ecsv"
    target.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half a file")
            raise RuntimeError("crash mid-write")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lc.ecsv"]


def test_written_table_round_trips_with_umask_permissions(tmp_path):
    t = Table({"time": [1.0, 2.0], "flux": [3.0, 4.0]})
    out = write_table(t, tmp_path / "sub" / "lc.ecsv")
    assert Table.read(out)["flux"].tolist() == [3.0, 4.0]
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~mask


def test_fast_ecsv_writer_is_byte_identical_to_astropy(tmp_path):
    """write_table's ECSV formatter (lcsim_core.io._fast_ecsv_class) against astropy's own ECSV
    writer, byte for byte, on every column kind it formats itself (float64 of every magnitude with
    NaN, +-inf, -0.0; ints; bools; 2-d and 3-d float vectors with NaN/inf) and on the ones it leaves
    to astropy (strings, masked, float32, Time, units, meta)."""
    import numpy as np
    from astropy import units as u
    from astropy.table import MaskedColumn, Table
    from astropy.time import Time

    from lcsim_core.io import write_table

    rng = np.random.default_rng(3)
    n = 200
    f = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    f[:6] = [np.nan, np.inf, -np.inf, -0.0, 1e16, 1e-5]
    vec = rng.standard_normal((n, 3))
    vec[0] = [np.nan, np.inf, -np.inf]
    t = Table({"time": Time("2026-12-14T00:00:00") + np.arange(n) * 10 * u.s,
               "f": f * u.W / u.m ** 2, "i": rng.integers(-2 ** 62, 2 ** 62, n), "u8": np.arange(n, dtype=np.uint8),
               "b": rng.random(n) > 0.5, "vec": vec, "cube": rng.standard_normal((n, 2, 2)),
               "f32": rng.standard_normal(n).astype(np.float32), "s": [f"x {k}" for k in range(n)],
               "m": MaskedColumn(rng.standard_normal(n), mask=rng.random(n) > 0.7)})
    t.meta.update({"name": "test", "list": [1, 2]})
    ours, theirs = tmp_path / "a.ecsv", tmp_path / "b.ecsv"
    write_table(t, ours)
    t.write(theirs, format="ascii.ecsv")
    assert ours.read_bytes() == theirs.read_bytes()
    back = Table.read(ours, format="ascii.ecsv")
    assert np.array_equal(np.asarray(back["vec"]), vec, equal_nan=True)
