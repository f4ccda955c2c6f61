# python -m bevpr.study backbones     (as budget allows; no pretrained weights offline: backbone.pretrained=false)
order: 9               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Backbones (deformable BEV-DFT, RGB)"
paper: "backbone figure"
question: How does the image backbone change R@1 of the deformable BEV-DFT model (trained from scratch here)?
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  deformable_resnet18: {train: [+experiment=table2_deformable_rgb, backbone=resnet18], minutes: 30}
  deformable_resnet34: {train: [+experiment=table2_deformable_rgb, backbone=resnet34], minutes: 50}
  deformable_effb0: {train: [+experiment=table2_deformable_rgb, backbone=efficientnet_b0], minutes: 45}
table: [test:query]
comparisons:
  - {a: deformable_resnet18, b: deformable_rgb}
  - {a: deformable_resnet34, b: deformable_rgb}
  - {a: deformable_effb0, b: deformable_rgb}
plot: bars
