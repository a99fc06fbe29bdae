"""Point cloud sources: files (PLY/PCD), RGB-D image pairs, ROS bags, and the camera model."""
