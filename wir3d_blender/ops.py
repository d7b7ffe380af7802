"""The add-on's settings (a PropertyGroup on the Scene) and its two operators.

``wir3d.abstract`` exports the active mesh object (:func:`.scene.export_object`), runs
``wir3d abstract FILE --preset P --curves N --up U --out DIR`` as a subprocess and imports the result
when it exits 0. Invoked from the panel it is a modal operator: a window-manager timer polls the
:class:`.job.Job` (Blender stays responsive), the latest line the command printed is shown in the status
bar and the panel, Esc stops the command, and a failure is reported with the command's ``wir3d: error:`` line.
Executed (``bpy.ops.wir3d.abstract()`` from a script, or in the background) it waits for the command.
``wir3d.import_result`` imports an existing result folder onto the active mesh object.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from .job import Job, command, find_executable
from .result import ResultError
from .scene import auto_up, export_object, import_result

__all__ = ["WIR3D_PG_settings", "WIR3D_OT_abstract", "WIR3D_OT_import_result"]

_UP_ITEMS = [("AUTO", "Auto", "The object's local axis that points up in the scene")] + [
    (k, k.replace("NEG_", "-"), f"The object's local {k.replace('NEG_', '-')} axis is up")
    for k in ("X", "Y", "Z", "NEG_X", "NEG_Y", "NEG_Z")]


class WIR3D_PG_settings(bpy.types.PropertyGroup):
    """``scene.wir3d``: what "Abstract" passes to the wir3d command."""

    preset: StringProperty(name="Preset", default="cpu",
                           description="A preset of wir3d's configs/ (cpu, quick, smoke, paper, ...)")
    curves: IntProperty(name="Curves", default=40, min=4, max=160, description="Number of strokes (--curves)")
    up: EnumProperty(name="Up", items=_UP_ITEMS, default="AUTO",
                     description="The mesh's up axis in the object's local coordinates (--up)")
    executable: StringProperty(name="wir3d", default="wir3d", subtype="FILE_PATH",
                               description="The wir3d command: a name on PATH or a path")
    out_dir: StringProperty(name="Result", default="", subtype="DIR_PATH",
                            description="The result folder (empty: a new temporary folder)")
    status: StringProperty(name="Status", default="", description="The latest line of the running command")
    running: BoolProperty(name="Running", default=False)


def up_value(settings, ob) -> str:
    """The ``--up`` value of ``settings.up`` for ``ob``."""
    return auto_up(ob) if settings.up == "AUTO" else settings.up.replace("NEG_", "-").lower()


def _status(context, text: str | None) -> None:
    ws = getattr(context, "workspace", None)
    if ws is not None:
        try:
            ws.status_text_set(text)
        except (RuntimeError, AttributeError):  # no window (background)
            pass
    for area in getattr(context.screen, "areas", []) if getattr(context, "screen", None) else []:
        area.tag_redraw()


class WIR3D_OT_import_result(bpy.types.Operator):
    """Import a wir3d result folder's strokes as Bézier curves on the active mesh object"""

    bl_idname = "wir3d.import_result"
    bl_label = "Import result"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(name="Result folder", subtype="DIR_PATH")
    filter_folder: BoolProperty(default=True, options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        ob = context.active_object
        target = ob if ob is not None and ob.type == "MESH" else None
        try:
            made = import_result(context, bpy.path.abspath(self.directory), target)
        except ResultError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        on = f" on {target.name}" if target is not None else ""
        self.report({"INFO"}, f"wir3d: imported {len(made['objects'])} strokes{on}")
        return {"FINISHED"}


class WIR3D_OT_abstract(bpy.types.Operator):
    """Abstract the active mesh object with wir3d (in the background) and import its strokes"""

    bl_idname = "wir3d.abstract"
    bl_label = "Abstract"
    bl_options = {"REGISTER"}

    _job: Job | None = None
    _timer = None

    @classmethod
    def poll(cls, context):
        ob = context.active_object
        return ob is not None and ob.type == "MESH" and not context.scene.wir3d.running

    def _start(self, context) -> bool:
        s = context.scene.wir3d
        ob = context.active_object
        exe = find_executable(s.executable)
        if exe is None:
            self.report({"ERROR"}, f"wir3d: error: the wir3d command '{s.executable}' is not on PATH "
                                   "(set its path in the panel)")
            return False
        out = bpy.path.abspath(s.out_dir) if s.out_dir else tempfile.mkdtemp(prefix=f"wir3d_{bpy.path.clean_name(ob.name)}_")
        self._tmp = tempfile.mkdtemp(prefix="wir3d_export_")
        try:
            mesh = export_object(context, ob, Path(self._tmp) / f"{bpy.path.clean_name(ob.name)}.obj")
            argv = command(exe, mesh, s.preset, s.curves, up_value(s, ob), out)
            self._job = Job(argv, cwd=self._tmp)
        except (OSError, RuntimeError) as e:  # the export failed, or the command cannot be started
            shutil.rmtree(self._tmp, ignore_errors=True)
            self.report({"ERROR"}, f"wir3d: error: {e}")
            return False
        self._out, self._target = out, ob.name
        s.running, s.status = True, "wir3d: starting"
        return True

    def _poll(self, context) -> int | None:
        job = self._job
        rc = job.poll()
        if job.latest and job.latest != context.scene.wir3d.status:
            context.scene.wir3d.status = job.latest
            _status(context, job.latest)
        return rc

    def _finish(self, context, rc: int | None) -> set[str]:
        s = context.scene.wir3d
        s.running = False
        _status(context, None)
        shutil.rmtree(getattr(self, "_tmp", ""), ignore_errors=True)
        if rc != 0:
            s.status = self._job.failure() if rc is not None else "wir3d: stopped"
            self.report({"ERROR"} if rc is not None else {"WARNING"}, s.status)
            return {"CANCELLED"}
        target = bpy.data.objects.get(self._target)
        try:
            made = import_result(context, self._out, target)
        except ResultError as e:
            s.status = f"wir3d: error: {e}"
            self.report({"ERROR"}, s.status)
            return {"CANCELLED"}
        s.status = f"wir3d: done: {len(made['objects'])} strokes from {self._out}"
        self.report({"INFO"}, s.status)
        return {"FINISHED"}

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        while (rc := self._poll(context)) is None:
            time.sleep(0.1)
        return self._finish(context, rc)

    def invoke(self, context, event):
        if not self._start(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._job.cancel()
            self._stop_timer(context)
            return self._finish(context, None)
        if event.type == "TIMER":
            rc = self._poll(context)
            if rc is not None:
                self._stop_timer(context)
                return self._finish(context, rc)
        return {"PASS_THROUGH"}

    def _stop_timer(self, context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None

    def cancel(self, context):  # Blender closes the window or file while the command runs
        if self._job is not None:
            self._job.cancel()
        self._stop_timer(context)
        context.scene.wir3d.running = False
        shutil.rmtree(getattr(self, "_tmp", ""), ignore_errors=True)

