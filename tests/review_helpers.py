"""tests/review/conftest.py as a plain module (make_dataset, write_tables, FRAMES, ...), for
tests outside tests/review that build the same small LeRobot dataset and review tables."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

_CONFTEST = Path(__file__).resolve().parent / "review" / "conftest.py"
_NAME = "finevla_review_test_fixtures"


def review_helpers() -> ModuleType:
    if _NAME not in sys.modules:
        spec = importlib.util.spec_from_file_location(_NAME, _CONFTEST)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[_NAME] = mod  # its dataclasses look their module up
        spec.loader.exec_module(mod)
    return sys.modules[_NAME]
