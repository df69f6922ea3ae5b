"""The panel draws without error in every state (headless has no regions, so draw() gets a
recording layout whose calls are checked against UILayout's real RNA signatures)."""

import time

import bpy
from plastic_deform.operators import jobs
from plastic_deform.ui import PLASTIC_DEFORM_PT_main, PLASTIC_DEFORM_PT_settings

import bl_util as u

RNA = bpy.types.UILayout.bl_rna.functions


class Layout:
    """Records UILayout calls; fails on a method or keyword UILayout does not have."""

    def __init__(self, log):
        self.log = log

    def __setattr__(self, name, value):
        if name != "log":
            assert name in bpy.types.UILayout.bl_rna.properties, name
        object.__setattr__(self, name, value)

    def __getattr__(self, name):
        assert name in RNA, f"UILayout has no {name}()"
        params = {p.identifier for p in RNA[name].parameters}

        def call(*args, **kw):
            assert set(kw) <= params, f"{name}() got {set(kw) - params}"
            self.log.append((name, args, kw))
            if name == "operator":
                return type("Props", (), {})()
            return Layout(self.log)

        return call


def _draw(panel_cls):
    log = []
    panel = type("P", (), {"layout": Layout(log)})()
    for name in ("draw", "draw_solve"):
        if hasattr(panel_cls, name):
            setattr(panel, name, getattr(panel_cls, name).__get__(panel))
    panel.draw(bpy.context)
    return log


def _texts(log):
    return [kw.get("text", "") for _name, _args, kw in log]


def test_panel_without_mesh():
    assert "Select a mesh object" in _texts(_draw(PLASTIC_DEFORM_PT_main))


def test_panel_idle_running_and_after(gated):
    obj = u.make_sphere()
    obj.plastic_deform.max_iters = 3
    u.pole_setup(obj)
    bpy.context.view_layer.objects.active = obj
    log = _draw(PLASTIC_DEFORM_PT_main)
    assert ("template_list", ("PLASTIC_DEFORM_UL_landmarks", "", bpy.data, "objects",
                              obj.plastic_deform, "active_index"), {"rows": 4}) in log
    assert any(a and a[0] == "plastic_deform.solve" for n, a, kw in log if n == "operator")
    assert ("prop", (obj.plastic_deform, "live"), {"toggle": True, "icon": 'REC'}) in log
    main = [a[1] for n, a, kw in log if n in ("prop", "prop_search")]
    assert ["mode", "falloff", "protect_group"] == [m for m in main if m in ("mode", "falloff", "protect_group")]
    shown = [a[1] for n, a, kw in _draw(PLASTIC_DEFORM_PT_settings) if n == "prop"]
    assert shown[:9] == ["follow_loose_parts", "smoothness", "custom_bias", "beta", "thickness",
                         "landmark_tolerance", "max_iters", "tolerance", "backend"]
    for name in shown:
        assert name in type(obj.plastic_deform).bl_rna.properties, name

    job = jobs.start(obj)
    while not job.history:
        job.pump()
        time.sleep(0.001)
    texts = _texts(_draw(PLASTIC_DEFORM_PT_main))
    assert any(t.startswith("Iteration 0 / 3") for t in texts)
    assert any(t.startswith("Landmark error") and "% of size" in t for t in texts)
    job.cancel.set()
    assert "Cancelling..." in _texts(_draw(PLASTIC_DEFORM_PT_main))
    job.stop()
    texts = _texts(_draw(PLASTIC_DEFORM_PT_main))
    assert any("stopped" in t or "cancelled" in t for t in texts)


def test_landmark_list_rows_and_filter():
    from plastic_deform.ui import PLASTIC_DEFORM_UL_landmarks as UL

    obj = u.make_sphere()
    other = u.make_sphere(name="Other", location=(3, 0, 0))
    (e,) = u.add_landmarks(obj, [4])
    u.add_landmarks(other, [5])
    e.plastic_landmark.anchor = True
    bpy.context.view_layer.objects.active = obj
    fake = type("UL", (), {"bitflag_filter_item": 1 << 30})()  # UILST_FLT_ITEM
    flags, order = UL.filter_items(fake, bpy.context, bpy.data, "objects")
    shown = [o.name for o, f in zip(bpy.data.objects, flags) if f]
    assert shown == [e.name] and order == []
    log = []
    UL.draw_item(fake, bpy.context, Layout(log), bpy.data, e, 0, None, "", 0)
    assert "v4" in _texts(log)
    ops = {a[0]: kw for n, a, kw in log if n == "operator"}
    assert set(ops) == {"plastic_deform.reset_landmarks", "plastic_deform.remove_landmark"}
    # a landmark bound to a face shows its (loop triangle) face
    e.plastic_landmark.face = 12
    log.clear()
    UL.draw_item(fake, bpy.context, Layout(log), bpy.data, e, 0, None, "", 0)
    assert "f12" in _texts(log) and "v4" not in _texts(log)


def test_falloff_overlay_rings_the_pulled_landmarks():
    import numpy as np
    from plastic_deform.operators import data
    from plastic_deform.ui import overlay

    obj = u.make_sphere(location=(1.0, 2.0, 0.0))
    obj.scale = (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()
    verts = data.base_coords(obj.data)
    top, side, bottom = int(np.argmax(verts[:, 2])), int(np.argmax(verts[:, 0])), int(np.argmin(verts[:, 2]))
    pull, still, anchor = u.add_landmarks(obj, [top, side, bottom])
    anchor.plastic_landmark.anchor = True
    assert overlay.falloff_lines(obj) is None                     # falloff 0: everywhere, no ring
    obj.plastic_deform.falloff = 25.0
    world = lambda v: np.array(obj.matrix_world @ obj.data.vertices[v].co)   # noqa: E731
    diag = np.linalg.norm(np.ptp(verts, axis=0))
    # nothing moved yet: a ring about every landmark that may pull (not the anchor)
    lines = overlay.falloff_lines(obj)
    rings = lines.reshape(2, -1, 3)
    for ring, v in zip(rings, (top, side)):
        np.testing.assert_allclose(np.linalg.norm(ring - world(v), axis=1), 2.0 * 0.25 * diag, rtol=1e-6)
    pull.location.z += 0.5                                         # now only the pulled one
    bpy.context.view_layer.update()
    lines = overlay.falloff_lines(obj)
    assert len(lines) == 3 * overlay.SEGMENTS * 2
    np.testing.assert_allclose(np.linalg.norm(lines - world(top), axis=1), 2.0 * 0.25 * diag, rtol=1e-6)


def test_falloff_overlay_is_registered_with_the_add_on():
    from plastic_deform.ui import overlay

    assert len(overlay._handles) == 1
