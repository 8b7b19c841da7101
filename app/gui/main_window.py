"""Marble's main window: tool palette, viewport, history, properties, timeline, status bar.

The window is a view of a Qt-free :class:`~app.gui.document.Document`: every change of the
session is a :class:`~app.gui.commands.SessionCommand` on the window's ``QUndoStack``, and the
window refreshes itself from the document's change notifications. Drags with a tool preview
live through :class:`~app.gui.interaction.DragController`; committed changes (and a drag's
preview, when the cursor pauses) are remeshed in the background by
:class:`~app.gui.remesh_controller.RemeshController`, Play is a
:class:`~app.gui.playback.Playback`, and the document is autosaved for crash recovery.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from PySide6.QtCore import QKeyCombination, QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QAction, QActionGroup, QCloseEvent, QKeySequence, QUndoStack
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDockWidget,
    QFileDialog,
    QFormLayout,
    QFrame,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QMainWindow,
    QMessageBox,
    QProgressBar,
    QScrollArea,
    QSlider,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QToolBar,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from app.demos import ASSETS
from marble_core.scene import check_scene
from marble_core.session import (
    MAX_STEPS,
    MAX_VIEW_COORDINATE,
    MeshShape,
    ObjectStep,
    Session,
    SessionError,
    SphereStep,
    View,
    load_session,
    outside_mesh_paths,
)
from marble_core.text import one_line, printable

from .axes_gizmo import AxesGizmo
from .commands import SessionCommand
from .document import (
    Document,
    append_step,
    move_step,
    remove_step,
    replace_step,
    set_enabled,
    with_resolution,
)
from .engine import SceneEngine
from .gestures import TOOL_BY_KIND, TOOLS, default_settings, gizmos_of
from .history_panel import HistoryPanel
from .icons import ACTION_ICON_KINDS, action_icon, tool_icon
from .interaction import DragController, MarbleStyle
from .lod import ProxyBuilder
from .native_view import NativeInteractor
from .playback import Playback
from .properties_panel import PropertiesPanel
from .recovery import RecoveryEntry, RecoveryStore
from .remesh_controller import RemeshController
from .section_view import SectionPlane
from .viewport import FrameTimes, MeshView


def _object_count(session: Session) -> int:
    return sum(isinstance(st, ObjectStep | SphereStep) for st in session.steps)


def _bundled(path: Path) -> bool:
    """Whether ``path`` lies in the app's bundled ``assets/`` folder (the demos)."""
    try:
        return Path(path).resolve().is_relative_to(ASSETS)
    except OSError:
        return False

__all__ = ["MainWindow", "EXPORT_FILTERS", "SCREENSHOT_PRESETS"]

EXPORT_FILTERS = {
    ".vtp": "VTK PolyData, lossless (*.vtp)",
    ".ply": "PLY with vertex colours (*.ply)",
    ".obj": "Wavefront OBJ (*.obj)",
    ".stl": "STL, geometry only (*.stl)",
    ".glb": "glTF binary (*.glb)",
}
SCREENSHOT_PRESETS: tuple[tuple[str, tuple[int, int] | None], ...] = (
    ("Current view", None),
    ("HD 1280 × 720", (1280, 720)),
    ("Full HD 1920 × 1080", (1920, 1080)),
    ("QHD 2560 × 1440", (2560, 1440)),
    ("4K 3840 × 2160", (3840, 2160)),
    ("Square 2048 × 2048", (2048, 2048)),
    ("Custom", (1024, 768)),
)
MAX_RECENT = 8
#: Milliseconds of stillness after which a move drawn through the proxy is drawn in full.
SETTLE_MS = 150
STYLE_SHEET = """
QMainWindow { background: #f3f1ee; }
QToolBar { background: #ebe8e3; border: none; spacing: 4px; padding: 3px; }
QToolBar#tools QToolButton { padding: 5px; border-radius: 6px; }
QToolBar#tools QToolButton:checked { background: #d8d2f0; border: 1px solid #9d8fd6; }
QToolBar#tools QToolButton:hover { background: #e2ddf5; }
QDockWidget::title { background: #e4e0da; padding: 5px 8px; font-weight: 600; }
QListWidget#history { background: #fbfaf8; alternate-background-color: #f4f2ee;
                      border: none; font-size: 12px; }
QListWidget#history::item { padding: 4px 2px; }
QListWidget#history::item:selected { background: #d8d2f0; color: #1d1b26; }
QStatusBar { background: #e4e0da; }
QStatusBar QLabel { padding: 0 8px; color: #3a3846; }
QWidget#timeline { background: #ebe8e3; }
"""


