"""Inversion and albedo views: run lcsim_core.inversion / lcsim_core.albedo when they exist; until then
they say plainly that the module is not available yet."""
from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from .session import module_available

WHAT = {"inversion": ("lcsim_core.inversion", "shape inversion (EGI fit, convex reconstruction, concavities) "
                      "of a light curve"),
        "albedo": ("lcsim_core.albedo", "albedo-area estimation of a GEO satellite from its light curve")}


class AnalysisView(QWidget):
    def __init__(self, window, kind: str):
        super().__init__()
        self.win, self.kind = window, kind
        module, what = WHAT[kind]
        self.available = module_available(module)
        self.message = QLabel()
        self.message.setObjectName(f"{kind}_message")
        self.message.setWordWrap(True)
        self.message.setAlignment(Qt.AlignCenter)
        if self.available:
            self.message.setText(f"{module} is installed; this view ({what}) is not wired to it yet in this build.")
        else:
            self.message.setText(f"<h3>Not available yet</h3><p>{what.capitalize()} needs <code>{module}</code>, "
                                 "which is not part of this build yet (another issue is building it). This view will "
                                 "run it on a light curve in a worker once it lands.</p>")
        lay = QVBoxLayout(self)
        lay.addWidget(self.message, 1)
