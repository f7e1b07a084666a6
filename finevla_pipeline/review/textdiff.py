"""Step lists and the edit distance between a draft and its verified version.

The edit distance is the word-level Levenshtein distance between the two step lists, each
flattened to ``Step1 text <sep> Step2 text ...`` (a step boundary counts as one token; case and punctuation are ignored), so
rewording one word costs 1, dropping a three-word step costs 4.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

_STEP_KEY = re.compile(r"^Step(\d+)$")
_WORD = re.compile(r"[\w'-]+")


def normalize_steps(steps: Mapping[str, str] | Sequence[str]) -> dict[str, str]:
    """Trimmed, non-empty steps renumbered ``Step1..StepN`` in their given order."""
    if isinstance(steps, Mapping):
        items = sorted(steps.items(), key=lambda kv: _order(kv[0]))
        texts = [str(v) for _, v in items]
    else:
        texts = [str(v) for v in steps]
    clean = [" ".join(t.split()) for t in texts]
    return {f"Step{i + 1}": t for i, t in enumerate(t for t in clean if t)}


def _order(key: str) -> tuple[int, str]:
    m = _STEP_KEY.match(key)
    return (int(m.group(1)), "") if m else (10**9, key)


def tokens(steps: Mapping[str, str]) -> list[str]:
    out: list[str] = []
    for i, text in enumerate(normalize_steps(steps).values()):
        if i:
            out.append("\x1f")
        out.extend(_WORD.findall(text.lower()))
    return out


def levenshtein(a: Sequence[str], b: Sequence[str]) -> int:
    """Word-level Levenshtein distance (rapidfuzz's, over token sequences)."""
    from rapidfuzz.distance import Levenshtein

    return int(Levenshtein.distance(list(a), list(b)))


def edit_distance(draft: Mapping[str, str], final: Mapping[str, str]) -> int:
    return levenshtein(tokens(draft), tokens(final))
