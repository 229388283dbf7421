"""Rendering helpers: image files in and out (image_io) and camera models (cameras)."""
