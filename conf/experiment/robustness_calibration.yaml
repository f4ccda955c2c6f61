# @package _global_
# Robustness to extrinsic calibration error (paper Sec. V-C: "deformable attention provides a solution to the
# problem of inaccurate synchronization and calibration"), on the synthetic world's fault injection
# (bevpr.data.synthetic.sessions.perturbed_extrinsics): the query session's cameras are rendered with
# T_body_cam composed with a fixed random rotation (roll, pitch, yaw ~ N(0, rot_sigma_deg), per camera) and a
# body-frame translation ~ N(0, trans_sigma_m) per axis, while the dataset records the nominal calibration -
# a miscalibrated query rig. Training uses the train region of both sessions (as the paper trains on Oxford's
# imperfect calibration); test = db (clean) vs query (faulty), test region. Vanilla vs deformable, DFT.
#   python -m bevpr.train -m +experiment=robustness_calibration seed=0,1,2   (2 encoders x 4 sigmas x 3 seeds)
# Each fault setting is another synthetic world (cached under data.root by its hash): generated on first use.
# Translation error: add data.world.sessions.query.faults.trans_sigma_m=0,0.05,0.1,0.2 on the command line.
# Faults on the map rig as well: +data.world.sessions.db.faults.rot_sigma_deg=... (the db node has no faults key).
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: none

paths:
  root: outputs/experiments/robustness_calibration

hydra:
  sweeper:
    params:
      encoder: vanilla,deformable
      data.world.sessions.query.faults.rot_sigma_deg: 0.0,1.0,2.0,4.0
