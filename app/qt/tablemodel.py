"""A read-only Qt table model over rows of already formatted values (astropy Tables or dicts)."""
from __future__ import annotations

from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt
from PySide6.QtGui import QBrush, QColor


def fmt(v) -> str:
    """Display text of one value (Time -> ISO to the second, floats to 4 significant digits)."""
    if hasattr(v, "isot"):
        return v.utc.iso[:19]
    if isinstance(v, float) or type(v).__name__.startswith("float"):
        x = float(v)
        if x != x:
            return "-"
        return f"{x:.4g}" if abs(x) < 1e5 else f"{x:.0f}"
    if isinstance(v, (bool,)) or type(v).__name__ == "bool_":
        return "yes" if v else ""
    return str(v)


class RowsModel(QAbstractTableModel):
    """Columns ``headers``; ``rows``: list of lists of raw values (kept for tests in ``raw``)."""

    def __init__(self, headers=(), rows=(), parent=None):
        super().__init__(parent)
        self.headers = list(headers)
        self.raw = [list(r) for r in rows]
        self.row_colors: dict[int, QColor] = {}
        self.tooltips: dict[int, str] = {}
        self.editable: set[int] = set()
        self.on_edit = None

    def set_rows(self, headers, rows, colors=None, tooltips=None):
        self.beginResetModel()
        self.headers = list(headers)
        self.raw = [list(r) for r in rows]
        self.row_colors = dict(colors or {})
        self.tooltips = dict(tooltips or {})
        self.endResetModel()

    @classmethod
    def from_table(cls, table, columns=None, parent=None):
        m = cls(parent=parent)
        m.set_table(table, columns)
        return m

    def set_table(self, table, columns=None, colors=None, tooltips=None):
        cols = list(columns or table.colnames)
        self.set_rows(cols, [[row[c] for c in cols] for row in table], colors, tooltips)

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.raw)

    def columnCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.headers)

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid():
            return None
        v = self.raw[index.row()][index.column()]
        if role in (Qt.DisplayRole, Qt.EditRole):
            return fmt(v) if role == Qt.DisplayRole else str(v)
        if role == Qt.BackgroundRole and index.row() in self.row_colors:
            return QBrush(self.row_colors[index.row()])
        if role == Qt.ToolTipRole:
            return self.tooltips.get(index.row())
        return None

    def flags(self, index):
        f = super().flags(index)
        if index.column() in self.editable:
            f |= Qt.ItemIsEditable
        return f

    def setData(self, index, value, role=Qt.EditRole):
        if role != Qt.EditRole or index.column() not in self.editable:
            return False
        if self.on_edit is not None and not self.on_edit(index.row(), index.column(), value):
            return False
        self.dataChanged.emit(index, index)
        return True

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if role != Qt.DisplayRole:
            return None
        if orientation == Qt.Horizontal:
            return self.headers[section] if section < len(self.headers) else None
        return str(section + 1)

    def column(self, name):
        j = self.headers.index(name)
        return [r[j] for r in self.raw]
