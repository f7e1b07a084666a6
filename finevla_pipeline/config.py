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

from finevla_policy.sim.spec import GenerationSpec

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


class SimSpec(GenerationSpec):
    """Generation settings of a ``format: maniskill`` source (the embedded default): the
    sim's own ``GenerationSpec`` fields, frozen like the rest of the config."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class StreamSpec(_Strict):
    """One MCAP topic feeding ``observation.state`` or ``action`` (streams concatenate in order).

    ``sensor_msgs/JointState``: ``names`` picks joints (in this order), ``field`` the array;
    ``geometry_msgs/PoseStamped|Pose|TransformStamped``: 7 values [x y z qx qy qz qw];
    ``tf2_msgs/TFMessage``: the transform ``parent`` -> ``frame`` (7 values);
    ``std_msgs/Float64MultiArray|Float32MultiArray``: ``data`` (``width`` values, checked);
    ``std_msgs/Float64|Float32``: 1 value.
    """

    topic: str
    names: list[str] | None = None
    field: Literal["position", "velocity", "effort"] = "position"
    frame: str | None = None
    parent: str | None = None
    width: int | None = Field(default=None, gt=0)


class McapSpec(_Strict):
    """Topic map, episode splitting and resampling of a ``format: mcap`` source."""

    fps: float = Field(default=30.0, gt=0)
    state: list[StreamSpec] = Field(min_length=1)
    action: list[StreamSpec] = Field(default_factory=list)  # empty: action[t] = state[t+1]
    cameras: dict[str, str] = Field(default_factory=dict)  # camera name -> image topic
    task: str | None = None  # the task string itself ...
    task_topic: str | None = None  # ... or a std_msgs/String topic (first message) ...
    task_metadata: str | None = None  # ... or a key of the bag's metadata
    split: Literal["bag", "marker", "gap"] = "bag"
    marker_topic: str | None = None  # split: marker; each message starts an episode
    gap_s: float = Field(default=1.0, gt=0)  # split: gap; silence that ends an episode
    stamp: Literal["header", "log_time"] = "header"
    state_tolerance_s: float | None = Field(default=None, gt=0)  # default 5 / fps
    image_tolerance_s: float | None = Field(default=None, gt=0)  # default 1 / fps

    @model_validator(mode="after")
    def _check(self) -> McapSpec:
        if self.split == "marker" and not self.marker_topic:
            raise ValueError("split: marker needs marker_topic")
        if sum(x is not None for x in (self.task, self.task_topic, self.task_metadata)) > 1:
            raise ValueError("give at most one of task, task_topic, task_metadata")
        for role, streams in (("state", self.state), ("action", self.action)):
            for i, st in enumerate(streams):
                if (st.frame is None) != (st.parent is None):
                    raise ValueError(f"{role}[{i}] ({st.topic}): a TF stream needs both "
                                     "parent and frame")
        return self


class Hdf5Spec(_Strict):
    """Keys (relative to one demo/episode group) of a ``format: hdf5`` source; ``None`` takes
    the detected layout's default."""

    layout: Literal["auto", "robomimic", "aloha", "maniskill"] = "auto"
    state: list[str] | None = None
    action: list[str] | None = None
    cameras: dict[str, str] | None = None  # camera name -> image key
    fps: float | None = Field(default=None, gt=0)
    task: str | None = None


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
    format: Literal["lerobot", "maniskill", "mcap", "hdf5"]
    path: str | None = None
    preset: str | None = None
    field_map: FieldMap | None = None
    thresholds: Thresholds = Field(default_factory=Thresholds)
    sim: SimSpec | None = None
    mcap: McapSpec | None = None  # format: mcap
    hdf5: Hdf5Spec | None = None  # format: hdf5
    vlm: VLMSpec | None = None
    main_camera: str | None = None  # video key that decides step boundaries
    # check: gate every camera's video (SPEC §2); none: ignore the dataset's videos (a
    # dataset shipped without them): no video gate, video_status "skipped", no frames for
    # VLM drafts, contact sheets or the review page (docs/ingest.md, "Sources without video")
    video: Literal["check", "none"] = "check"
    propagate_max_distance: float | None = None  # None: use the cluster's own radius

    @model_validator(mode="after")
    def _check(self) -> SourceConfig:
        if self.preset and self.field_map:
            raise ValueError("give either preset or field_map, not both")
        if not self.preset and not self.field_map:
            raise ValueError("needs a preset name or a field_map")
        if self.format == "lerobot" and not self.path:
            raise ValueError("path: a lerobot source needs the dataset directory")
        if self.format in ("mcap", "hdf5") and not self.path:
            raise ValueError(f"path: a {self.format} source needs a file or directory")
        if self.format == "mcap" and self.mcap is None:
            raise ValueError("mcap: a mcap source needs its topic map (mcap: {state: [...]})")
        return self


