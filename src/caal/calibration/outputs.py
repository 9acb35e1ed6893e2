"""Write a calibration result: extrinsics.yaml, camera.yaml, calib_kitti.txt, report.png.

Together these files are a **rig calibration** (``--calibration DIR`` elsewhere).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.geometry import quaternion_xyzw
from caal.io.atomic import write_files_atomic
from caal.io.camera_info import camera_info_text
from caal.io.extrinsics import extrinsics_yaml_text
from caal.io.kitti import kitti_calib_text


def ros_static_transform_command(T_cam_radar: np.ndarray, camera_frame: str = "camera_optical_frame", radar_frame: str = "radar") -> str:
    """ROS 2 ``static_transform_publisher`` line publishing the radar frame as a child of the camera's optical frame."""
    x, y, z = T_cam_radar[:3, 3]
    qx, qy, qz, qw = quaternion_xyzw(T_cam_radar[:3, :3])
    return (
        f"ros2 run tf2_ros static_transform_publisher --x {x:.6f} --y {y:.6f} --z {z:.6f} "
        f"--qx {qx:.8f} --qy {qy:.8f} --qz {qz:.8f} --qw {qw:.8f} --frame-id {camera_frame} --child-frame-id {radar_frame}"
    )


def calibration_files(result) -> dict[str, str | bytes]:
    """{file name: content} of a rig calibration: extrinsics.yaml, camera.yaml, calib_kitti.txt, report.png.

    ``result`` is a :class:`caal.calibration.result.CalibrationResult`."""
    from caal.calibration.report import calibration_report_png

    camera = result.camera
    return {
        "extrinsics.yaml": extrinsics_yaml_text(result.to_record()),
        "camera.yaml": camera_info_text(camera),
        "calib_kitti.txt": kitti_calib_text(camera.camera_matrix, result.T_cam_radar),
        "report.png": calibration_report_png(result),
    }


def write_calibration_outputs(result, out_dir: str | Path) -> list[Path]:
    """Render every file first, then write them all (temporary names, renamed once all are written).

    ``result`` is a :class:`caal.calibration.result.CalibrationResult`; returns the paths written.
    """
    return write_files_atomic(Path(out_dir), calibration_files(result))
