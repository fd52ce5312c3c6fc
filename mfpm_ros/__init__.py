"""mfpm_ros: 3D human pose and body mesh from 2D keypoints with the MFPM optimiser."""
