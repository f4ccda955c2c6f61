# The embedded procedural world (bevpr.data.synthetic; docs/synthetic.md). Generated on first use, cached under
# ${data.root}/<hash of world + rig + image_size + seed>.
name: synthetic
root: ${oc.env:BEVPR_DATA_ROOT,data_cache}/synthetic
seed: 0
rig: default              # default | nclt_like | oxford_like (bevpr.data.synthetic.rigs), or {cameras: [...]}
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
world:
  size: default           # default | tiny: fills the knobs below that are null
  block: null             # road spacing, metres (default 22, tiny 18)
  rows: null              # blocks per region across the route: 2 (loops) or 1 (straight street); default 2, tiny 1
  region_blocks: null     # blocks per region along x, e.g. {train: 3, val: 1, test: 1} (default) / {2, 1, 1} (tiny)
  buffer_length: null     # metres of buffer between regions (default 30, tiny 20)
  frame_spacing: null     # metres between frames at nominal speed (default 1.0, tiny 2.0)
  chunk_length: 25.0      # metres; heading reversal is decided per chunk of the route
  max_lateral_offset: 1.0 # metres; clip of every session's lateral offset from the route
  road_width: 8.0
  sidewalk_width: 2.0
  building_types: 24      # facade styles in the atlas
  common_types: 4         # the first N styles are reused verbatim (aliasing) ...
  shared_type_fraction: 0.4  # ... by this fraction of buildings
  view_distance: 90.0     # metres; camera rays end (haze) here
  ground_resolution: 0.1  # metres per ground texel
  lidar:
    beams: 32
    vfov_deg: [-25.0, 15.0]
    azimuth_resolution_deg: null  # degrees (default 1.0, tiny 2.0)
    max_range: 60.0
    min_range: 1.0
    range_noise: 0.02     # metres (std)
    height: 1.9           # metres above the body origin (T_body_lidar)
  extra_queries: 0        # add query2, query3, ... (random appearance) besides the sessions below
  sessions:               # name -> overrides of bevpr.data.synthetic.sessions.SESSION_DEFAULTS
    db:
      reversed_fraction: 0.0
      lateral_offset_m: 0.3
      speed_variation: 0.15
      structure_change: 0.0
      season: summer
      appearance: {brightness: 1.0, cast: [1.0, 1.0, 1.0], sun_azimuth_deg: 135.0, sun_elevation_deg: 50.0,
                   noise_sigma: 0.01}
    query:                # winter evening: low sun, haze, snow, bare trees; 35% driven the other way
      reversed_fraction: 0.35
      lateral_offset_m: 0.9
      yaw_wobble_deg: 6.0
      speed_variation: 0.3
      structure_change: 0.7
      moving_cars: 16
      season: winter
      appearance: {brightness: 0.75, cast: [1.08, 0.97, 0.85], sun_azimuth_deg: 250.0, sun_elevation_deg: 18.0,
                   ambient: 0.35, sun: 0.6, noise_sigma: 0.03, fog_distance: 70.0,
                   sky_top: [0.45, 0.5, 0.65], sky_horizon: [0.85, 0.78, 0.7]}
      faults: {rot_sigma_deg: 0.0, trans_sigma_m: 0.0, time_offset_s: 0.0}

prepare:
  _target_: bevpr.data.synthetic.prepare_synthetic
