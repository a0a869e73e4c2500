"""The wheel carries everything the code opens (issue 9, item 6), checked offline.

Builds the wheel from a copy of the source tree (``pip wheel --no-deps --no-build-isolation``, no
network), lists its files, checks every data file of the repository (``data/``, station presets,
shaders) and every Python module is inside, installs it into a fresh venv outside the repository
(``--no-deps --no-index``; the dependencies come from this interpreter's site-packages through a
``.pth`` line, whose own ``.pth`` files - the editable install of this checkout - are not run), then
there: runs every data loader under an audit hook recording the files opened (each must lie in the
new venv) and runs ``lcsim night --plan-only``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SKIP_DIRS = {".git", ".venv", "results", "build", "dist", "__pycache__", ".pytest_cache", ".hypothesis"}

# Run inside the fresh venv: load every bundled file through the code's own loaders, record what is opened.
LOADERS = r"""
import sys, json
opened = []
sys.addaudithook(lambda ev, args: opened.append(str(args[0])) if ev == "open" and isinstance(args[0], str) else None)
from lcsim_core import paths, spectra, sky, starmap, render
from lcsim_core.orbit import Catalog
from station_config import load_station
for p in sorted(q for q in paths.TABLE_DIR.glob("*.csv") if q.name != "twilight_patat_v.csv"):  # that one: sky._patat
    spectra.load_table(p.name)
spectra.solar_irradiance(); spectra.zero_mag_star(); spectra.quantum_efficiency("krag")
sky._phase_table(); sky._moon_table(); sky._zodi_table(); sky._patat(); starmap.load()
from lcsim_core.scene import bundled_models, load_scene_model
for name in bundled_models():
    load_scene_model(name)
for p in sorted(paths.TLE_DIR.glob("*.tle")):
    Catalog.from_file(p)
load_station("pogs")
render._source("common.glsl", "depth.vert", "depth.frag", "shade.vert", "shade.frag", "brdf.glsl")
import lcsim_core
print(json.dumps({"package": lcsim_core.__file__, "data": str(paths.DATA_DIR), "opened": opened}))
"""


def _source_files() -> list[Path]:
    out = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        out += [Path(dirpath, f).relative_to(ROOT) for f in filenames if not f.endswith(".pyc")]
    return out


def _expected_in_wheel(files: list[Path]) -> set[str]:
    """Wheel paths of every data file and module of the repository's packages."""
    want = set()
    for rel in files:
        top = rel.parts[0]
        if top == "data":
            want.add(str(Path("lcsim_data", *rel.parts[1:])))
        elif top in ("lcsim_core", "station_config", "app") and (
                rel.suffix in (".py", ".toml", ".glsl", ".vert", ".frag")):
            want.add(str(rel))
    return want


@pytest.mark.slow
def test_wheel_has_every_data_file_and_runs_outside_the_repo(tmp_path):
    pytest.importorskip("setuptools", minversion="77")
    files = _source_files()
    src = tmp_path / "src"
    for rel in files:                                        # a clean copy: no build/ or egg-info in the repo
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, src / rel)
    dist = tmp_path / "dist"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LCSIM_DATA")}
    env["PIP_NO_INDEX"] = "1"
    run = dict(env=env, capture_output=True, text=True, timeout=300)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(dist), str(src)], cwd=tmp_path, **run)
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = dist.glob("lcsim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(_expected_in_wheel(files) - names)
    assert not missing, f"not in the wheel: {missing}"
    assert "lcsim_data/tables/starlight_map.npz" in names and "lcsim_data/tle/celestrak-weather-2024-06-17.tle" in names

    target = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(target)
    py = target / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               **run).stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")   # dependencies, no network
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q",
                        str(wheel)], cwd=tmp_path, **run)
    assert r.returncode == 0, r.stdout + r.stderr

    import json
    r = subprocess.run([str(py), "-c", LOADERS], cwd=tmp_path, **run)
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(info["package"]).resolve().is_relative_to(target.resolve())
    assert Path(info["data"]).resolve().is_relative_to(site.resolve())
    ours = [p for p in info["opened"] if Path(p).suffix in (".csv", ".npz", ".obj", ".mtl", ".tle", ".toml", ".glsl",
                                                             ".vert", ".frag")]
    assert len(ours) >= 20
    outside = [p for p in ours if not Path(p).resolve().is_relative_to(target.resolve())]
    assert not outside, f"opened outside the installed wheel: {outside}"
    # nothing from the repository itself (the dependencies' venv may lie inside it, as `make test` makes it)
    deps = Path(sys.prefix).resolve()
    from_repo = [p for p in info["opened"] if Path(p).resolve().is_relative_to(ROOT.resolve())
                 and not Path(p).resolve().is_relative_to(deps)]
    assert not from_repo, from_repo

    out = tmp_path / "night"
    r = subprocess.run([str(target / "bin" / "lcsim"), "night", "--plan-only", "--date", "2026-12-14", "--step", "120",
                        "--no-plot", "--out", str(out)], cwd=tmp_path, **run)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert (out / "windows.ecsv").is_file() and (out / "objects.ecsv").is_file()
    assert "GOES 16" in (out / "objects.ecsv").read_text()
