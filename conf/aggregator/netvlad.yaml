# NetVLAD (the paper's image-retrieval baseline): soft-assignment residuals to 16 learned clusters, intra- and
# L2-normalized, projected to 256-d. Pools the panorama feature map (encoder=panorama) or the polar BEV (BEV
# encoders; exactly invariant to whole-sector yaw shifts). bevpr.models.aggregators_netvlad.
# init: random (random unit centroids) | kmeans (as the NetVLAD paper, whose backbone is pretrained: clusters and
# assignment sharpness from k-means of the features of training batches, set before the first step). Use kmeans
# with backbone.pretrained=true; from scratch it scored below random (experiments/results/baselines.md).
_target_: bevpr.models.aggregators_netvlad.NetVLADHead
in_channels: ${oc.select:fusion.out_channels,${encoder.out_channels}}   # the fused channels, else the encoder's
clusters: 16
alpha: 10.0
out_dim: 256
init: random
init_samples: 50000
