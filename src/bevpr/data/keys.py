"""Batch keys: the single definition of the names that travel between data and models (docs/design.md)."""

IMAGES = "images"  # (B, V, 3, H, W) float, normalized
INTRINSICS = "intrinsics"  # (B, V, 3, 3) K of the images as given (after crop/resize)
T_BODY_CAM = "T_body_cam"  # (B, V, 4, 4) camera -> body
IMAGE_VALID = "image_valid"  # (B, V) bool
PANORAMA = "panorama"  # (B, 3, Hp, Wp) equirectangular panorama
POINTS = "points"  # (B, P, 4) x, y, z, intensity in the body frame
POINTS_VALID = "points_valid"  # (B, P) bool
POSITION = "position"  # (B, 2) planar map position, metres
YAW = "yaw"  # (B,) heading, radians CCW from map +x
INDEX = "index"  # (B,) index into the split
SESSION = "session"  # (B,) integer session id within the split
T_BODY_LIDAR = "T_body_lidar"  # (B, 4, 4) provenance only; scans are already in the body frame
