"""Visual front end: an OpenCV KLT tracker in the style of R-VIO2's (images -> cam0/tracks.csv)."""
from .tracker import TrackerParams, image_paths, load_image, track_images  # noqa: F401

__all__ = ["TrackerParams", "image_paths", "load_image", "track_images"]
