"""The Qt desk planner: ``make app`` (``python -m app.planner``) opens its window (app/qt)."""
from __future__ import annotations

import sys


def main(argv=None) -> int:
    try:
        from app.qt.app import main as run
    except ImportError as exc:  # PySide6 or pyqtgraph missing: say what to install
        print(f"the Qt planner needs the 'app' extra (pip install -e '.[app]'): {exc}", file=sys.stderr)
        return 2
    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
