"""Where the project's bundled data lives.

The data files sit in the repository's top-level ``data/`` directory, which the wheel installs as the
package ``lcsim_data`` (see pyproject.toml). :data:`DATA_DIR` is, in order: ``$LCSIM_DATA`` if set;
the ``data/`` directory next to the package in a source checkout (editable installs and
``PYTHONPATH`` runs); else the installed ``lcsim_data`` package, found with :mod:`importlib.resources`
(a wheel installs it as plain files, so its path is a real directory).
"""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path


def _data_dir() -> Path:
    env = os.environ.get("LCSIM_DATA")
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parent.parent / "data"
    if (checkout / "__init__.py").is_file() and (checkout / "tables").is_dir():
        return checkout
    try:
        return Path(str(resources.files("lcsim_data")))
    except ModuleNotFoundError:     # neither a checkout nor an installed lcsim_data: name where we looked
        return checkout


DATA_DIR = _data_dir()
TLE_DIR = DATA_DIR / "tle"
MODEL_DIR = DATA_DIR / "models"
TABLE_DIR = DATA_DIR / "tables"


def data_path(*parts: str) -> Path:
    """Path of a bundled data file; raises FileNotFoundError naming it if absent."""
    p = DATA_DIR.joinpath(*parts)
    if not p.exists():
        raise FileNotFoundError(f"bundled data file not found: {p}")
    return p
