"""Baking: freeze the result into shape keys so it plays back without the solver.

*Bake to Shape Key* copies the result key (the one Solve and Live write) into a new key.
*Bake Animation* solves every frame of a range through ``jobs`` (one solve at a time, each
frame warm-started from the previous frame's plastic state and shape unless *Continue Frame to
Frame* is off), keeps the shapes in memory and only when every frame is solved writes one key
per frame, keyframed to 1 on its frame and 0 on the neighbouring ones (linear, so subframes
blend two neighbouring frames; the first and last key hold before and after the range).
Cancelling or a failed frame writes nothing: the result key, the plastic state, the stretch
colors, Live and the current frame are put back as they were. A finished bake puts them back
too, with the result key at value 0 so the baked keys play alone, and Live switched off (it
would re-solve on top of the playback).
"""

import time

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import data, jobs
from .common import cancel_modal, leave_edit_mode, modal_tick, report_end, run_modal
from .state import session

BAKED = "plastic_deform_bake"  # Key datablock ID property: names of the keys of the last bake
_STATE_PROPS = (data.STATE, data.STATE_TRIS, *data.STATE_CONTINUATION, data.STATE_KEY,
                data.STATE_SHAPE)


def running(obj):
    """The Bake Animation in progress on ``obj``, if any."""
    return session.of(obj).bake


def result_key(obj):
    """The key the last solve wrote (``New Key per Solve`` adds one per solve), else the
    panel's result key; None when there is no such key yet."""
    keys = obj.data.shape_keys
    if keys is None:
        return None
    for name in (obj.data.get(data.STATE_KEY), obj.plastic_deform.key_name or "Plastic Deform"):
        key = keys.key_blocks.get(name) if name else None
        if key is not None and key != keys.reference_key:
            return key
    return None


def _coords32(key):
    co = np.empty(len(key.data) * 3, np.float32)
    key.data.foreach_get("co", co)
    return co


def _fcurves(id_block):
    """F-curves of ``id_block``'s action: ``action.fcurves`` before Blender 5.0, the slot's
    channelbag from 5.0 on (the legacy list is gone there)."""
    ad = id_block.animation_data
    action = ad.action if ad else None
    if action is None:
        return None
    if hasattr(action, "fcurves"):
        return action.fcurves
    from bpy_extras import anim_utils

    bag = anim_utils.action_get_channelbag_for_slot(action, ad.action_slot)
    return bag.fcurves if bag else None


class _Snapshot:
    """What the per-frame solves overwrite: the result key (``data.KeySnapshot``), the plastic
    state on the mesh and the stretch colors."""

    def __init__(self, obj):
        mesh = obj.data
        self.keys = data.KeySnapshot(obj, obj.plastic_deform.key_name or "Plastic Deform")
        self.props = {p: (np.array(mesh[p]) if p == data.STATE else mesh[p])
                      for p in _STATE_PROPS if p in mesh}
        attr = mesh.attributes.get(data.STRETCH)
        self.stretch = None
        if attr is not None and attr.domain == 'FACE' and attr.data_type == 'FLOAT_COLOR':
            self.stretch = np.empty(len(attr.data) * 4, np.float32)
            attr.data.foreach_get("color", self.stretch)

    @property
    def key_name(self):
        return self.keys.key_name

    def restore(self, obj, written, value=None):
        """Put everything back; ``written``: the key name the solves wrote (None if none did);
        ``value``: the result key's value instead of its old one."""
        mesh = obj.data
        if not self.keys.existing:
            self.keys.key_name = written
        for p in _STATE_PROPS:
            mesh.pop(p, None)
        for p, v in self.props.items():
            mesh[p] = v
        attr = mesh.attributes.get(data.STRETCH)
        if attr is not None and (self.stretch is None or len(attr.data) * 4 != len(self.stretch)):
            mesh.attributes.remove(attr)
            attr = None
        if self.stretch is not None:
            if attr is None:
                attr = mesh.attributes.new(data.STRETCH, 'FLOAT_COLOR', 'FACE')
            attr.data.foreach_set("color", self.stretch)
        self.keys.restore(obj, value)


