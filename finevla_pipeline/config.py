"""Pydantic models of ``finevla.yaml`` (or the file named by ``$FINEVLA_CONFIG``).

A bad file fails at load with one message that names the file, the source and the field,
e.g. ``finevla.yaml: source 'g1': field_map.slices[2].state.tag: unknown tag 'abs_foo'``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

PRESETS_DIR = Path(__file__).resolve().parent.parent / "assets" / "presets"
DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "finevla.yaml"

STATE_TAGS = ("abs_joint", "abs_rotvec", "abs_quat", "abs_wxyz", "abs_euler")
ACTION_TAGS = ("abs_joint", "delta_joint", "rel_joint") + tuple(
    f"{t}_{k}" for t in ("abs", "delta", "rel") for k in ("rotvec", "quat", "wxyz", "euler")
)
ROT_WIDTH = {"rotvec": 3, "euler": 3, "quat": 4, "wxyz": 4}


class ConfigError(ValueError):
    """A configuration problem; the message names the file, the source and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def tag_parts(tag: str) -> tuple[str, str]:
    """``"delta_euler"`` -> ``("delta", "euler")``."""
    temporal, _, kinematic = tag.partition("_")
    return temporal, kinematic


class VecRef(_Strict):
    """A slice ``[start, stop)`` of one vector feature of the dataset, with its tag."""

    key: str | None = None  # defaults: "observation.state" for state, "action" for action
    start: int = Field(ge=0)
    stop: int = Field(gt=0)
    tag: str

    @model_validator(mode="after")
    def _check(self) -> VecRef:
        if self.stop <= self.start:
            raise ValueError(f"stop ({self.stop}) must be > start ({self.start})")
        return self

    @property
    def width(self) -> int:
        return self.stop - self.start


class SliceSpec(_Strict):
    """One physical quantity (an arm's joints, an EEF pose, a gripper) in state and action.

    ``kind`` decides the canonical space: ``joint`` (absolute joints), ``eef`` (position m +
    quaternion xyzw, w >= 0) or ``gripper`` (each dim mapped to [0, 1], 0 = open).
    """

    name: str
    arm: str = "main"
    kind: Literal["joint", "eef", "gripper"]
    state: VecRef | None = None
    action: VecRef | None = None
    euler_convention: str = "xyz"
    delta_frame: Literal["world", "local"] = "world"
    gripper_open: float = 0.0
    gripper_closed: float = 1.0

    @model_validator(mode="after")
    def _check(self) -> SliceSpec:
        if self.state is None and self.action is None:
            raise ValueError("a slice needs a state or an action reference")
        if self.state is not None and self.state.tag not in STATE_TAGS:
            raise ValueError(f"state.tag: unknown state tag {self.state.tag!r}; "
                             f"expected one of {', '.join(STATE_TAGS)}")
        if self.action is not None and self.action.tag not in ACTION_TAGS:
            raise ValueError(f"action.tag: unknown action tag {self.action.tag!r}; "
                             f"expected one of {', '.join(ACTION_TAGS)}")
        for role, ref in (("state", self.state), ("action", self.action)):
            if ref is None:
                continue
            _temporal, kin = tag_parts(ref.tag)
            if self.kind in ("joint", "gripper") and kin != "joint":
                raise ValueError(f"{role}.tag: a {self.kind} slice needs a *_joint tag, "
                                 f"got {ref.tag!r}")
            if self.kind == "eef":
                if kin == "joint":
                    raise ValueError(f"{role}.tag: an eef slice needs a rotation tag, "
                                     f"got {ref.tag!r}")
                want = 3 + ROT_WIDTH[kin]
                if ref.width != want:
                    raise ValueError(f"{role}: {ref.tag} needs {want} values (3 position + "
                                     f"{ROT_WIDTH[kin]} rotation), slice has {ref.width}")
        if self.action is not None and self.state is None and not self.action.tag.startswith("abs"):
            raise ValueError(f"action.tag {self.action.tag!r} is relative to the state, "
                             "but the slice has no state reference")
        if self.state is not None and self.action is not None and self.kind != "eef" \
                and self.state.width != self.action.width:
            raise ValueError(f"state width ({self.state.width}) != action width "
                             f"({self.action.width})")
        if self.kind == "gripper" and self.gripper_open == self.gripper_closed:
            raise ValueError("gripper_open and gripper_closed must differ")
        return self


