# Oxford Radar RobotCar: stereo centre + mono left/rear/right cameras, left + right Velodyne HDL-32E.
# Prepare once:  python -m bevpr.prepare data=oxford data.raw_root=/path/to/oxford   (docs/datasets.md)
name: oxford
root: ${oc.env:BEVPR_DATA_ROOT,data_cache}/oxford     # the converted place dataset
raw_root: ${oc.env:OXFORD_RAW_ROOT,null}              # traversals + the SDK's models/ and extrinsics/
sessions: ["2019-01-11-13-24-51", "2019-01-15-13-06-37"]

# --- sessions and splits (read by the DataModule) ---
train_sessions: ${.sessions}
val: {database: "2019-01-11-13-24-51", queries: ["2019-01-15-13-06-37"]}
test: {database: "2019-01-11-13-24-51", queries: ["2019-01-15-13-06-37"]}
positive_radius: 2.0      # metres
negative_radius: 3.0      # metres
revisit_radius: 2.0       # metres; evaluation also reports 2, 5, 10, 20 m

# --- geometry (body frame = the stereo camera / vehicle frame turned z-up: x forward, y left, z up) ---
image_size: [320, 640]    # H, W of every converted camera image
bev_range: 70.0
z_range: [-3.0, 25.0]     # body origin is the roof-mounted stereo camera, the road is roughly 1.5-2 m below it
max_points: 35000
intensity_scale: 0.00392156862745098   # stored intensities are 0..255; the LiDAR encoders see 0..1

# --- regions, in UTM (northing, easting) metres, as the paper's release ---
regions:
  test: {center: [5735400.0, 620000.0], radius: 220.0, buffer: 50.0}
  val: {center: auto, radius: 100.0, buffer: 50.0}    # auto: inside the training area (raw_utils.auto_val_center)
map_origin: null          # (northing, easting) of the map origin; null = the test centre

# --- conversion knobs (bevpr.data.oxford) ---
convert:
  cameras:                # name -> model, Bayer pattern, raw size (W, H), crop (x0, y0, w, h) before resizing
    stereo_centre: {model: stereo_narrow_left, extrinsics: stereo, dir: stereo/centre, timestamps: stereo.timestamps,
                    bayer: gbrg, raw_size: [1280, 960], crop: [0, 160, 1280, 640]}     # x0.5
    mono_left: {model: mono_left, extrinsics: mono_left, dir: mono_left, timestamps: mono_left.timestamps,
                bayer: rggb, raw_size: [1024, 1024], crop: [0, 200, 1024, 512]}        # x0.625
    mono_rear: {model: mono_rear, extrinsics: mono_rear, dir: mono_rear, timestamps: mono_rear.timestamps,
                bayer: rggb, raw_size: [1024, 1024], crop: [0, 200, 1024, 512]}        # x0.625
    mono_right: {model: mono_right, extrinsics: mono_right, dir: mono_right, timestamps: mono_right.timestamps,
                 bayer: rggb, raw_size: [1024, 1024], crop: [0, 200, 1024, 512]}       # x0.625
  subsample_distance: 0.2         # metres
  pose_max_gap_us: 100000         # interpolate INS poses only across gaps up to 0.1 s
  lidar_tolerance_us: 50000       # velodyne_right vs velodyne_left (anchor) timestamps
  image_tolerance_us: 50000       # camera vs velodyne_left timestamps (mono 11 Hz, stereo 16 Hz)
  ins_good_status: [INS_SOLUTION_GOOD]
  image_ext: .jpg
  scan_max_range: 80.0            # metres (planar); null keeps every point
  max_frames: null
  strict: false
  paths:
    traversal: "{session}-radar-oxford-10k"
    ins: gps/ins.csv
    models: models
    extrinsics: extrinsics

prepare:
  _target_: bevpr.data.oxford.prepare_oxford
