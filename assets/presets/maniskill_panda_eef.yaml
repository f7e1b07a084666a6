# ManiSkill Panda (the embedded sim source), as the FineVLA sim recorder writes it:
#   state  (15) = [7 arm joint positions (qpos), tcp x, y, z, tcp qx, qy, qz, qw, gripper]
#   action (8)  = [target tcp x, y, z, target qx, qy, qz, qw, target gripper]
# Poses in the robot base frame (+x forward, +y left, +z up). Quaternions are xyzw: the
# recorder reorders SAPIEN's wxyz (a recorder that keeps wxyz uses abs_wxyz tags instead).
# Gripper = one finger's opening in metres (0.04 = open, 0.0 = closed), in state and action
# alike (the recorder maps the controller's [-1, 1] command into these units).
description: ManiSkill Panda, joints + absolute TCP pose state, absolute TCP pose targets
slices:
  - {name: arm_joints, arm: main, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: tcp, arm: main, kind: eef,
     state: {start: 7, stop: 14, tag: abs_quat}, action: {start: 0, stop: 7, tag: abs_quat}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 14, stop: 15, tag: abs_joint}, action: {start: 7, stop: 8, tag: abs_joint}}
