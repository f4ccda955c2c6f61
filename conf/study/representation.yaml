# python -m bevpr.study representation
order: 4               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Representation: panorama-GeM, BEV-GeM, BEV-DFT, RGB and fusion (late fusion for the panorama)"
paper: tab:representation
question: >
  Is the BEV better than the panorama, and the DFT better than GeM on the BEV? The paper (NCLT R@1): panorama-GeM
  58.7, BEV-GeM 63.6, BEV-DFT 81.3; fusion 77.8 / 81.5 / 91.6.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  pano_gem_rgb: {train: [+experiment=table1_panorama_rgb], minutes: 5}
  bev_gem_rgb: {train: [+experiment=table1_bev_rgb_gem], minutes: 6.5}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}       # BEV-DFT
  pano_gem_fusion: {train: [+experiment=table1_panorama_fusion], minutes: 8}
  bev_gem_fusion: {train: [+experiment=table1_bev_fusion_gem], minutes: 16}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16, cost: "issue 11 (old code and world: fusion 16-19 min)"}  # BEV-DFT fusion
table: [test:query]
comparisons:        # claim: what the paper's tab:representation reports (NCLT R@1) and which side it finds better
  - {a: bev_gem_rgb, b: pano_gem_rgb, claim: {paper: "RGB, NCLT R@1 BEV-GeM 63.6 vs panorama-GeM 58.7", expect: a}}
  - {a: deformable_rgb, b: bev_gem_rgb, claim: {paper: "RGB, NCLT R@1 BEV-DFT 81.3 vs BEV-GeM 63.6", expect: a}}
  - {a: deformable_rgb, b: pano_gem_rgb, claim: {paper: "RGB, NCLT R@1 BEV-DFT 81.3 vs panorama-GeM 58.7", expect: a}}
  - {a: bev_gem_fusion, b: pano_gem_fusion, claim: {paper: "fusion, NCLT R@1 BEV-GeM 81.5 vs panorama-GeM 77.8", expect: a}}
  - {a: deformable_fusion, b: bev_gem_fusion, claim: {paper: "fusion, NCLT R@1 BEV-DFT 91.6 vs BEV-GeM 81.5", expect: a}}
  - {a: deformable_fusion, b: pano_gem_fusion, claim: {paper: "fusion, NCLT R@1 BEV-DFT 91.6 vs panorama-GeM 77.8", expect: a}}
plot: bars
