"""``python -m app``: the ``lcsim`` command line (no arguments: ``lcsim night``)."""
from __future__ import annotations

import sys

from app.cli import main

if __name__ == "__main__":
    sys.exit(main())
