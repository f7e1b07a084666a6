"""The bench's prompt files (``finevla_pipeline/bench/prompts/*.md``), in the annotate
prompt format (front matter, ``[system]``/``[user]`` sections, ``$placeholders``)."""

from __future__ import annotations

from pathlib import Path

from finevla_pipeline.annotate.prompts import PromptTemplate, load_prompt

BENCH_PROMPTS = Path(__file__).resolve().parent / "prompts"
NAMES = ("vqa", "caption_easy", "caption_hard", "judge")


def load_bench_prompt(name: str) -> PromptTemplate:
    if name not in NAMES:
        raise KeyError(f"no bench prompt {name!r}; known: {', '.join(NAMES)}")
    return load_prompt(name, str(BENCH_PROMPTS))
