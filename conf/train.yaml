# python -m bevpr.train [group=option ...] [key=value ...]      (multirun: -m backbone=tiny,resnet18 seed=1,2)
# Groups (flat, docs/design.md): data backbone encoder aggregator fusion lidar loss optimizer scheduler trainer
# logger callbacks debug hydra/launcher. Default: the paper's method (encoder=deformable aggregator=dft) on the
# synthetic world, CPU; the panorama-GeM baseline is encoder=panorama.
defaults:
  - data: synthetic
  - backbone: tiny                      # CPU default; the paper uses resnet50 (backbone=resnet50 backbone.pretrained=true)
  - encoder: deformable
  - aggregator: by_encoder_${encoder}   # gem for encoder=panorama, dft for the BEV encoders
  - fusion: none
  - optional lidar: polar_pillars       # used only by fusion=lidar
  - loss: triplet
  - optimizer: adam
  - scheduler: multistep
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - _self_
  - debug: null                         # debug=fast: tiny world, tiny backbone, whole loop < 2 min
  - override hydra/launcher: basic      # hydra/launcher=submitit_slurm (or slurm) with the `slurm` extra

seed: 0
precision: auto       # bf16-mixed | 32-true | 16-mixed | auto: bf16-mixed where the CPU (AMX-BF16/AVX512-BF16) or
                      # GPU has native bf16, else 32-true (GPU: 16-mixed); resolved at start, recorded in the checkpoint
ckpt_path: null       # resume: `last` (newest last.ckpt of this run dir, else of outputs/train) or a path
test_after_fit: true  # evaluate the best checkpoint (val/R@1) on the test split at the end
cpu_allocator: reuse  # reuse | system: glibc keeps freed large blocks in the heap instead of page-faulting new
                      # ones every step: faster, more peak memory (bevpr.allocator; measured in docs/performance.md);
                      # system: the C library's defaults

model:
  num_rings: 40            # polar grid (R, S) of every BEV model: the one definition (lidar.* interpolate it)
  num_sectors: 120
  bev_channels: 128
  yaw_temperature: 10.0
  spectrum_centring: true  # DFT head (aggregator.centre): subtract the mean magnitude spectrum before the L2
                           # normalization; false: the paper's head (docs/design.md "Spectrum centring")

datamodule:
  _target_: bevpr.data.datamodule.PlaceDataModule
  _recursive_: false
  data: ${data}
  batch_size: 16           # frames per batch = 8 pairs of positives
  eval_batch_size: 32
  num_workers: 2
  # what to load (images or a panorama, LiDAR scans) comes from the model: PlaceModel.input_spec
  image_size: null         # null: images as stored; (H, W) resizes them (intrinsics adjusted)
  panorama_size: [64, 256] # Hp, Wp of the equirectangular panorama (encoder=panorama; paper: [160, 768] on NCLT)
  panorama_elevation_deg: null   # null: the band every camera sees, from the rig calibration
  augment:
    enabled: true
    color_jitter: {brightness: 0.3, contrast: 0.3, saturation: 0.3}
    erase_p: 0.3
    random_yaw: true       # exact body-frame yaw (docs/design.md); panorama: whole-column roll
    rig:                   # other rigs than the training rig (bevpr.data.rig_augment; BEV encoders; off by default)
      enabled: false
      camera_dropout_p: 0.0        # per camera; at least one camera kept
      zoom: [1.0, 1.0]             # focal-length factor s ~ U(min, max), s >= 1: crop 1/s + resize, K adjusted
      mount_rot_sigma_deg: 0.0     # camera turned about its optical centre (roll, pitch, yaw ~ N(0, sigma)): exact warp
      calib_rot_sigma_deg: 0.0     # recorded T_body_cam rotated (image unchanged): calibration error
      calib_trans_sigma_m: 0.0     # recorded T_body_cam shifted (body frame, per axis)
  seed: ${seed}
  persistent_workers: true
  pin_memory: false

paths:
  root: outputs/train
  output_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: ${paths.root}/${data.name}/${hydra:runtime.choices.encoder}-${hydra:runtime.choices.backbone}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.root}/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    name: train            # pinned: the log file is train.log however bevpr is started
    chdir: false
    config:
      override_dirname:
        exclude_keys: [ckpt_path, data.root, paths.root, paths.output_dir, hydra.run.dir]
