# The embedded procedural world (bevpr.data.synthetic). Generated on first use, cached under
# ${data.root}/<key derived from the world config>.
name: synthetic
root: ${oc.env:BEVPR_DATA_ROOT,data_cache}/synthetic
seed: 0
rig: default              # default | nclt_like | oxford_like (bevpr.data.synthetic.rigs)
image_size: [96, 192]     # rendered H, W

# --- sessions and splits (read by the DataModule) ---
train_sessions: [db, query]
val: {database: db, queries: [query]}
test: {database: db, queries: [query]}
positive_radius: 2.0      # metres
negative_radius: 3.0      # metres
revisit_radius: 2.0       # metres; evaluation also reports 2, 5, 10, 20 m

# --- geometry of the BEV (body frame, metres) ---
bev_range: 32.0           # half side of the Cartesian BEV; radius of the polar disc
z_range: [0.0, 8.0]       # voxel / anchor heights (body origin is on the ground)
max_points: 16384         # LiDAR points per scan after (seeded, random) subsampling

# --- the world generator (owned by bevpr.data.synthetic) ---
world: {}

prepare:
  _target_: bevpr.data.synthetic.prepare_synthetic
