"""Start the desk app: ``python -m app.planner`` / ``make app``."""
from __future__ import annotations

import sys


def main(argv=None) -> int:
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(list(argv or sys.argv))
    app.setOrganizationName("lcsim")
    app.setApplicationName("planner")
    from .errors import ErrorSink
    errors = ErrorSink()
    errors.install()
    from .window import MainWindow
    win = MainWindow(errors=errors)
    win.restore()
    win.show()
    from .procworker import worker
    app.aboutToQuit.connect(lambda: worker().stop())
    return app.exec()