class _Warm:
    """The panel's *Continue from Last Solve* set to ``value`` for one gather (None: as is)."""

    def __init__(self, obj, value):
        self.settings, self.value = obj.plastic_deform, value

    def __enter__(self):
        self.old = self.settings.warm_start
        if self.value is not None:
            self.settings.warm_start = self.value

    def __exit__(self, *_exc):
        self.settings.warm_start = self.old


class Bake:
    """One Bake Animation of one object. ``pump()`` (main thread) drives it: it pumps the
    frame's job and starts the next frame when it is done. ``state``: "running", then
    "finished", "cancelled" or "failed"; ``level``/``message`` for the report."""

    def __init__(self, obj, scene, frames, preview=False, warm=True):
        self.name, self.uid = obj.name, obj.session_uid
        self.scene = scene.name
        self.frames = list(frames)
        self.preview = preview  # the frames' iterates show in the result key while solving
        self.warm = warm  # frame to frame; else every frame starts from the rest shape
        self.frame = (scene.frame_current, scene.frame_subframe)
        self.index = 0  # frame being solved
        self.shapes, self.steps = [], []  # per solved frame: float32 coords, iterations
        self.job = None
        self.written = None  # result key name the jobs wrote into
        self.cancelled = False
        self.state, self.level, self.message = "running", 'INFO', ""
        self.keys = []  # names of the keys written by a finished bake
        self.started = time.perf_counter()
        self.snapshot = _Snapshot(obj)
        self.live = obj.plastic_deform.live
        keys = obj.data.shape_keys
        old = set(keys.get(BAKED, ())) if keys else ()
        # The previous bake plays on the timeline: silence it while the frames solve.
        self.muted = [k.name for k in (keys.key_blocks if keys else ())
                      if k.name in old and not k.mute]
        for name in self.muted:
            keys.key_blocks[name].mute = True
        session.record(self.uid).bake = self
        if self.live:
            obj.plastic_deform.live = False  # its handler would re-solve every frame set here
        self._next(obj)

    @property
    def done(self):
        return self.state != "running"

    def current(self):
        return self.frames[min(self.index, len(self.frames) - 1)]

    def progress(self):
        """One line for the status bar: frame, iteration of its solve."""
        it = self.job.history[-1]["index"] if self.job and self.job.history else 0
        cap = self.job.problem.settings.max_iters if self.job else 0
        return (f"Baking '{self.name}': frame {self.current()} ({self.index + 1} of "
                f"{len(self.frames)}), iteration {it} / {cap}. Esc cancels")

    def _scene(self):
        return bpy.data.scenes.get(self.scene)

    def _object(self):
        obj = data.object_of(self.uid, self.name)
        return obj if obj is not None and obj.type == 'MESH' else None

    def _next(self, obj):
        scene = self._scene()
        if scene is None:
            return self._end("failed", 'ERROR', f"Scene '{self.scene}' is gone; nothing was baked.")
        scene.frame_set(self.current())
        try:
            # The first frame continues from the last solve if the panel says so.
            with _Warm(obj, (True if self.index else None) if self.warm else False):
                self.job = jobs.start(obj, preview=self.preview, new_key=False)
        except data.PlasticError as err:
            self._end("failed", 'ERROR', f"Frame {self.current()}: {err} Nothing was baked.")

    def pump(self):
        """Advance (main thread). Returns True once the bake is done."""
        if self.done or not self.job.pump():
            return self.done
        job, self.job = self.job, None
        if self.cancelled or job.state == "cancelled":
            return self._end("cancelled", 'WARNING', f"Bake of '{self.name}' cancelled at frame "
                             f"{self.current()} ({self.index + 1} of {len(self.frames)}); "
                             "nothing was baked.")
        if job.state != "finished":
            return self._end("failed", job.level, f"Frame {self.current()}: {job.message} "
                             "Nothing was baked.")
        self.written = job.key
        self.shapes.append(np.asarray(job.result.vertices, np.float32).ravel())
        self.steps.append(jobs.steps(job.result))
        self.index += 1
        obj = self._object()
        if obj is None:
            return self._end("failed", 'ERROR', f"'{self.name}' was deleted; nothing was baked.")
        if self.index < len(self.frames):
            self._next(obj)
        else:
            self._write(obj)
        return self.done

    def cancel(self):
        """Ask to stop (Esc); the next ``pump()`` finishes the cancel."""
        self.cancelled = True
        if self.job is not None:
            self.job.cancel.set()

    def stop(self):
        """Cancel and wait for the running solve (the window closes, a file loads)."""
        self.cancel()
        if self.job is not None:
            self.job.stop()
        if not self.done:
            self.pump()
        if not self.done:
            self._end("cancelled", 'WARNING', f"Bake of '{self.name}' stopped; nothing was baked.")

    def _write(self, obj):
        """All frames solved: replace the previous bake's keys by one key per frame."""
        keys = obj.data.shape_keys
        fcurves = _fcurves(keys)
        for name in list(keys.get(BAKED, ())):
            key = keys.key_blocks.get(name)
            if key is None:
                continue
            fc = fcurves.find(key.path_from_id("value")) if fcurves is not None else None
            if fc is not None:
                fcurves.remove(fc)  # removing a shape key leaves its F-curve behind
            obj.shape_key_remove(key)
        base = self.written
        n = len(self.frames)
        for i, (frame, co) in enumerate(zip(self.frames, self.shapes)):
            key = obj.shape_key_add(name=f"{base} f{frame:04d}", from_mix=False)
            key.relative_key = keys.reference_key
            key.data.foreach_set("co", co)
            points = ([(frame - 1, 0.0)] * (i > 0) + [(frame, 1.0)]
                      + [(frame + 1, 0.0)] * (i < n - 1))
            for f, value in points:
                key.value = value
                key.keyframe_insert("value", frame=f)
            for p in _fcurves(keys).find(key.path_from_id("value")).keyframe_points:
                p.interpolation = 'LINEAR'
            self.keys.append(key.name)
        keys[BAKED] = self.keys
        total = sum(self.steps)
        self._end("finished", 'INFO', f"Baked frames {self.frames[0]}-{self.frames[-1]} of "
                  f"'{self.name}' into {n} shape keys ('{self.keys[0]}' ...), {total} iterations, "
                  f"{time.perf_counter() - self.started:.1f} s."
                  + (f" '{self.snapshot.key_name}' is at 0 so the bake plays alone."
                     if self.snapshot.key_name else "")
                  + (" Live is off (it would re-solve over the playback)." if self.live else ""))

    def _end(self, state, level, message):
        """Put back what the solves changed, the frame and (unless finished) Live and the
        previous bake."""
        self.state, self.level, self.message = state, level, message
        session.record(self.uid).bake = None
        obj = self._object()
        if obj is not None and not obj.data.is_editmode:
            self.snapshot.restore(obj, self.written, 0.0 if state == "finished" else None)
            if state != "finished":
                keys = obj.data.shape_keys
                for name in self.muted:
                    key = keys.key_blocks.get(name) if keys else None
                    if key is not None:
                        key.mute = False
                if self.live:
                    obj.plastic_deform.live = True
        scene = self._scene()
        if scene is not None:
            scene.frame_set(self.frame[0], subframe=self.frame[1])
        session.tell(self.uid, level, message)
        return True


