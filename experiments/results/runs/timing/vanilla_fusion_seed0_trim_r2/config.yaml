data:
  name: synthetic
  root: /work/data_cache/synthetic
  seed: 0
  rig: default
  image_size:
  - 96
  - 192
  train_sessions:
  - db
  - query
  val:
    database: db
    queries:
    - query
  test:
    database: db
    queries:
    - query
  positive_radius: 2.0
  negative_radius: 3.0
  revisit_radius: 2.0
  bev_range: 32.0
  z_range:
  - 0.0
  - 8.0
  max_points: 16384
  world:
    size: default
    block: null
    rows: null
    region_blocks: null
    buffer_length: null
    frame_spacing: null
    chunk_length: 25.0
    max_lateral_offset: 1.0
    road_width: 8.0
    sidewalk_width: 2.0
    building_types: 24
    common_types: 4
    shared_type_fraction: 0.4
    view_distance: 90.0
    ground_resolution: 0.1
    lidar:
      beams: 32
      vfov_deg:
      - -25.0
      - 15.0
      azimuth_resolution_deg: null
      max_range: 60.0
      min_range: 1.0
      range_noise: 0.02
      height: 1.9
    extra_queries: 0
    sessions:
      db:
        reversed_fraction: 0.0
        lateral_offset_m: 0.3
        speed_variation: 0.15
        structure_change: 0.0
        season: summer
        appearance:
          brightness: 1.0
          cast:
          - 1.0
          - 1.0
          - 1.0
          sun_azimuth_deg: 135.0
          sun_elevation_deg: 50.0
          noise_sigma: 0.01
      query:
        reversed_fraction: 0.35
        lateral_offset_m: 0.9
        yaw_wobble_deg: 6.0
        speed_variation: 0.3
        structure_change: 0.7
        moving_cars: 16
        season: winter
        appearance:
          brightness: 0.75
          cast:
          - 1.08
          - 0.97
          - 0.85
          sun_azimuth_deg: 250.0
          sun_elevation_deg: 18.0
          ambient: 0.35
          sun: 0.6
          noise_sigma: 0.03
          fog_distance: 70.0
          sky_top:
          - 0.45
          - 0.5
          - 0.65
          sky_horizon:
          - 0.85
          - 0.78
          - 0.7
        faults:
          rot_sigma_deg: 0.0
          trans_sigma_m: 0.0
          time_offset_s: 0.0
      night:
        base: query
        appearance:
          brightness: 1.0
          cast:
          - 0.85
          - 0.9
          - 1.1
          ambient: 0.1
          sun: 0.0
          sun_elevation_deg: 5.0
          noise_sigma: 0.05
          fog_distance: 60.0
          sky_top:
          - 0.02
          - 0.03
          - 0.06
          sky_horizon:
          - 0.06
          - 0.06
          - 0.09
          cloud: 0.1
          ego_light: 1.5
          ego_light_range: 14.0
      fog:
        base: query
        appearance:
          fog_distance: 14.0
          sky_top:
          - 0.72
          - 0.73
          - 0.74
          sky_horizon:
          - 0.78
          - 0.78
          - 0.78
          cloud: 0.0
          sun: 0.25
          noise_sigma: 0.03
        lidar:
          max_range: 20.0
          dropout: 0.5
      change:
        base: query
        structure_change: 1.0
        parked_occupancy: 0.9
        construction: 0.7
        season: autumn
      reversed:
        base: query
        reversed_fraction: 1.0
      rot1deg:
        base: query
        faults:
          rot_sigma_deg: 1.0
      rot2deg:
        base: query
        faults:
          rot_sigma_deg: 2.0
      rot4deg:
        base: query
        faults:
          rot_sigma_deg: 4.0
      trans10cm:
        base: query
        faults:
          trans_sigma_m: 0.1
      trans25cm:
        base: query
        faults:
          trans_sigma_m: 0.25
      trans50cm:
        base: query
        faults:
          trans_sigma_m: 0.5
      sync20ms:
        base: query
        faults:
          time_jitter_s: 0.02
      sync50ms:
        base: query
        faults:
          time_jitter_s: 0.05
      sync100ms:
        base: query
        faults:
          time_jitter_s: 0.1
  prepare:
    _target_: bevpr.data.synthetic.prepare_synthetic
backbone:
  _target_: bevpr.models.backbones.ImageBackbone
  name: tiny
  out_stage: 3
  fuse_previous: true
  out_channels: 128
  pretrained: false
  weights_path: null
