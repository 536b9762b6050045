"""The controller variants of the paper's comparisons (section 4), and what the paper reports."""
from __future__ import annotations

import functools

from ..controller import PROPOSED, PUBLISHED_SLEW, runtime_vector
from ..params import Params
from ..sim import VariantSpec

__all__ = ["paper_variants", "PAPER_FIGURES"]

# What the paper reports (section 4) for the same comparisons, for the report's table.
PAPER_FIGURES = {
    "proposed": "+-0.3 deg (Fig. 5c)",
    "proposed_literal_gains": "(the paper's gains; its result is the row above)",
    "no_feedforward": "\"drastically increased\" (Fig. 7a)",
    "conventional_feedback": "clearly worse, even at 20x Lambda1 (Fig. 7b)",
    "camera_error_10pct": "about +-1 deg",
    "proposed_rotational_ff": "(our extension, docs/controller.md)",
    "rotational_ff_camera_error_10pct": "(our extension, with the camera error above)",
    "proposed_mekf": "(alpha, beta within +-0.3 deg: our target)",
}


def paper_variants(params: Params) -> dict[str, VariantSpec]:
    """The comparison runs of section 4, the paper's literal gains, and our extension."""
    lit = params.controller.literal
    lam1_conv = 20.0 * float(lit.Lambda1[0])        # "approximately 20 times" Lambda1, N m s/rad
    wrong = params.with_camera(mass=1.1 * params.camera.mass, com=1.1 * params.camera.com)
    paper = functools.partial(runtime_vector, rotational_ff=0.0,       # the published law
                              slew_rate=PUBLISHED_SLEW)
    v = [VariantSpec("proposed", PROPOSED, paper(params),
                     "eqs. (21)+(22), tuned gains [controller.tuned]"),
         VariantSpec("proposed_literal_gains", PROPOSED, paper(params, lit),
                     "eqs. (21)+(22), the paper's Lambda0 = 10, Lambda1 = 0.13"),
         VariantSpec("no_feedforward", (0.0, 1.0, 0.0, 0.0), paper(params),
                     "tau_ff = 0, feedback (22) with the tuned gains"),
         VariantSpec("conventional_feedback", (1.0, 0.0, 1.0, lam1_conv), paper(params),
                     f"feedforward (21) + {lam1_conv:g} N m s/rad J^-1 (omega_d - omega), eq. (1)"),
         VariantSpec("camera_error_10pct", PROPOSED, paper(wrong),
                     "proposed, controller's camera mass and COG 10% too large"),
         VariantSpec("proposed_rotational_ff", PROPOSED,
                     runtime_vector(params, rotational_ff=1.0),
                     "proposed + handle-rotation feedforward (our extension, exact base rate and "
                     "angular acceleration)"),
         VariantSpec("rotational_ff_camera_error_10pct", PROPOSED,
                     runtime_vector(wrong, rotational_ff=1.0),
                     "proposed_rotational_ff, controller's camera mass and COG 10% too large")]
    return {s.name: s for s in v}
