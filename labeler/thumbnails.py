"""The image list panel: every image of the project with a status icon, filter and search.

The list is a ``QAbstractListModel`` over the project, so 5,000 images cost nothing until they
are scrolled into view; statuses come from the project's index (no annotation file is read).
Thumbnails are decoded lazily, only for rows that are shown, and cached.
"""


from PySide6.QtCore import QAbstractListModel, QModelIndex, QSize, QSortFilterProxyModel, Qt, Signal
from PySide6.QtGui import QBrush, QColor, QIcon, QImage, QPainter, QPixmap
from PySide6.QtWidgets import QCheckBox, QComboBox, QHBoxLayout, QLabel, QLineEdit, QListView, QVBoxLayout, QWidget

STATUS_COLORS = {"unlabelled": "#8e8e93", "auto": "#ff9f0a", "verified": "#30d158"}
STATUS_LABELS = {"unlabelled": "not labelled", "auto": "auto-placed (check it)", "verified": "verified"}
THUMB = 56


def status_icon(status, size=14):
    """A filled circle in the status colour (grey / orange / green)."""
    pm = QPixmap(size, size)
    pm.fill(Qt.transparent)
    p = QPainter(pm)
    p.setRenderHint(QPainter.Antialiasing)
    p.setBrush(QBrush(QColor(STATUS_COLORS.get(status, "#ff453a"))))
    p.setPen(QColor("#202020"))
    p.drawEllipse(1, 1, size - 2, size - 2)
    if status == "verified":
        p.setPen(QColor("white"))
        p.drawLine(int(size * .28), int(size * .52), int(size * .45), int(size * .7))
        p.drawLine(int(size * .45), int(size * .7), int(size * .74), int(size * .32))
    p.end()
    return QIcon(pm)


class ImageListModel(QAbstractListModel):
    """Rows = project images; display = file name, decoration = status icon (or thumbnail)."""

    StatusRole = Qt.UserRole + 1

    def __init__(self, project=None, parent=None):
        super().__init__(parent)
        self.project = project
        self.thumbnails = False
        self._icons = {s: status_icon(s) for s in STATUS_COLORS}
        self._error_icon = status_icon("error")
        self._thumbs = {}
        self.errors = {}
        #: ``status_fn(i)`` gives the status shown (the Label tab's, unsaved edits included);
        #: ``None`` shows the saved status
        self.status_fn = None
        #: ``face_status_fn(i, face)``: the same for one face of a group photo
        self.face_status_fn = None

    def set_project(self, project):
        """Show another project (``None``: nothing); images marked unreadable stay marked."""
        self.beginResetModel()
        self.project = project
        self._thumbs = {}
        self.errors = project.broken_images() if project is not None else {}
        self.endResetModel()

    def status(self, i):
        """The status shown for row ``i``."""
        return self.status_fn(i) if self.status_fn is not None else self.project.status(i)

    def face_statuses(self, i):
        """Status of each face of row ``i`` (face 1 first)."""
        n = self.project.faces.get(self.project.images[i], 1)
        fn = self.face_status_fn if self.face_status_fn is not None else self.project.status
        return [fn(i, f) for f in range(1, n + 1)]

    def rowCount(self, parent=QModelIndex()):  # noqa: N802
        return 0 if (self.project is None or parent.isValid()) else len(self.project.images)

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid() or self.project is None:
            return None
        i = index.row()
        rel = self.project.images[i]
        if role == Qt.DisplayRole:
            n = self.project.faces.get(rel, 1)
            if n == 1:
                return rel
            v = sum(st == "verified" for st in self.face_statuses(i))
            return f"{rel}  ({n} faces, {v} ✔)"
        if role == self.StatusRole:
            return self.status(i)
        if role == Qt.DecorationRole:
            if rel in self.errors:
                return self._error_icon
            if self.thumbnails:
                return self._thumb(i)
            return self._icons.get(self.status(i))
        if role == Qt.ToolTipRole:
            st = self.status(i)
            tip = f"{rel}\n{STATUS_LABELS.get(st, st)}"
            rec = self.project._records.get(rel)
            if rec is not None and rec.action:
                tip += f"\nexpression: {rec.action.replace('_', ' ')}"
            if self.project.faces.get(rel, 1) > 1:
                tip += "".join(f"\nface {f}: {STATUS_LABELS.get(st, st)}"
                               for f, st in enumerate(self.face_statuses(i), start=1))
            if rel in self.errors:
                tip += f"\nproblem: {self.errors[rel]}"
            return tip
        if role == Qt.ForegroundRole and rel in self.errors:
            return QBrush(QColor("#ff453a"))
        return None

    def _thumb(self, i):
        rel = self.project.images[i]
        if rel not in self._thumbs:
            img = QImage(self.project.image_path(i))
            if img.isNull():
                self._thumbs[rel] = self._error_icon
            else:
                pm = QPixmap.fromImage(img.scaled(THUMB, THUMB, Qt.KeepAspectRatio, Qt.SmoothTransformation))
                p = QPainter(pm)
                p.drawPixmap(0, 0, self._icons[self.status(i)].pixmap(14, 14))
                p.end()
                self._thumbs[rel] = QIcon(pm)
        return self._thumbs[rel]

    def refresh(self, i):
        """Repaint row ``i`` (after its status changed)."""
        if self.project is None or not 0 <= i < len(self.project.images):
            return
        self._thumbs.pop(self.project.images[i], None)
        ix = self.index(i)
        self.dataChanged.emit(ix, ix)

    def set_error(self, i, message):
        """Mark row ``i`` as unreadable (red) with a tooltip, or clear with ``None``."""
        rel = self.project.images[i]
        if message:
            self.errors[rel] = message
        else:
            self.errors.pop(rel, None)
        self.refresh(i)


