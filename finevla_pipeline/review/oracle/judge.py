"""The judgement of one draft: align, run every check, collect the verdicts."""

from __future__ import annotations

from typing import Any

from finevla_pipeline.review.oracle import checks, text
from finevla_pipeline.review.oracle.alignment import align
from finevla_pipeline.review.oracle.common import TOL, Tolerances
from finevla_pipeline.review.oracle.draft import draft_steps
from finevla_pipeline.review.oracle.findings import Findings, Judgement
from finevla_pipeline.review.oracle.truth import Truth

__all__ = ["STEP_CHECKS", "judge"]

# per aligned step, in this order (a later check may look at what an earlier one found)
STEP_CHECKS = (checks.check_actor, checks.check_objects, checks.check_contact,
               checks.check_translation, checks.check_rotation, checks.check_state,
               text.check_text_words, text.check_text_against_slots)


def judge(steps: dict[str, str], slots: dict[str, Any] | None, truth: Truth,
          tol: Tolerances = TOL) -> Judgement:
    """Per-dimension verdicts of one draft against the episode's structured ground truth."""
    ds = draft_steps(steps, slots, truth.fps)
    al = align(ds, truth, tol)
    out = Findings()
    for a in al:
        c = checks.StepCtx(a, truth, tol, out)
        if not checks.check_hallucinated(c):
            continue
        for check in STEP_CHECKS:
            check(c)
    checks.check_order(al, truth, out)
    checks.check_omissions(al, truth, out)
    return Judgement(out.verdicts(len(ds)), out.items, al, truth)
