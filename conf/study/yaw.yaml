# python -m bevpr.study yaw      (no new training: the vanilla_vs_deformable runs)
order: 6               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Yaw estimation: error quartiles and share of queries localized with a yaw error under 5 deg"
paper: tab:yaw_estimation
question: >
  How accurate is the relative yaw from the polar BEV (DFT phase correlation) per model? Quartiles over the
  queries whose top-1 is correct; the share counts queries localized (top-1) with an error under 5 deg.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  vanilla_fusion: {train: [+experiment=table2_vanilla_fusion], minutes: 19, cost: "issue 11 (old code and world: fusion 16-19 min)"}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16, cost: "issue 11 (old code and world: fusion 16-19 min)"}
table: [test:query]
plot: bars
