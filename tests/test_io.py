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
