# python -m bevpr.study deformable_fixes      (run early: is the deformable encoder's gap to vanilla its own defect?)
# experiments/results/deformable_review.md: finding 1 (per-cell learned queries break the BEV's yaw equivariance;
# fix: encoder.query_sharing=radius) and finding 2 (the learned offsets never leave their init, which samples no
# point at the anchor's projection; cheapest fix: encoder.offset_init=centred). Same recipe as vanilla_vs_deformable.
order: 0.5             # run order of `python -m bevpr.study all`: after training_length, before the grid
title: "Deformable encoder fixes: radius-shared queries, centred offset init, both (RGB)"
paper: "-"
question: >
  Do the review's fixes of the deformable encoder (yaw-equivariant radius-shared queries; a sampling point on each
  anchor's projection at init) change its R@1, and do they close the gap to the vanilla encoder?
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  deformable_radius_rgb: {train: [+experiment=table2_deformable_rgb, encoder.query_sharing=radius], minutes: 8}
  deformable_centred_rgb: {train: [+experiment=table2_deformable_rgb, encoder.offset_init=centred], minutes: 8}
  deformable_fixed_rgb: {train: [+experiment=table2_deformable_rgb, encoder.query_sharing=radius, encoder.offset_init=centred], minutes: 8}
table: [test:query]
comparisons:
  - {a: deformable_radius_rgb, b: deformable_rgb}
  - {a: deformable_centred_rgb, b: deformable_rgb}
  - {a: deformable_fixed_rgb, b: deformable_rgb}
  - {a: deformable_fixed_rgb, b: vanilla_rgb}
plot: bars
