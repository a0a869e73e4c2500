"""``lcsim invert`` and the library front door."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from app.cli import main
from lcsim_core.errors import InputError
from lcsim_core.inversion import invert_light_curves

from tests.inversion_helpers import W0, tumble_table


def _table(n=500, step=20.0, body=True):
    tab = tumble_table("cube", n, step, body=body)
    tab["flags"][:5] = 8                         # not observable
    return tab


def test_cli_writes_obj_and_report(tmp_path, capsys):
    lc = tmp_path / "lc.ecsv"
    _table().write(lc)
    out, rep = tmp_path / "shape.obj", tmp_path / "report.json"
    rc = main(["invert", str(lc), "--out", str(out), "--truth", "cube", "--candidates", "500",
               "--report", str(rep), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "IoU" in text and "rank(GᵀG)" in text and "time:" in text
    mesh = trimesh.load_mesh(out)
    assert mesh.is_watertight and abs(mesh.volume - 8.0) / 8.0 < 0.05       # 2 m cube
    r = json.loads(rep.read_text())
    assert r["iou"] > 0.97 and r["dropped"] == {"not_observable": 5}
    assert r["observability"]["n_never_lit_and_seen"] == 0
    for k in ("egi_nnls", "supports", "total"):
        assert k in r["timings_s"]


def test_cli_attitude_spec_gives_the_same_body_vectors(tmp_path):
    lc = tmp_path / "lc_gcrs.ecsv"
    _table(body=False).write(lc)
    w = ",".join(f"{np.degrees(x):.10g}" for x in W0)
    res = invert_light_curves([lc], attitude=f"tumble:{w}:1,2,3", truth="cube", n_candidates=500,
                              out=tmp_path / "s.obj")
    assert res.iou > 0.97
    assert (tmp_path / "s.obj").is_file()


def test_cli_errors_are_one_line(tmp_path, capsys):
    lc = tmp_path / "lc.ecsv"
    t = _table(body=False)
    t.write(lc)
    assert main(["invert", str(lc), "--out", str(tmp_path / "x.obj")]) == 2
    err = capsys.readouterr().err
    assert "sun_body" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.obj").exists()
    assert main(["invert", str(tmp_path / "missing.ecsv"), "--out", str(tmp_path / "x.obj")]) == 2
    assert "no such light-curve file" in capsys.readouterr().err
    zero = _table()
    zero["irradiance"] = 0.0
    zero.write(tmp_path / "zero.ecsv")
    assert main(["invert", str(tmp_path / "zero.ecsv"), "--out", str(tmp_path / "x.obj"), "--no-progress"]) == 2
    assert "no signal" in capsys.readouterr().err
    assert not (tmp_path / "x.obj").exists()


def test_two_nights_concatenate(tmp_path):
    a, b = _table(250), _table(250)
    with pytest.raises(InputError):
        invert_light_curves([])
    res = invert_light_curves([a, b], n_candidates=400)
    assert res.n_obs == 490 and res.dropped == {"not_observable": 10}
