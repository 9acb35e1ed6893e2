"""Readers (sessions, datasets, masks) and writers (extrinsics, labels, KITTI calib)."""
