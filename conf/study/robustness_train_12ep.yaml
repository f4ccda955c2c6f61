# python -m bevpr.study robustness_train_12ep    (robustness_train at the training length that converges)
# training_length found the deformable encoder under-trained by the 3-epoch recipe (12 vs 3 epochs: +17.4 R@1,
# Holm p 0.0008; experiments/results/training_length.md), so robustness_train's deformable rows show the recipe.
# The same study with every arm trained for 12 epochs (LR decay at epoch 8). The clean arms are training_length's
# (same names and overrides: their run folders are shared, nothing is retrained); the faulty arms are new.
# Everything not set here (seeds, common, the evaluated rigs, table, plot) is robustness_train's.
extends: robustness_train
order: 3.5             # run order of `python -m bevpr.study all`: after robustness_train
title: "Robustness at training time, 12-epoch models: faults in a training session (rotation 0 / 2 deg, time offset 0 / 50 ms)"
question: >
  Trained for 12 epochs (both encoders converged) with the miscalibration (or desynchronization) in a training
  session, does deformable beat vanilla on the faulty rig, and does training on the faulty rig recover what a
  clean-trained model loses on it?
arms:
  vanilla_rgb_12ep: {train: [+experiment=table2_vanilla_rgb, trainer.max_epochs=12], minutes: 34, cost: "measured (training_length seeds 0-1: 34.0 min each)"}
  deformable_rgb_12ep: {train: [+experiment=table2_deformable_rgb, trainer.max_epochs=12], minutes: 22.4, cost: "measured (training_length seed 0, alone: 22.4 min)"}
  vanilla_rot2_12ep: {train: [+experiment=table2_vanilla_rgb, trainer.max_epochs=12, data.world.sessions.query.faults.rot_sigma_deg=2.0], minutes: 36, cost: "estimate (vanilla_rgb_12ep + its faulty query renders)"}
  deformable_rot2_12ep: {train: [+experiment=table2_deformable_rgb, trainer.max_epochs=12, data.world.sessions.query.faults.rot_sigma_deg=2.0], minutes: 24, cost: "estimate (deformable_rgb_12ep + its faulty query renders)"}
  vanilla_sync50_12ep: {train: [+experiment=table2_vanilla_rgb, trainer.max_epochs=12, ++data.world.sessions.query.faults.time_jitter_s=0.05], minutes: 24, cost: "estimate (vanilla_rot2_12ep on the AMD CPU of 2026-12-21: 23.2 / 24.0 / 22.4 min)"}
  deformable_sync50_12ep: {train: [+experiment=table2_deformable_rgb, trainer.max_epochs=12, ++data.world.sessions.query.faults.time_jitter_s=0.05], minutes: 20, cost: "estimate (deformable_rot2_12ep on the AMD CPU of 2026-12-21: 19.5 / 18.9 / 21.1 min)"}
comparisons:
  - {a: deformable_rot2_12ep, b: vanilla_rot2_12ep, on: fault_d0:rot2deg,
     claim: {paper: "Oxford (imperfect calibration, in training too): RGB R@1 deformable 81.0 vs vanilla 79.0", expect: a}}
  - {a: deformable_sync50_12ep, b: vanilla_sync50_12ep, on: fault_d0:sync50ms,
     claim: {paper: "Sec. IV: deformable attention alleviates synchronization error (no number given)", expect: a}}
  - {a: vanilla_rot2_12ep, b: vanilla_rgb_12ep, on: fault_d0:rot2deg}       # does training on the faulty rig recover the loss?
  - {a: deformable_rot2_12ep, b: deformable_rgb_12ep, on: fault_d0:rot2deg}
  - {a: vanilla_sync50_12ep, b: vanilla_rgb_12ep, on: fault_d0:sync50ms}
  - {a: deformable_sync50_12ep, b: deformable_rgb_12ep, on: fault_d0:sync50ms}
  - {a: deformable_rot2_12ep, b: deformable_rgb_12ep, on: fault_d0:clean}   # ... and at what cost on a clean rig
  - {a: vanilla_rot2_12ep, b: vanilla_rgb_12ep, on: fault_d0:clean}
drops:              # trained on the faulty rig: loss from the clean rig to that faulty rig, deformable vs vanilla
  - {a: deformable_rot2_12ep, b: vanilla_rot2_12ep, clean: fault_d0:clean, on: fault_d0:rot2deg,
     claim: {paper: "Sec. IV: deformable attention alleviates inaccurate calibration (no number given)", expect: a}}
  - {a: deformable_sync50_12ep, b: vanilla_sync50_12ep, clean: fault_d0:clean, on: fault_d0:sync50ms,
     claim: {paper: "Sec. IV: deformable attention alleviates synchronization error (no number given)", expect: a}}
