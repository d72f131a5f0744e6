"""Writers of what other tools read: point clouds, COLMAP models, nerfstudio transforms."""
