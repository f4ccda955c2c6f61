# python -m bevpr.study robustness_deploy_12ep    (robustness_deploy at the training length that converges)
# training_length found the deformable encoder under-trained by the 3-epoch recipe (12 vs 3 epochs: +17.4 R@1,
# Holm p 0.0008; experiments/results/training_length.md), so robustness_deploy's deformable rows show the recipe.
# This is the same deploy-time study on the 12-epoch checkpoints: the arms are training_length's (same names and
# overrides, so the run folders are shared and nothing is retrained); only the fault evaluations run.
# Everything not set here (seeds, common, the fault sessions and their units, table, plot) is robustness_deploy's.
extends: robustness_deploy
order: 2.5             # run order of `python -m bevpr.study all`: after robustness_deploy
title: "Robustness at deploy time, 12-epoch models: R@1 vs calibration and synchronization error of the query rig"
question: >
  Trained clean for 12 epochs (both encoders converged), does deformable lose less R@1 than vanilla when the query
  rig's cameras are rotated (sigma 1, 2, 4 deg), shifted (0.1, 0.25, 0.5 m) or out of sync (20, 50, 100 ms per camera)?
arms:
  vanilla_rgb_12ep: {train: [+experiment=table2_vanilla_rgb, trainer.max_epochs=12], minutes: 34, cost: "measured (training_length seeds 0-1: 34.0 min each)"}
  deformable_rgb_12ep: {train: [+experiment=table2_deformable_rgb, trainer.max_epochs=12], minutes: 22.4, cost: "measured (training_length seed 0, alone: 22.4 min)"}
fault_draws:
  minutes: 3.7          # measured: robustness_deploy's evaluations alone, 3.3-4.2 min (db + 9 x 686 queries)
comparisons:        # R@1 of the two encoders at each fault level (the clean level: tab:vpr_result's RGB claim)
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep, on: test:query,
     claim: {paper: "clean RGB, NCLT R@1 deformable 81.3 vs vanilla 74.5", expect: a}}
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep, on: ["fault_d*:rot1deg", "fault_d*:rot2deg", "fault_d*:rot4deg",
                                            "fault_d*:trans10cm", "fault_d*:trans25cm", "fault_d*:trans50cm",
                                            "fault_d*:sync20ms", "fault_d*:sync50ms", "fault_d*:sync100ms"]}
drops:              # the paper's claim proper: deformable loses less R@1 than vanilla from the clean to a faulty rig
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep, clean: test:query, on: ["fault_d*:rot1deg", "fault_d*:rot2deg",
                                                               "fault_d*:rot4deg"],
     claim: {paper: "Sec. IV: deformable attention alleviates inaccurate calibration (rotation error; no number given)", expect: a}}
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep, clean: test:query, on: ["fault_d*:trans10cm", "fault_d*:trans25cm",
                                                               "fault_d*:trans50cm"],
     claim: {paper: "Sec. IV: deformable attention alleviates inaccurate calibration (translation error; no number given)", expect: a}}
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep, clean: test:query, on: ["fault_d*:sync20ms", "fault_d*:sync50ms",
                                                               "fault_d*:sync100ms"],
     claim: {paper: "Sec. IV: deformable attention alleviates synchronization error (no number given)", expect: a}}
