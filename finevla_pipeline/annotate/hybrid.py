"""VLM drafting: request building (vlm and hybrid modes), one repair re-prompt, the outcome.

In ``vlm`` mode the model decides the steps from the frames. In ``hybrid`` mode the signal
skeleton fixes the steps (count, order, time spans, measured facts) and the model words
and enriches them; a reply with a different step count is sent back once for repair.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from finevla_pipeline.annotate.frames import FrameSet, contact_sheets, to_jpeg
from finevla_pipeline.annotate.kinematic import KStep
from finevla_pipeline.annotate.prompts import load_prompt
from finevla_pipeline.annotate.render import skeleton_lines
from finevla_pipeline.annotate.schema import SchemaError, parse_steps
from finevla_pipeline.annotate.vlm import (
    ChatClient,
    ChatRequest,
    ImagePart,
    JSONExtractError,
    VLMError,
    extract_json,
)


@dataclass
class VLMOutcome:
    texts: list[str] | None
    status: str  # "ok" | "failed"
    reason: str | None = None
    prompt_tokens: int = 0
    completion_tokens: int = 0
    seconds: float = 0.0
    calls: int = 0
    cached_calls: int = 0
    repaired: bool = False
    prompts: list[str] = field(default_factory=list)


def frame_parts(fs: FrameSet, sheets: bool = False, quality: int = 85) -> tuple[ImagePart, ...]:
    """Captioned images, view by view (main first): one per time point, or contact sheets."""
    parts: list[ImagePart] = []
    for v in fs.views:
        if sheets:
            for sh in contact_sheets(v):
                parts.append(ImagePart(to_jpeg(sh.image, quality),
                                       f"{v.label}, contact sheet {sh.t0:.2f}s-{sh.t1:.2f}s "
                                       f"({sh.n_tiles} tiles, time on each tile)"))
        else:
            for t, im in zip(v.timestamps, v.images, strict=True):
                parts.append(ImagePart(to_jpeg(im, quality), f"{v.label} t={t:.2f}s"))
    return tuple(parts)


def build_request(task: str, fs: FrameSet, mode: str, skeleton: list[KStep] | None = None,
                  sheets: bool = False) -> tuple[ChatRequest, list[str], int | None]:
    """(request, prompt file names used, expected step count or None)."""
    multi = len(fs.views) > 1
    name = "fg_multi_view" if multi else "fg_single_view"
    ts = fs.main.timestamps
    duration = float(ts[-1] - ts[0]) if len(ts) else 0.0
    views = "; ".join(f"{v.label}" for v in fs.views)
    system, user = load_prompt(name).render(task=task, n_frames=fs.n_time_points, fps=fs.fps,
                                            duration_s=f"{duration:.1f}", n_views=len(fs.views),
                                            views=views)
    names, expected = [name], None
    if mode == "hybrid":
        if not skeleton:
            raise ValueError("hybrid mode needs a non-empty signal skeleton")
        _, extra = load_prompt("hybrid_skeleton").render(n_steps=len(skeleton),
                                                         skeleton=skeleton_lines(skeleton))
        user = f"{user}\n\n{extra}"
        names.append("hybrid_skeleton")
        expected = len(skeleton)
    elif mode != "vlm":
        raise ValueError(f"unknown VLM mode {mode!r}; expected vlm or hybrid")
    return ChatRequest(system, user, frame_parts(fs, sheets)), names, expected


def _parse(text: str, expected: int | None) -> list[str]:
    return parse_steps(extract_json(text), expected)


def repair_request(previous: str, error: str, expected: int | None) -> ChatRequest:
    rule = f" with exactly {expected} steps" if expected else ""
    system, user = load_prompt("repair").render(previous=previous.strip()[:6000] or "(empty)",
                                                error=error, count_rule=rule)
    return ChatRequest(system, user)


def draft_with_vlm(client: ChatClient, request: ChatRequest, expected: int | None,
                   prompts: list[str]) -> VLMOutcome:
    """Ask, parse, repair once if needed. Never raises for a model or transport failure."""
    out = VLMOutcome(None, "failed", prompts=list(prompts))
    text = ""
    for stage in ("ask", "repair"):
        req = request
        if stage == "repair":
            req = repair_request(text, out.reason or "", expected)
            out.prompts.append("repair")
        try:
            c = client.complete(req)
        except VLMError as err:
            out.reason = f"{stage}: {err.reason}"
            return out
        out.calls += 1
        out.cached_calls += int(c.cached)
        out.prompt_tokens += c.prompt_tokens
        out.completion_tokens += c.completion_tokens
        out.seconds += c.seconds
        text = c.text
        try:
            out.texts = _parse(text, expected)
        except (JSONExtractError, SchemaError) as err:
            what = "invalid reply after one repair" if stage == "repair" else "invalid reply"
            out.reason = f"{what}: {err}"
            continue
        out.status, out.repaired = "ok", stage == "repair"
        out.reason = "repaired after one re-prompt" if out.repaired else None
        return out
    return out
