# python -m bevpr.study yaw      (no new training: the vanilla_vs_deformable runs)
title: "Yaw estimation: error quartiles and share of queries localized with a yaw error under 5 deg"
paper: tab:yaw_estimation
question: >
  How accurate is the relative yaw from the polar BEV (DFT phase correlation) per model? Quartiles over the
  queries whose top-1 is correct; the share counts queries localized (top-1) with an error under 5 deg.
seeds: [0, 1, 2]
common: []
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 15}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 6.5}
  vanilla_fusion: {train: [+experiment=table2_vanilla_fusion], minutes: 19}
  deformable_fusion: {train: [+experiment=table2_deformable_fusion], minutes: 16}
table: [test:query]
plot: bars
