"""Checks of the words a policy is trained on (filled in below)."""

from __future__ import annotations

from finevla_pipeline.review.oracle.checks import StepCtx


def check_text_words(c: StepCtx) -> None:
    return None


def check_text_against_slots(c: StepCtx) -> None:
    return None
