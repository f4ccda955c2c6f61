# python -m bevpr.study vanilla_vs_deformable_12ep     (tab:vpr_result again, at the training length that converges)
# training_length found the deformable encoder under-trained by the 3-epoch recipe (12 vs 3 epochs: +17.4 R@1,
# Holm p 0.0008 over its 4 comparisons, McNemar 3/3 seeds; experiments/results/training_length.md). This is vanilla_vs_deformable with
# trainer.max_epochs=12 (the LR decay follows: epoch 8). The RGB arms are training_length's (same name and
# overrides: the run folders are shared, finished runs are not retrained).
order: 0.7             # run order of `python -m bevpr.study all`: after training_length and deformable_fixes
title: "Vanilla vs deformable BEV encoder at 12 epochs, RGB and vision-LiDAR fusion (benchmark world, test region)"
paper: tab:vpr_result
question: >
  Trained long enough to converge (12 epochs), does the deformable encoder beat the vanilla one on the same
  queries, with and without LiDAR fusion? The paper reports RGB 81.3 vs 74.5 (deformable better) and fusion
  91.6 vs 92.8 (vanilla better) R@1 on NCLT.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (as vanilla_vs_deformable)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb_12ep: {train: [+experiment=table2_vanilla_rgb, trainer.max_epochs=12], minutes: 36}
  deformable_rgb_12ep: {train: [+experiment=table2_deformable_rgb, trainer.max_epochs=12], minutes: 22.4, cost: "measured (training_length seed 0, alone: 22.4 min)"}
  vanilla_fusion_12ep: {train: [+experiment=table2_vanilla_fusion, trainer.max_epochs=12], minutes: 50, cost: "estimate (4x the 3-epoch fusion runs' training, 12.4-13.4 min)"}
  deformable_fusion_12ep: {train: [+experiment=table2_deformable_fusion, trainer.max_epochs=12], minutes: 50, cost: "estimate (4x the 3-epoch fusion runs' training, 12.4-13.4 min)"}
table: [test:query]
comparisons:        # claim: what the paper's tab:vpr_result reports (NCLT, R@1) and which side it finds better
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep,
     claim: {paper: "RGB, NCLT R@1 deformable 81.3 vs vanilla 74.5 (+6.8; Oxford 81.0 vs 79.0)", expect: a}}
  - {a: deformable_fusion_12ep, b: vanilla_fusion_12ep,
     claim: {paper: "fusion, NCLT R@1 deformable 91.6 vs vanilla 92.8 (-1.2; Oxford 87.2 vs 86.7)", expect: none}}
  - {a: deformable_fusion_12ep, b: deformable_rgb_12ep,
     claim: {paper: "LiDAR fusion helps the deformable encoder: NCLT R@1 91.6 vs 81.3", expect: a}}
  - {a: vanilla_fusion_12ep, b: vanilla_rgb_12ep,
     claim: {paper: "LiDAR fusion helps the vanilla encoder: NCLT R@1 92.8 vs 74.5", expect: a}}
plot: bars
