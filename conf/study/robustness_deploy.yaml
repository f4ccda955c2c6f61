# python -m bevpr.study robustness_deploy
# Trained on the clean world (the same trainings as vanilla_vs_deformable's RGB arms), evaluated without
# retraining on miscalibrated / unsynchronized query rigs: each level defined here completely (base: query,
# every fault key set), with 3 independent draws (faults.seed = draw; one draw = one rig, drawn per camera).
order: 2               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Robustness at deploy time: R@1 vs calibration and synchronization error of the query rig"
paper: "Sec. IV (Deformable BEV Representation: deformable attention vs inaccurate calibration and synchronization)"
question: >
  The paper claims "deformable attention provides a solution to the problem of inaccurate synchronization and
  calibration". Trained clean, does deformable lose less R@1 than vanilla when the query rig's cameras are
  rotated (sigma 1, 2, 4 deg), shifted (0.1, 0.25, 0.5 m) or out of sync (20, 50, 100 ms per camera)?
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
fault_draws:
  draws: [0, 1, 2]
  minutes: 3.5          # estimate: db + 9 x 686 queries at ~27 ms/frame (the benchmark's inference rate);
                        # the renders of new draws are counted apart (--dry-run, budget.md)
  zero: test:query      # level 0 of every family: the training's own test of the clean query session (bevpr.evaluate
                        # of the same checkpoint reproduces it query for query: default seed 0, 539/686, 0 differ)
  units: {rotation: "sigma, deg", translation: "sigma, m", time_offset: "sigma, ms"}
  sessions:
    rot1deg: {family: rotation, level: 1, faults: {rot_sigma_deg: 1.0}}
    rot2deg: {family: rotation, level: 2, faults: {rot_sigma_deg: 2.0}}
    rot4deg: {family: rotation, level: 4, faults: {rot_sigma_deg: 4.0}}
    trans10cm: {family: translation, level: 0.1, faults: {trans_sigma_m: 0.1}}
    trans25cm: {family: translation, level: 0.25, faults: {trans_sigma_m: 0.25}}
    trans50cm: {family: translation, level: 0.5, faults: {trans_sigma_m: 0.5}}
    sync20ms: {family: time_offset, level: 20, faults: {time_jitter_s: 0.02}}
    sync50ms: {family: time_offset, level: 50, faults: {time_jitter_s: 0.05}}
    sync100ms: {family: time_offset, level: 100, faults: {time_jitter_s: 0.1}}
table: [test:query, "fault_d*:rot1deg", "fault_d*:rot2deg", "fault_d*:rot4deg", "fault_d*:trans10cm",
        "fault_d*:trans25cm", "fault_d*:trans50cm", "fault_d*:sync20ms", "fault_d*:sync50ms", "fault_d*:sync100ms"]
comparisons:        # R@1 of the two encoders at each fault level (the clean level: tab:vpr_result's RGB claim)
  - {a: deformable_rgb, b: vanilla_rgb, on: test:query,
     claim: {paper: "clean RGB, NCLT R@1 deformable 81.3 vs vanilla 74.5", expect: a}}
  - {a: deformable_rgb, b: vanilla_rgb, on: ["fault_d*:rot1deg", "fault_d*:rot2deg", "fault_d*:rot4deg",
                                            "fault_d*:trans10cm", "fault_d*:trans25cm", "fault_d*:trans50cm",
                                            "fault_d*:sync20ms", "fault_d*:sync50ms", "fault_d*:sync100ms"]}
drops:              # the paper's claim proper: deformable loses less R@1 than vanilla from the clean to a faulty rig
  - {a: deformable_rgb, b: vanilla_rgb, clean: test:query, on: ["fault_d*:rot1deg", "fault_d*:rot2deg",
                                                               "fault_d*:rot4deg"],
     claim: {paper: "Sec. IV: deformable attention alleviates inaccurate calibration (rotation error; no number given)", expect: a}}
  - {a: deformable_rgb, b: vanilla_rgb, clean: test:query, on: ["fault_d*:trans10cm", "fault_d*:trans25cm",
                                                               "fault_d*:trans50cm"],
     claim: {paper: "Sec. IV: deformable attention alleviates inaccurate calibration (translation error; no number given)", expect: a}}
  - {a: deformable_rgb, b: vanilla_rgb, clean: test:query, on: ["fault_d*:sync20ms", "fault_d*:sync50ms",
                                                               "fault_d*:sync100ms"],
     claim: {paper: "Sec. IV: deformable attention alleviates synchronization error (no number given)", expect: a}}
plot: faults
