# The ten dimensions of a fine-grained (FG) step annotation (SPEC §5), with their slots.
# kind: enum (one of `values`), text (short literal phrase), number (with optional min/max),
# int, bool, list (of enum `values`). Every slot is optional in a step: a step asserts only
# what is visible or supported by the signals.
version: 1
dimensions:
  action_sequence:
    primitive: {kind: enum, values: [approach, grasp, lift, move, place, release, rotate, push, retreat, hold, other]}
    gripper_state: {kind: enum, values: [open, closing, closed, opening]}
    step_order: {kind: int, min: 1}
    transition: {kind: text}
  active_actor:
    actor: {kind: enum, values: [left_arm, right_arm, both_arms, arm, left_hand, right_hand, both_hands, gripper, finger, end_effector]}
    coordination: {kind: enum, values: [stabilize_and_act, simultaneous, sequential, handoff]}
  target_object:
    category: {kind: text}
    colour: {kind: text}
    material: {kind: text}
    shape: {kind: text}
    size: {kind: text}
    spatial_reference: {kind: text}
  initial_configuration:
    pose: {kind: text}
    location: {kind: text}
    attachment: {kind: text}
    relation: {kind: text}
  final_configuration:
    pose: {kind: text}
    location: {kind: text}
    relation: {kind: text}
    object_state: {kind: text}
  contact_approach:
    contact_region: {kind: text}
    approach_direction: {kind: enum, values: [forward, backward, left, right, up, down]}
    grasp_type: {kind: text}
    modality: {kind: enum, values: [grasp, push, pinch, wrap, hook, press, none]}
  trajectory_orientation:
    translation_direction: {kind: list, values: [forward, backward, left, right, up, down]}
    path_shape: {kind: enum, values: [straight, arc, curved, zigzag]}
    extent_m: {kind: number, min: 0}
    rotation_direction: {kind: enum, values: [clockwise, counterclockwise]}
    rotation_axis: {kind: enum, values: [vertical, forward, lateral]}
    rotation_angle_deg: {kind: number, min: 0, max: 360}
  object_interaction:
    effect: {kind: text}
    affected_object: {kind: text}
  failure_recovery:
    failure_type: {kind: enum, values: [missed_grasp, slippage, drop, collision, other]}
    retry: {kind: bool}
    attempt: {kind: int, min: 1}
    slippage: {kind: bool}
  body_motion:
    base: {kind: enum, values: [static, moving, forward, backward, left, right, turning]}
    torso: {kind: text}
    camera: {kind: enum, values: [static, moving]}
