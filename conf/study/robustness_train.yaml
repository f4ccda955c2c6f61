# python -m bevpr.study robustness_train
# The paper's setting (Oxford's imperfect calibration): the faults are in a TRAINING session (query, whose
# train region is trained on) and in the test queries. faults.seed stays 0 in training and in the evaluated
# sessions, so the faulty test rig is the rig seen in training (one rig, as a real car has).
order: 3               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Robustness at training time: faults in a training session (rotation 0 / 2 deg, time offset 0 / 50 ms)"
paper: "Sec. IV (Deformable BEV Representation) and tab:vpr_result Oxford (trained on imperfect calibration)"
question: >
  With the miscalibration (or desynchronization) present in training, does deformable beat vanilla on the faulty
  rig, and does training on the faulty rig recover what a clean-trained model loses on it?
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  vanilla_rot2: {train: [+experiment=table2_vanilla_rgb, data.world.sessions.query.faults.rot_sigma_deg=2.0], minutes: 10.5}  # + its faulty query renders
  deformable_rot2: {train: [+experiment=table2_deformable_rgb, data.world.sessions.query.faults.rot_sigma_deg=2.0], minutes: 10.2}
  vanilla_sync50: {train: [+experiment=table2_vanilla_rgb, ++data.world.sessions.query.faults.time_jitter_s=0.05], minutes: 10.5}
  deformable_sync50: {train: [+experiment=table2_deformable_rgb, ++data.world.sessions.query.faults.time_jitter_s=0.05], minutes: 10.2}
fault_draws:            # the evaluated query rigs, fully defined (whatever the training's query faults were)
  draws: [0]
  minutes: 1.5         # estimate: db + 3 x 686 queries at ~27 ms/frame (the benchmark's inference rate)
  sessions:
    clean: {family: none, level: 0, faults: {}}
    rot2deg: {family: rotation, level: 2, faults: {rot_sigma_deg: 2.0}}
    sync50ms: {family: time_offset, level: 50, faults: {time_jitter_s: 0.05}}
table: [fault_d0:clean, fault_d0:rot2deg, fault_d0:sync50ms]
comparisons:
  - {a: deformable_rot2, b: vanilla_rot2, on: fault_d0:rot2deg,
     claim: {paper: "Oxford (imperfect calibration, in training too): RGB R@1 deformable 81.0 vs vanilla 79.0", expect: a}}
  - {a: deformable_sync50, b: vanilla_sync50, on: fault_d0:sync50ms,
     claim: {paper: "Sec. IV: deformable attention alleviates synchronization error (no number given)", expect: a}}
  - {a: vanilla_rot2, b: vanilla_rgb, on: fault_d0:rot2deg}       # does training on the faulty rig recover the loss?
  - {a: deformable_rot2, b: deformable_rgb, on: fault_d0:rot2deg}
  - {a: vanilla_sync50, b: vanilla_rgb, on: fault_d0:sync50ms}
  - {a: deformable_sync50, b: deformable_rgb, on: fault_d0:sync50ms}
  - {a: deformable_rot2, b: deformable_rgb, on: fault_d0:clean}   # ... and at what cost on a clean rig
  - {a: vanilla_rot2, b: vanilla_rgb, on: fault_d0:clean}
drops:              # trained on the faulty rig: loss from the clean rig to that faulty rig, deformable vs vanilla
  - {a: deformable_rot2, b: vanilla_rot2, clean: fault_d0:clean, on: fault_d0:rot2deg,
     claim: {paper: "Sec. IV: deformable attention alleviates inaccurate calibration (no number given)", expect: a}}
  - {a: deformable_sync50, b: vanilla_sync50, clean: fault_d0:clean, on: fault_d0:sync50ms,
     claim: {paper: "Sec. IV: deformable attention alleviates synchronization error (no number given)", expect: a}}
plot: bars
