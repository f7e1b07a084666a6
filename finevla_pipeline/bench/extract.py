"""Answer extraction: a strict and a lenient normaliser, both reported.

A VQA reply is one JSON object ``{"answers": {"<question_id>": "<answer>", ...}}`` (the
prompt asks for exactly that). :func:`reply_answers` pulls the per-question strings out of
it; then each string is normalised per answer type:

=================  ===================================  =====================================
type               strict                               lenient
=================  ===================================  =====================================
multiple_choice    exactly one option letter, ``B``     ``<think>`` dropped; ``(B)``, ``b)``,
                   (upper case, nothing else)           ``Answer: (B)``, ``B. ...``, ``B
                                                        because A is wrong`` -> B; the option
                                                        text itself -> its letter
yes_no             ``yes`` / ``no`` (case, surrounding  leading yes/no/true/false in any
                   space and one final period ignored)  wording (``Yes, it does``)
number             a plain numeral (``3``, ``90.0``)    the first number, units and words
                                                        allowed (``3 attempts``, ``90°``,
                                                        ``two``)
=================  ===================================  =====================================

Strict parsing of the reply needs the JSON object (``<think>`` blocks around it are
allowed); lenient parsing falls back to ``<question_id>: answer`` lines.
"""

from __future__ import annotations

import re
from typing import Any, Literal

from finevla_pipeline.annotate.vlm import JSONExtractError, extract_json, strip_thinking
from finevla_pipeline.bench.vocab import NUMBER_WORDS

Mode = Literal["strict", "lenient"]
_NUM = re.compile(r"[-+]?\d+(?:\.\d+)?")
_LETTER_LEAD = re.compile(r"^\s*(?:the\s+)?(?:final\s+)?(?:answer|option|choice)?\s*(?:is|:)?\s*"
                          r"[\(\[]?([A-Ha-h])[\)\]]?(?=$|[\s\.\):,;-])")
_LETTER_ANY = re.compile(r"(?:answer|option|choice)\s*(?:is|:)?\s*[\(\[]?([A-Ha-h])\b[\)\]]?",
                         re.IGNORECASE)


def reply_answers(text: str, question_ids: list[str], mode: Mode) -> dict[str, str]:
    """``question_id -> raw answer string`` for the ids the reply answers."""
    try:
        obj = extract_json(text)
    except JSONExtractError:
        obj = None
    found: dict[str, str] = {}
    if isinstance(obj, dict):
        answers = obj.get("answers", obj)
        if isinstance(answers, dict):
            found = {q: _as_text(answers[q]) for q in question_ids if q in answers}
    if mode == "lenient":
        plain = strip_thinking(text or "")
        for q in question_ids:
            if q not in found:
                m = re.search(re.escape(q) + r"\]?\"?\s*[:=]\s*\"?([^\"\n,}]+)", plain)
                if m:
                    found[q] = m.group(1).strip()
    return found


def _as_text(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, dict):  # {"answer": "B"} style
        for key in ("answer", "value", "option"):
            if key in v:
                return _as_text(v[key])
    return str(v)


def normalise(raw: str | None, answer_type: str, options: tuple[str, ...] | list[str],
              mode: Mode) -> str | None:
    """The normalised answer (letter, yes/no, number text) or None when unreadable."""
    if raw is None:
        return None
    if answer_type == "multiple_choice":
        return _choice(raw, len(options), list(options), mode)
    if answer_type == "yes_no":
        return _yes_no(raw, mode)
    if answer_type == "number":
        return _number(raw, mode)
    raise ValueError(f"unknown answer_type {answer_type!r}")


def _choice(raw: str, n: int, options: list[str], mode: Mode) -> str | None:
    letters = "ABCDEFGH"[:n]
    s = raw.strip()
    if mode == "strict":
        return s if len(s) == 1 and s in letters else None
    s = strip_thinking(s)
    m = _LETTER_LEAD.match(s) or _LETTER_ANY.search(s)
    if m and m.group(1).upper() in letters:
        return m.group(1).upper()
    low = s.lower().strip(" .")
    hits = [i for i, o in enumerate(options) if o.lower() == low]
    if not hits:
        hits = [i for i, o in enumerate(options) if re.search(r"\b" + re.escape(o.lower()) + r"\b", low)]
        hits = hits if len(hits) == 1 else []
    return letters[hits[0]] if hits else None


def _yes_no(raw: str, mode: Mode) -> str | None:
    s = raw.strip().lower()
    if mode == "strict":
        s = s.removesuffix(".")
        return s if s in ("yes", "no") else None
    s = strip_thinking(s)
    m = re.match(r"^\W*(yes|no|true|false|correct|incorrect)\b", s)
    if not m:
        return None
    return "yes" if m.group(1) in ("yes", "true", "correct") else "no"


def _number(raw: str, mode: Mode) -> str | None:
    s = raw.strip()
    if mode == "strict":
        return _fmt(float(s)) if re.fullmatch(r"[-+]?\d+(?:\.\d+)?", s) else None
    s = strip_thinking(s).lower()
    m = _NUM.search(s)
    if m:
        return _fmt(float(m.group(0)))
    for w in re.findall(r"[a-z]+", s):
        if w in NUMBER_WORDS:
            return str(NUMBER_WORDS[w])
    return None


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def is_correct(normalised: str | None, answer: str, answer_type: str) -> bool:
    if normalised is None:
        return False
    if answer_type == "number":
        return abs(float(normalised) - float(answer)) < 1e-9
    return normalised == answer
