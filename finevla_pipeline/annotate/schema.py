"""The fine-grained annotation schema (SPEC §5) as typed records, with precise validation.

The ten dimensions and their slots live in ``assets/schema/fine_grained.yaml`` (editable);
this module loads them into frozen records and validates drafts against them. A draft is an
ordered list of :class:`Step` (text + the structured slots the step asserts); its wire form
is SPEC §6's ``{"Step1": "...", "Step2": "..."}``.

Every error names where it is: ``Step2.slots.trajectory_orientation.rotation_direction:
unknown value 'cw'; expected one of clockwise, counterclockwise``.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

SCHEMA_FILE = Path(__file__).resolve().parents[2] / "assets" / "schema" / "fine_grained.yaml"
SlotKind = Literal["enum", "text", "number", "int", "bool", "list"]
_STEP_KEY = re.compile(r"^Step([1-9][0-9]*)$")
MAX_STEP_WORDS = 200


class SchemaError(ValueError):
    """A draft or slot set that breaks the schema; ``errors`` lists every problem found."""

    def __init__(self, errors: list[str]):
        self.errors = list(errors)
        super().__init__("; ".join(self.errors))


@dataclass(frozen=True)
class SlotSpec:
    name: str
    kind: SlotKind
    values: tuple[str, ...] = ()
    min: float | None = None
    max: float | None = None

    def check(self, value: Any, where: str) -> str | None:
        """Return an error message for ``value`` or None when it is valid."""
        if self.kind == "enum":
            if not isinstance(value, str) or value not in self.values:
                return f"{where}: unknown value {value!r}; expected one of {', '.join(self.values)}"
        elif self.kind == "list":
            if not isinstance(value, list) or not value:
                return f"{where}: expected a non-empty list, got {value!r}"
            bad = [v for v in value if v not in self.values]
            if bad:
                return f"{where}: unknown values {bad}; expected any of {', '.join(self.values)}"
        elif self.kind == "text":
            if not isinstance(value, str) or not value.strip():
                return f"{where}: expected a non-empty string, got {value!r}"
        elif self.kind == "bool":
            if not isinstance(value, bool):
                return f"{where}: expected true/false, got {value!r}"
        else:  # number / int
            ok = isinstance(value, int) if self.kind == "int" else isinstance(value, (int, float))
            if isinstance(value, bool) or not ok:
                what = "an integer" if self.kind == "int" else "a number"
                return f"{where}: expected {what}, got {value!r}"
            if self.min is not None and value < self.min:
                return f"{where}: {value} < minimum {self.min}"
            if self.max is not None and value > self.max:
                return f"{where}: {value} > maximum {self.max}"
        return None


@dataclass(frozen=True)
class Dimension:
    name: str
    slots: dict[str, SlotSpec]


@dataclass(frozen=True)
class Schema:
    version: int
    dimensions: dict[str, Dimension]

    def slot(self, dim: str, slot: str) -> SlotSpec:
        return self.dimensions[dim].slots[slot]

    def slot_errors(self, slots: Any, where: str = "slots") -> list[str]:
        """Every problem in a ``{dimension: {slot: value}}`` mapping."""
        if not isinstance(slots, dict):
            return [f"{where}: expected an object of dimensions, got {type(slots).__name__}"]
        errors: list[str] = []
        for dim, values in slots.items():
            if dim not in self.dimensions:
                errors.append(f"{where}.{dim}: unknown dimension; expected one of "
                              f"{', '.join(self.dimensions)}")
                continue
            if not isinstance(values, dict):
                errors.append(f"{where}.{dim}: expected an object of slots, got {values!r}")
                continue
            spec = self.dimensions[dim]
            for slot, value in values.items():
                if slot not in spec.slots:
                    errors.append(f"{where}.{dim}.{slot}: unknown slot; expected one of "
                                  f"{', '.join(spec.slots)}")
                    continue
                err = spec.slots[slot].check(value, f"{where}.{dim}.{slot}")
                if err:
                    errors.append(err)
        return errors


@functools.cache
def load_schema(path: str | None = None) -> Schema:
    p = Path(path) if path else SCHEMA_FILE
    raw = yaml.safe_load(p.read_text())
    dims: dict[str, Dimension] = {}
    for dname, slots in raw["dimensions"].items():
        specs = {}
        for sname, s in slots.items():
            kind = s.get("kind")
            if kind not in ("enum", "text", "number", "int", "bool", "list"):
                raise SchemaError([f"{p}: {dname}.{sname}.kind: unknown kind {kind!r}"])
            if kind in ("enum", "list") and not s.get("values"):
                raise SchemaError([f"{p}: {dname}.{sname}: an {kind} slot needs values"])
            specs[sname] = SlotSpec(sname, kind, tuple(s.get("values", ())), s.get("min"),
                                    s.get("max"))
        dims[dname] = Dimension(dname, specs)
    if len(dims) != 10:
        raise SchemaError([f"{p}: expected the ten dimensions of SPEC §5, found {len(dims)}"])
    return Schema(int(raw.get("version", 1)), dims)


@dataclass(frozen=True)
class Step:
    """One physical movement. ``start_s``/``end_s`` are episode-relative seconds (if known)."""

    text: str
    slots: dict[str, dict[str, Any]] = field(default_factory=dict)
    start_s: float | None = None
    end_s: float | None = None

    @property
    def words(self) -> int:
        return count_words(self.text)


@dataclass(frozen=True)
class Draft:
    """An ordered list of steps for one episode."""

    episode_id: str
    steps: tuple[Step, ...]

    def steps_json(self) -> dict[str, str]:
        return {f"Step{i + 1}": s.text for i, s in enumerate(self.steps)}

    def slots_json(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for i, s in enumerate(self.steps):
            entry: dict[str, Any] = dict(s.slots)
            if s.start_s is not None:
                entry["_span_s"] = [round(s.start_s, 3), round(s.end_s or s.start_s, 3)]
            out[f"Step{i + 1}"] = entry
        return out

    @property
    def words(self) -> int:
        return sum(s.words for s in self.steps)


def count_words(text: str) -> int:
    return len(re.findall(r"[A-Za-z0-9]+(?:[-'][A-Za-z0-9]+)*", text or ""))


def parse_steps(obj: Any, expected_steps: int | None = None) -> list[str]:
    """Validate SPEC §6's ``{"Step1": ..., "StepN": ...}`` object; return the texts in order.

    Keys must be exactly Step1..StepN (no gaps, no extras), values non-empty strings. With
    ``expected_steps`` (hybrid mode), N must equal it.
    """
    if not isinstance(obj, dict):
        raise SchemaError([f"expected a JSON object {{\"Step1\": ...}}, got {type(obj).__name__}"])
    if not obj:
        raise SchemaError(["the object has no steps"])
    errors: list[str] = []
    numbered: dict[int, str] = {}
    for key, value in obj.items():
        m = _STEP_KEY.match(str(key))
        if not m:
            errors.append(f"{key!r}: unexpected key; keys must be Step1, Step2, ...")
            continue
        if not isinstance(value, str) or not value.strip():
            errors.append(f"{key}: expected a non-empty string, got {value!r}")
            continue
        if count_words(value) > MAX_STEP_WORDS:
            errors.append(f"{key}: {count_words(value)} words > {MAX_STEP_WORDS}")
        numbered[int(m.group(1))] = value.strip()
    n = max(numbered) if numbered else 0
    missing = [f"Step{i}" for i in range(1, n + 1) if i not in numbered]
    if missing and not errors:
        errors.append(f"missing {', '.join(missing)}: steps must be numbered 1..{n} without gaps")
    if expected_steps is not None and not errors and n != expected_steps:
        errors.append(f"expected exactly {expected_steps} steps (the fixed skeleton), got {n}")
    if errors:
        raise SchemaError(errors)
    return [numbered[i] for i in range(1, n + 1)]


def validate_draft(draft: Draft, schema: Schema | None = None) -> None:
    """Raise :class:`SchemaError` listing every problem of ``draft``."""
    schema = schema or load_schema()
    errors: list[str] = []
    if not draft.steps:
        errors.append(f"{draft.episode_id}: a draft needs at least one step")
    prev_end = None
    for i, step in enumerate(draft.steps, start=1):
        where = f"{draft.episode_id}: Step{i}"
        if not step.text.strip():
            errors.append(f"{where}.text: empty")
        errors += schema.slot_errors(step.slots, f"{where}.slots")
        if step.start_s is not None and step.end_s is not None:
            if step.end_s < step.start_s:
                errors.append(f"{where}: end_s ({step.end_s}) < start_s ({step.start_s})")
            if prev_end is not None and step.start_s < prev_end - 1e-6:
                errors.append(f"{where}: start_s ({step.start_s}) before the previous step's "
                              f"end ({prev_end})")
            prev_end = step.end_s
    if errors:
        raise SchemaError(errors)


def dumps(obj: Any) -> str:
    """Canonical JSON for table cells (sorted keys, no spaces)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
