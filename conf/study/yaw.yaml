# python -m bevpr.study yaw      (no new training: the vanilla_vs_deformable runs)
order: 6               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Yaw estimation: error quartiles and share of queries localized with a yaw error under 5 deg"
paper: tab:yaw_estimation
question: >
  How accurate is the relative yaw from the polar BEV (DFT phase correlation) per model? Quartiles over the
  queries whose top-1 is correct; the share counts queries localized (top-1) with an error under 5 deg.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  vanilla_fusion: {train: [+experiment=table2_vanilla_fusion], minutes: 19, cost: "issue 11 (old code and world: fusion 16-19 min)"}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16, cost: "issue 11 (old code and world: fusion 16-19 min)"}
table: [test:query]
# yaw<D counts a query as right when its top-1 place is correct AND its relative yaw error is under D deg (in % of
# the evaluated queries), so a better retrieval also scores higher here; the quartile table (top-1 correct only)
# separates the two. The paper gives quartiles for the deformable rows only: its claim is on those.
comparisons:
  - {a: deformable_fusion, b: deformable_rgb, metric: "yaw<5",
     claim: {paper: "tab:yaw_estimation, NCLT yaw error quartiles: deformable fusion 1.5 / 3.3 / 6.3 deg vs deformable RGB 1.8 / 3.9 / 6.9 deg", expect: a}}
  - {a: deformable_fusion, b: deformable_rgb, metric: "yaw<1",
     claim: {paper: "tab:yaw_estimation, NCLT yaw error quartiles: deformable fusion 1.5 / 3.3 / 6.3 deg vs deformable RGB 1.8 / 3.9 / 6.9 deg (at a 1 deg threshold)", expect: a}}
  - {a: vanilla_fusion, b: vanilla_rgb, metric: "yaw<1"}
  - {a: deformable_rgb, b: vanilla_rgb, metric: "yaw<1"}
plot: bars
