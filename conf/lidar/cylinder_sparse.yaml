# The paper's LiDAR branch: sparse 3D convolutions (spconv) over cylindrical voxels on the visual polar
# grid, height compression -> polar BEV (B, out_channels, R, S). Needs spconv (`pip install 'bevpr[sparse]'`
# for CPU inference; a CUDA build such as spconv-cu120 to train). Training on CPU is refused (spconv
# has no CPU backward): use lidar=polar_pillars there.
_target_: bevpr.models.lidar.cylinder_sparse.CylinderSparseEncoder
num_rings: ${model.num_rings}
num_sectors: ${model.num_sectors}
bev_range: ${data.bev_range}
z_range: ${data.z_range}
num_heights: 8                      # halved once by a stride-2 sparse conv along height
channels: [16, 32, 64, 64]          # sparse 3D stack (the release's UNet stages)
out_channels: ${model.bev_channels}
intensity_scale: ${oc.select:data.intensity_scale,1.0}
