"""Geometry leaf package: rigid transforms, camera projection, polar grids. Imports nothing from bevpr."""
