"""What the checks record: findings per dimension (and step), and the judgement."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.oracle.alignment import Aligned
from finevla_pipeline.review.oracle.truth import GTStep, Truth

__all__ = ["Finding", "Findings", "Judgement"]


@dataclass
class Finding:
    dimension: str
    step: int | None  # draft step index (0-based), None for an episode-level finding
    message: str
    insert_gt: GTStep | None = None  # a GT step the draft leaves out


@dataclass
class Findings:
    """The findings so far and the dimensions some check positively confirmed."""

    items: list[Finding] = field(default_factory=list)
    passed: set[str] = field(default_factory=set)

    def fail(self, dim: str, step: int | None, msg: str, **kw: Any) -> None:
        f = Finding(dim, step, msg, **kw)
        if f not in self.items:  # the slot and the text check may find the same thing
            self.items.append(f)

    def ok(self, dim: str) -> None:
        self.passed.add(dim)

    def clean_here(self, step: int) -> set[str]:
        """The dimensions with no finding yet for ``step``."""
        return set(DIMENSION_KEYS) - {f.dimension for f in self.items if f.step == step}

    def verdicts(self, n_steps: int) -> dict[str, str]:
        failed = {f.dimension for f in self.items}
        v = {k: "fail" if k in failed else "pass" if k in self.passed else "na"
             for k in DIMENSION_KEYS}
        if v["hallucinated_events"] == "na":
            v["hallucinated_events"] = "pass"
        if v["temporal_order"] == "na" and n_steps > 1:
            v["temporal_order"] = "pass"
        return v


@dataclass
class Judgement:
    verdicts: dict[str, str]
    findings: list[Finding]
    aligned: list[Aligned]
    truth: Truth

    @property
    def failed(self) -> list[str]:
        return [k for k, v in self.verdicts.items() if v == "fail"]
