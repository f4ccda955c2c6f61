# Batch-hard triplet margin loss on L2-normalized descriptors (averaged over non-zero triplets)
# + yaw_weight * yaw cross-entropy on positive pairs (BEV models with a yaw head).
name: triplet
margin: 0.2
yaw_weight: 0.001
positive_radius: ${data.positive_radius}   # metres
negative_radius: ${data.negative_radius}   # metres