class MainWindow(QMainWindow):
    """The application window.

    Parameters
    ----------
    session : Session, optional
        Initial content (default: an empty session).
    path : Path, optional
        Its file.
    backend : DeformBackend, optional
        Deformation backend (default numpy; :func:`app.gui.app.run_gui` resolves OpenCL).
    backend_notice : str, optional
        Shown in the status bar (e.g. why OpenCL is not used).
    auto_remesh : bool
        Remesh in the background after every committed change.
    recovery_dir : Path, optional
        Folder of recovery files (default ``$MARBLE_RECOVERY_DIR`` or the app data folder).
    multi_samples : int
        Multisampling of still frames (default none: frames look the same still and moving).
    settings : QSettings, optional
        UI state (recent files, geometry).
    """

    remesh_applied = Signal(int)
    #: A remesh of the drag in progress was shown (its negative job revision).
    preview_remeshed = Signal(int)
    frame_rendered = Signal()
    autosaved = Signal(str)

    def __init__(
        self,
        session: Session | None = None,
        path: Path | None = None,
        *,
        backend: Any = None,
        backend_notice: str | None = None,
        auto_remesh: bool = True,
        recovery_dir: Path | None = None,
        multi_samples: int = 0,
        settings: QSettings | None = None,
    ) -> None:
        super().__init__()
        self.setStyleSheet(STYLE_SHEET)
        self.settings = settings if settings is not None else QSettings("Marble", "Marble")
        self.document = Document(session, path)
        self.undo_stack = QUndoStack(self)
        self.engine = SceneEngine(backend, on_fallback=self._backend_failed)
        self.tool_settings = default_settings()
        self.errors: list[str] = []
        self._message_box: QMessageBox | None = None
        self.ask_save_changes = self._ask_save_changes
        self._closing = False
        self._selected = -1
        self._last_status = 0.0

        # viewport
        central = QWidget()
        lay = QVBoxLayout(central)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        self.plotter = NativeInteractor(central, multi_samples=multi_samples)
        self.proxies = ProxyBuilder()
        self.view = MeshView(self.plotter, multi_samples=multi_samples, proxies=self.proxies)
        # The axes gizmo in a corner: clicking a ball looks along its axis, a drag orbits.
        self.axes = AxesGizmo(self.plotter.render_window, self.plotter.camera, self.snap_view)
        self.controller = DragController(self.view, self.engine, self._commit_drag,
                                         lambda: self.tool_settings, on_frame=self._on_frame)
        self.controller.on_end = self._drag_ended
        self.controller.on_hover_end = self._show_gizmos
        self.style_ = MarbleStyle(self.controller)
        self.style_.axes = self.axes
        self.style_.on_motion = self._moved
        self.plotter.iren.style = self.style_
        for key in list(getattr(self.plotter, "_key_press_event_callbacks", {})):
            self.plotter.clear_events_for_key(key)
        lay.addWidget(self.plotter, 1)
        lay.addWidget(self._build_timeline())
        self.setCentralWidget(central)

        # panels
        self.history = HistoryPanel()
        self.history.toggled.connect(self.toggle_step)
        self.history.moved.connect(self.move_step)
        self.history.delete_requested.connect(self.delete_step)
        self.history.step_selected.connect(self._step_selected)
        self.properties = PropertiesPanel()
        self.properties.step_edited.connect(self._step_edited)
        self.properties.defaults_edited.connect(lambda _k: None)
        right = Qt.DockWidgetArea.RightDockWidgetArea
        self._side_docks: list[QDockWidget] = []
        # The properties scroll instead of widening their dock: the dock keeps its width
        # whichever step they show (a comb's form is wider than a drop's).
        props = QScrollArea()
        props.setObjectName("propertiesScroll")
        props.setWidgetResizable(True)
        props.setFrameShape(QFrame.Shape.NoFrame)
        props.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        props.setWidget(self.properties)
        for title, widget, area in (("History", self.history, right),
                                    ("Properties", props, right)):
            dock = QDockWidget(title, self)
            dock.setObjectName(f"dock_{title.lower()}")
            dock.setWidget(widget)
            dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                             | QDockWidget.DockWidgetFeature.DockWidgetFloatable)
            self.addDockWidget(area, dock)
            self._side_docks.append(dock)

        self._build_status_bar()
        self.remesh = RemeshController(self.engine, self.document, self.controller,
                                       lambda: self.playback.playing, self)
        self.remesh.auto = auto_remesh
        self.remesh.activity.connect(self._remesh_activity)
        self.remesh.message.connect(lambda text, ms: self.statusBar().showMessage(text, ms))
        self.remesh.mesh_replaced.connect(self._remesh_shown)
        self.remesh.preview_replaced.connect(self._preview_remesh_shown)
        self.remesh.applied.connect(self.remesh_applied)
        self.remesh.preview_applied.connect(self.preview_remeshed)
        # A drag or camera move drawn through the level-of-detail proxy is drawn in full once
        # the mouse pauses.
        self._settle_timer = QTimer(self, singleShot=True, interval=SETTLE_MS)
        self._settle_timer.timeout.connect(self.controller.settle)

        self.recovery = RecoveryStore(recovery_dir)
        self._autosave_timer = QTimer(self, singleShot=True, interval=600)
        self._autosave_timer.timeout.connect(self.autosave)

        self._build_actions()
        self._build_animation_and_variations()
        self.device_label.setText(self.engine.device_name)
        if backend_notice:
            self.statusBar().showMessage(backend_notice, 10000)
        self.document.subscribe(self._on_document)
        self.section = SectionPlane(self.view, self.engine, lambda: self.document.revision, self)
        self.section.failed.connect(lambda m: self.statusBar().showMessage(f"section: {m}", 8000))
        self.document.subscribe(lambda _doc, reason: reason != "path" and self.section.refresh())
        self._refresh(reset=True)
        self.remesh.schedule()  # the opened model is remeshed too, not only later edits
        self.resize(1400, 900)
        self.resizeDocks(self._side_docks, [self.SIDE_WIDTH] * len(self._side_docks),
                         Qt.Orientation.Horizontal)

    # -- construction ---------------------------------------------------------------------

    def _build_timeline(self) -> QWidget:
        bar = QWidget()
        bar.setObjectName("timeline")
        h = QHBoxLayout(bar)
        h.setContentsMargins(8, 4, 8, 4)
        self.play_button = QToolButton()
        self.play_button.setText("▶ Play")
        self.play_button.setToolTip("Animate the history: each step grows from zero (Space)")
        self.play_button.clicked.connect(self.toggle_play)
        h.addWidget(self.play_button)
        self.timeline = QSlider(Qt.Orientation.Horizontal)
        self.timeline.setObjectName("timelineSlider")
        self.timeline.setTickPosition(QSlider.TickPosition.TicksBelow)
        self.timeline.setPageStep(1)
        self.timeline.valueChanged.connect(self._timeline_changed)
        h.addWidget(self.timeline, 1)
        self.timeline_label = QLabel("")
        self.timeline_label.setMinimumWidth(150)
        h.addWidget(self.timeline_label)
        self.playback = Playback(self.FRAMES_PER_STEP)
        self._play_timer = QTimer(self, interval=33)
        self._play_timer.timeout.connect(self._play_tick)
        return bar

    #: Widest share of the window the side panels take by themselves (the viewport is the work).
    SIDE_SHARE = 0.32
    #: Width of the side panels at start: the widest step's form (three-number fields) fits.
    SIDE_WIDTH = 360
    #: Window widths below which the status bar drops the timing, the device, then the mesh
    #: size (all stay in the volume label's tooltip), so messages are not cut off.
    STATUS_WIDE = (1250, 1000, 900)
    #: Window width below which the tool palette shows icons only (names in tooltips).
    PALETTE_WIDE = 1000

    def resizeEvent(self, event: Any) -> None:  # noqa: N802 - Qt's name
        super().resizeEvent(event)
        self._fit_layout()

    def _fit_layout(self) -> None:
        """Keep the side panels to :attr:`SIDE_SHARE` of the width and the status bar's
        permanent labels to what leaves room for a message."""
        if not hasattr(self, "device_label") or not hasattr(self, "tools_bar"):
            return  # a resize while the window is being built
        width = self.width()
        cap = max(200, int(self.SIDE_SHARE * width))
        docks = [d for d in self._side_docks if d.isVisible() and not d.isFloating()
                 and self.dockWidgetArea(d) in (Qt.DockWidgetArea.RightDockWidgetArea,
                                                Qt.DockWidgetArea.LeftDockWidgetArea)]
        if docks and max(d.width() for d in docks) > cap:
            self.resizeDocks(docks, [cap] * len(docks), Qt.Orientation.Horizontal)
        style = (Qt.ToolButtonStyle.ToolButtonTextUnderIcon if width >= self.PALETTE_WIDE
                 else Qt.ToolButtonStyle.ToolButtonIconOnly)  # names cost the viewport width
        if self.tools_bar.toolButtonStyle() != style:
            self.tools_bar.setToolButtonStyle(style)
        wide = tuple(width >= w for w in self.STATUS_WIDE)
        if wide != getattr(self, "_status_wide", None):  # the labels change at thresholds only
            self._status_wide = wide
            self._fit_message(self.statusBar().currentMessage())
            self._update_status(force=True)

    def _fit_message(self, message: str) -> None:
        """Show the status bar's optional labels (timing, device, mesh size) that the window's
        width allows, dropping them in that order while ``message`` would not fit beside them
        (a tool's hint is longer than a remesh report); all come back when it goes."""
        sb = self.statusBar()
        optional = (self.eval_label, self.device_label, self.mesh_label)
        show = list(getattr(self, "_status_wide", (True, True, True)))
        if message:
            # The message is drawn left of the permanent widgets, which keep their widths: the
            # labels their texts', the progress bar its most (it expands), plus the layout's
            # spacing and the size grip.
            need = sb.fontMetrics().horizontalAdvance(message) + 16 + 24
            spacing = max(sb.layout().spacing(), 0)

            def width(w: QWidget) -> int:
                return (w.maximumWidth() if w is self.remesh_bar else w.sizeHint().width()) \
                    + spacing

            fixed = sum(width(w) for w in (self.volume_label, self.remesh_bar,
                                           self.remesh_cancel)
                        if w is self.volume_label or not w.isHidden())
            for i in range(len(optional)):
                used = fixed + sum(width(w) for w, on in zip(optional, show, strict=True) if on)
                if need + used <= sb.width():
                    break
                show[i] = False
        for label, on in zip(optional, show, strict=True):
            if label.isHidden() == on:
                label.setVisible(on)

    def _build_status_bar(self) -> None:
        sb = self.statusBar()
        self.mesh_label = QLabel()
        self.volume_label = QLabel()
        self.eval_label = QLabel()
        self.device_label = QLabel()
        for w in (self.mesh_label, self.volume_label, self.eval_label, self.device_label):
            sb.addPermanentWidget(w)
        self.remesh_bar = QProgressBar()
        self.remesh_bar.setRange(0, 100)
        self.remesh_bar.setMaximumWidth(160)
        self.remesh_bar.setFormat("remesh %p%")
        self.remesh_cancel = QToolButton()
        self.remesh_cancel.setText("✕")
        self.remesh_cancel.setToolTip("Cancel remeshing")
        self.remesh_cancel.clicked.connect(lambda: self.remesh.cancel())
        sb.addPermanentWidget(self.remesh_bar)
        sb.addPermanentWidget(self.remesh_cancel)
        self.remesh_bar.hide()
        self.remesh_cancel.hide()
        sb.messageChanged.connect(self._fit_message)

    def _action(self, text: str, slot: Any, shortcut: Any = None, tip: str = "",
                checkable: bool = False) -> QAction:
        action = QAction(text, self)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        if tip:
            action.setStatusTip(tip)
            action.setToolTip(tip)
        action.setCheckable(checkable)
        action.triggered.connect(slot)
        self.addAction(action)
        return action

    def _build_actions(self) -> None:
        sk = QKeySequence.StandardKey
        mb = self.menuBar()
        a = self.actions_by_name = {}
        a["new"] = self._action("&New", self.new_session, sk.New)
        a["open"] = self._action("&Open…", self.open_dialog, sk.Open)
        a["save"] = self._action("&Save", self.save, sk.Save)
        a["save_as"] = self._action("Save &As…", self.save_as_dialog, sk.SaveAs)
        a["import"] = self._action("&Import Mesh…", self.import_dialog, "Ctrl+I",
                                   "Add a mesh file (OBJ, PLY, STL, VTP, VTK) as an object")
        a["screenshot"] = self._action("Screens&hot…", self.screenshot_dialog, "Ctrl+Shift+P",
                                       "Save a PNG of the current view")
        a["export"] = self._action("&Export Mesh…", self.export_dialog, "Ctrl+E",
                                   "Write the model as VTP, PLY, OBJ, STL or GLB")
        a["quit"] = self._action("&Quit", self.close, "Ctrl+Q")
        file_menu = mb.addMenu("&File")
        file_menu.addActions([a["new"], a["open"]])
        self.recent_menu = file_menu.addMenu("Open &Recent")
        self._fill_recent()
        file_menu.addSeparator()
        file_menu.addActions([a["save"], a["save_as"]])
        file_menu.addSeparator()
        file_menu.addActions([a["import"], a["screenshot"], a["export"]])
        a["animation"] = self._action("Export &Animation…", self.animation_dialog,
                                      "Ctrl+Shift+A", "Render the history as an MP4 or GIF")
        file_menu.addAction(a["animation"])
        file_menu.addSeparator()
        file_menu.addAction(a["quit"])

        undo = self.undo_stack.createUndoAction(self, "&Undo")
        undo.setShortcut(QKeySequence(sk.Undo))
        redo = self.undo_stack.createRedoAction(self, "&Redo")
        # Ctrl+Y as well as the platform's Redo (Ctrl+Shift+Z on Linux): both are habits.
        redo.setShortcuts(list(dict.fromkeys(
            [*QKeySequence.keyBindings(sk.Redo), QKeySequence("Ctrl+Y")])))
        self.addActions([undo, redo])
        a["undo"], a["redo"] = undo, redo
        a["delete"] = self._action("&Delete Step", lambda: self.delete_step(self._selected),
                                   None, "Remove the selected step")
        a["cancel"] = self._action("Cancel Drag", self.cancel_drag, "Esc")
        edit = mb.addMenu("&Edit")
        edit.addActions([undo, redo])
        edit.addSeparator()
        edit.addAction(a["delete"])

        # tool palette
        self.tool_group = QActionGroup(self)
        self.tool_group.setExclusive(True)
        self.tool_actions: dict[str, QAction] = {}
        tools = self.tools_bar = QToolBar("Tools", self)
        tools.setObjectName("tools")
        tools.setMovable(False)
        tools.setIconSize(tools.iconSize() * 1.4)
        # Names under the icons: a palette read at a glance, not learnt from tooltips.
        tools.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextUnderIcon)
        tool_menu = mb.addMenu("&Tools")
        for info in TOOLS:
            act = QAction(tool_icon(info.kind), info.label, self)
            act.setShortcut(QKeySequence(info.key))
            act.setCheckable(True)
            act.setToolTip(f"{info.label} ({info.key}): {info.tip}")
            act.setStatusTip(info.tip)
            act.setData(info.kind)
            act.triggered.connect(lambda _=False, k=info.kind: self.set_tool(k))
            self.tool_group.addAction(act)
            self.addAction(act)
            tools.addAction(act)
            tool_menu.addAction(act)
            self.tool_actions[info.kind] = act
        prim_menu = tool_menu.addMenu("Add &Primitive")
        for kind in ("sphere", "torus", "box", "cylinder"):
            prim_menu.addAction(kind.capitalize(),
                                lambda k=kind: self.set_tool("object", primitive=k))
        tools.addSeparator()
        imp = QAction(tool_icon("import"), "Import mesh", self)
        imp.setToolTip("Import mesh (Ctrl+I)")
        imp.triggered.connect(self.import_dialog)
        tools.addAction(imp)
        tool_menu.addAction(a["import"])
        self.tool_actions["navigate"].setChecked(True)
        self.addToolBar(Qt.ToolBarArea.LeftToolBarArea, tools)

        view = self.view_menu = mb.addMenu("&View")
        a["frame"] = self._action("&Frame All", self.view.frame_all, "F")
        a["reset_camera"] = self._action("&Reset Camera", self.reset_camera, "Home")
        a["wireframe"] = self._action("&Wireframe Overlay", self.view.set_wireframe, "Shift+W",
                                      checkable=True)
        a["gizmos"] = self._action("Show &Gizmos", self._set_gizmos_visible, "Shift+G",
                                   checkable=True)
        a["gizmos"].setChecked(True)
        a["play"] = self._action("&Play History", self.toggle_play, "Space")
        view.addActions([a["frame"], a["reset_camera"]])
        snap = view.addMenu("&Views")
        kp, ctrl = Qt.KeyboardModifier.KeypadModifier, Qt.KeyboardModifier.ControlModifier
        for name, key, opposite in (("front", Qt.Key.Key_1, "back"),
                                    ("right", Qt.Key.Key_3, "left"),
                                    ("top", Qt.Key.Key_7, "bottom")):
            for side, mods in ((name, Qt.KeyboardModifier.NoModifier), (opposite, ctrl)):
                act = self._action(side.capitalize(), lambda _=False, v=side: self.snap_view(v))
                # Numpad keys as in Blender; the row digits too, for keyboards without a numpad.
                act.setShortcuts([QKeySequence(QKeyCombination(mods | kp, key)),
                                  QKeySequence(QKeyCombination(mods, key))])
                snap.addAction(act)
                a[f"view_{side}"] = act
        view.addSeparator()
        view.addActions([a["wireframe"], a["gizmos"]])
        a["ground"] = self._action("Ground &Grid", self._set_ground_visible, None,
                                   "A grid on the floor under the model", checkable=True)
        a["ground"].setChecked(True)
        view.addAction(a["ground"])
        a["axes"] = self._action("&Axes Gizmo", self._set_axes_visible, None,
                                 "The axes in the corner: click a ball to look along its axis",
                                 checkable=True)
        a["axes"].setChecked(True)
        view.addAction(a["axes"])
        a["section"] = self._action("&Section Plane", self.set_section_plane, "Shift+S",
                                    "Cut the model with a plane and show its exact section",
                                    checkable=True)
        view.addAction(a["section"])
        view.addSeparator()
        view.addAction(a["play"])

        help_menu = mb.addMenu("&Help")
        a["shortcuts"] = self._action("&Shortcuts", self.show_shortcuts, "F1")
        help_menu.addAction(a["shortcuts"])
        help_menu.addAction("&About Marble", self._about)

        top = QToolBar("File", self)
        top.setObjectName("file")
        top.setMovable(False)
        top.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonIconOnly)
        for name in ACTION_ICON_KINDS:
            act = a[name]
            act.setIcon(action_icon(name))
            if name not in ("undo", "redo"):  # those tooltips follow the undo text
                keys = act.shortcut().toString(QKeySequence.SequenceFormat.NativeText)
                label = act.text().replace("&", "").rstrip("…")
                act.setToolTip(f"{label} ({keys})" if keys else label)
        top.addActions([a["new"], a["open"], a["save"]])
        top.addSeparator()
        top.addActions([undo, redo])
        top.addSeparator()
        top.addActions([a["frame"], a["reset_camera"], a["wireframe"], a["gizmos"]])
        top.addSeparator()
        top.addActions([a["screenshot"], a["export"]])
        self.addToolBar(Qt.ToolBarArea.TopToolBarArea, top)

    # -- document -> view -------------------------------------------------------------------

    def _on_document(self, _doc: Document, reason: str) -> None:
        if reason == "path":
            self._update_title()
            return
        self._refresh(reset=reason == "reset")
        if reason == "reset":
            self.undo_stack.clear()
        self._autosave_timer.start()
        self.remesh.schedule()

    def _refresh(self, reset: bool = False) -> None:
        session = self.document.session
        self._stop_play()
        try:
            rebuilt = self.engine.set_session(session)
        except Exception as exc:  # noqa: BLE001 - a bad mesh must not take the app down
            self.report_error("Cannot evaluate the model", one_line(exc))
            return
        if rebuilt or reset:
            self._show_engine_mesh()
            self._show_ground()
        else:
            self.view.update_points(self.engine.points, self.engine.normals)
            self.view.set_embedded(self.engine.cullable_faces())  # edits may fold a surface
        n = len(session.steps)
        self.timeline.blockSignals(True)
        self.timeline.setRange(0, n)
        self.timeline.setValue(n)
        self.timeline.blockSignals(False)
        self._timeline_text(n)
        if self._selected >= n:
            self._selected = n - 1
        self.history.set_session(session, select=self._selected)
        self._show_selection()
        if reset:
            self.view.apply_view(session.view)
        self._update_title()
        self._update_status(force=True)
        self.view.render()

    #: What the empty scene says.
    EMPTY_HINT = "Press D and drag to drop paint, P to add a shape"

    def _show_ground(self) -> None:
        """The ground grid under the objects at rest (a unit scene when empty) and, in an
        empty scene, the hint."""
        e = self.engine
        empty = e.scene is None or not e.scene.objects
        rest = getattr(e, "rest", None)
        bounds = (np.array([[-1.0, -1, -1], [1, 1, 1]]) if empty or rest is None or not len(rest)
                  else np.array([rest.min(axis=0), rest.max(axis=0)]))
        self.view.set_ground(bounds)
        self.view.set_hint(self.EMPTY_HINT if empty else None)

    def _set_axes_visible(self, on: bool) -> None:
        self.axes.set_enabled(bool(on))
        self.view.render()

    def _set_ground_visible(self, on: bool) -> None:
        self.view.show_ground = bool(on)
        self._show_ground()
        self.view.render()

    def _show_engine_mesh(self, visible: np.ndarray | None = None) -> None:
        e = self.engine
        self.view.set_mesh(e.points, e.faces, e.colors, e.normals, visible,
                           closed=e.closed_faces, embedded=e.cullable_faces())

    def _update_title(self) -> None:
        self.setWindowTitle(f"Marble — {printable(self.document.title)}[*]")
        self.setWindowModified(self.document.dirty)

    def _update_status(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_status < 0.2:
            return
        self._last_status = now
        e = self.engine
        narrow = self.width() < self.STATUS_WIDE[1]  # short labels leave room for messages
        self.mesh_label.setText((f"{e.n_faces:,} faces" if narrow else
                                 f"{e.n_vertices:,} vertices · {e.n_faces:,} faces")
                                + (" · refining" if e.refining else
                                   " · remeshed" if e.remeshed else ""))
        vol, rest = e.volumes()
        if rest:
            change = f"({(vol / rest - 1) * 100:+.3f}%)"
            self.volume_label.setText(f"volume {vol:.5g} {change}" if narrow else
                                      f"volume {vol:.5g} / rest {rest:.5g} {change}")
        else:
            self.volume_label.setText("volume —")
        self.eval_label.setText(f"eval {e.stats.deform * 1e3:.1f} ms "
                                f"+ normals {e.stats.normals * 1e3:.1f} ms")
        self.device_label.setText(e.device_name)
        self.mesh_label.setToolTip(f"{self.eval_label.text()} on {e.device_name}")
        volume = (f"volume {vol:.6g} / rest {rest:.6g}: closed objects now and at rest (every "
                  f"tool preserves volume)" if rest else "no closed object")
        self.volume_label.setToolTip(
            f"{volume}\n{self.mesh_label.text()}\n{self.mesh_label.toolTip()}")

    # -- commands -----------------------------------------------------------------------------

    def push(self, after: Session, text: str, merge_key: Any = None) -> None:
        """Apply ``after`` as one undoable command (its resolution fixed, see
        :func:`~app.gui.document.with_resolution`)."""
        scene = self.engine.scene
        if len(after.steps) > MAX_STEPS:  # a longer history could not be opened again
            self.statusBar().showMessage(
                f"{text}: refused, a session holds at most {MAX_STEPS:,} steps", 8000)
            return
        after = with_resolution(after, scene.max_edge if scene is not None and scene.objects
                                else None)
        if _object_count(after) != _object_count(self.document.session):
            try:  # a new object must keep the scene within what the commands accept
                check_scene(after, remesh=False)
            except ValueError as exc:  # SessionError: the budget, a size past the limit
                self.report_error(f"Cannot {text}", one_line(exc))
                return
        if self.timeline.value() != self.timeline.maximum():
            self.timeline.setValue(self.timeline.maximum())
        self.undo_stack.push(SessionCommand(self.document, after, text, merge_key))

    def _commit_drag(self, step: Any) -> None:
        self._selected = len(self.document.session.steps)
        self.push(append_step(self.document.session, step), f"add {step.type}")

    def _moved(self) -> None:
        if self.view.lod_shown:
            self._settle_timer.start()  # restarted by every move: fires on a pause

    def _drag_ended(self) -> None:
        self._settle_timer.stop()
        self._show_selection()
        self.remesh.interaction_ended()

    def toggle_step(self, index: int, enabled: bool) -> None:
        """Enable or disable ``steps[index]`` (undoable)."""
        session = self.document.session
        if 0 <= index < len(session.steps) and session.steps[index].enabled != enabled:
            self.push(set_enabled(session, index, enabled),
                      f"{'enable' if enabled else 'disable'} step {index + 1}")

    def move_step(self, src: int, dst: int) -> None:
        """Move ``steps[src]`` to ``dst`` (undoable)."""
        session = self.document.session
        if src != dst and 0 <= src < len(session.steps):
            self._selected = dst
            self.push(move_step(session, src, dst), f"move step {src + 1}")

    def delete_step(self, index: int) -> None:
        """Remove ``steps[index]`` (undoable)."""
        session = self.document.session
        if 0 <= index < len(session.steps):
            self._selected = min(index, len(session.steps) - 2)
            self.push(remove_step(session, index), f"delete step {index + 1}")

    def _step_edited(self, index: int, step: Any, token: Any) -> None:
        session = self.document.session
        if 0 <= index < len(session.steps):
            self.push(replace_step(session, index, step), f"edit step {index + 1}",
                      merge_key=("edit", token))

    # -- selection, tools -----------------------------------------------------------------

    def _step_selected(self, row: int) -> None:
        self._selected = row
        self._show_selection()

    def select_step(self, index: int) -> None:
        """Select ``steps[index]`` in the history (shows its gizmo and parameters)."""
        self.history.setCurrentRow(index)
        self._selected = index
        self._show_selection()

    def _show_selection(self) -> None:
        session = self.document.session
        kind = self.controller.kind
        if 0 <= self._selected < len(session.steps):
            self.properties.show_step(self._selected, session.steps[self._selected])
        elif kind and kind != "navigate":
            self.properties.show_defaults(kind, self.tool_settings[kind])
        else:
            self.properties.clear_selection()
        self._show_gizmos()
        self.view.render()

    def _show_gizmos(self, upto: int | None = None) -> None:
        """The selected step's gizmo, unless the timeline shows the model before that step
        (``upto``: steps shown; ``None``: all)."""
        session = self.document.session
        i = self._selected
        if 0 <= i < len(session.steps) and (upto is None or i < upto):
            r = self.controller.scene_radius()
            self.view.set_gizmos(gizmos_of(session.steps[i], r, self.view.bounds(),
                                           self.view.view_direction()), scale=r)
        else:
            self.view.set_gizmos([])

    def set_tool(self, kind: str, primitive: str | None = None) -> None:
        """Choose a palette tool (``"navigate"``: none, the mouse moves the camera)."""
        if kind not in TOOL_BY_KIND:
            raise ValueError(f"unknown tool {kind!r}")
        if primitive is not None:
            self.tool_settings["object"]["kind"] = primitive
        self.controller.kind = None if kind == "navigate" else kind
        self.tool_actions[kind].setChecked(True)
        self.plotter.setCursor(Qt.CursorShape.ArrowCursor if kind == "navigate"
                               else Qt.CursorShape.CrossCursor)
        if kind != "navigate":
            self.history.clearSelection()
            self.history.setCurrentRow(-1)
            self._selected = -1
        self._show_selection()
        info = TOOL_BY_KIND[kind]
        self.statusBar().showMessage(f"{info.label}: {info.tip}", 6000)

    def cancel_drag(self) -> None:
        """Esc: cancel the drag in progress (the history is unchanged)."""
        if self.controller.cancel():
            self.style_.drag_cancelled()
            self.statusBar().showMessage("drag cancelled", 3000)

    def _on_frame(self, times: FrameTimes) -> None:
        self._update_status()
        self.frame_rendered.emit()
        self._moved()
        self.remesh.drag_moved()

    def _set_gizmos_visible(self, on: bool) -> None:
        self.view.show_gizmos = bool(on)
        self._show_selection()

    # -- timeline and play --------------------------------------------------------------------

    def _timeline_text(self, k: int) -> None:
        n = len(self.document.session.steps)
        self.timeline_label.setText("all steps" if k >= n else f"after step {k} of {n}")

    def _timeline_changed(self, k: int) -> None:
        self._timeline_text(k)
        if self.controller.active:
            self.controller.cancel()
        self.show_upto(k)

    def show_upto(self, k: int | None, grow: float = 1.0) -> None:
        """Show the model after ``steps[:k]`` (non-destructive; ``None``: everything)."""
        e = self.engine
        points, mask = e.view_upto(k, grow)
        self.view.set_visible(mask, points, e.colors, e.normals)
        self._show_gizmos(k)
        self.view.render()
        self._update_status()

    def toggle_play(self) -> None:
        """Play the history (each step grows from zero to full strength), or stop."""
        if self.playback.playing:
            self._stop_play()
            self.show_upto(None)
            return
        if not self.playback.start(len(self.document.session.steps)):
            return
        self.play_button.setText("■ Stop")
        self.view.set_interactive(True, lod=False)  # every frame of Play in full
        self._play_timer.start()

    @property
    def playing(self) -> bool:
        """Play is running."""
        return self.playback.playing

    FRAMES_PER_STEP = 14

    def _play_tick(self) -> None:
        if not self.playback.playing:
            return
        frame = self.playback.tick(len(self.document.session.steps))
        if frame is None:
            self._stop_play()
            self.show_upto(None)
            return
        self.timeline.blockSignals(True)
        self.timeline.setValue(frame.upto)
        self.timeline.blockSignals(False)
        self._timeline_text(frame.upto)
        self.show_upto(frame.upto, grow=frame.grow)

    def _stop_play(self) -> None:
        self.playback.stop()
        if not self._play_timer.isActive():  # Play's controls show Play already
            return
        self._play_timer.stop()
        self.play_button.setText("▶ Play")
        self.view.set_interactive(False)
        self.timeline.blockSignals(True)
        self.timeline.setValue(self.timeline.maximum())
        self.timeline.blockSignals(False)
        self._timeline_text(self.timeline.maximum())
        self.remesh.interaction_ended()  # a remesh that finished during Play is shown now

    # -- remeshing ------------------------------------------------------------------------

    def _remesh_activity(self, busy: bool, fraction: float, message: str) -> None:
        # The first use in an environment compiles the remesher first (tens of seconds): the
        # bar says so instead of sitting at 0 %.
        compiling = self.remesh.compiling
        self.remesh_bar.setFormat("compiling…" if compiling else "remesh %p%")
        if self.remesh_bar.isHidden() == busy:  # the bar takes room from the message
            self.remesh_bar.setVisible(busy)
            self.remesh_cancel.setVisible(busy)
            self._fit_message(self.statusBar().currentMessage())
        self.remesh_bar.setValue(int(round(fraction * 100)) if busy else 0)
        self.remesh_bar.setToolTip("compiling the remesher (once per installation; the remesh "
                                   "follows)" if compiling else message)

    def _remesh_shown(self) -> None:
        self._show_engine_mesh()
        self.view.render()
        self._update_status(force=True)

    def _preview_remesh_shown(self, step: Any) -> None:
        self._show_engine_mesh()
        points = self.engine.preview_tool(step.tool())
        self.view.update_points(points, self.engine.normals)
        self.view.render()
        self._update_status(force=True)

    # -- files --------------------------------------------------------------------------------

    def new_session(self) -> None:
        """File → New (asks about unsaved changes)."""
        if not self._maybe_save():
            return
        self.recovery.discard()
        self.document.reset(Session.new(metadata={"title": "Untitled"}), None)

    def open_dialog(self) -> None:
        """File → Open…"""
        if not self._maybe_save():
            return
        path, _ = QFileDialog.getOpenFileName(self, "Open session", self._last_dir(),
                                              "Marble sessions (*.marble.json *.json)")
        if path:
            self.open_file(path, ask=False)

    def open_file(self, path: str | Path, ask: bool = True, allow_outside: bool = False) -> bool:
        """Open a session file; a bad file shows a message and changes nothing.

        A session that names mesh files outside its folder opens only after
        :meth:`confirm_outside_meshes` (or with ``allow_outside``, ``marble gui
        --allow-outside``); no mesh is read before that.
        """
        if ask and not self._maybe_save():
            return False
        p = Path(path)
        try:
            session = load_session(p, allow_outside=True)
            outside = outside_mesh_paths(session)
            if not outside:  # later edits are held to the folder again
                session = session.located(session.base_dir, allow_outside=False)
            elif not (allow_outside or self.confirm_outside_meshes(p, outside)):
                return False
            # What the commands check (sizes, the scene budget, mesh files), then the scene
            # itself, before switching: a bad file changes nothing.
            checked = check_scene(session, remesh=False)
            self.engine.try_session(session, checked.meshes)
        except Exception as exc:  # noqa: BLE001 - SessionError, MeshError, OSError...
            self.report_error("Cannot open session", one_line(exc))
            return False
        self.recovery.discard()
        self._selected = -1
        self.document.reset(session, p)
        self._add_recent(p)
        return True

    def confirm_outside_meshes(self, path: Path, outside: list[str]) -> bool:
        """Ask before opening a session that reads mesh files outside its folder.

        A shared session could otherwise read any mesh on this computer into an export (as
        Blender asks before running a file's scripts). Returns True for "Open anyway".
        """
        shown = "\n".join(f"  {printable(p)}" for p in outside[:10])
        more = f"\n  ... and {len(outside) - 10} more" if len(outside) > 10 else ""
        box = QMessageBox(
            QMessageBox.Icon.Warning, "Open session?",
            f"{printable(path.name)} reads mesh files outside its folder:\n{shown}{more}\n\n"
            "Open it only if you trust where it came from.", QMessageBox.StandardButton.NoButton,
            self)
        box.setTextFormat(Qt.TextFormat.PlainText)  # the paths are the file's text
        open_button = box.addButton("Open anyway", QMessageBox.ButtonRole.AcceptRole)
        box.addButton(QMessageBox.StandardButton.Cancel)
        box.setDefaultButton(QMessageBox.StandardButton.Cancel)
        self._message_box = box
        box.exec()
        return box.clickedButton() is open_button

    def save(self) -> bool:
        """File → Save (Save As when the document has no file)."""
        if self.document.path is None:
            return self.save_as_dialog()
        return self.save_to(self.document.path)

    def save_as_dialog(self) -> bool:
        """File → Save As…"""
        path, _ = QFileDialog.getSaveFileName(self, "Save session", self._last_dir(),
                                              "Marble sessions (*.marble.json)")
        if not path:
            return False
        if not path.endswith(".json"):
            path += ".marble.json"
        return self.save_to(path)

    def save_to(self, path: str | Path) -> bool:
        """Save the session (and the current camera) to ``path``."""
        try:
            self.document.save(path, view=self.current_view())
        except (OSError, ValueError) as exc:
            self.report_error("Cannot save", one_line(exc))
            return False
        self.recovery.discard()
        self._add_recent(Path(path))
        self.statusBar().showMessage(f"saved {path}", 4000)
        return True

    def current_view(self) -> View:
        """The camera as a session ``view``."""
        cam = self.plotter.camera
        focal = np.asarray(cam.focal_point, dtype=np.float64)
        position = np.asarray(cam.position, dtype=np.float64)
        # A camera zoomed out past the format's coordinate bound is saved nearer along its
        # line of sight: the file must open again (the view looks the same way).
        reach = float(np.abs(position).max())
        bound = MAX_VIEW_COORDINATE
        if reach > 0.99 * bound and float(np.abs(focal).max()) < 0.5 * bound:
            d = position - focal
            scale = (0.5 * bound) / max(float(np.abs(d).max()), 1e-300)
            position = focal + d * min(scale, 1.0)
        return View(position=[round(float(x), 6) for x in position],
                    focal_point=[round(float(x), 6) for x in focal],
                    up=[round(x, 6) for x in cam.up], view_angle=round(cam.view_angle, 4),
                    parallel=bool(cam.parallel_projection))

    def reset_camera(self) -> None:
        """The session's view, or a framing three-quarter view."""
        self.view.apply_view(self.document.session.view)
        self.view.render()

    def snap_view(self, name: str) -> None:
        """Look from the front, back, right, left, top or bottom (numpad 1/3/7, Ctrl: opposite)."""
        self.view.snap_view(name)

    def _last_dir(self) -> str:
        """Where the session dialogs start: the session's folder, else the last one used, else
        home (never the bundled demos' folder: saving over a demo loses it at the next update)."""
        p = self.document.path
        if p is not None and not _bundled(p):
            return str(p.parent)
        last = self.settings.value("last_dir", "")
        if last and Path(str(last)).is_dir() and not _bundled(Path(str(last)) / "x"):
            return str(last)
        return str(Path.home())

    def output_path(self, suffix: str, pictures: bool = True) -> str:
        """The default file of a screenshot, mesh or film dialog: the session's name and folder,
        or, for a new scene or a bundled demo, ``~/Pictures`` (home without one)."""
        p = self.document.path
        stem = (p.name.removesuffix(".json").removesuffix(".marble") if p is not None
                else "marble")
        if p is not None and not _bundled(p):
            folder = p.parent
        else:
            pics = Path.home() / "Pictures"
            folder = pics if pictures and pics.is_dir() else Path.home()
        return str(folder / f"{stem}{suffix}")

    def recent_files(self) -> list[str]:
        """Recently opened or saved sessions (newest first)."""
        value = self.settings.value("recent", [])
        if isinstance(value, str):
            value = [value]
        return [str(v) for v in (value or [])]

    def _add_recent(self, path: Path) -> None:
        p = str(Path(path).resolve())
        items = [p] + [r for r in self.recent_files() if r != p]
        self.settings.setValue("recent", items[:MAX_RECENT])
        self.settings.setValue("last_dir", str(Path(p).parent))
        self._fill_recent()

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        recent = self.recent_files()
        for r in recent:
            self.recent_menu.addAction(Path(r).name, lambda r=r: self.open_file(r))
        self.recent_menu.setEnabled(bool(recent))

    def import_dialog(self) -> None:
        """File → Import Mesh…"""
        path, _ = QFileDialog.getOpenFileName(self, "Import mesh", self._last_dir(),
                                              "Meshes (*.obj *.ply *.stl *.vtp *.vtk *.glb)")
        if path:
            self.import_mesh(path)

    def import_mesh(self, path: str | Path) -> bool:
        """Add a mesh file as an object step; a bad mesh shows a message and adds nothing."""
        from marble_core.mesh_io import read_mesh

        p = Path(path).resolve()
        session = self.document.session
        try:
            read_mesh(p)
            base = session.base_dir
            rel = Path(os.path.relpath(p, os.path.realpath(base))) if base is not None else None
            if rel is not None and not rel.as_posix().startswith("../"):
                step = ObjectStep(shape=MeshShape(path=rel.as_posix()))
            else:  # the user chose this file: it may lie outside the session's folder
                step = ObjectStep(shape=MeshShape(path=str(p)))
                if base is not None:
                    session = session.located(base, allow_outside=True)
            after = append_step(session, step)
        except Exception as exc:  # noqa: BLE001 - MeshError, OSError, validation
            self.report_error("Cannot import mesh", one_line(exc))
            return False
        self._selected = len(after.steps) - 1
        self.push(after, f"import {p.name}")
        return True

    # -- recovery ---------------------------------------------------------------------------

    def autosave(self) -> Path | None:
        """Write the committed session to the recovery file (or remove it when clean)."""
        if not self.document.dirty:
            self.recovery.discard()
            return None
        try:
            path = self.recovery.write(self.document.session, self.document.path)
        except OSError as exc:
            self.statusBar().showMessage(f"autosave failed: {exc}", 8000)
            return None
        self.autosaved.emit(str(path))
        return path

    def recover(self, entry: RecoveryEntry) -> bool:
        """Open a recovery file; it is kept (and updated) until the user saves or discards."""
        try:
            session = entry.load()
        except (OSError, SessionError) as exc:
            self.report_error("Cannot recover", one_line(exc))
            return False
        self.recovery.adopt(entry)
        self.document.reset(session, entry.original, dirty=True)
        return True

    # -- export -------------------------------------------------------------------------------

    def screenshot_dialog(self) -> None:
        """File → Screenshot… (size presets, custom size, transparent background)."""
        dialog = ScreenshotDialog(self, self.plotter.window_size)
        if dialog.exec() != QDialog.DialogCode.Accepted:
            return
        path, _ = QFileDialog.getSaveFileName(self, "Save screenshot", self.output_path(".png"),
                                              "PNG images (*.png)")
        if path:
            if not path.lower().endswith(".png"):
                path += ".png"
            self.save_screenshot(path, dialog.size(), dialog.transparent.isChecked())

    def save_screenshot(self, path: str | Path, size: tuple[int, int] | None = None,
                        transparent: bool = False) -> Path | None:
        """Render the current view to a PNG of ``size`` (default: the viewport's size)."""
        import pyvista as pv

        from marble_core.render import apply_look, write_png_atomic

        w, h = size or tuple(self.plotter.window_size)
        off = pv.Plotter(off_screen=True, window_size=[int(w), int(h)], lighting="none")
        try:
            off.render_window.SetMultiSamples(8)
            apply_look(off, background=not transparent)
            self.view.add_copy_to(off)
            self.section.add_copy_to(off)
            off.camera = self.plotter.camera.copy()
            off.renderer.ResetCameraClippingRange()
            image = off.screenshot(None, transparent_background=transparent, return_img=True)
            out = write_png_atomic(np.asarray(image), Path(path))
        except Exception as exc:  # noqa: BLE001 - OpenGL or file errors
            self.report_error("Cannot save screenshot", one_line(exc))
            return None
        finally:
            off.close()
        self.statusBar().showMessage(f"wrote {path} ({w}×{h})", 4000)
        return out

    def export_format(self) -> str:
        """The suffix the export dialog starts with: the format last exported (UI state, kept
        in QSettings), else OBJ."""
        value = str(self.settings.value("export_format", ".obj") or ".obj")
        return value if value in EXPORT_FILTERS else ".obj"

    def export_dialog(self) -> None:
        """File → Export Mesh… (the default name and the selected filter name one format)."""
        suffix = self.export_format()
        path, chosen = QFileDialog.getSaveFileName(self, "Export mesh",
                                                   self.output_path(suffix, pictures=False),
                                                   ";;".join(EXPORT_FILTERS.values()),
                                                   EXPORT_FILTERS[suffix])
        if not path:
            return
        if Path(path).suffix.lower() not in EXPORT_FILTERS:
            # A name typed without a known suffix gets the chosen filter's; a typed one wins.
            path += next((s for s, f in EXPORT_FILTERS.items() if f == chosen), suffix)
        self.export_mesh(path)

    def export_mesh(self, path: str | Path) -> Path | None:
        """Write the current model (as remeshed) to ``path`` (format by suffix)."""
        from marble_core.export import export_scene_mesh

        p = Path(path)
        if p.suffix.lower() not in EXPORT_FILTERS:
            self.report_error("Cannot export", f"{p.name}: use one of "
                              + ", ".join(EXPORT_FILTERS))
            return None
        try:
            self.engine.evaluate_committed()
            export_scene_mesh(self.engine.scene_mesh(), p)
        except Exception as exc:  # noqa: BLE001
            self.report_error("Cannot export", one_line(exc))
            return None
        self.settings.setValue("export_format", p.suffix.lower())
        self.statusBar().showMessage(f"wrote {p}", 4000)
        return p

    # -- animation, variations ----------------------------------------------------------------

    def _build_animation_and_variations(self) -> None:
        """The Variations dock (View → Variations) and the Export Animation dialog's slot."""
        from .variations_panel import VariationsPanel

        self._animation_dialog: Any = None
        self.variations = VariationsPanel()
        self.variations.variant_chosen.connect(self.apply_variation)
        dock = self.variations_dock = QDockWidget("Variations", self)
        dock.setObjectName("dock_variations")
        dock.setWidget(self.variations)
        # The side panels own the bottom-right corner: the variations strip never takes the
        # history's height, so closing it has nothing to give back.
        self.setCorner(Qt.Corner.BottomRightCorner, Qt.DockWidgetArea.RightDockWidgetArea)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        dock.hide()
        dock.visibilityChanged.connect(self.variations.set_active)
        act = self.actions_by_name["variations"] = dock.toggleViewAction()
        act.setText("&Variations")
        act.setShortcut(QKeySequence("Ctrl+Shift+V"))
        act.setStatusTip("Thumbnails of variants of the session; click one to use it")
        self.addAction(act)
        self.view_menu.addSeparator()
        self.view_menu.addAction(act)
        self.document.subscribe(self._variations_follow)
        self._variations_follow(self.document, "session")

    def _variations_follow(self, doc: Document, reason: str) -> None:
        if reason != "path":
            self.variations.set_session(doc.session, doc.revision)

    def apply_variation(self, session: Session, index: int) -> None:
        """Make a variant the current session (one undoable step)."""
        self._selected = -1
        self.push(session, f"apply variation {index + 1}")

    def animation_dialog(self) -> Any:
        """File → Export Animation… (non-modal; renders the committed session)."""
        from .animation_dialog import AnimationDialog

        if self._animation_dialog is None:
            stem = self.document.title.replace("/", "_") or "animation"
            self._animation_dialog = AnimationDialog(
                self, session_provider=lambda: self.document.session,
                view_provider=self.current_view,
                default_path=Path(self.output_path(".mp4")).with_name(f"{stem}.mp4"))
        dialog = self._animation_dialog
        dialog.show()
        dialog.raise_()
        dialog.activateWindow()
        return dialog

    # -- section plane ----------------------------------------------------------------------

    def set_section_plane(self, on: bool) -> None:
        """View → Section Plane: clip the model at a draggable plane, show its exact section."""
        self.actions_by_name["section"].setChecked(bool(on))
        self.section.set_enabled(bool(on))

    # -- messages, help -----------------------------------------------------------------------

    def report_error(self, title: str, text: str) -> None:
        """Show a clear, non-blocking message box (also kept in ``self.errors``)."""
        self.errors.append(f"{title}: {text}")
        box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok,
                          self)
        box.setTextFormat(Qt.TextFormat.PlainText)  # messages quote names from files
        box.setWindowModality(Qt.WindowModality.WindowModal)
        box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        box.open()
        self._message_box = box

    def _backend_failed(self, message: str) -> None:
        self.report_error("OpenCL failed", message)
        self.device_label.setText(self.engine.device_name)

    def shortcut_table(self) -> list[tuple[str, str]]:
        """(action, shortcut) of every action with a shortcut (the Help → Shortcuts sheet)."""
        rows = []
        for act in self.actions():
            seq = act.shortcut().toString(QKeySequence.SequenceFormat.NativeText)
            if seq:
                rows.append((act.text().replace("&", "").rstrip("…"), seq))
        rows.append(("Delete step (history list)", "Del"))
        rows.append(("Orbit / pan / zoom (Navigate)", "left / middle / wheel"))
        return rows

    def show_shortcuts(self) -> QDialog:
        """Help → Shortcuts."""
        dialog = QDialog(self)
        dialog.setWindowTitle("Marble shortcuts")
        rows = self.shortcut_table()
        table = QTableWidget(len(rows), 2, dialog)
        table.setHorizontalHeaderLabels(["Action", "Shortcut"])
        for i, (name, seq) in enumerate(rows):
            table.setItem(i, 0, QTableWidgetItem(name))
            table.setItem(i, 1, QTableWidgetItem(seq))
        table.horizontalHeader().setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        table.verticalHeader().hide()
        lay = QVBoxLayout(dialog)
        lay.addWidget(table)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(dialog.reject)
        lay.addWidget(buttons)
        dialog.resize(460, 560)
        dialog.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        dialog.open()
        return dialog

    def _about(self) -> None:
        QMessageBox.about(self, "About Marble",
                          "Marble: marbling-based creative modelling.\n"
                          "Every tool is a closed-form, volume-preserving bijection.")

    # -- closing ------------------------------------------------------------------------------

    def _ask_save_changes(self) -> str:
        answer = QMessageBox.question(
            self, "Unsaved changes",
            f"Save the changes to {self.document.title} before closing?",
            QMessageBox.StandardButton.Save | QMessageBox.StandardButton.Discard
            | QMessageBox.StandardButton.Cancel, QMessageBox.StandardButton.Save)
        return {QMessageBox.StandardButton.Save: "save",
                QMessageBox.StandardButton.Discard: "discard"}.get(answer, "cancel")

    def _maybe_save(self) -> bool:
        """Ask about unsaved changes; False when the user cancelled."""
        if not self.document.dirty:
            return True
        answer = self.ask_save_changes()
        if answer == "save":
            return self.save()
        if answer == "discard":
            self.recovery.discard()
            return True
        return False

    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802 - Qt API
        if self._closing:
            event.accept()
            return
        if not self._maybe_save():
            event.ignore()
            return
        self.shutdown()
        event.accept()

    def shutdown(self) -> None:
        """Stop timers and the worker, close the plotter (idempotent)."""
        if self._closing:
            return
        self._closing = True
        self._stop_play()
        for timer in (self._autosave_timer, self._play_timer, self._settle_timer):
            timer.stop()
        self.remesh.stop()
        self.proxies.shutdown()
        self.variations.shutdown()
        if self._animation_dialog is not None:
            self._animation_dialog.shutdown()
        if self._message_box is not None:
            try:
                self._message_box.close()
            except RuntimeError:
                pass
        self.settings.setValue("geometry", self.saveGeometry())
        self.section.shutdown()
        self.axes.close()
        self.plotter.close()


