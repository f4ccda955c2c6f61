# Vanilla BEV (paper Sec. IV-B, Eq. 1): voxel centres projected into every view, features averaged over
# the views that see each voxel, height compressed by convolutions -> Cartesian BEV (B, C, X, Y).
# Defaults suit the synthetic world (data=synthetic: +-32 m, z 0..8 m -> 2 m cells, 1 m slices).
# Paper's NCLT setting: encoder.grid_size=100 encoder.num_heights=20 with data=nclt (+-70 m -> 1.4 m cells).
_target_: bevpr.models.encoders.vanilla_bev.VanillaBEVEncoder
in_channels: ${backbone.out_channels}
out_channels: ${model.bev_channels}
bev_range: ${data.bev_range}      # half side of the BEV square, metres
z_range: ${data.z_range}          # voxel heights (body frame), metres
grid_size: 32                     # X = Y cells
num_heights: 8                    # voxel slices over z_range
compress_kernel: 3                # height-compressing conv (C * num_heights -> out_channels)
num_refine: 1                     # extra 3x3 conv blocks
