# python -m bevpr.study rig_transfer
# Train on each rig preset (bevpr.data.synthetic.rigs), evaluate every checkpoint on every preset in a held-out
# town (data.seed=7). *_rgb arms are the default-rig trainings (shared with the other studies); *_rigaug arms are
# the same trainings with the training-time rig augmentation (bevpr.data.rig_augment: camera dropout, focal length
# by crop + resize, camera rotations about the optical centre; the other rigs' pitch and HFOV are inside its range).
order: 5               # run order of `python -m bevpr.study all` (the issue's priority)
title: "Rig transfer: train rig x test rig, held-out town (data.seed=7), per encoder"
paper: "- (no paper has it)"
question: >
  Does a BEV model trained on one camera rig keep its recall on another rig? Each test rig's column compares the
  model trained on that rig with the models trained on the others, on the same queries.
seeds: [0, 1, 2]
common: [callbacks.recall.max_polar_mb=4096]   # keep the test's polar BEVs for the yaw error (1363 test frames: 1.7 GB, fusion 3.3 GB; 1024 dropped them)
pinned: [model.spectrum_centring=false, precision=bf16-mixed, trainer.gradient_clip_val=null]   # what every run here was trained with (before
                        # spectrum centring and gradient clipping; bf16 CPUs); not part of the run folders' names (bevpr.study.recipe)
arms:
  vanilla_rgb: {train: [+experiment=table2_vanilla_rgb], minutes: 9.5, cost: "estimate (step CPU within 10% of deformable, docs/performance.md)"}
  vanilla_nclt_like: {train: [+experiment=table2_vanilla_rgb, data.rig=nclt_like], minutes: 18}
  vanilla_oxford_like: {train: [+experiment=table2_vanilla_rgb, data.rig=oxford_like], minutes: 15}
  deformable_rgb: {train: [+experiment=table2_deformable_rgb], minutes: 9.2, cost: "measured (default runs of 2026-12-15, seeds 1-2, bf16: 9.5 / 8.8 min)"}
  deformable_nclt_like: {train: [+experiment=table2_deformable_rgb, data.rig=nclt_like], minutes: 8}
  deformable_oxford_like: {train: [+experiment=table2_deformable_rgb, data.rig=oxford_like], minutes: 6.5}
  vanilla_rigaug: {train: [+experiment=table2_vanilla_rgb, datamodule.augment.rig.enabled=true, datamodule.augment.rig.camera_dropout_p=0.2, "datamodule.augment.rig.zoom=[1.0,1.4]", datamodule.augment.rig.mount_rot_sigma_deg=5.0], minutes: 9.5}
  deformable_rigaug: {train: [+experiment=table2_deformable_rgb, datamodule.augment.rig.enabled=true, datamodule.augment.rig.camera_dropout_p=0.2, "datamodule.augment.rig.zoom=[1.0,1.4]", datamodule.augment.rig.mount_rot_sigma_deg=5.0], minutes: 9.2}
evaluations:
  town7_default: {overrides: [data.seed=7, data.rig=default], minutes: 3}
  town7_nclt_like: {overrides: [data.seed=7, data.rig=nclt_like], minutes: 3}
  town7_oxford_like: {overrides: [data.seed=7, data.rig=oxford_like], minutes: 3}
table: [town7_default:query, town7_nclt_like:query, town7_oxford_like:query]
comparisons:
  - {a: vanilla_rgb, b: vanilla_nclt_like, on: town7_default:query}
  - {a: vanilla_rgb, b: vanilla_oxford_like, on: town7_default:query}
  - {a: vanilla_nclt_like, b: vanilla_rgb, on: town7_nclt_like:query}
  - {a: vanilla_nclt_like, b: vanilla_oxford_like, on: town7_nclt_like:query}
  - {a: vanilla_oxford_like, b: vanilla_rgb, on: town7_oxford_like:query}
  - {a: vanilla_oxford_like, b: vanilla_nclt_like, on: town7_oxford_like:query}
  - {a: deformable_rgb, b: deformable_nclt_like, on: town7_default:query}
  - {a: deformable_rgb, b: deformable_oxford_like, on: town7_default:query}
  - {a: deformable_nclt_like, b: deformable_rgb, on: town7_nclt_like:query}
  - {a: deformable_nclt_like, b: deformable_oxford_like, on: town7_nclt_like:query}
  - {a: deformable_oxford_like, b: deformable_rgb, on: town7_oxford_like:query}
  - {a: deformable_oxford_like, b: deformable_nclt_like, on: town7_oxford_like:query}
  # the rig augmentation: does it close the transfer gap (other rigs), and at what cost on the training rig?
  - {a: vanilla_rigaug, b: vanilla_rgb, on: town7_nclt_like:query}
  - {a: vanilla_rigaug, b: vanilla_rgb, on: town7_oxford_like:query}
  - {a: vanilla_rigaug, b: vanilla_rgb, on: town7_default:query}
  - {a: deformable_rigaug, b: deformable_rgb, on: town7_nclt_like:query}
  - {a: deformable_rigaug, b: deformable_rgb, on: town7_oxford_like:query}
  - {a: deformable_rigaug, b: deformable_rgb, on: town7_default:query}
plot: matrix
