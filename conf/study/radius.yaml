# python -m bevpr.study radius   (no new training beyond vanilla_vs_deformable and representation's panorama)
# R@5 at each revisit radius is recomputed from the per-query tables (top-10 planar distances, nearest positive).
order: 7               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Recall@5 vs revisit radius"
paper: "figure Recall@5 vs. Revisit Criteria"
question: How does R@5 grow with the revisit radius (the distance under which a retrieved place counts as correct)?
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  pano_gem_rgb: {train: [+experiment=table1_panorama_rgb], minutes: 5}
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  vanilla_fusion: {train: [+experiment=table2_vanilla_fusion], minutes: 19, cost: "issue 11 (old code and world: fusion 16-19 min)"}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16, cost: "issue 11 (old code and world: fusion 16-19 min)"}
table: [test:query]
radii: [1, 2, 3, 5, 7.5, 10, 15, 20]   # the CSV keeps the top 10 retrieved frames: enough for R@5
plot: radius
