"""Config options added after runs existed, each with the value that reproduces those runs.

A run's ``config.yaml`` records the resolved config of its commit, so a run made before an option existed lacks
its key. Where the option's value below is what the code did before the option was added, such a run and a
newer one with that value trained the same thing: :func:`bevpr.reporting.runs.group_key` groups them into one
row, and :func:`bevpr.study.recipe.config_differences` lets the newer one join the older one's study arm.
Add an entry whenever a new option changes nothing at this value. Keys are dotted paths of the train config.
"""

from __future__ import annotations

LEGACY_VALUES: dict[str, object] = {
    "model.spectrum_centring": False,  # the DFT head had no spectrum centring
    "aggregator.centre": False,
    "aggregator.centre_momentum": 0.1,  # read only with centre=true; its default
    "encoder.query_sharing": "cell",  # deformable encoder: one learned query per cell (6e7d71d added the others)
    "encoder.offset_init": "detr",
    "datamodule.augment.rig.enabled": False,  # rig augmentation (bevpr.data.rig_augment) did not exist
    "datamodule.augment.rig.camera_dropout_p": 0.0,
    "datamodule.augment.rig.zoom": [1.0, 1.0],
    "datamodule.augment.rig.mount_rot_sigma_deg": 0.0,
    "datamodule.augment.rig.calib_rot_sigma_deg": 0.0,
    "datamodule.augment.rig.calib_trans_sigma_m": 0.0,
    "aggregator.init": "random",  # NetVLAD: random centroids (k-means initialisation came later)
    "aggregator.init_samples": 50000,  # read by init=kmeans only
}
