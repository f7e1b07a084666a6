# ALOHA / AgileX Cobot Magic dual arm, 14 dims in state and action, left arm first:
#   [left 6 joints, left gripper, right 6 joints, right gripper]
# Actions are absolute joint position targets (leader-arm readings).
# Grippers follow ACT's normalised convention (1 = open, 0 = closed); a dataset storing raw
# gripper joint angles or widths should override gripper_open / gripper_closed.
description: ALOHA/AgileX 14-joint dual arm, absolute joint state and joint targets
slices:
  - {name: left_arm, arm: left, kind: joint,
     state: {start: 0, stop: 6, tag: abs_joint}, action: {start: 0, stop: 6, tag: abs_joint}}
  - {name: left_gripper, arm: left, kind: gripper, gripper_open: 1.0, gripper_closed: 0.0,
     state: {start: 6, stop: 7, tag: abs_joint}, action: {start: 6, stop: 7, tag: abs_joint}}
  - {name: right_arm, arm: right, kind: joint,
     state: {start: 7, stop: 13, tag: abs_joint}, action: {start: 7, stop: 13, tag: abs_joint}}
  - {name: right_gripper, arm: right, kind: gripper, gripper_open: 1.0, gripper_closed: 0.0,
     state: {start: 13, stop: 14, tag: abs_joint}, action: {start: 13, stop: 14, tag: abs_joint}}
