"""Ground-station presets (TOML files) and their validating loader.

The types (:class:`Station`, :class:`Telescope`, ...) are the core's, from :mod:`lcsim_core.station`;
this package only finds station files and parses them into those types.

A station file has the sections ``[station]``, ``[constraints]``,
``[telescope]``, ``[sky]`` and ``[mount]``; every field is checked for type,
unit range and consistency, and a bad one raises
:class:`lcsim_core.errors.InputError` naming the file, the field and what was
expected. Bundled presets live in ``station_config/presets/*.toml``; files in
the user directory (``$LCSIM_STATIONS`` or ``~/.config/lcsim/stations/``)
override presets of the same name or add new ones.

>>> from station_config import load_station
>>> pogs = load_station("pogs")
>>> round(pogs.lat_deg, 3), pogs.constraints.min_elevation_deg
(32.9, 15.0)
"""
from __future__ import annotations

from station_config.loader import (Constraints, HorizonMask, Mount, Sky, Station, Telescope,
                                   list_stations, load_station, preset_dir, scan_stations, user_dir)

__all__ = ["Station", "Constraints", "Telescope", "Sky", "Mount", "HorizonMask",
           "load_station", "list_stations", "scan_stations", "preset_dir", "user_dir"]
