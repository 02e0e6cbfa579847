"""What a sensor sees: camera files and depth images (``capture``), virtual scans of meshes
(``scan``), the per-pixel evidence of a capture (``evidence``) and its segmentation into objects
(``segment``)."""