encoder:
  _target_: bevpr.models.encoders.vanilla_bev.VanillaBEVEncoder
  in_channels: 128
  out_channels: 128
  bev_range: 32.0
  z_range:
  - 0.0
  - 8.0
  grid_size: 32
  num_heights: 8
  compress_kernel: 3
  num_refine: 1
aggregator:
  _target_: bevpr.models.aggregators.DFTHead
  in_channels: 256
  reduced_channels: 1
  crop: 16
  centre: true
fusion:
  _target_: bevpr.models.fusion.MiddleFusion
  lidar_encoder:
    _target_: bevpr.models.lidar.polar_pillars.PolarPillarsEncoder
    num_rings: 40
    num_sectors: 120
    bev_range: 32.0
    z_range:
    - 0.0
    - 8.0
    num_heights: 8
    point_channels:
    - 16
    - 32
    out_channels: 128
    hidden_channels: 64
    num_blocks: 1
    intensity_scale: 1.0
  visual_channels: 128
  lidar_channels: 128
  out_channels: 256
lidar:
  _target_: bevpr.models.lidar.polar_pillars.PolarPillarsEncoder
  num_rings: 40
  num_sectors: 120
  bev_range: 32.0
  z_range:
  - 0.0
  - 8.0
  num_heights: 8
  point_channels:
  - 16
  - 32
  out_channels: 128
  hidden_channels: 64
  num_blocks: 1
  intensity_scale: 1.0
loss:
  name: triplet
  margin: 0.2
  yaw_weight: 0.001
  positive_radius: 2.0
  negative_radius: 3.0
optimizer:
  _target_: torch.optim.Adam
  lr: 0.001
  weight_decay: 0.0001
  fused: true
scheduler:
  _target_: bevpr.training.schedulers.MultiStepFraction
  max_epochs: 3
  fractions:
  - 0.667
  gamma: 0.1
  interval: epoch
trainer:
  _target_: lightning.pytorch.Trainer
  accelerator: cpu
  devices: 1
  max_epochs: 3
  max_time: null
  precision: 32-true
  log_every_n_steps: 5
  num_sanity_val_steps: 0
  check_val_every_n_epoch: 1
  use_distributed_sampler: false
  deterministic: false
  benchmark: false
  gradient_clip_val: 1.0
  limit_train_batches: null
  limit_val_batches: null
  limit_test_batches: null
  enable_model_summary: true
  default_root_dir: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2
logger:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2
  name: tensorboard
  version: ''
  default_hp_metric: false
  log_graph: false
callbacks:
  checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2/checkpoints
    filename: best
    monitor: val/R@1
    mode: max
    save_last: false
    save_top_k: 1
    auto_insert_metric_name: false
  last:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2/checkpoints
    filename: last
    monitor: null
    save_top_k: 1
    every_n_epochs: 1
    enable_version_counter: false
  recall:
    _target_: bevpr.evaluation.callbacks.RecallCallback
    n_values:
    - 1
    - 5
    - 10
    - 25
    radii:
    - 2.0
    - 5.0
    - 10.0
    - 20.0
    revisit_radius: 2.0
    csv_top_k: 10
    grid_queries: 8
    yaw_error: true
    max_polar_mb: 1024
    output_dir: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2
  data_wait:
    _target_: bevpr.evaluation.callbacks.DataWaitMonitor
    output_dir: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2
  progress:
    _target_: lightning.pytorch.callbacks.RichProgressBar
    leave: true
  summary:
    _target_: lightning.pytorch.callbacks.RichModelSummary
    max_depth: 2
seed: 0
precision: 32-true
ckpt_path: null
test_after_fit: true
cpu_allocator: reuse
model:
  num_rings: 40
  num_sectors: 120
  bev_channels: 128
  yaw_temperature: 10.0
  spectrum_centring: true
