"""Prompt files (``assets/prompts/*.md``) and their rendering.

A prompt file starts with a front matter (``name``, ``version``) and has ``[system]`` and/or
``[user]`` sections. Placeholders are ``$name`` (``string.Template``), so JSON braces need no
escaping; a missing placeholder is an error naming the file and the key. ``$rules`` expands
to ``fg_rules.md`` (the SPEC §6 rules shared by both views). The prompt version recorded in
the drafts table is ``<name>@v<version>+<sha8>`` (sha of the file text and the rules it
uses), so an edit is visible even if someone forgets to bump the version.
"""

from __future__ import annotations

import functools
import hashlib
import re
import string
from dataclasses import dataclass
from pathlib import Path

PROMPTS_DIR = Path(__file__).resolve().parents[2] / "assets" / "prompts"
VARIANTS = ("fg_single_view", "fg_multi_view", "hybrid_skeleton", "repair", "caption_easy",
            "caption_hard")
_SECTION = re.compile(r"^\[(system|user)\]\s*$", re.MULTILINE)


class PromptError(ValueError):
    pass


@dataclass(frozen=True)
class PromptTemplate:
    name: str
    version: int
    sha8: str
    system: str
    user: str
    path: Path

    @property
    def tag(self) -> str:
        return f"{self.name}@v{self.version}+{self.sha8}"

    def render(self, **values: object) -> tuple[str, str]:
        """``(system, user)`` with placeholders filled; ``$rules`` is always available."""
        values.setdefault("rules", rules_text())
        out = []
        for part in (self.system, self.user):
            try:
                out.append(string.Template(part).substitute({k: str(v) for k, v in values.items()}))
            except KeyError as err:
                raise PromptError(f"{self.path}: placeholder ${err.args[0]} has no value") from None
            except ValueError as err:
                raise PromptError(f"{self.path}: bad placeholder: {err}") from None
        return out[0].strip(), out[1].strip()


def _front_matter(text: str, path: Path) -> tuple[dict[str, str], str]:
    if not text.startswith("---\n"):
        raise PromptError(f"{path}: expected a front matter block starting with '---'")
    head, sep, body = text[4:].partition("\n---\n")
    if not sep:
        raise PromptError(f"{path}: front matter is not closed with '---'")
    meta = {}
    for line in head.splitlines():
        k, _, v = line.partition(":")
        if k.strip():
            meta[k.strip()] = v.strip()
    return meta, body


@functools.cache
def load_prompt(name: str, directory: str | None = None) -> PromptTemplate:
    d = Path(directory) if directory else PROMPTS_DIR
    path = d / f"{name}.md"
    if not path.is_file():
        raise PromptError(f"{path}: prompt file not found; known: "
                          f"{sorted(p.stem for p in d.glob('*.md'))}")
    text = path.read_text()
    meta, body = _front_matter(text, path)
    if meta.get("name") != name:
        raise PromptError(f"{path}: front matter name {meta.get('name')!r} != file name {name!r}")
    try:
        version = int(meta.get("version", ""))
    except ValueError:
        raise PromptError(f"{path}: version must be an integer, "
                          f"got {meta.get('version')!r}") from None
    parts = _SECTION.split(body)
    sections = {parts[i]: parts[i + 1].strip() for i in range(1, len(parts) - 1, 2)}
    if not sections.get("user"):
        raise PromptError(f"{path}: needs a [user] section")
    hashed = text + (rules_text(directory) if "$rules" in text else "")
    sha8 = hashlib.sha256(hashed.encode()).hexdigest()[:8]
    return PromptTemplate(name, version, sha8, sections.get("system", ""), sections["user"], path)


@functools.cache
def rules_text(directory: str | None = None) -> str:
    return ((Path(directory) if directory else PROMPTS_DIR) / "fg_rules.md").read_text().strip()


def prompt_version(*names: str) -> str:
    """The tag recorded for a draft made with these prompt files, e.g. single + hybrid."""
    return ",".join(load_prompt(n).tag for n in names)
