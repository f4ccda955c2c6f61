# python -m bevpr.prepare data=<synthetic|nclt|oxford> [options.preview=true]
defaults:
  - data: synthetic
  - _self_

options:
  preview: false      # write a contact sheet PNG (camera views + LiDAR BEV) of one frame
  overwrite: false    # rebuild even when a complete dataset exists
  workers: 2          # processes used for rendering / conversion

hydra:
  run:
    dir: outputs/prepare/${data.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: prepare            # pinned: the log file is prepare.log however bevpr is started
