# FineVLA sim suite, one Panda (finevla_policy.sim, single-arm tasks), recorded at 10 fps.
# observation.state (15): joints 1-7 (rad), TCP [x y z qx qy qz qw] (world, xyzw), gripper
#   (mean finger joint, 0.04 m open .. 0 closed).
# action (8): TCP target [x y z qx qy qz qw] (absolute, world, xyzw), finger target (0.04 / 0).
# observation.environment_state (14): two object poses [x y z qx qy qz qw] (see
#   ground_truth.parquet `objects` for which object each slot holds).
description: ManiSkill Panda (sim), TCP pose targets for pd_ee_pose, xyzw quaternions
slices:
  - {name: arm, arm: main, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: eef, arm: main, kind: eef,
     state: {start: 7, stop: 14, tag: abs_quat}, action: {start: 0, stop: 7, tag: abs_quat}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 14, stop: 15, tag: abs_joint}, action: {start: 7, stop: 8, tag: abs_joint}}