class _StatusFilter(QSortFilterProxyModel):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.status = None
        self.setFilterCaseSensitivity(Qt.CaseInsensitive)

    def filterAcceptsRow(self, row, parent):  # noqa: N802
        src = self.sourceModel()
        if self.status is not None and src.data(src.index(row), ImageListModel.StatusRole) != self.status:
            return False
        return super().filterAcceptsRow(row, parent)


class ThumbnailPanel(QWidget):
    """List of the project's images with status icons, a status filter and a name search.

    Signals
    -------
    image_activated(int)
        The user picked image ``i`` (project index).
    """

    image_activated = Signal(int)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.model = ImageListModel()
        self.proxy = _StatusFilter(self)
        self.proxy.setSourceModel(self.model)
        self.view = QListView()
        self.view.setModel(self.proxy)
        self.view.setUniformItemSizes(True)
        self.view.setIconSize(QSize(14, 14))
        self.filter = QComboBox()
        self.filter.addItems(["All images", "Not labelled", "Auto-placed", "Verified"])
        self.filter.currentIndexChanged.connect(self._filter_changed)
        self.search = QLineEdit()
        self.search.setPlaceholderText("Filter by name")
        self.search.textChanged.connect(self.proxy.setFilterFixedString)
        self.thumbs = QCheckBox("Thumbnails")
        self.thumbs.toggled.connect(self._thumbs_toggled)
        self.counts = QLabel("")
        self.counts.setWordWrap(True)
        #: ``counts_fn()`` gives ``{status: n}`` for the footer (unsaved edits included); ``None``: saved counts
        self.counts_fn = None
        top = QHBoxLayout()
        top.addWidget(self.filter, 1)
        top.addWidget(self.thumbs)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addLayout(top)
        lay.addWidget(self.search)
        lay.addWidget(self.view, 1)
        lay.addWidget(self.counts)
        self.view.clicked.connect(self._clicked)
        self.view.activated.connect(self._clicked)

    def set_project(self, project):
        """Show a project's images."""
        self.model.set_project(project)
        self.update_counts()

    def _filter_changed(self, k):
        self.proxy.status = [None, "unlabelled", "auto", "verified"][k]
        self.proxy.invalidateFilter() if hasattr(self.proxy, "invalidateFilter") else self.proxy.invalidate()

    def _thumbs_toggled(self, on):
        self.model.thumbnails = on
        self.view.setIconSize(QSize(THUMB, THUMB) if on else QSize(14, 14))
        self.model.beginResetModel()
        self.model.endResetModel()

    def _clicked(self, proxy_index):
        self.image_activated.emit(self.proxy.mapToSource(proxy_index).row())

    def set_current(self, i):
        """Highlight image ``i`` without emitting :attr:`image_activated`."""
        ix = self.proxy.mapFromSource(self.model.index(i))
        if ix.isValid():
            self.view.blockSignals(True)
            self.view.setCurrentIndex(ix)
            self.view.scrollTo(ix)
            self.view.blockSignals(False)

    def refresh(self, i):
        """Repaint image ``i`` and the counts."""
        self.model.refresh(i)
        self.update_counts()

    def update_counts(self):
        """The line under the list: how many images have each status."""
        p = self.model.project
        if p is None:
            self.counts.setText("")
            return
        c = self.counts_fn() if self.counts_fn is not None else p.counts()
        self.counts.setText(f"{c['verified']} verified · {c['auto']} auto · {c['unlabelled']} not labelled "
                            f"· {len(p)} images")
