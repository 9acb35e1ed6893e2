"""The ego's poses from a bag's odometry (``nav_msgs/Odometry``) and its static transforms (``/tf_static``).

A reader turns the messages into :class:`Odometry` (stamps and poses of the odometry's child frame, e.g.
``base_link``, in its frame, e.g. ``odom``) and a list of static edges ``(parent, child, T_parent_child)``; the
radar's poses are then ``T_odom_base(t) @ T_base_radar``, with ``T_base_radar`` the chain of static
transforms from the odometry's child frame to the radar's frame and the poses interpolated at each scan's
stamp (positions linearly, rotations by slerp).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

#: a scan may lie this far outside the odometry's time span and still take its first or last pose, ns
_EDGE_NS = 50_000_000


@dataclass
class Odometry:
    """A pose stream.

    Attributes
    ----------
    stamps_ns : (K,) increasing header stamps
    T_world_base : (K, 4, 4) the child frame's pose in the odometry's frame
    frame_id, child_frame_id : the two frames' names (as the messages give them, without a leading "/")
    """

    stamps_ns: np.ndarray
    T_world_base: np.ndarray
    frame_id: str
    child_frame_id: str

    def covers(self, stamps_ns) -> bool:
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        return len(self.stamps_ns) >= 2 and stamps.min() >= self.stamps_ns[0] - _EDGE_NS and stamps.max() <= self.stamps_ns[-1] + _EDGE_NS

    def poses_at(self, stamps_ns) -> np.ndarray:
        """(M, 4, 4) the child frame's poses at ``stamps_ns`` (M,), interpolated (held at the span's ends)."""
        t = np.clip(np.asarray(stamps_ns, dtype=np.int64), self.stamps_ns[0], self.stamps_ns[-1]).astype(float)
        known = self.stamps_ns.astype(float)
        out = np.tile(np.eye(4), (len(t), 1, 1))
        out[:, :3, :3] = Slerp(known, Rotation.from_matrix(self.T_world_base[:, :3, :3]))(t).as_matrix()
        for axis in range(3):
            out[:, axis, 3] = np.interp(t, known, self.T_world_base[:, axis, 3])
        return out


def transform_from(position, orientation) -> np.ndarray:
    """(4, 4) from a ROS position (x, y, z) and quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([orientation.x, orientation.y, orientation.z, orientation.w]).as_matrix()
    T[:3, 3] = [position.x, position.y, position.z]
    return T


def static_chain(edges: list[tuple[str, str, np.ndarray]], parent: str, child: str) -> np.ndarray | None:
    """(4, 4) ``T_parent_child`` through the static edges (either direction), or None when they do not join the two."""
    if parent == child:
        return np.eye(4)
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for a, b, T in edges:
        graph.setdefault(a, []).append((b, T))
        graph.setdefault(b, []).append((a, np.linalg.inv(T)))
    seen, queue = {parent}, deque([(parent, np.eye(4))])
    while queue:
        frame, T_parent_frame = queue.popleft()
        for nxt, T_frame_next in graph.get(frame, []):
            if nxt in seen:
                continue
            T = T_parent_frame @ T_frame_next
            if nxt == child:
                return T
            seen.add(nxt)
            queue.append((nxt, T))
    return None


def radar_poses(odometry: Odometry | None, edges, radar_frame: str | None, stamps_ns) -> tuple[np.ndarray | None, str]:
    """(K, 4, 4) the radar's poses in the odometry's frame at ``stamps_ns``, or None, and a line saying which (or why not)."""
    if odometry is None:
        return None, "no odometry in the bag: ego motion from the radar"
    if not radar_frame:
        return None, "the radar's messages name no frame_id: its place on the car is unknown, ego motion from the radar"
    T_base_radar = static_chain(edges, odometry.child_frame_id, radar_frame)
    if T_base_radar is None:
        return None, (f"odometry of {odometry.child_frame_id} found, but no static transform (/tf_static) joins it to the radar's frame "
                      f"{radar_frame}: ego motion from the radar")
    if not odometry.covers(stamps_ns):
        return None, "the odometry does not span the radar's scans: ego motion from the radar"
    return odometry.poses_at(stamps_ns) @ T_base_radar, f"poses from the odometry ({odometry.frame_id} -> {odometry.child_frame_id} -> {radar_frame})"


#: what a gyro's yaw rate may be off by beyond its noise (bias), rad/s: the floor of a scan's IMU yaw-rate sigma
_IMU_BIAS_RAD_S = np.radians(0.1)


def imu_yaw_rates(imu, edges, radar_frame: str | None, stamps_ns) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """The radar's yaw rate between consecutive scans from an IMU: ``imu`` (stamps (M,), angular velocity (M, 3)
    rad/s in the IMU's frame, its frame id; a reader's :meth:`imu`), the static ``edges`` that join the IMU's
    frame to the radar's, the scans' ``stamps_ns`` (K,). Returns (K,) yaw rates about the radar's z axis (the mean
    of the samples since the scan before; NaN for the first scan), their (K,) sigma (the samples' scatter over
    their count, at least ``_IMU_BIAS_RAD_S``) and a line saying where they came from — or None, None and why not."""
    if imu is None:
        return None, None, "no IMU in the bag"
    stamps_imu, rates, imu_frame = imu
    if not radar_frame or not imu_frame:
        return None, None, "the IMU's or the radar's messages name no frame_id: the IMU's axes in the radar's are unknown"
    T_radar_imu = static_chain(edges, radar_frame, imu_frame)
    if T_radar_imu is None:
        return None, None, f"no static transform (/tf_static) joins the IMU's frame {imu_frame} to the radar's {radar_frame}"
    yaw = (np.asarray(rates, dtype=float) @ T_radar_imu[:3, :3].T)[:, 2]  # the angular velocity in radar axes, its z
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps_imu[0] > stamps[0] + _EDGE_NS or stamps_imu[-1] < stamps[-1] - _EDGE_NS:
        return None, None, "the IMU does not span the radar's scans"
    out, sigma = np.full(len(stamps), np.nan), np.full(len(stamps), np.nan)
    # the samples in (t_{k-1}, t_k] of each scan k >= 1, from cumulative sums
    right = np.searchsorted(stamps_imu, stamps, side="right")
    total, squares = np.concatenate([[0.0], np.cumsum(yaw)]), np.concatenate([[0.0], np.cumsum(yaw**2)])
    a, b = right[:-1], right[1:]
    count = np.maximum(b - a, 1)
    mean = (total[b] - total[a]) / count
    scatter = np.sqrt(np.maximum((squares[b] - squares[a]) / count - mean**2, 0.0) / count)
    between = (stamps[:-1] + stamps[1:]) / 2  # no sample between two scans: the rate at their midpoint
    empty = b == a
    mean[empty], scatter[empty] = np.interp(between[empty], stamps_imu, yaw), 0.0
    out[1:], sigma[1:] = mean, np.maximum(scatter, _IMU_BIAS_RAD_S)
    return out, sigma, f"yaw rate from the IMU ({imu_frame})"
