"""Encoders: image features -> Cartesian BEV (vanilla, deformable) or panorama feature map."""
