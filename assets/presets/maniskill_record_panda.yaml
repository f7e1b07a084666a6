# ManiSkill RecordEpisode trajectories of one Panda (obs_mode state_dict, pd_ee_pose), read
# by the hdf5 source's ManiSkill defaults:
# observation.state (9): obs/agent/qpos = joints 1-7 (rad), two finger joints (0.04 open .. 0).
# action (7): pd_ee_pose target = TCP position (m) + axis-angle (robot base frame, absolute),
#   then the gripper joint target (0.04 open .. -0.01 closed).
description: ManiSkill RecordEpisode Panda (pd_ee_pose), joint state, absolute TCP targets
slices:
  - {name: arm, arm: main, kind: joint,
     state: {start: 0, stop: 7, tag: abs_joint}}
  - {name: gripper, arm: main, kind: gripper, gripper_open: 0.04, gripper_closed: 0.0,
     state: {start: 7, stop: 9, tag: abs_joint}}
  - {name: eef_target, arm: main, kind: eef,
     action: {start: 0, stop: 6, tag: abs_rotvec}}
  - {name: gripper_cmd, arm: main, kind: gripper, gripper_open: 0.04, gripper_closed: -0.01,
     action: {start: 6, stop: 7, tag: abs_joint}}
