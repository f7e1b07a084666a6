# DROID style (Franka Panda, 7 joints), one flat vector per role:
#   state  (14) = [7 joint positions, x, y, z, roll, pitch, yaw, gripper]
#   action (7)  = [target x, y, z, roll, pitch, yaw, target gripper]   absolute EEF pose
# Euler angles are extrinsic xyz (DROID's cartesian_position). Gripper: 0 = open, 1 = closed.
# A dataset keeping these as separate features points `key:` at them instead, e.g.
#   state: {key: observation.state.cartesian_position, start: 0, stop: 6, tag: abs_euler}
description: DROID-style 7-joint arm, absolute EEF euler pose actions, gripper
slices:
  - {name: arm_joints, arm: main, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: eef, arm: main, kind: eef, euler_convention: xyz,
     state: {start: 7, stop: 13, tag: abs_euler}, action: {start: 0, stop: 6, tag: abs_euler}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 0.0, gripper_closed: 1.0,
     state: {start: 13, stop: 14, tag: abs_joint}, action: {start: 6, stop: 7, tag: abs_joint}}
