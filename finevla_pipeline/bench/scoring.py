"""SPEC §8 scoring: VQA accuracies and axes, caption metrics, Wilson intervals.

- per-dimension accuracy = correct / questions of that dimension;
- axis = **unweighted mean** of its dimensions' accuracies (a dimension without questions
  is left out of the mean; an axis with none is undefined, NaN);
- Overall = accuracy over **all** questions (not the mean of the dimensions);
- Wilson 95% score intervals on every accuracy.

Caption metrics from the judge's counts (M, P, C, O over the GT facts; H hallucinated action
events among the caption's S steps), with A = M+P+C and G = A+O:
Consistency = (M + 0.5P)/A, Coverage = (M + 0.5P)/G, Anti-Hallucination = 1 - H/S,
Overall = their mean. Zero cases (our definitions, SPEC §8 leaves them open): A = 0 (the
caption addresses no fact) gives Consistency 0; S = 0 (an empty caption) gives
Anti-Hallucination 0, so an empty caption scores 0 everywhere; G = 0 (no GT facts) is an
invalid item and raises.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from finevla_pipeline.bench.facts import AXES, DIMENSIONS

Z95 = 1.959963984540054


def wilson(correct: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (0, 0 bounds for n = 0: NaN)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = correct / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Accuracy:
    correct: int
    n: int

    @property
    def value(self) -> float:
        return self.correct / self.n if self.n else math.nan

    @property
    def ci(self) -> tuple[float, float]:
        return wilson(self.correct, self.n)


@dataclass(frozen=True)
class VQAScores:
    overall: Accuracy
    dimensions: dict[str, Accuracy]
    axes: dict[str, float]


def vqa_scores(outcomes: Iterable[tuple[str, bool]]) -> VQAScores:
    """Scores from ``(dimension, correct)`` pairs, one per question."""
    counts = {d: [0, 0] for d in DIMENSIONS}
    for dim, ok in outcomes:
        if dim not in counts:
            raise ValueError(f"unknown dimension {dim!r}; expected one of {', '.join(DIMENSIONS)}")
        counts[dim][0] += int(bool(ok))
        counts[dim][1] += 1
    dims = {d: Accuracy(c, n) for d, (c, n) in counts.items()}
    return VQAScores(Accuracy(sum(c for c, _ in counts.values()), sum(n for _, n in counts.values())),
                     dims, axis_scores({d: a.value for d, a in dims.items() if a.n}))


def axis_scores(dim_acc: Mapping[str, float]) -> dict[str, float]:
    """Axis = unweighted mean of the accuracies of its dimensions that have questions."""
    out = {}
    for axis, dims in AXES.items():
        vals = [dim_acc[d] for d in dims if d in dim_acc and not math.isnan(dim_acc[d])]
        out[axis] = sum(vals) / len(vals) if vals else math.nan
    return out


@dataclass(frozen=True)
class CaptionCounts:
    match: int = 0
    partial: int = 0
    contradiction: int = 0
    omission: int = 0
    hallucinated: int = 0
    steps: int = 0

    def __add__(self, o: CaptionCounts) -> CaptionCounts:
        return CaptionCounts(self.match + o.match, self.partial + o.partial,
                             self.contradiction + o.contradiction, self.omission + o.omission,
                             self.hallucinated + o.hallucinated, self.steps + o.steps)


@dataclass(frozen=True)
class CaptionMetrics:
    consistency: float
    coverage: float
    anti_hallucination: float

    @property
    def overall(self) -> float:
        return (self.consistency + self.coverage + self.anti_hallucination) / 3


def caption_metrics(c: CaptionCounts) -> CaptionMetrics:
    addressed = c.match + c.partial + c.contradiction
    total = addressed + c.omission
    if total == 0:
        raise ValueError("caption item with no ground-truth facts (G = 0): nothing to score")
    if c.hallucinated > c.steps:
        raise ValueError(f"H ({c.hallucinated}) > S ({c.steps}): more hallucinated events "
                         "than caption steps")
    credit = c.match + 0.5 * c.partial
    return CaptionMetrics(credit / addressed if addressed else 0.0, credit / total,
                          1 - c.hallucinated / c.steps if c.steps else 0.0)


def mean_metrics(ms: list[CaptionMetrics]) -> CaptionMetrics:
    """Sample mean of per-caption metrics (the default aggregate; ``pooled`` sums counts)."""
    if not ms:
        return CaptionMetrics(math.nan, math.nan, math.nan)
    n = len(ms)
    return CaptionMetrics(sum(m.consistency for m in ms) / n, sum(m.coverage for m in ms) / n,
                          sum(m.anti_hallucination for m in ms) / n)
