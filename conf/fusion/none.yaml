# No fusion: the visual polar BEV (or the panorama descriptor) alone; the model consumes no LiDAR.
_target_: null
