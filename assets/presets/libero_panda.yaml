# LIBERO (robosuite Panda, OSC_POSE controller), 20 fps, the hdf5 source's default LIBERO keys:
# observation.state (15): obs/joint_states (7 joints, rad), obs/ee_states (EEF position m +
#   axis-angle, robot base frame), obs/gripper_states (2 finger joints: +0.04 .. 0 and its
#   mirror -0.04 .. 0, open .. closed; one gripper slice each, every state dim is mapped).
# action (7): OSC_POSE deltas normalised to [-1, 1] (x 0.05 m position, x 0.5 rad axis-angle
#   at robosuite's default output limits), then the gripper command (-1 open, +1 close).
#   The canonical EEF delta is therefore in those scaled units, not in metres/radians.
description: LIBERO Panda (robosuite OSC_POSE), joints + EEF axis-angle state, normalised EEF deltas
slices:
  - {name: arm, arm: main, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: eef, arm: main, kind: eef,
     state: {start: 7, stop: 13, tag: abs_rotvec}, action: {start: 0, stop: 6, tag: delta_rotvec}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 13, stop: 14, tag: abs_joint}}
  - {name: gripper_mirror, arm: main, kind: gripper, gripper_open: -0.04, gripper_closed: 0.0,
     state: {start: 14, stop: 15, tag: abs_joint}}
  - {name: gripper_cmd, arm: main, kind: gripper, gripper_open: -1.0, gripper_closed: 1.0,
     action: {start: 6, stop: 7, tag: abs_joint}}
