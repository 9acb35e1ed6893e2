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