class FieldMap(_Strict):
    slices: list[SliceSpec]
    description: str = ""

    @model_validator(mode="after")
    def _check(self) -> FieldMap:
        names = [s.name for s in self.slices]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"slice names must be unique, repeated: {dup}")
        if not self.slices:
            raise ValueError("a field map needs at least one slice")
        return self

    @property
    def arms(self) -> list[str]:
        return sorted({s.arm for s in self.slices})


class Thresholds(_Strict):
    """Quality gate thresholds (SPEC §2)."""

    min_seconds: float = 1.0
    black_level: float = 10.0  # mean intensity below this (0-255) counts as black
    black_fraction: float = 0.2  # reject above this fraction of black frames
    video_sample_fps: float = 4.0  # frames/s decoded for the black-segment check
    consistency: float | None = None  # action-state DTW threshold; None = median + k*MAD
    consistency_mad_k: float = 5.0
    # the default threshold never goes below this (per-frame cost units): on clean data the
    # MAD is ~0 and median + k*MAD alone would reject perfectly consistent episodes
    consistency_floor: float = 0.05


class SimSpec(_Strict):
    """Generation settings of a ``format: maniskill`` source (the embedded default)."""

    tasks: list[str] = Field(default_factory=list)  # empty = every registered task
    episodes_per_variant: int = 10
    seed: int = 0
    cameras: list[str] = Field(default_factory=lambda: ["base_camera"])
    image_size: int = 128
    options: dict[str, Any] = Field(default_factory=dict)


class VLMSpec(_Strict):
    """An OpenAI-compatible chat endpoint. The key is read from ``api_key_env``."""

    base_url: str
    model: str
    api_key_env: str | None = None
    timeout_s: float = 120.0
    max_concurrency: int = 4
    max_retries: int = 4
    temperature: float = 0.0
    max_tokens: int = 2048
    mode: Literal["vlm", "hybrid"] = "hybrid"
    backoff_s: float = 0.5  # first retry wait (doubles, jittered; Retry-After honoured)
    contact_sheets: bool = False  # send timestamped contact sheets instead of single frames


class SourceConfig(_Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")]
    format: Literal["lerobot", "maniskill"]
    path: str | None = None
    preset: str | None = None
    field_map: FieldMap | None = None
    thresholds: Thresholds = Field(default_factory=Thresholds)
    sim: SimSpec | None = None
    vlm: VLMSpec | None = None
    main_camera: str | None = None  # video key that decides step boundaries
    propagate_max_distance: float | None = None  # None: use the cluster's own radius

    @model_validator(mode="after")
    def _check(self) -> SourceConfig:
        if self.preset and self.field_map:
            raise ValueError("give either preset or field_map, not both")
        if not self.preset and not self.field_map:
            raise ValueError("needs a preset name or a field_map")
        if self.format == "lerobot" and not self.path:
            raise ValueError("path: a lerobot source needs the dataset directory")
        return self


class DTWSpec(_Strict):
    w_pos: float = 1.0
    w_rot: float = 1.0
    w_grip: float = 100.0
    threads: int | None = None
    plots_top_tasks: int = 3


class ReviewSpec(_Strict):
    database_url: str | None = None  # default: sqlite under the data root
    lease_minutes: float = 20.0


class Config(_Strict):
    data_root: str = "data"
    sources: list[SourceConfig]
    dtw: DTWSpec = Field(default_factory=DTWSpec)
    vlm: VLMSpec | None = None  # global default endpoint; a source's own wins
    review: ReviewSpec = Field(default_factory=ReviewSpec)
    config_path: str | None = None  # filled by load_config
    # load_config(strict=False): sources set aside (name -> error) and every source's name
    _invalid_sources: dict[str, str] = PrivateAttr(default_factory=dict)
    _source_names: list[str] = PrivateAttr(default_factory=list)

    @property
    def partition_names(self) -> list[str]:
        """Every source's name, valid or set aside, in file order (the DAG's partitions)."""
        return self._source_names or [s.name for s in self.sources]

    @property
    def invalid_sources(self) -> dict[str, str]:
        return dict(self._invalid_sources)

    @field_validator("sources")
    @classmethod
    def _unique(cls, v: list[SourceConfig]) -> list[SourceConfig]:
        if not v:
            raise ValueError("at least one source is needed (they are the DAG's partitions)")
        names = [s.name for s in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"source names must be unique, repeated: {dup}")
        return v

    # -- helpers -------------------------------------------------------------------
    @property
    def root(self) -> Path:
        p = Path(self.data_root).expanduser()
        if not p.is_absolute() and self.config_path:
            p = Path(self.config_path).parent / p
        return p.resolve()

    def source(self, name: str) -> SourceConfig:
        for s in self.sources:
            if s.name == name:
                return s
        if name in self._invalid_sources:
            raise ConfigError(self._invalid_sources[name])
        raise KeyError(f"no source named {name!r} in {self.config_path}; "
                       f"known: {[s.name for s in self.sources]}")

    def source_path(self, src: SourceConfig) -> Path | None:
        if src.path is None:
            return None
        p = Path(src.path).expanduser()
        if not p.is_absolute() and self.config_path:
            p = Path(self.config_path).parent / p
        return p.resolve()

    def field_map(self, src: SourceConfig) -> FieldMap:
        if src.field_map is not None:
            return src.field_map
        return load_preset(src.preset or "", where=f"{self.config_path}: source {src.name!r}")

    def vlm_for(self, src: SourceConfig) -> VLMSpec | None:
        return src.vlm or self.vlm


def _format_error(err: ValidationError, where: str, raw: dict[str, Any] | None) -> str:
    lines = []
    for e in err.errors():
        loc = list(e["loc"])
        prefix = where
        if raw is not None and len(loc) >= 2 and loc[0] == "sources" and isinstance(loc[1], int):
            try:
                name = raw["sources"][loc[1]].get("name", f"#{loc[1]}")
            except (KeyError, IndexError, AttributeError, TypeError):
                name = f"#{loc[1]}"
            prefix = f"{where}: source {name!r}"
            loc = loc[2:]
        field = ".".join(str(p) for p in loc if p not in ("function-after",)) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        lines.append(f"{prefix}: {field}: {msg}")
    return "\n".join(lines)


def load_preset(name: str, where: str = "") -> FieldMap:
    path = PRESETS_DIR / f"{name}.yaml"
    # a preset is a file name in assets/presets/, never a path
    if not name or "/" in name or "\\" in name or name.startswith(".") or not path.is_file():
        known = sorted(p.stem for p in PRESETS_DIR.glob("*.yaml"))
        raise ConfigError(f"{where}: preset: unknown preset {name!r}; known: {known}")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path} (preset {name!r}): not valid YAML: {err}") from None
    try:
        return FieldMap.model_validate(raw)
    except ValidationError as err:
        raise ConfigError(_format_error(err, f"{path} (preset {name!r})", None)) from None


