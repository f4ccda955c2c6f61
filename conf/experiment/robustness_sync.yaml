# @package _global_
# Robustness to camera time offsets (synchronization error; paper Sec. V-C), on the synthetic world's fault
# injection (bevpr.data.synthetic.sessions.camera_time_offsets): in the query session camera k renders at
# t + k * time_offset_s while the frame's pose is that of time t (at the world's 6 m/s nominal speed,
# 0.05 s displaces the last of 4 cameras by 0.9 m). Vanilla vs deformable, DFT; setup as robustness_calibration.
#   python -m bevpr.train -m +experiment=robustness_sync seed=0,1,2          (2 encoders x 4 offsets x 3 seeds)
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: none

paths:
  root: outputs/experiments/robustness_sync

hydra:
  sweeper:
    params:
      encoder: vanilla,deformable
      data.world.sessions.query.faults.time_offset_s: 0.0,0.02,0.05,0.1
