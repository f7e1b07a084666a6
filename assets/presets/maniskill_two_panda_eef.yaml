# Two ManiSkill Pandas side by side (FineVLA-Arm-v1), left arm (agent 0) first; each arm
# has the layout of maniskill_panda_eef.yaml:
#   state  (30) = [left: 7 joints, tcp xyz, tcp quat xyzw, gripper | right: the same]
#   action (16) = [left: target tcp xyz, target quat xyzw, gripper | right: the same]
# Poses in the shared world frame (+x forward, +y left, +z up). Gripper = finger opening in
# metres (0.04 = open, 0.0 = closed) in state and action.
description: two ManiSkill Pandas, joints + absolute TCP pose state, absolute TCP pose targets
slices:
  - {name: left_arm_joints, arm: left, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: left_tcp, arm: left, kind: eef,
     state: {start: 7, stop: 14, tag: abs_quat}, action: {start: 0, stop: 7, tag: abs_quat}}
  - {name: left_gripper, arm: left, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 14, stop: 15, tag: abs_joint}, action: {start: 7, stop: 8, tag: abs_joint}}
  - {name: right_arm_joints, arm: right, kind: joint,
     state: {start: 15, stop: 22, tag: abs_joint}}
  - {name: right_tcp, arm: right, kind: eef,
     state: {start: 22, stop: 29, tag: abs_quat}, action: {start: 8, stop: 15, tag: abs_quat}}
  - {name: right_gripper, arm: right, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 29, stop: 30, tag: abs_joint}, action: {start: 15, stop: 16, tag: abs_joint}}
