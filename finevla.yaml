# FineVLA pipeline configuration. Relative paths are relative to this file.
# Validate with: finevla config check
data_root: data

sources:
  # The embedded default: the ManiSkill steerability suite, generated on the CPU.
  - name: sim
    format: maniskill
    preset: maniskill_panda_eef
    sim:
      episodes_per_variant: 6
      seed: 0
      cameras: [base_camera]
      image_size: 128
      tasks: [FineVLA-Color-v1, FineVLA-Approach-v1, FineVLA-Rotate-v1, FineVLA-Stack-v1, FineVLA-Pose-v1]

  # The two-arm task of the suite (a source has one field map, so it is its own source).
  - name: sim_bimanual
    format: maniskill
    preset: maniskill_two_panda_eef
    sim:
      episodes_per_variant: 6
      seed: 0
      cameras: [base_camera]
      image_size: 128
      tasks: [FineVLA-Arm-v1]

  # Real Unitree G1 recordings (LeRobot v2.1, converted to v3.0 into the data root).
  - name: g1
    format: lerobot
    path: ../shared/data/real/g1_pick_bottle_v21
    preset: g1_inspire_26
    main_camera: observation.images.cam_high

dtw:
  w_pos: 1.0
  w_rot: 1.0
  w_grip: 100.0

# FG:Raw training mixtures (docs/mixtures.md). One policy has one state/action layout, so
# the default trains on the single-arm suite; `sources: [sim_bimanual]` gives the Arm task
# (its `left_to_right_zone` variant is the OOD test and is held out by default).
train:
  sources: [sim]
  fg_set: representatives        # or verified (+ propagated cluster members)
  mode: sampling                 # or pairing
  seed: 0
  held_out: {variants: [left_to_right_zone]}
  bench_split: {fraction: 0.1}   # episodes held out of every mixture for RoboFine-Bench
