"""Every error in the window: a message bar + log, and a global excepthook to a dialog (never a crash)."""
from __future__ import annotations

import sys
import threading
import traceback

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtWidgets import QMessageBox


def describe(exc: BaseException) -> str:
    """One line naming the problem: an LcsimError/InputError message already names file, line and field."""
    name = type(exc).__name__
    msg = str(exc) or name
    return msg if name in ("InputError", "LcsimError") else f"{name}: {msg}"


class ErrorSink(QObject):
    """Collects errors from anywhere (any thread) and shows them on the UI thread."""

    error = Signal(str, str)         # one-line message, details (traceback)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.messages: list[str] = []
        self.dialogs = True          # tests switch the modal-free dialog off
        self.error.connect(self._show, Qt.QueuedConnection)
        self.window = None

    def report(self, exc: BaseException | str, details: str = "") -> None:
        text = exc if isinstance(exc, str) else describe(exc)
        self.error.emit(text, details)

    def _show(self, text: str, details: str) -> None:
        self.messages.append(text)
        if self.window is not None:
            self.window.show_error(text, details)
        if self.dialogs and self.window is not None:
            box = QMessageBox(QMessageBox.Warning, "lcsim", text, QMessageBox.Ok, self.window)
            if details:
                box.setDetailedText(details)
            box.setWindowModality(Qt.NonModal)
            box.show()                # never exec(): the window stays usable

    def install(self) -> None:
        """Route uncaught exceptions (UI thread and Python threads) here instead of aborting."""
        def hook(tp, value, tb):
            if issubclass(tp, KeyboardInterrupt):
                sys.__excepthook__(tp, value, tb)
                return
            self.report(value, "".join(traceback.format_exception(tp, value, tb)))
        sys.excepthook = hook
        threading.excepthook = lambda a: hook(a.exc_type, a.exc_value, a.exc_traceback)
