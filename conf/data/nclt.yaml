# NCLT (UMich North Campus Long-Term), Ladybug3 cameras 1-5 + Velodyne HDL-32E (velodyne_sync).
# Prepare once:  python -m bevpr.prepare data=nclt data.raw_root=/path/to/nclt   (docs/datasets.md)
name: nclt
root: ${oc.env:BEVPR_DATA_ROOT,data_cache}/nclt      # the converted place dataset
raw_root: ${oc.env:NCLT_RAW_ROOT,null}               # the downloaded raw release (layout: docs/datasets.md)
sessions: ["2012-02-04", "2012-03-17"]

# --- sessions and splits (read by the DataModule) ---
train_sessions: ${.sessions}
val: {database: "2012-02-04", queries: ["2012-03-17"]}
test: {database: "2012-02-04", queries: ["2012-03-17"]}
positive_radius: 2.0      # metres
negative_radius: 3.0      # metres
revisit_radius: 2.0       # metres; evaluation also reports 2, 5, 10, 20 m

# --- geometry (body frame: x forward, y left, z up; metres) ---
image_size: [224, 384]    # H, W of every converted camera image (upright)
bev_range: 70.0
z_range: [-2.0, 20.0]     # body origin is near the ground (the Ladybug sits 1.23 m above it)
max_points: 30000
intensity_scale: 0.00392156862745098   # stored intensities are 0..255; the LiDAR encoders see 0..1

# --- regions, in NCLT's own local NED metres (x north, y east), as the paper's release ---
regions:
  test: {center: [50.0, -50.0], radius: 220.0, buffer: 50.0}    # train = beyond 270 m
  val: {center: auto, radius: 75.0, buffer: 50.0}               # auto: inside the training area (raw_utils.auto_val_center)

# --- conversion knobs (bevpr.data.nclt) ---
convert:
  cameras: [1, 2, 3, 4, 5]
  crop: [182, 400, 900, 600]        # x0, y0, w, h in the upright 1232x1616 undistorted image
                                    # (= the release's stored rows 150:1050, cols 400:1000)
  subsample_distance: 0.2           # metres; a scan closer than this to the last kept one is skipped
  pose_max_gap_us: 100000           # interpolate ground truth only across gaps up to 0.1 s
  image_tolerance_us: 5000          # image stem vs scan utime (they are equal in the release)
  image_suffix: .tiff
  image_ext: .jpg                   # converted images (.png for lossless)
  scan_max_range: 80.0              # metres (planar); null keeps every point
  max_frames: null                  # per session, for quick trials
  strict: false                     # true: the first per-frame problem raises instead of being skipped
  T_body_lb3: [0.035, 0.002, -1.23, -179.93, -0.23, 0.50]   # devkit constant (m, deg)
  u2d_name: "U2D_Cam{cam}_1616X1232.txt"
  paths:
    velodyne: "{session}/velodyne_sync"
    images: "{session}/lb3"
    ground_truth: ["ground_truth/groundtruth_{session}.csv", "{session}/groundtruth_{session}.csv"]
    cam_params: cam_params
    u2d: U2D

prepare:
  _target_: bevpr.data.nclt.prepare_nclt