class PLASTIC_DEFORM_OT_bake_shape_key(bpy.types.Operator):
    """Copy the current result into a new shape key (value 0) that later solves leave alone"""

    bl_idname = "plastic_deform.bake_shape_key"
    bl_label = "Bake to Shape Key"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Name", default="Plastic Bake",
                         description="Name of the new shape key (made unique if taken)")

    @classmethod
    def poll(cls, context):
        return data.mesh_for(context) is not None

    def execute(self, context):
        obj = data.mesh_for(context)
        leave_edit_mode(context, obj)
        if jobs.running(obj) is not None or running(obj) is not None:
            self.report({'ERROR'}, f"A solve is running on '{obj.name}'. Wait for it (or cancel "
                        "it), then bake.")
            return {'CANCELLED'}
        src = result_key(obj)
        if src is None:
            self.report({'ERROR'}, f"'{obj.name}' has no result to bake yet. Solve first (or "
                        "switch Live on).")
            return {'CANCELLED'}
        key = obj.shape_key_add(name=self.name or "Plastic Bake", from_mix=False)
        key.data.foreach_set("co", _coords32(src))
        key.relative_key = obj.data.shape_keys.reference_key
        key.value = 0.0  # at 1 it would add the same deformation again on top of the result
        obj.data.update()
        self.report({'INFO'}, f"Baked '{src.name}' of '{obj.name}' into '{key.name}' (value 0: "
                    f"raise it and lower '{src.name}' to use it).")
        return {'FINISHED'}


