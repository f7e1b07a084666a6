"""The VLM answerer: SPEC §6 frames, all questions of an episode in one prompt, one caption
request per setting, through the project's OpenAI-compatible client."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from finevla_pipeline.annotate.frames import FrameSet
from finevla_pipeline.annotate.vlm import ChatClient, ChatRequest, ImagePart, VLMError
from finevla_pipeline.bench.answerers import BenchEpisode, EpisodeAnswers, Reply
from finevla_pipeline.bench.items import VQAItem
from finevla_pipeline.bench.templates import load_bench_prompt

FrameLoader = Callable[[BenchEpisode], FrameSet]
FRAME_ERRORS = (FileNotFoundError, KeyError, ValueError, OSError, RuntimeError)


def questions_block(questions: tuple[VQAItem, ...] | list[VQAItem]) -> str:
    lines = []
    for i, q in enumerate(questions, start=1):
        line = f"Q{i} [{q.question_id}] ({q.answer_type}) {q.question}"
        if q.options:
            line += " Options: " + q.option_block()
        lines.append(line)
    return "\n".join(lines)


def vqa_request(ep: BenchEpisode, images: tuple[ImagePart, ...]) -> ChatRequest:
    system, user = load_bench_prompt("vqa").render(questions=questions_block(ep.questions))
    return ChatRequest(system, user, images)


def caption_request(setting: str, task: str, images: tuple[ImagePart, ...]) -> ChatRequest:
    values = {"task": task} if setting == "easy" else {}
    system, user = load_bench_prompt(f"caption_{setting}").render(**values)
    return ChatRequest(system, user, images)


def ask(client: ChatClient, request: ChatRequest) -> Reply:
    try:
        c = client.complete(request)
    except VLMError as err:
        return Reply(status="failed", reason=err.reason)
    return Reply(c.text, "ok", None, c.prompt_tokens, c.completion_tokens, c.seconds, c.cached)


def parse_caption(text: str) -> list[str]:
    """Caption steps from a ``{"Step1": ...}`` reply (raises ValueError with the reason)."""
    from finevla_pipeline.annotate.schema import SchemaError, parse_steps
    from finevla_pipeline.annotate.vlm import JSONExtractError, extract_json

    try:
        return parse_steps(extract_json(text))
    except (JSONExtractError, SchemaError) as err:
        raise ValueError(f"caption reply: {err}") from None


@dataclass
class VLMAnswerer:
    client: ChatClient
    frame_loader: FrameLoader
    name: str = "vlm"
    contact_sheets: bool = False

    def answer(self, ep: BenchEpisode) -> EpisodeAnswers:
        from finevla_pipeline.annotate.hybrid import frame_parts

        try:
            images = frame_parts(self.frame_loader(ep), self.contact_sheets)
        except FRAME_ERRORS as err:
            bad = Reply(status="failed", reason=f"frames: {type(err).__name__}: {err}")
            return EpisodeAnswers(bad, {c.setting: (bad, []) for c in ep.captions})
        vqa = ask(self.client, vqa_request(ep, images)) if ep.questions else Reply("{}")
        captions = {}
        for c in ep.captions:
            r = ask(self.client, caption_request(c.setting, c.instruction or ep.task, images))
            steps: list[str] = []
            if r.status == "ok":
                try:
                    steps = parse_caption(r.text)
                except ValueError as err:
                    r.status, r.reason = "failed", str(err)
            captions[c.setting] = (r, steps)
        return EpisodeAnswers(vqa, captions)
