# python -m bevpr.study training_length      (run FIRST: is the deformable encoder under-trained by the recipe?)
# The LR schedule follows the epochs (scheduler=multistep: decay at 2/3 of trainer.max_epochs), so 12 epochs is
# the same recipe, 4x longer. experiments/results/deformable_review.md (finding 2): after 3 epochs the learned
# offsets are still at their initialisation.
order: 0               # run order of `python -m bevpr.study all` (the issue: before the grid)
title: "Training length: 3 vs 12 epochs, vanilla and deformable (RGB)"
paper: "-"
question: >
  Is the deformable encoder under-trained by the default 3-epoch recipe? If 12 epochs close (or reverse) the gap to
  the vanilla encoder, the other studies should use the longer recipe.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  vanilla_rgb_12ep: {train: [+experiment=table2_vanilla_rgb, trainer.max_epochs=12], minutes: 36}
  deformable_rgb_12ep: {train: [+experiment=table2_deformable_rgb, trainer.max_epochs=12], minutes: 35}
table: [test:query]
comparisons:
  - {a: deformable_rgb_12ep, b: deformable_rgb}
  - {a: vanilla_rgb_12ep, b: vanilla_rgb}
  - {a: deformable_rgb_12ep, b: vanilla_rgb_12ep}
  - {a: deformable_rgb, b: vanilla_rgb}
plot: bars
