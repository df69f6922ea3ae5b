"""Data stored in the .blend: per-mesh solve settings and the landmark binding of each Empty.

Both are PropertyGroups on ``bpy.types.Object``, so they survive save/reload, renaming and undo.
"""

import dataclasses
import math

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, IntVectorProperty, PointerProperty, StringProperty)

from ..solver import Settings
from ..solver.api import MODE_DEFAULTS
from . import live

DEFAULTS = {f.name: f.default for f in dataclasses.fields(Settings)}
SOLVER_FIELDS = ("mode", "alpha", "thickness", "max_iters", "tolerance", "landmark_tolerance",
                 "follow_loose_parts", "backend")
#: Settings shown in the panel's Settings box, in order ("smoothness" is α on a log10 slider;
#: mode, falloff and protect group sit in the main panel).
PANEL_FIELDS = ("follow_loose_parts", "smoothness", "custom_bias", "beta", "thickness",
                "landmark_tolerance", "max_iters", "tolerance", "backend")
SMOOTHNESS_MIN, SMOOTHNESS_MAX = -10.0, 2.0  # log10 α shown by the slider (α = 0 shows as -10)


def _get_smoothness(self):
    alpha = self.alpha
    return SMOOTHNESS_MIN if alpha <= 0 else min(max(math.log10(alpha), SMOOTHNESS_MIN), SMOOTHNESS_MAX)


def _set_smoothness(self, value):
    self.alpha = 0.0 if value <= SMOOTHNESS_MIN else 10.0 ** value


def _is_mesh(_self, obj):
    return obj.type == 'MESH'


def _select_active(self, context):
    """Clicking a row of the landmark list selects that Empty (and makes it active, ready to grab)."""
    objs = bpy.data.objects
    if not (0 <= self.active_index < len(objs)) or context.mode != 'OBJECT':
        return
    empty = objs[self.active_index]
    if empty.name not in context.view_layer.objects:
        return
    for o in context.selected_objects:
        o.select_set(False)
    empty.select_set(True)
    context.view_layer.objects.active = empty


class Landmark(bpy.types.PropertyGroup):
    """Binds an Empty to one vertex of a mesh object, or to a point on one of its faces
    (``face`` >= 0: loop triangle ``face`` with vertices ``corners``, at ``Σ barycentric[i] ·
    corners[i]``): the solver pulls that vertex or point to the Empty."""

    target: PointerProperty(
        type=bpy.types.Object, poll=_is_mesh, name="Mesh",
        description="Mesh object whose vertex this Empty pulls")
    vertex: IntProperty(name="Vertex", default=-1, min=-1,
                        description="Index of the bound vertex (-1: bound to a face)")
    face: IntProperty(name="Face", default=-1, min=-1,
                      description="Index of the bound loop triangle (-1: bound to a vertex)")
    corners: IntVectorProperty(
        name="Corners", size=3, default=(-1, -1, -1),
        description="Vertices of the bound loop triangle when it was bound: the triangle index is "
        "only meaningful while they match")
    barycentric: FloatVectorProperty(
        name="Barycentric", size=3, precision=6,
        description="Weights of the bound point in its triangle's corners (>= 0, summing to 1)")
    rest: FloatVectorProperty(
        name="Rest Position", size=3, subtype='TRANSLATION',
        description="Position of the bound vertex or point in the mesh's own space when it was bound")
    topology: StringProperty(
        name="Topology", description="Fingerprint of the mesh topology when bound: "
        "vertex indices are only meaningful while it matches")
    anchor: BoolProperty(
        name="Anchor", description="Hold this vertex fixed at its rest position instead of "
        "pulling it toward the Empty")
    weight: FloatProperty(
        name="Weight", default=1.0, min=0.0, soft_max=10.0,
        description="How strongly this landmark pulls compared to the others")
    mirror: PointerProperty(
        type=bpy.types.Object, name="Mirror Partner",
        description="The landmark Empty bound to this vertex's mirror partner (symmetric edits): "
        "moving either one moves the other mirrored")