class PLASTIC_DEFORM_OT_bake_animation(bpy.types.Operator):
    """Solve every frame of the range (the landmark Empties may be animated) and keyframe one
    shape key per frame, so the deformation plays back without solving"""

    bl_idname = "plastic_deform.bake_animation"
    bl_label = "Bake Animation"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start", description="First frame to bake (default: the "
                             "scene's start frame)")
    frame_end: IntProperty(name="End", description="Last frame to bake (default: the scene's "
                           "end frame)")
    warm_start: BoolProperty(
        name="Continue Frame to Frame", default=True,
        description="Start each frame from the previous frame's result: coherent motion, the "
        "shape can depend on the path there. Off: every frame solves from the rest shape, "
        "exactly like a separate Solve of that frame")

    @classmethod
    def poll(cls, context):
        obj = data.mesh_for(context)
        return obj is not None and jobs.running(obj) is None and running(obj) is None

    def _begin(self, context, preview):
        obj = data.mesh_for(context)
        leave_edit_mode(context, obj)
        scene = context.scene
        for prop, value in (("frame_start", scene.frame_start), ("frame_end", scene.frame_end)):
            if not self.properties.is_property_set(prop):
                setattr(self, prop, value)
        if self.frame_end < self.frame_start:
            self.report({'ERROR'}, f"End frame {self.frame_end} is before start frame "
                        f"{self.frame_start}.")
            return None
        if jobs.running(obj) is not None or running(obj) is not None:
            self.report({'ERROR'}, f"A solve is running on '{obj.name}'. Wait for it (or cancel "
                        "it), then bake.")
            return None
        return Bake(obj, scene, range(self.frame_start, self.frame_end + 1), preview,
                    self.warm_start)

    def execute(self, context):
        bake = self._begin(context, preview=False)
        if bake is None:
            return {'CANCELLED'}
        while not bake.pump():
            time.sleep(0.005)
        return report_end(self, bake)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)  # no event loop: timers would never fire
        self.bake = self._begin(context, preview=True)
        if self.bake is None:
            return {'CANCELLED'}
        if self.bake.done:
            return report_end(self, self.bake)
        return run_modal(self, context)

    def modal(self, context, event):
        return modal_tick(self, context, event, self.bake, self.bake.cancel, self.bake.progress)

    def cancel(self, context):
        cancel_modal(self, context, self.bake, self.bake.progress)


def stop_all():
    """Stop every bake, putting its object back while it still exists (file load, unregister)."""
    for bake in session.each("bake"):
        bake.stop()


CLASSES = (PLASTIC_DEFORM_OT_bake_shape_key, PLASTIC_DEFORM_OT_bake_animation)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
