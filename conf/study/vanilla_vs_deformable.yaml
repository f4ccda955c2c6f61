# python -m bevpr.study vanilla_vs_deformable     (docs/studies.md; run folders under outputs/studies)
order: 1               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Vanilla vs deformable BEV encoder, RGB and vision-LiDAR fusion (benchmark world, test region)"
paper: tab:vpr_result
question: >
  Does the deformable encoder (paper Sec. IV) beat the voxel-projection (vanilla) encoder on the same
  queries, with and without LiDAR fusion? The paper reports RGB 81.3 vs 74.5 (deformable better) and fusion
  91.6 vs 92.8 (vanilla better) R@1 on NCLT.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:               # minutes: per run on the 2-core machine (source in cost; measured ones replace them)
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  vanilla_fusion: {train: [+experiment=table2_vanilla_fusion], minutes: 19, cost: "issue 11 (old code and world: fusion 16-19 min)"}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16, cost: "issue 11 (old code and world: fusion 16-19 min)"}
table: [test:query]
comparisons:        # claim: what the paper's tab:vpr_result reports (NCLT, R@1) and which side it finds better
  - {a: deformable_rgb, b: vanilla_rgb,
     claim: {paper: "RGB, NCLT R@1 deformable 81.3 vs vanilla 74.5 (+6.8; Oxford 81.0 vs 79.0)", expect: a}}
  - {a: deformable_fusion, b: vanilla_fusion,
     claim: {paper: "fusion, NCLT R@1 deformable 91.6 vs vanilla 92.8 (-1.2; Oxford 87.2 vs 86.7)", expect: none}}
  - {a: deformable_fusion, b: deformable_rgb,
     claim: {paper: "LiDAR fusion helps the deformable encoder: NCLT R@1 91.6 vs 81.3", expect: a}}
  - {a: vanilla_fusion, b: vanilla_rgb,
     claim: {paper: "LiDAR fusion helps the vanilla encoder: NCLT R@1 92.8 vs 74.5", expect: a}}
plot: bars
