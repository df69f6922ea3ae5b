"""Continuation of the outer problem (docs/design.md §8): the schedule of its weights.

A thick shell and a large α find the smooth, global deformation (e.g. uniform growth) without
buckling on the way. Each time progress stalls the solve moves to the next :class:`Stage`:

1. the shell is halved toward its final thickness h (a halving without an equilibrium is not
   taken: h is then raised to the thickness kept);
2. while the landmarks are not reached, α is lowered tenfold, down to ``alpha_min`` (the mode's
   unless set), in ``edit`` mode not below :data:`SPREADING_ALPHA` yet;
3. ``edit`` mode only, still while they are not reached: the cheap region of the bias widens by
   :data:`~.locality.SPREAD` until it covers the mesh, then α drops to ``alpha_min`` in one stage
   (the bias keeps the problem well posed), then β tenfold, down to ``beta_min``. A stage
   before a lower β also ends when the landmarks stop approaching, and a stage with a lowered
   β ends the solve once they are reached (``gauss_newton.py``).

Stages are values: each function returns a new one, nothing here holds or changes solver state.
"""

from dataclasses import dataclass, replace

from .locality import SPREAD

#: α an edit is lowered to before its cheap region widens. Lowered further while the region is
#: still small, an edit that needs the whole part (a twisted bar) roughens and stalls; once the
#: region covers the mesh, a lower α is what keeps the change local (a lower bias instead lets
#: every face grow).
SPREADING_ALPHA = 1e-8


@dataclass(frozen=True)
class Stage:
    """Weights in use: smoothness α, bias β, spread of the bias's cheap region (``locality.py``),
    and the shell thickness with the final one it is thinned toward."""
    alpha: float
    beta: float
    spread: float
    thickness: float
    final_thickness: float

    @property
    def thinner(self):
        """Not on the final shell yet."""
        return self.thickness > self.final_thickness

    def halved(self):
        """The next, thinner shell (not below the final thickness)."""
        return replace(self, thickness=max(self.thickness / 2, self.final_thickness))

    def kept_at(self, thickness):
        """This stage on a shell that stays at ``thickness`` (a thinner one buckles)."""
        return replace(self, thickness=thickness, final_thickness=thickness)


def first_stage(settings, thickness_start, thickness):
    """The stage a solve starts in: the settings' α and β, on the thickest shell."""
    return Stage(settings.alpha, settings.resolved("beta"), 1.0, thickness_start, thickness)


def relaxes(settings):
    """``edit`` mode: the bias is relaxed while landmarks are not reached."""
    return settings.mode == "edit"


def resumed(stage, settings, alpha=None, thickness=None, beta=None, spread=None):
    """``stage`` moved on to where a previous solve's continuation ended (a warm start), never
    past the floors of the settings nor back beyond where ``stage`` is."""
    if alpha is not None:
        stage = replace(stage, alpha=min(max(alpha, settings.resolved("alpha_min")), stage.alpha))
    if relaxes(settings) and (beta is not None or spread is not None):
        beta = stage.beta if beta is None else min(max(beta, settings.beta_min), stage.beta)
        stage = replace(stage, beta=beta, spread=max(spread or 1.0, 1.0))
    if thickness is not None:
        stage = replace(stage, thickness=min(max(thickness, stage.final_thickness), stage.thickness))
    return stage


def relaxed(stage, settings, covers):
    """The next stage with the same shell (steps 2 and 3 of the module docstring), or None when
    none is left. ``covers(spread)``: the cheap region of that spread covers the whole mesh."""
    edit = relaxes(settings)
    # The least plastic change that reaches the landmarks: an edit lowers α to SPREADING_ALPHA,
    # lets the change spread farther from the pull, then sharpens it (α on to its floor), and
    # only then weakens the bias.
    widening = edit and not covers(stage.spread)
    alpha_min = settings.resolved("alpha_min")
    floor = max(alpha_min, SPREADING_ALPHA) if widening else alpha_min
    if stage.alpha > floor:
        # Once an edit's cheap region covers the mesh, its bias keeps the problem well posed:
        # α goes to its floor in one stage instead of one per decade.
        to_floor = edit and not widening and stage.alpha <= SPREADING_ALPHA
        return replace(stage, alpha=floor if to_floor else max(stage.alpha / 10, floor))
    if edit:
        if widening:
            return replace(stage, spread=stage.spread * SPREAD)
        if stage.beta > settings.beta_min:
            return replace(stage, beta=max(stage.beta / 10, settings.beta_min))
    return None

