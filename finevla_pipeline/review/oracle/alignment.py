"""Alignment of draft steps to ground-truth steps: by time (the draft's spans), else by
order (a monotone alignment maximising compatible primitives); each GT step is *owned* by
the draft step that aligned to it (or overlaps it most)."""

from __future__ import annotations

from dataclasses import dataclass, field

from finevla_pipeline.review.oracle.common import TOL, Tolerances
from finevla_pipeline.review.oracle.draft import DStep
from finevla_pipeline.review.oracle.truth import GTStep, Truth

__all__ = ["Aligned", "align", "compatible"]

_COMPAT = {"reach": {"reach"}, "grasp": {"grasp"}, "release": {"release"},
           "lift": {"lift", "carry", "hold"}, "carry": {"carry", "lift", "place", "hold"},
           "place": {"place", "carry"}, "rotate": {"rotate"},
           "hold": {"hold", "lift", "carry"}, "push": {"push"}, "other": set()}


def compatible(d_class: str, gt: GTStep) -> bool:
    return bool(_COMPAT.get(d_class, set()) & set(gt.classes))


def _overlap(a: tuple[int, int], g: GTStep) -> int:
    return max(0, min(a[1], g.end) - max(a[0], g.start))


@dataclass
class Aligned:
    step: DStep
    group: list[GTStep]  # GT steps overlapping the step in time (or its order match)
    near: list[GTStep]  # group plus the GT steps within the boundary tolerance
    primary: GTStep | None
    owned: list[GTStep] = field(default_factory=list)


def align(ds: list[DStep], truth: Truth, tol: Tolerances = TOL) -> list[Aligned]:
    gts = truth.steps
    out: list[Aligned] = []
    if ds and all(d.span is not None for d in ds):
        for d in ds:
            assert d.span is not None
            group = [g for g in gts if _overlap(d.span, g) > 0]
            wide = (d.span[0] - tol.boundary_frames, d.span[1] + tol.boundary_frames)
            near = [g for g in gts if _overlap(wide, g) > 0]
            comp = [g for g in near if any(compatible(c, g) for c in d.classes)]
            pool = [g for g in group if g in comp] or comp or group
            primary = max(pool, key=lambda g: (_overlap(wide, g), -g.index)) if pool else None
            out.append(Aligned(d, group, near, primary))
        for g in gts:  # ownership: the step that aligned to g (most overlap), else most overlap
            over = [a for a in out if _overlap(a.step.span, g) > 0]  # type: ignore[arg-type]
            cands = [a for a in over if a.primary is g] or over
            if cands:
                max(cands, key=lambda a: _overlap(a.step.span, g)).owned.append(g)  # type: ignore[arg-type]
        return out
    # no spans: a monotone alignment of draft steps to GT steps maximising compatible matches
    # (several draft steps may share one GT step; a GT step may go unmatched)
    n, m = len(ds), len(gts)
    memo: dict[tuple[int, int], tuple[float, int | None]] = {}

    def best(i: int, j: int) -> float:
        if i == n:
            return 0.0
        if (i, j) not in memo:
            top, arg = best(i + 1, j), None
            for g in range(j, m):
                if any(compatible(c, gts[g]) for c in ds[i].classes):
                    exact = bool(set(ds[i].classes) & set(gts[g].classes))
                    v = (1.0 if exact else 0.6) - 0.001 * (g - j) + best(i + 1, g)
                    if v > top:
                        top, arg = v, g
            memo[(i, j)] = (top, arg)
        return memo[(i, j)][0]

    best(0, 0)
    match: dict[int, int] = {}
    j = 0
    for i in range(n):
        g = memo[(i, j)][1]
        if g is not None:
            match[i] = j = g
    owners: dict[int, int] = {}
    for di, gi in sorted(match.items()):
        owners.setdefault(gi, di)
    for k, d in enumerate(ds):
        g = gts[match[k]] if k in match else None
        grp = [g] if g else []
        # near: the GT steps from this match up to the next draft step's match (by order, a
        # step may cover what lies between: "place it and let go")
        nxt = min((match[q] for q in match if q > k and match[q] > match.get(k, m)), default=m)
        near = gts[match[k]:nxt] if g else []
        out.append(Aligned(d, grp, near or grp, g))
    for gi, di in owners.items():
        out[di].owned.append(gts[gi])
    return out

