"""The steerability suite: tasks, their paired variants and their instructions.

Pure data (no SAPIEN import), so the pipeline can list tasks on a machine without Vulkan.
Within a task every variant shares the scene (same seed -> same object layout); variants
differ in one language-specified factor (SPEC §10). The raw instruction is the task's goal
in one short sentence that does not name the factor; each variant has its fine-grained (FG)
instruction.

Frames: world = robot base frame of the single-arm tasks shifted to the table centre;
+x forward (away from the robot), +y left, +z up. "Clockwise" is as seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

CONTROL_FREQ = 10  # Hz: control rate of every env and the recorded fps


@dataclass(frozen=True)
class Variant:
    name: str
    factor: str  # the one factor this variant pins: colour | approach | rotation | arm | pose
    fg_instruction: str
    params: dict[str, Any] = field(default_factory=dict)
    ood: bool = False  # an out-of-distribution actor-target combination (evaluation only)


@dataclass(frozen=True)
class TaskSpec:
    env_id: str
    name: str  # short name used in CLI and SimSpec.tasks (env id also accepted)
    raw_instruction: str
    variants: tuple[Variant, ...]
    bimanual: bool = False
    max_episode_steps: int = 200
    description: str = ""

    def variant(self, name: str) -> Variant:
        for v in self.variants:
            if v.name == name:
                return v
        raise KeyError(f"task {self.env_id}: no variant {name!r}; "
                       f"known: {[v.name for v in self.variants]}")

    @property
    def source_kind(self) -> str:
        """The field map a dataset of this task needs: one source per kind."""
        return "bimanual" if self.bimanual else "single"


TASKS: tuple[TaskSpec, ...] = (
    TaskSpec(
        env_id="FineVLA-Color-v1", name="color",
        raw_instruction="Put a cube in the green zone.",
        description="A red and a blue cube side by side (order random); put the named one in "
                    "the green zone.",
        variants=(
            Variant("red", "colour", "Pick up the red cube and place it in the green zone.",
                    {"target": "red_cube", "other": "blue_cube"}),
            Variant("blue", "colour", "Pick up the blue cube and place it in the green zone.",
                    {"target": "blue_cube", "other": "red_cube"}),
        ),
    ),
    TaskSpec(
        env_id="FineVLA-Approach-v1", name="approach",
        raw_instruction="Pick up the block.",
        description="A tall block; grasp it from above or from its left side, then lift it.",
        variants=(
            Variant("top", "approach",
                    "Approach the block from above, grasp its top and lift it.",
                    {"approach": "top"}),
            Variant("left", "approach",
                    "Approach the block from its left side, grasp it around the middle and "
                    "lift it.",
                    {"approach": "left"}),
        ),
    ),
    TaskSpec(
        env_id="FineVLA-Rotate-v1", name="rotate",
        raw_instruction="Turn the bar and put it back down.",
        description="A bar with a red tip; grasp, lift, turn it 90 degrees about the vertical "
                    "(clockwise or counter-clockwise seen from above), put it down, release.",
        variants=(
            Variant("cw", "rotation",
                    "Grasp the bar, lift it, turn it 90 degrees clockwise, put it down and "
                    "release it.",
                    {"direction": "cw", "angle_deg": -90.0}),
            Variant("ccw", "rotation",
                    "Grasp the bar, lift it, turn it 90 degrees counter-clockwise, put it down "
                    "and release it.",
                    {"direction": "ccw", "angle_deg": 90.0}),
        ),
    ),
    TaskSpec(
        env_id="FineVLA-Stack-v1", name="stack",
        raw_instruction="Stack the cubes.",
        description="A red and a blue cube; put one on top of the other.",
        variants=(
            Variant("red_on_blue", "colour", "Pick up the red cube and stack it on the blue cube.",
                    {"target": "red_cube", "base": "blue_cube"}),
            Variant("blue_on_red", "colour", "Pick up the blue cube and stack it on the red cube.",
                    {"target": "blue_cube", "base": "red_cube"}),
        ),
    ),
    TaskSpec(
        env_id="FineVLA-Pose-v1", name="pose", max_episode_steps=260,
        raw_instruction="Put the bar in the green zone.",
        description="A bar with a red tip lying on the table; carry it into the green zone and "
                    "either stand it up on one end or lay it down flat.",
        variants=(
            Variant("upright", "pose",
                    "Pick up the bar, stand it upright on its end in the green zone and "
                    "release it.",
                    {"pose": "upright"}),
            Variant("lying", "pose",
                    "Pick up the bar, lay it down flat in the green zone and release it.",
                    {"pose": "lying"}),
        ),
    ),
    TaskSpec(
        env_id="FineVLA-Arm-v1", name="arm", bimanual=True, max_episode_steps=220,
        raw_instruction="Put the cube in a zone.",
        description="Two Pandas side by side, a cube between them and one zone in front of "
                    "each arm; the named arm carries the cube into its zone (the last variant, "
                    "left arm into the right zone, is out of distribution).",
        variants=(
            Variant("left", "arm", "Use the left arm to put the cube in the left zone.",
                    {"arm": "left", "zone": "left_zone"}),
            Variant("right", "arm", "Use the right arm to put the cube in the right zone.",
                    {"arm": "right", "zone": "right_zone"}),
            Variant("left_to_right_zone", "arm",
                    "Use the left arm to put the cube in the right zone.",
                    {"arm": "left", "zone": "right_zone"}, ood=True),
        ),
    ),
)

_BY_KEY = {t.env_id: t for t in TASKS} | {t.name: t for t in TASKS}


def get_task(key: str) -> TaskSpec:
    """A task by env id (``FineVLA-Color-v1``) or short name (``color``)."""
    try:
        return _BY_KEY[key]
    except KeyError:
        raise KeyError(f"unknown sim task {key!r}; known: "
                       f"{', '.join(t.name for t in TASKS)} (or their env ids)") from None


def select_tasks(keys: list[str] | tuple[str, ...]) -> list[TaskSpec]:
    """Tasks named by ``keys`` (empty: every single-arm task, the default source)."""
    if not keys:
        return [t for t in TASKS if not t.bimanual]
    return [get_task(k) for k in keys]
