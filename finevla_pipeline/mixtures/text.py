"""Instruction texts shared by the mixtures and the LeRobot exports."""

from __future__ import annotations

INSTRUCTION_MODES = ("raw", "fg", "both")


def fg_text(steps: dict[str, str]) -> str:
    """``{"Step1": "Reach the cup", ...}`` -> ``"Reach the cup. Grasp its handle."``."""
    parts = []
    for text in steps.values():
        t = " ".join(str(text).split())
        if t:
            parts.append(t if t[-1] in ".!?" else t + ".")
    return " ".join(parts)


def task_text(raw: str, fg: str, instruction: str) -> str:
    """The task text of an episode under ``instruction`` (raw | fg | both): ``raw`` keeps the
    original, ``fg`` the FG instruction, ``both`` gives ``"<raw>: <FG>"``; no FG text keeps
    the original in every mode."""
    if instruction == "raw" or not fg:
        return raw
    if instruction == "fg":
        return fg
    raw = raw.strip().rstrip(".!?:;")
    return f"{raw}: {fg}" if raw else fg
