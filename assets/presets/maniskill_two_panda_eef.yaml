# FineVLA sim suite, two Pandas side by side (FineVLA-Arm-v1), recorded at 10 fps.
# Left arm (base at y = +0.26) first, then right arm (y = -0.26); per arm as in
# maniskill_panda_eef: state 15 = joints 7, TCP [x y z qx qy qz qw] (world, xyzw), gripper
# (0.04 m open .. 0 closed); action 8 = TCP target (absolute, world, xyzw), finger target.
# observation.environment_state (14): object pose slots (the cube in slot 0).
description: ManiSkill two Pandas (sim), TCP pose targets for pd_ee_pose, xyzw quaternions
slices:
  - {name: left_arm, arm: left, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: left_eef, arm: left, kind: eef,
     state: {start: 7, stop: 14, tag: abs_quat}, action: {start: 0, stop: 7, tag: abs_quat}}
  - {name: left_gripper, arm: left, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 14, stop: 15, tag: abs_joint}, action: {start: 7, stop: 8, tag: abs_joint}}
  - {name: right_arm, arm: right, kind: joint,
     state: {start: 15, stop: 22, tag: abs_joint}}
  - {name: right_eef, arm: right, kind: eef,
     state: {start: 22, stop: 29, tag: abs_quat}, action: {start: 8, stop: 15, tag: abs_quat}}
  - {name: right_gripper, arm: right, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 29, stop: 30, tag: abs_joint}, action: {start: 15, stop: 16, tag: abs_joint}}