class MeshSettings(bpy.types.PropertyGroup):
    """Solve settings of one mesh object (defaults come from the solver's Settings)."""

    alpha: FloatProperty(
        name="Alpha", default=DEFAULTS["alpha"], min=0.0, soft_max=10.0, precision=8,
        description="Smoothness weight α of the plastic field the solve starts with (the panel "
        "shows it as Smoothness, log10 α). While landmarks are not reached it is lowered tenfold "
        "whenever progress stalls, down to "
        f"{MODE_DEFAULTS['edit']['alpha_min']:g} in Edit mode, "
        f"{MODE_DEFAULTS['grow']['alpha_min']:g} in Grow")
    smoothness: FloatProperty(
        name="Smoothness", min=SMOOTHNESS_MIN, max=SMOOTHNESS_MAX, precision=1, step=50,
        get=_get_smoothness, set=_set_smoothness,
        description="How evenly stretch and bending spread over the surface, as log10 of the "
        f"smoothness weight α (default {math.log10(DEFAULTS['alpha']):g}, i.e. α = "
        f"{DEFAULTS['alpha']:g}). Higher: a broader, smoother deformation (one landmark can grow "
        "a whole part uniformly). While landmarks are not reached the solve lowers α tenfold "
        "whenever progress stalls, down to "
        f"{MODE_DEFAULTS['edit']['alpha_min']:g} in Edit mode, "
        f"{MODE_DEFAULTS['grow']['alpha_min']:g} in Grow; "
        "that floor trades landmark accuracy for smoothness")
    mode: EnumProperty(
        name="Mode", default=DEFAULTS["mode"],
        items=[('edit', "Edit", "Change the shape only where the landmarks need it: the surface "
                "stretches and bends near the pull, the rest keeps its size and form. The change "
                "spreads farther only while a landmark is not reached"),
               ('grow', "Grow", "Let whole parts grow, shrink or stretch freely: one pulled point "
                "can scale up everything it is attached to (e.g. a bigger bunny from one ear)")],
        description="What a pull may change")
    falloff: FloatProperty(
        name="Falloff", default=100.0 * DEFAULTS["falloff"], min=0.0, soft_max=100.0,
        precision=1, subtype='PERCENTAGE',
        description="Like Proportional Editing: the shape changes only within this distance of "
        "the pulled landmarks, in % of the mesh size (bounding-box diagonal, straight-line), and "
        "blends smoothly into the untouched rest. 0 = no limit")
    symmetry: EnumProperty(
        name="Symmetry", default='MESH',
        items=[('MESH', "Mesh", "Follow the mesh's own X / Y / Z Symmetry setting (Edit Mode "
                "header; the first axis turned on)"),
               ('NONE', "Off", "No symmetry"),
               ('X', "X", "Mirror about the plane through the mesh's centre, normal to X"),
               ('Y', "Y", "Mirror about the plane through the mesh's centre, normal to Y"),
               ('Z', "Z", "Mirror about the plane through the mesh's centre, normal to Z")],
        description="Symmetric edits: Add Landmarks also adds each vertex's mirror partner, "
        "moving a landmark moves its partner mirrored, and the result is exactly mirror "
        "symmetric (the mesh must be symmetric)")
    protect_group: StringProperty(
        name="Protect Group",
        description="Vertex group painted over regions that must keep their shape: weight 1 "
        "keeps a region exactly as it is (it may still move and turn as a whole), lower weights "
        "resist less")
    follow_loose_parts: BoolProperty(
        name="Loose Parts Follow", default=DEFAULTS["follow_loose_parts"],
        description="Parts with no landmark and no anchor (eyes, teeth, buttons) move with the "
        "surface nearest to them (and scale with it in Grow mode). Off: they stay where they are")
    custom_bias: BoolProperty(
        name="Custom Shape Bias",
        description="Set the pull toward the input shape by hand instead of the mode's "
        f"(Edit {MODE_DEFAULTS['edit']['beta']:g}, Grow {MODE_DEFAULTS['grow']['beta']:g})")
    beta: FloatProperty(
        name="Shape Bias", default=MODE_DEFAULTS["edit"]["beta"], min=0.0, soft_max=1.0, precision=5,
        description="Pull toward the input shape (with Custom Shape Bias). 0 lets parts grow or "
        "shrink freely; higher keeps more of the original proportions. In Edit mode this is "
        "where the solve starts: it relaxes the pull while landmarks are not reached")
    thickness: FloatProperty(
        name="Thickness", default=DEFAULTS["thickness"], min=1e-6, soft_max=0.05, precision=4,
        step=0.01,
        description="Shell thickness of the result as a fraction of the mesh size (bounding-box "
        "diagonal). Thinner follows the landmarks' stretch more exactly (uniform growth gives the "
        "exactly scaled shape); thicker resists bending, keeps curvature and smooths. Never "
        f"thinner than {DEFAULTS['thickness_floor']:g} mean edge lengths (a shell much thinner than "
        "its triangles is floppy); the solve starts at "
        f"{DEFAULTS['thickness_start']:g} and thins down to this")
    landmark_tolerance: FloatProperty(
        name="Landmark Tolerance", default=DEFAULTS["landmark_tolerance"], min=0.0, soft_max=5.0,
        precision=3, step=1, subtype='PERCENTAGE',
        description="Landmark distance, in % of the mesh size (bounding-box diagonal), that counts "
        "as reached. While landmarks are farther, the solve keeps lowering the smoothness")
    max_iters: IntProperty(
        name="Iterations", default=DEFAULTS["max_iters"], min=1, soft_max=200,
        description="Upper limit on solver iterations. Each one moves the landmarks closer "
        "to their targets; fewer is faster but may stop short")
    tolerance: FloatProperty(
        name="Tolerance", default=DEFAULTS["tolerance"], min=0.0, soft_max=0.2, precision=4,
        step=0.1,
        description="Progress per iteration (fraction of the objective) that counts as stalled. "
        "When an iteration improves less, the solve moves on to its next stage (thinner shell, "
        "then lower smoothness while landmarks are not reached) or stops; larger stops sooner "
        "with a rougher fit")
    backend: EnumProperty(
        name="Backend", default=DEFAULTS["backend"],
        items=[('auto', "Auto", "libigl when installed, else plain Python"),
               ('python', "Python", "numpy/scipy only"),
               ('igl', "libigl", "Use libigl for the geometry kernels")],
        description="Implementation of the geometry kernels; the result is the same")
    key_name: StringProperty(
        name="Shape Key", default="Plastic Deform",
        description="Shape key that receives the result (relative to Basis)")
    new_key: BoolProperty(
        name="New Key per Solve",
        description="Write every solve to a new shape key (Plastic Deform.001, ...) instead of "
        "overwriting the last one")
    warm_start: BoolProperty(
        name="Continue from Last Solve", default=True,
        description="Start from the plastic state of the previous solve, so small landmark "
        "edits solve quickly and continue the same deformation")
    live: BoolProperty(
        name="Live", update=lambda self, _context: live.switched(self.id_data),
        description="Solve again whenever a landmark Empty of this mesh moves (after a short "
        "pause; a solve in progress restarts from the newest positions, continuing from the "
        "last result)")
    anchor_group: StringProperty(
        name="Anchor Group",
        description="Vertex group whose vertices are held fixed (weight above 0.5)")
    active_index: IntProperty(name="Active Landmark", default=-1, update=_select_active)
    collection: PointerProperty(
        type=bpy.types.Collection, name="Landmarks",
        description="Collection that holds this mesh's landmark Empties")

    def symmetry_axis(self):
        """"x", "y", "z" or "" (off): the panel's Symmetry, or the mesh's own for 'MESH'."""
        if self.symmetry == 'MESH':
            mesh = self.id_data.data
            return next((a for a in "xyz" if getattr(mesh, f"use_mirror_{a}", False)), "")
        return "" if self.symmetry == 'NONE' else self.symmetry.lower()

    def solver_settings(self, **overrides):
        values = {name: _clean(getattr(self, name)) for name in SOLVER_FIELDS}
        values["symmetry"] = self.symmetry_axis()
        values["falloff"] = _clean(self.falloff / 100.0)
        values["beta"] = _clean(self.beta) if self.custom_bias else None
        values.update(overrides)
        return Settings().replace(**values)


def _clean(value):
    """Float properties are float32: 0.01 reads back as 0.009999999776; give the solver 0.01."""
    return float(f"{value:.7g}") if isinstance(value, float) else value


CLASSES = (Landmark, MeshSettings)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.plastic_deform = PointerProperty(type=MeshSettings)
    bpy.types.Object.plastic_landmark = PointerProperty(type=Landmark)


def unregister():
    del bpy.types.Object.plastic_landmark
    del bpy.types.Object.plastic_deform
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
