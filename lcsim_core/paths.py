"""Where the project's bundled data lives.

``data/`` sits at the repository root (the package is installed editable by the
Makefile). ``LCSIM_DATA`` overrides it.
"""
from __future__ import annotations

import os
from pathlib import Path

DATA_DIR = Path(os.environ.get("LCSIM_DATA", Path(__file__).resolve().parent.parent / "data"))
TLE_DIR = DATA_DIR / "tle"
MODEL_DIR = DATA_DIR / "models"
TABLE_DIR = DATA_DIR / "tables"


def data_path(*parts: str) -> Path:
    """Path of a bundled data file; raises FileNotFoundError naming it if absent."""
    p = DATA_DIR.joinpath(*parts)
    if not p.exists():
        raise FileNotFoundError(f"bundled data file not found: {p}")
    return p
