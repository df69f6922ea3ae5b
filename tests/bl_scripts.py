"""Script text shared by the tests that drive a fresh bpy process (``python -c SCRIPT``): the
extension enabled from the checkout (tests/blender) and installed from the zip (tests/package)."""

# After ``import bpy, bmesh`` with the add-on enabled and a new mesh active: ``obj``, with
# landmarks on its vertices 0 and 1 added the artist's way (Edit Mode, Add Landmarks).
ADD_TWO_LANDMARKS = """\
obj = bpy.context.object
bpy.ops.object.mode_set(mode="EDIT")
bm = bmesh.from_edit_mesh(obj.data)
for v in bm.verts:
    v.select = v.index in (0, 1)
bmesh.update_edit_mesh(obj.data)
assert bpy.ops.plastic_deform.add_landmarks() == {"FINISHED"}
bpy.ops.object.mode_set(mode="OBJECT")
"""
