# python -m bevpr.study baselines
order: 8               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Baselines the paper compares with: NetVLAD (panorama, BEV) and Scan Context (LiDAR, training-free)"
paper: tab:vpr_result
question: >
  Where do a NetVLAD aggregator (on the panorama feature map and on the polar BEV) and the training-free Scan
  Context (LiDAR) stand against the BEV-DFT models on the same queries?
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  # NetVLAD with random unit clusters (aggregator.init=random, the default), and with its clusters and sharpness
  # from k-means of the features of training batches (as the NetVLAD paper, whose backbone is pretrained)
  netvlad_pano: {train: [encoder=panorama, aggregator=netvlad], minutes: 1.2}
  netvlad_bev: {train: [encoder=deformable, aggregator=netvlad], minutes: 5.5}
  netvlad_pano_kmeans: {train: [encoder=panorama, aggregator=netvlad, aggregator.init=kmeans], minutes: 1.2}
  pano_gem_rgb: {train: [+experiment=table1_panorama_rgb], minutes: 5}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16, cost: "issue 11 (old code and world: fusion 16-19 min)"}
  scan_context: {kind: scan_context, minutes: 3}
table: [test:query]
comparisons:
  - {a: netvlad_pano_kmeans, b: netvlad_pano}
  - {a: netvlad_pano, b: pano_gem_rgb}
  - {a: deformable_rgb, b: netvlad_pano, claim: {paper: "tab:vpr_result, NCLT R@1: deformable 81.3 vs NetVLAD on the panorama 52.6 (Pittsburgh-pretrained, fine-tuned)", expect: a}}
  - {a: deformable_rgb, b: netvlad_bev}
  - {a: deformable_fusion, b: scan_context}
  - {a: deformable_rgb, b: scan_context}
plot: bars
