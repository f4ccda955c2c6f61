# The embedded procedural world (bevpr.data.synthetic; docs/synthetic.md). Rendered on first use, per session
# and region, cached under ${data.root}/<world key>/sessions/<name>-<session key>/<region> (docs/synthetic.md "Cache").
name: synthetic
root: ${oc.env:BEVPR_DATA_ROOT,data_cache}/synthetic
seed: 0
rig: default              # default | nclt_like | oxford_like (bevpr.data.synthetic.rigs), or {cameras: [...]}
image_size: [96, 192]     # rendered H, W

# --- sessions and splits (read by the DataModule) ---
# The held-out condition sessions under world.sessions (night, fog, change, reversed, rot*, trans*, sync*) are
# never trained on; pick them for evaluation with e.g. data.test.queries=[query,night] (python -m bevpr.benchmark
# evaluates all of them). Only what is used is rendered, and only in the regions it is used in.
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
  region_blocks: null     # blocks per region along x: {train: 3, val: 2, test: 9} (default) / {2, 1, 1} (tiny)
  buffer_length: null     # metres of open land between regions; null: 2 x (sensor reach + 4 m) = 188 m (never rendered)
  frame_spacing: null     # metres between frames at nominal speed (default 1.0, tiny 2.0)
  chunk_length: 25.0      # metres; heading reversal is decided per chunk of the route
  max_lateral_offset: 1.0 # metres; clip of every session's lateral offset from the route
  road_width: 8.0
  sidewalk_width: 2.0
  building_types: 24      # facade styles in the atlas
  common_types: 4         # the first N styles are reused verbatim (aliasing) ...
  shared_type_fraction: 0.4  # ... by this fraction of buildings
  view_distance: 90.0     # metres; camera rays end (haze) here (with lidar.max_range: the sensor reach)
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
    # ---- held-out conditions: each is `query` (same route, parked cars, movers and noise, frame by frame) with
    # one thing changed; never trained on. Difficulty tuned on the val region only, then frozen (docs/synthetic.md).
    night:                # low light: dark sky, weak ambient, vehicle lights, strong sensor noise
      base: query
      appearance: {brightness: 1.0, cast: [0.85, 0.9, 1.1], ambient: 0.1, sun: 0.0, sun_elevation_deg: 5.0,
                   noise_sigma: 0.05, fog_distance: 60.0, sky_top: [0.02, 0.03, 0.06], sky_horizon: [0.06, 0.06, 0.09],
                   cloud: 0.1, ego_light: 1.5, ego_light_range: 14.0}
    fog:                  # dense fog: camera contrast gone beyond ~20 m; LiDAR loses range and returns
      base: query
      appearance: {fog_distance: 14.0, sky_top: [0.72, 0.73, 0.74], sky_horizon: [0.78, 0.78, 0.78], cloud: 0.0,
                   sun: 0.25, noise_sigma: 0.03}
      lidar: {max_range: 20.0, dropout: 0.5}
    change:               # heavy structural change: every parked car / small object resampled, more cars,
      base: query         # 70% of the buildings demolished or in scaffolding, autumn foliage
      structure_change: 1.0
      parked_occupancy: 0.9
      construction: 0.7
      season: autumn
    reversed:             # the whole route driven the other way
      base: query
      reversed_fraction: 1.0
    rot1deg: {base: query, faults: {rot_sigma_deg: 1.0}}    # miscalibrated cameras: roll, pitch, yaw ~ N(0, sigma)
    rot2deg: {base: query, faults: {rot_sigma_deg: 2.0}}    #   per camera; faults.seed picks the draw (one rig)
    rot4deg: {base: query, faults: {rot_sigma_deg: 4.0}}
    trans10cm: {base: query, faults: {trans_sigma_m: 0.1}}  # camera positions off by N(0, sigma) per axis
    trans25cm: {base: query, faults: {trans_sigma_m: 0.25}}
    trans50cm: {base: query, faults: {trans_sigma_m: 0.5}}
    sync20ms: {base: query, faults: {time_jitter_s: 0.02}}  # unsynchronized cameras: per-camera capture time
    sync50ms: {base: query, faults: {time_jitter_s: 0.05}}  #   offset ~ N(0, sigma) (6 m/s: 0.05 s is 0.3 m)
    sync100ms: {base: query, faults: {time_jitter_s: 0.1}}

prepare:
  _target_: bevpr.data.synthetic.prepare_synthetic
