# A Panda in ROS 2 with the topic map of docs/sources.md (finevla_pipeline.sources.robot_bags):
# observation.state (15): /joint_states panda_joint1-7 (rad), panda_finger_joint1 (0.04 open
#   .. 0 closed), /eef_pose [x y z qx qy qz qw] (m, xyzw).
# action (8): /joint_command = 7 joint position targets (rad) + gripper command (1 open, 0 closed).
description: ROS 2 Panda, joint states + EEF pose, joint position targets
slices:
  - {name: arm, arm: main, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}, action: {start: 0, stop: 7, tag: abs_joint}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 7, stop: 8, tag: abs_joint}}
  - {name: gripper_cmd, arm: main, kind: gripper, gripper_open: 1.0, gripper_closed: 0.0,
     action: {start: 7, stop: 8, tag: abs_joint}}
  - {name: eef, arm: main, kind: eef,
     state: {start: 8, stop: 15, tag: abs_quat}}
