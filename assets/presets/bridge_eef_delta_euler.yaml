# Single 7-DoF arm, Bridge / RT-1 style (WidowX, Google robot):
#   state  (7) = [x, y, z, roll, pitch, yaw, gripper]      absolute EEF pose, extrinsic xyz
#   action (7) = [dx, dy, dz, droll, dpitch, dyaw, gripper] delta EEF + absolute gripper
# The rotation delta is applied in the world (base) frame: R[t+1] = dR * R[t].
# Gripper: 1 = open, 0 = closed (Bridge). For RT-1 "gripper_closedness" use open 0 / closed 1.
description: single arm, absolute EEF euler state, delta EEF euler actions, gripper
slices:
  - {name: eef, arm: main, kind: eef, euler_convention: xyz, delta_frame: world,
     state: {start: 0, stop: 6, tag: abs_euler}, action: {start: 0, stop: 6, tag: delta_euler}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 1.0, gripper_closed: 0.0,
     state: {start: 6, stop: 7, tag: abs_joint}, action: {start: 6, stop: 7, tag: abs_joint}}
