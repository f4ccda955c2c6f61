# NetVLAD (the paper's image-retrieval baseline): soft-assignment residuals to 16 learned clusters, intra- and
# L2-normalized, projected to 256-d. Pools the panorama feature map (encoder=panorama) or the polar BEV (BEV
# encoders; exactly invariant to whole-sector yaw shifts). bevpr.models.aggregators_netvlad.
# init: kmeans (as the NetVLAD paper: clusters from k-means of the features of training batches, set before the
# first step) | random (random unit centroids).
_target_: bevpr.models.aggregators_netvlad.NetVLADHead
in_channels: ${oc.select:fusion.out_channels,${encoder.out_channels}}   # the fused channels, else the encoder's
clusters: 16
alpha: 10.0
out_dim: 256
init: kmeans
init_samples: 50000
