# Unitree G1 humanoid with two Inspire hands (26 joints): 7 per arm, then 6 per hand.
# Inspire hand joints read 1.0 when open and 0.0 when closed.
description: Unitree G1 + Inspire hands, absolute joint state and joint position targets
slices:
  - {name: left_arm, arm: left, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}, action: {start: 0, stop: 7, tag: abs_joint}}
  - {name: right_arm, arm: right, kind: joint,
     state: {start: 7, stop: 14, tag: abs_joint}, action: {start: 7, stop: 14, tag: abs_joint}}
  - {name: left_hand, arm: left, kind: gripper, gripper_open: 1.0, gripper_closed: 0.0,
     state: {start: 14, stop: 20, tag: abs_joint}, action: {start: 14, stop: 20, tag: abs_joint}}
  - {name: right_hand, arm: right, kind: gripper, gripper_open: 1.0, gripper_closed: 0.0,
     state: {start: 20, stop: 26, tag: abs_joint}, action: {start: 20, stop: 26, tag: abs_joint}}