def config_path_from_env() -> Path:
    return Path(os.environ.get("FINEVLA_CONFIG") or DEFAULT_CONFIG)


def _split_bad_sources(raw: dict[str, Any], p: Path) -> tuple[list[Any], dict[str, str]]:
    """Validate each source on its own: (the good raw sources, name -> error of the bad)."""
    good, bad = [], {}
    for src in raw.get("sources") or []:
        name = src.get("name") if isinstance(src, dict) else None
        try:
            one = Config.model_validate({**raw, "sources": [src], "config_path": str(p.resolve())})
            one.field_map(one.sources[0])
        except ValidationError as err:
            msg = _format_error(err, str(p), {**raw, "sources": [src]})
            if not isinstance(name, str) or "source " not in msg:
                raise ConfigError(msg) from None  # not one source's problem: all fail
            bad[name] = msg
            continue
        except ConfigError as err:
            if not isinstance(name, str):
                raise
            bad[name] = str(err)
            continue
        good.append(src)
    return good, bad


def load_config(path: str | os.PathLike[str] | None = None, *, strict: bool = True) -> Config:
    """Load and validate the config; every preset named by a source is resolved now.

    ``strict=False`` (the Dagster code location and resource): a source whose own entry is
    invalid (a typo in its preset, a bad field) is set aside instead of failing the whole
    config; ``cfg.source(name)`` then raises its ConfigError, so only that partition fails.
    """
    p = Path(path) if path is not None else config_path_from_env()
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found")
    try:
        raw = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML: {err}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    bad: dict[str, str] = {}
    names = [s.get("name") for s in raw.get("sources") or [] if isinstance(s, dict)]
    if not strict and isinstance(raw.get("sources"), list):
        good, bad = _split_bad_sources(raw, p)
        raw = {**raw, "sources": good} if good else raw
    try:
        cfg = Config.model_validate({**raw, "config_path": str(p.resolve())})
    except ValidationError as err:
        raise ConfigError(_format_error(err, str(p), raw)) from None
    for src in cfg.sources:
        cfg.field_map(src)  # fail at load on an unknown or invalid preset
    cfg._invalid_sources = bad
    cfg._source_names = [n for n in names if isinstance(n, str)]
    return cfg
