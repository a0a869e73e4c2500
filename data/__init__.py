"""The bundled data (tables, models, TLEs), installed as the package ``lcsim_data``.

In a source checkout this is the repository's ``data/`` directory; a wheel ships it as
``lcsim_data`` (pyproject.toml maps the package to this directory). Code finds it through
:mod:`lcsim_core.paths`, never by a path relative to the repository.
"""