class DTWSpec(_Strict):
    w_pos: float = 1.0
    w_rot: float = 1.0
    w_grip: float = 100.0
    threads: int | None = None
    plots_top_tasks: int = 3
    # the dendrogram cut (docs/dedupe.md, "Clusters"): nested (default) or the SPEC's paper
    cut: Literal["nested", "paper"] = "nested"
    nested_gap: float = Field(1.25, gt=0)
    min_cluster_size: int = Field(2, ge=1)
    nested_min_height: float = Field(0.4, ge=0)  # a nested split merges at least this high
    # then split every cluster by the members' own signal facts on these factors
    # (review.label_facts.FACTORS; [] turns it off)
    split_facts: tuple[Literal["target", "arm", "approach", "rotation", "tilt", "base", "zone",
                               "retry"], ...] = (
        "target", "arm", "approach", "rotation", "tilt", "base", "zone", "retry")
    merge_same_facts: bool = True  # DTW clusters of one uniform fact key merge first


class ReviewSpec(_Strict):
    database_url: str | None = None  # default: sqlite under the data root
    lease_minutes: float = 20.0


class HeldOutSpec(_Strict):
    """Episodes never trained on (in no mixture). Sim variants and task names are read from
    the generated dataset's ground truth; ``tasks`` also matches a source's task string."""

    variants: list[str] = Field(default_factory=lambda: ["left_to_right_zone"])
    tasks: list[str] = Field(default_factory=list)  # env id, task name or task string
    episodes: list[str] = Field(default_factory=list)  # "<source>/<episode_index>"


class BenchSplitSpec(_Strict):
    """The benchmark split: episodes held out of every training mixture (RoboFine-Bench
    items come from these). An episode is in it when listed in ``episodes`` or when the
    hash of ``salt`` + its id falls below ``fraction`` (stable: adding episodes never moves
    one in or out). ``finevla_pipeline.mixtures.bench_split(cfg)`` gives the ids."""

    fraction: float = Field(default=0.1, ge=0.0, lt=1.0)
    episodes: list[str] = Field(default_factory=list)
    salt: str = "finevla-bench"


class TrainSpec(_Strict):
    """``train:``: what the FG:Raw training mixtures (SPEC §9) are built from. The policy and
    evaluation settings live in their own nested models next to these fields."""

    sources: list[str] = Field(default_factory=list)  # empty: every configured source
    fg_set: Literal["representatives", "verified"] = "representatives"
    ratios: list[str] = Field(default_factory=lambda: list(_ratio_keys()))
    mode: Literal["sampling", "pairing"] = "sampling"
    seed: int = 0
    # trainer seeds of every (ratio, head): the first trains policies/<ratio>/<head>/, each
    # further one policies/<ratio>/seeds/<k>/<head>/ (training-run replicates on the same
    # mixture, evaluated on the same scenes); empty: [seed]
    seeds: list[int] = Field(default_factory=list)
    held_out: HeldOutSpec = Field(default_factory=HeldOutSpec)
    bench_split: BenchSplitSpec = Field(default_factory=BenchSplitSpec)
    epoch_draws: int | None = Field(default=None, gt=0)  # None: one draw per frame

    @field_validator("ratios")
    @classmethod
    def _ratios(cls, v: list[str]) -> list[str]:
        from finevla_pipeline.mixtures.ratios import parse_ratio

        for key in v:
            parse_ratio(key)
        if len(set(v)) != len(v):
            raise ValueError(f"ratios must be unique, got {v}")
        return v

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: list[int]) -> list[int]:
        if len(set(v)) != len(v):
            raise ValueError(f"seeds must be unique, got {v}")
        if any(k < 0 for k in v):
            raise ValueError(f"seeds must be >= 0, got {v}")
        return v

    @property
    def trainer_seeds(self) -> list[int]:
        """The trainer seeds of every (ratio, head), the first one the primary checkpoint."""
        return list(self.seeds) or [self.seed]


