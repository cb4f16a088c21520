"""Perception: RGB-D sensor, segmentation, mapping (G_obs, occupancy, frontiers, detections) and the Mapper system."""
