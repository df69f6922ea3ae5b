"""What the Solve and Bake Animation operators and Live share: leaving Edit Mode before they
read the mesh, the modal loop that pumps a running task (a ``jobs.Job`` or a ``bake.Bake``: both
have ``pump()``, ``stop()``, ``state``, ``level`` and ``message``) from a window timer, and
redrawing the 3D Viewports that show the progress."""

import bpy


def leave_edit_mode(context, obj):
    """Object Mode if ``obj`` is in Edit Mode (its edits reach the mesh data only then)."""
    if obj.data.is_editmode and context.object == obj:
        bpy.ops.object.mode_set(mode='OBJECT')


def run_modal(op, context):
    """Start ``op``'s modal loop: a 0.1 s timer (``op.timer``) sends it TIMER events."""
    wm = context.window_manager
    op.timer = wm.event_timer_add(0.1, window=context.window)
    wm.modal_handler_add(op)
    return {'RUNNING_MODAL'}


def modal_tick(op, context, event, task, cancel, progress=None):
    """``op.modal`` for ``task``: Esc calls ``cancel`` (the task stops promptly; a later tick
    ends it), each tick pumps the task, puts ``progress()`` in the status bar if given and
    redraws the 3D Viewports; once the task is done, the timer goes and ``op`` reports."""
    if event.type == 'ESC' and event.value == 'PRESS':
        cancel()
        return {'RUNNING_MODAL'}
    if event.type != 'TIMER':
        return {'PASS_THROUGH'}
    done = task.pump()
    if progress is not None:
        context.workspace.status_text_set(None if done else progress())
    redraw()
    if not done:
        return {'PASS_THROUGH'}
    context.window_manager.event_timer_remove(op.timer)
    return report_end(op, task)


def cancel_modal(op, context, task, progress=None):
    """``op.cancel`` (the window closes, a file loads): stop the timer, clear the status bar if
    ``op`` shows ``progress`` there, and wait for ``task`` to stop."""
    context.window_manager.event_timer_remove(op.timer)
    if progress is not None:
        context.workspace.status_text_set(None)
    task.stop()


def report_end(op, task):
    """Report how ``task`` ended; FINISHED only if it finished."""
    op.report({task.level}, task.message)
    return {'FINISHED'} if task.state == "finished" else {'CANCELLED'}


def redraw():
    """Redraw every 3D Viewport (the panel's progress, the previewed shape)."""
    wm = getattr(bpy.context, "window_manager", None)
    for window in (wm.windows if wm else ()):
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()
