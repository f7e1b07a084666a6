"""FG:Raw ratio keys (SPEC §9): ``raw_only``, ``a:b`` (positive integers), ``fg_only``.

The key is the Dagster partition key and the directory name under ``mixtures/``. Dependency
free (the config validator imports it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

RATIO_KEYS = ("raw_only", "1:4", "1:2", "1:1", "2:1", "4:1", "fg_only")
_AB = re.compile(r"^([0-9]+):([0-9]+)$")


@dataclass(frozen=True)
class Ratio:
    """One FG:Raw mixing ratio; ``fg_fraction`` = a / (a + b)."""

    key: str
    fg: int
    raw: int

    @property
    def fg_fraction(self) -> float:
        return self.fg / (self.fg + self.raw)

    @property
    def needs_fg(self) -> bool:
        return self.fg > 0

    @property
    def needs_raw(self) -> bool:
        return self.raw > 0


def parse_ratio(key: str) -> Ratio:
    """``"1:2"`` -> ``Ratio("1:2", 1, 2)``; ``raw_only`` = 0:1, ``fg_only`` = 1:0.

    Raises ValueError naming the bad key and the accepted syntax."""
    if key == "raw_only":
        return Ratio(key, 0, 1)
    if key == "fg_only":
        return Ratio(key, 1, 0)
    m = _AB.match(str(key))
    if not m:
        raise ValueError(f"ratio {key!r}: expected 'raw_only', 'fg_only' or 'a:b' with positive "
                         f"integers a (FG) and b (raw), e.g. '1:2'; the standard seven are "
                         f"{', '.join(RATIO_KEYS)}")
    a, b = int(m.group(1)), int(m.group(2))
    if a == 0 or b == 0:
        raise ValueError(f"ratio {key!r}: a and b must be > 0 (write "
                         f"{'raw_only' if a == 0 else 'fg_only'} for {a}:{b})")
    return Ratio(key, a, b)