def _ratio_keys() -> tuple[str, ...]:
    from finevla_pipeline.mixtures.ratios import RATIO_KEYS

    return RATIO_KEYS


class BenchModelSpec(_Strict):
    """One answerer of RoboFine-Bench (a ``bench_predictions`` partition): an
    OpenAI-compatible VLM (``kind: vlm`` with ``vlm:``) or a baseline that needs no model
    (``signal``: the signal annotator's own slots; ``facts``: the upper bound; ``chance``)."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")]
    kind: Literal["vlm", "signal", "facts", "chance"]
    vlm: VLMSpec | None = None

    @model_validator(mode="after")
    def _check(self) -> BenchModelSpec:
        if self.kind == "vlm" and self.vlm is None:
            raise ValueError(f"model {self.name!r}: kind vlm needs a vlm: endpoint")
        if self.kind != "vlm" and self.vlm is not None:
            raise ValueError(f"model {self.name!r}: kind {self.kind} takes no vlm: endpoint")
        return self


def _default_bench_models() -> list[BenchModelSpec]:
    return [BenchModelSpec(name=k, kind=k) for k in ("signal", "facts", "chance")]


class BenchSpec(_Strict):
    """``bench:``: RoboFine-Bench (SPEC §8). Episodes come from ``train.bench_split``."""

    sources: list[str] = Field(default_factory=list)  # empty: every configured source
    seed: int = 0  # option shuffling / yes-no coins (with the question id)
    max_episodes: int | None = Field(default=None, gt=0)  # per source
    models: list[BenchModelSpec] = Field(default_factory=_default_bench_models)
    judges: list[Literal["structured", "llm"]] = Field(default_factory=lambda: ["structured"])
    judge_vlm: VLMSpec | None = None  # the LLM judge's endpoint (judges: [.., llm])
    caption_aggregate: Literal["sample_mean", "pooled"] = "sample_mean"
    match_threshold: float = Field(default=0.72, gt=0, le=1)  # MiniLM cosine, free text
    partial_threshold: float = Field(default=0.55, gt=0, le=1)

    @model_validator(mode="after")
    def _check(self) -> BenchSpec:
        names = [m.name for m in self.models]
        if dup := sorted({n for n in names if names.count(n) > 1}):
            raise ValueError(f"models: names must be unique, repeated: {dup}")
        if "llm" in self.judges and self.judge_vlm is None:
            raise ValueError("judges: 'llm' needs judge_vlm (an OpenAI-compatible endpoint)")
        if self.partial_threshold > self.match_threshold:
            raise ValueError(f"partial_threshold ({self.partial_threshold}) > match_threshold "
                             f"({self.match_threshold})")
        return self

    def model(self, name: str) -> BenchModelSpec:
        for m in self.models:
            if m.name == name:
                return m
        raise KeyError(f"no bench model {name!r}; known: {[m.name for m in self.models]}")


class Config(_Strict):
    data_root: str = "data"
    sources: list[SourceConfig]
    dtw: DTWSpec = Field(default_factory=DTWSpec)
    vlm: VLMSpec | None = None  # global default endpoint; a source's own wins
    review: ReviewSpec = Field(default_factory=ReviewSpec)
    train: TrainSpec = Field(default_factory=TrainSpec)
    bench: BenchSpec = Field(default_factory=BenchSpec)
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

    def train_sources(self) -> list[SourceConfig]:
        """The sources the mixtures are built from (``train.sources``; empty: all). Checked
        here, not at load: a config loaded with ``strict=False`` validates each source on
        its own, where the other sources' names are unknown."""
        names = self.train.sources or [s.name for s in self.sources]
        known = [s.name for s in self.sources] + list(getattr(self, "_invalid_sources", {}))
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ConfigError(f"{self.config_path}: train.sources: unknown source(s) "
                              f"{unknown}; known: {known}")
        return [self.source(n) for n in names]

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


def load_config(path: str | os.PathLike[str] | None = None, *, strict: bool = False) -> Config:
    """Load and validate the config; every preset named by a source is resolved now.

    A source whose own entry is invalid (a typo in its preset, a bad field) is set aside
    instead of failing the whole config: it is left out of ``cfg.sources``, still listed in
    ``cfg.partition_names`` and ``cfg.invalid_sources``, and ``cfg.source(name)`` raises its
    ConfigError, so only that partition fails (``finevla config check`` reports it). When no
    source is valid, or the problem is not one source's, loading fails as a whole.
    ``strict=True`` fails on any bad source.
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