datamodule:
  _target_: bevpr.data.datamodule.PlaceDataModule
  _recursive_: false
  data:
    name: synthetic
    root: /work/data_cache/synthetic
    seed: 0
    rig: default
    image_size:
    - 96
    - 192
    train_sessions:
    - db
    - query
    val:
      database: db
      queries:
      - query
    test:
      database: db
      queries:
      - query
    positive_radius: 2.0
    negative_radius: 3.0
    revisit_radius: 2.0
    bev_range: 32.0
    z_range:
    - 0.0
    - 8.0
    max_points: 16384
    world:
      size: default
      block: null
      rows: null
      region_blocks: null
      buffer_length: null
      frame_spacing: null
      chunk_length: 25.0
      max_lateral_offset: 1.0
      road_width: 8.0
      sidewalk_width: 2.0
      building_types: 24
      common_types: 4
      shared_type_fraction: 0.4
      view_distance: 90.0
      ground_resolution: 0.1
      lidar:
        beams: 32
        vfov_deg:
        - -25.0
        - 15.0
        azimuth_resolution_deg: null
        max_range: 60.0
        min_range: 1.0
        range_noise: 0.02
        height: 1.9
      extra_queries: 0
      sessions:
        db:
          reversed_fraction: 0.0
          lateral_offset_m: 0.3
          speed_variation: 0.15
          structure_change: 0.0
          season: summer
          appearance:
            brightness: 1.0
            cast:
            - 1.0
            - 1.0
            - 1.0
            sun_azimuth_deg: 135.0
            sun_elevation_deg: 50.0
            noise_sigma: 0.01
        query:
          reversed_fraction: 0.35
          lateral_offset_m: 0.9
          yaw_wobble_deg: 6.0
          speed_variation: 0.3
          structure_change: 0.7
          moving_cars: 16
          season: winter
          appearance:
            brightness: 0.75
            cast:
            - 1.08
            - 0.97
            - 0.85
            sun_azimuth_deg: 250.0
            sun_elevation_deg: 18.0
            ambient: 0.35
            sun: 0.6
            noise_sigma: 0.03
            fog_distance: 70.0
            sky_top:
            - 0.45
            - 0.5
            - 0.65
            sky_horizon:
            - 0.85
            - 0.78
            - 0.7
          faults:
            rot_sigma_deg: 0.0
            trans_sigma_m: 0.0
            time_offset_s: 0.0
        night:
          base: query
          appearance:
            brightness: 1.0
            cast:
            - 0.85
            - 0.9
            - 1.1
            ambient: 0.1
            sun: 0.0
            sun_elevation_deg: 5.0
            noise_sigma: 0.05
            fog_distance: 60.0
            sky_top:
            - 0.02
            - 0.03
            - 0.06
            sky_horizon:
            - 0.06
            - 0.06
            - 0.09
            cloud: 0.1
            ego_light: 1.5
            ego_light_range: 14.0
        fog:
          base: query
          appearance:
            fog_distance: 14.0
            sky_top:
            - 0.72
            - 0.73
            - 0.74
            sky_horizon:
            - 0.78
            - 0.78
            - 0.78
            cloud: 0.0
            sun: 0.25
            noise_sigma: 0.03
          lidar:
            max_range: 20.0
            dropout: 0.5
        change:
          base: query
          structure_change: 1.0
          parked_occupancy: 0.9
          construction: 0.7
          season: autumn
        reversed:
          base: query
          reversed_fraction: 1.0
        rot1deg:
          base: query
          faults:
            rot_sigma_deg: 1.0
        rot2deg:
          base: query
          faults:
            rot_sigma_deg: 2.0
        rot4deg:
          base: query
          faults:
            rot_sigma_deg: 4.0
        trans10cm:
          base: query
          faults:
            trans_sigma_m: 0.1
        trans25cm:
          base: query
          faults:
            trans_sigma_m: 0.25
        trans50cm:
          base: query
          faults:
            trans_sigma_m: 0.5
        sync20ms:
          base: query
          faults:
            time_jitter_s: 0.02
        sync50ms:
          base: query
          faults:
            time_jitter_s: 0.05
        sync100ms:
          base: query
          faults:
            time_jitter_s: 0.1
    prepare:
      _target_: bevpr.data.synthetic.prepare_synthetic
  batch_size: 16
  eval_batch_size: 32
  num_workers: 2
  image_size: null
  panorama_size:
  - 64
  - 256
  panorama_elevation_deg: null
  augment:
    enabled: true
    color_jitter:
      brightness: 0.3
      contrast: 0.3
      saturation: 0.3
    erase_p: 0.3
    random_yaw: true
    rig:
      enabled: false
      camera_dropout_p: 0.0
      zoom:
      - 1.0
      - 1.0
      mount_rot_sigma_deg: 0.0
      calib_rot_sigma_deg: 0.0
      calib_trans_sigma_m: 0.0
  seed: 0
  persistent_workers: true
  pin_memory: false
paths:
  root: outputs/train
  output_dir: /work/sweep_trim/outputs/timing/vanilla_fusion_seed0_trim_r2
