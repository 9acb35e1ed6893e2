"""Write a calibration result: extrinsics.yaml, calib_kitti.txt, report.png (all or nothing)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.geometry import quaternion_xyzw
from caal.io.atomic import write_bytes_atomic, write_text_atomic
from caal.io.extrinsics import extrinsics_yaml_text, kitti_calib_text


def ros_static_transform_command(T_cam_radar: np.ndarray, camera_frame: str = "camera", radar_frame: str = "radar") -> str:
    """ROS 2 ``static_transform_publisher`` line publishing the radar frame as a child of the camera."""
    x, y, z = T_cam_radar[:3, 3]
    qx, qy, qz, qw = quaternion_xyzw(T_cam_radar[:3, :3])
    return (
        f"ros2 run tf2_ros static_transform_publisher --x {x:.6f} --y {y:.6f} --z {z:.6f} "
        f"--qx {qx:.8f} --qy {qy:.8f} --qz {qz:.8f} --qw {qw:.8f} --frame-id {camera_frame} --child-frame-id {radar_frame}"
    )


def write_calibration_outputs(result, out_dir: str | Path) -> list[Path]:
    """Render everything first, then write each file atomically; returns the paths written.

    ``result`` is a :class:`caal.calibration.pipeline.CalibrationResult`.
    """
    from caal.viz import calibration_report_png

    out_dir = Path(out_dir)
    contents = {
        "extrinsics.yaml": extrinsics_yaml_text(result.to_record()),
        "calib_kitti.txt": kitti_calib_text(result.session.camera.camera_matrix, result.T_cam_radar),
        "report.png": calibration_report_png(result),
    }
    written = []
    for name, content in contents.items():
        path = out_dir / name
        (write_text_atomic if isinstance(content, str) else write_bytes_atomic)(path, content)
        written.append(path)
    return written