class ScreenshotDialog(QDialog):
    """Screenshot options: a size preset or a custom size, transparent background."""

    def __init__(self, parent: QWidget | None, current: Any) -> None:
        super().__init__(parent)
        self.setWindowTitle("Screenshot")
        form = QFormLayout(self)
        self.preset = QComboBox()
        self.current = (int(current[0]), int(current[1]))
        for name, size in SCREENSHOT_PRESETS:
            shown = size or self.current
            self.preset.addItem(f"{name}" + ("" if name == "Custom" else
                                             f" ({shown[0]} × {shown[1]})"), shown)
        self.width_box = QSpinBox()
        self.height_box = QSpinBox()
        for box in (self.width_box, self.height_box):
            box.setRange(16, 8192)
        self.width_box.setValue(self.current[0])
        self.height_box.setValue(self.current[1])
        self.transparent = QCheckBox("Transparent background")
        self.preset.currentIndexChanged.connect(self._preset)
        form.addRow("Size", self.preset)
        form.addRow("Width", self.width_box)
        form.addRow("Height", self.height_box)
        form.addRow("", self.transparent)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok
                                   | QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        form.addRow(buttons)
        self._preset(0)

    def _preset(self, i: int) -> None:
        custom = self.preset.itemText(i).startswith("Custom")
        w, h = self.preset.itemData(i)
        if not custom:
            self.width_box.setValue(w)
            self.height_box.setValue(h)
        self.width_box.setEnabled(custom)
        self.height_box.setEnabled(custom)

    def size(self) -> tuple[int, int]:  # type: ignore[override]
        """The chosen size in pixels."""
        return int(self.width_box.value()), int(self.height_box.value())
