"""The ego's motion between consecutive radar scans: velocity from each scan's Doppler, yaw from registration.

The radar's velocity comes from one scan alone (:func:`caal.ego_motion.estimate_ego_velocity`, the static
points' Doppler). A single radar's Doppler cannot tell a turn (Kellner et al. need the mounting or a second
radar), so the yaw between two scans comes from registering their static points: with the translation
fixed by the velocities (``v dt``, along the turn's chord), the rotation about the radar's z axis that lays the
later scan's static points onto the earlier one's on the ground plane — a one-parameter problem: iterated
closest points (closed form per step) from the yaw the scan pair before predicts, or, every
:data:`FULL_SEARCH_EVERY` scans and where the prediction fails, from a grid search over +- 3 deg (the
robust nearest-neighbour cost), so that a wrong start cannot carry on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from caal.ego_motion import EgoVelocity, estimate_ego_velocity

#: without a predicted yaw, the yaw between scans is searched over +- this, rad (40 deg/s at 13 Hz), in steps of
#: _COARSE_RAD, then of a quarter of that about the best coarse one, on at most _COARSE_POINTS points
_SEARCH_RAD = np.radians(3.0)
_COARSE_RAD = np.radians(0.25)
_COARSE_POINTS = 96
#: the yaw then found by iterated closest points (at most _ICP_ITERATIONS, until it moves less than _ICP_DONE_RAD)
_ICP_ITERATIONS = 6
_ICP_DONE_RAD = 1e-6
#: a registration that started from the predicted yaw and ended farther than this from it starts again with
#: the search (the prediction was wrong, or it slid into another minimum), rad; chosen on the tuning drives
#: (seeds 4-6, 20-25): 0.5 deg let a few wrong minima through
_PREDICTION_TRUST_RAD = np.radians(0.25)
#: nearest-neighbour distances are capped at this in the registration cost (a scatterer seen in one scan only), m
_CAP_M = 0.75
#: static points farther than this are left out of the registration (angle noise grows with range), m
_MAX_RANGE_M = 60.0
_MIN_POINTS = 10
#: the least-squares sigma of the yaw is this many times too small (nearest neighbours are not the same
#: scatterer, and both scans are noisy): rms error / sigma measured on the tuning drives (seeds 4-6, 153 pairs)
_SIGMA_SCALE = 2.2


@dataclass
class ScanMotion:
    """The ego's motion at one scan.

    Attributes
    ----------
    velocity : the radar's velocity from this scan's Doppler (None without a static majority)
    yaw_rate_rad_s : the yaw rate from registering this scan on the previous one (None for the first scan,
        without enough static points in either, or with fewer than three matched)
    yaw_rate_sigma_rad_s : its 1-sigma (least squares, :func:`yaw_between`)
    """

    velocity: EgoVelocity | None
    yaw_rate_rad_s: float | None
    yaw_rate_sigma_rad_s: float | None = None


def _rotation_z(angle: float) -> np.ndarray:
    """(2, 2) the rotation by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _registration_cost(tree: cKDTree, current_xy_m: np.ndarray, translation_m: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(A,) the robust cost of each yaw in ``angles``: capped squared nearest-neighbour distances summed."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    x, y = current_xy_m[:, 0], current_xy_m[:, 1]
    moved = np.stack([c * x - s * y + translation_m[0], s * x + c * y + translation_m[1]], axis=-1)  # (A, Q, 2)
    distance, _ = tree.query(moved.reshape(-1, 2), distance_upper_bound=_CAP_M)
    return (np.minimum(distance, _CAP_M).reshape(len(angles), -1) ** 2).sum(axis=1)


def _searched_yaw(tree: cKDTree, current_xy_m: np.ndarray, translation_m: np.ndarray) -> float:
    """The yaw of least cost on a coarse grid over +- ``_SEARCH_RAD`` and on one four times finer about its
    best, both on at most ``_COARSE_POINTS`` of the points (the finer one with the translation turned by half
    the coarse best)."""
    few = current_xy_m[:: max(1, -(-len(current_xy_m) // _COARSE_POINTS))]
    best = 0.0
    for angles in (np.arange(-_SEARCH_RAD, _SEARCH_RAD + _COARSE_RAD / 2, _COARSE_RAD), (_COARSE_RAD / 4) * np.arange(-4, 5)):
        angles = best + angles
        best = float(angles[int(np.argmin(_registration_cost(tree, few, _rotation_z(best / 2) @ translation_m, angles)))])
    return best


def _closest_point_yaw(tree: cKDTree, current_xy_m: np.ndarray, translation_m: np.ndarray, start_rad: float):
    """Iterated closest points from ``start_rad``: pair each current point (turned by the yaw, moved by the
    translation turned by half of it: the path's chord) with the nearest previous one within ``_CAP_M``, take
    the yaw that lays the pairs onto each other (closed form for a rotation alone), repeat. Returns the yaw (rad),
    the pairs' distances (M,) and the moved current points (M, 2) at it; None with fewer than three pairs."""
    yaw, previous_xy = start_rad, tree.data
    for _ in range(_ICP_ITERATIONS):
        chord = _rotation_z(yaw / 2) @ translation_m
        moved = current_xy_m @ _rotation_z(yaw).T + chord
        distance, index = tree.query(moved, distance_upper_bound=_CAP_M)
        paired = np.isfinite(distance)
        if paired.sum() < 3:
            return None
        p, q = current_xy_m[paired], previous_xy[index[paired]] - chord
        new = float(np.arctan2(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]), np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])))
        done = abs(new - yaw) < _ICP_DONE_RAD
        yaw = new
        if done:
            break
    chord = _rotation_z(yaw / 2) @ translation_m
    moved = current_xy_m @ _rotation_z(yaw).T + chord
    distance, _ = tree.query(moved, distance_upper_bound=_CAP_M)
    paired = np.isfinite(distance)
    return yaw, distance[paired], moved[paired] - chord


def yaw_between(previous_xy_m: np.ndarray, current_xy_m: np.ndarray, translation_m: np.ndarray, tree: cKDTree | None = None,
                predicted_rad: float | None = None) -> tuple[float, float] | None:
    """The rotation (rad, about z) of the current scan's frame in the previous one's and its 1-sigma (rad): static
    points (P, 2) and (Q, 2) on the ground plane of each scan, ``translation_m`` (2,) the current radar's position
    in the previous radar's frame had it driven straight (the mean velocity times the scan period; a turn by
    the yaw moves it along the chord, turned by half the yaw); ``tree`` the previous points' cKDTree when the
    caller has it.

    From ``predicted_rad`` (the yaw the scan pair before predicts), else from a grid search
    (:func:`_searched_yaw`), iterated closest points (:func:`_closest_point_yaw`); one that started from the
    prediction and ends more than ``_PREDICTION_TRUST_RAD`` from it starts again from the search. The sigma is
    the least-squares one (the pairs' scatter per coordinate over the sum of their squared lever arms,
    Gauss-Newton) times ``_SIGMA_SCALE``; inf with fewer than three pairs. None with fewer than ``_MIN_POINTS``
    points in either."""
    if len(previous_xy_m) < _MIN_POINTS or len(current_xy_m) < _MIN_POINTS:
        return None
    tree = tree if tree is not None else cKDTree(previous_xy_m)
    found = None
    if predicted_rad is not None:
        found = _closest_point_yaw(tree, current_xy_m, translation_m, predicted_rad)
        if found is not None and abs(found[0] - predicted_rad) > _PREDICTION_TRUST_RAD:
            found = None
    if found is None:
        start = _searched_yaw(tree, current_xy_m, translation_m)
        found = _closest_point_yaw(tree, current_xy_m, translation_m, start)
        if found is None:
            return start, np.inf
    yaw, distance, lever_xy = found
    lever = np.linalg.norm(lever_xy, axis=1)
    if len(distance) < 3 or not lever.any():
        return yaw, np.inf
    scatter = float(np.sum(distance**2)) / max(2 * len(distance) - 1, 1)  # per coordinate, m^2
    return yaw, _SIGMA_SCALE * float(np.sqrt(scatter / np.sum(lever**2)))


#: the yaw rate dead reckoning follows is a random walk: it changes by this per square root of a second, rad/s;
#: it starts at zero within _RATE_START_SIGMA (a car drives straight more often than not)
_RATE_WALK = np.radians(5.0)
_RATE_START_SIGMA = np.radians(3.0)


class DeadReckoning:
    """The radar's pose on the ground plane (yaw and position, in the first scan's radar frame), advanced scan by
    scan from the velocities and yaw rates (midpoint rule; a missing velocity holds the last). The yaw rate used
    is filtered (a scalar Kalman filter, random walk ``_RATE_WALK``): each measured rate weighs by its sigma, so a
    scan pair that registered poorly (few static points, a sigma of several deg/s) moves it little, and without
    measurements it holds. Drift grows with time: for associating frames seconds apart, not for a map."""

    def __init__(self):
        self.yaw_rad, self.position_m = 0.0, np.zeros(2)
        self._velocity_last = np.zeros(2)
        self._rate, self._rate_variance = 0.0, _RATE_START_SIGMA**2

    def _filtered_rate(self, dt_s: float, current: ScanMotion) -> float:
        self._rate_variance += _RATE_WALK**2 * dt_s
        sigma = current.yaw_rate_sigma_rad_s
        if current.yaw_rate_rad_s is not None and sigma is not None and np.isfinite(sigma) and sigma > 0:
            gain = self._rate_variance / (self._rate_variance + sigma**2)
            self._rate += gain * (current.yaw_rate_rad_s - self._rate)
            self._rate_variance *= 1.0 - gain
        return self._rate

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) radar -> world."""
        pose = np.eye(4)
        pose[:2, :2] = _rotation_z(self.yaw_rad)
        pose[:2, 3] = self.position_m
        return pose

    def advance(self, dt_s: float, previous: ScanMotion, current: ScanMotion) -> np.ndarray:
        """The pose after one scan period ``dt_s`` from the scan ``previous`` to ``current``."""
        before = previous.velocity.velocity_radar_mps[:2] if previous.velocity is not None else self._velocity_last
        now = current.velocity.velocity_radar_mps[:2] if current.velocity is not None else before
        turn = self._filtered_rate(dt_s, current) * dt_s
        # the two velocities in the world: the previous at the previous yaw, the current one turned on by the step
        self.position_m = self.position_m + (_rotation_z(self.yaw_rad) @ before + _rotation_z(self.yaw_rad + turn) @ now) / 2 * dt_s
        self.yaw_rad += turn
        self._velocity_last = now
        return self.pose


#: a scan whose index in the drive is a multiple of this is registered without the yaw the pair before predicts
#: (from the search): the results of a drive cut into runs that start at such scans equal those of one pass
FULL_SEARCH_EVERY = 25


class EgoMotion:
    """The ego's motion scan by scan (a stream): :meth:`step` takes the next scan and returns its
    :class:`ScanMotion` and the radar's dead-reckoned pose in the world (the first scan's radar frame).
    ``register`` False: the velocities alone (the poses come from elsewhere, e.g. odometry). ``first_index``: the
    first scan's index in the drive (a run of a drive cut into runs; :data:`FULL_SEARCH_EVERY`)."""

    def __init__(self, rng: np.random.Generator | None = None, register: bool = True, first_index: int = 0):
        self.rng, self.register = rng, register
        self._previous = None  # (stamp_ns, static xy (P, 2) or None, its ScanMotion, their cKDTree or None)
        self._reckoning = DeadReckoning()
        self._index = first_index

    def step(self, stamp_ns: int, xyz_radar_m: np.ndarray, radial_mps: np.ndarray) -> tuple[ScanMotion, np.ndarray]:
        xyz = np.asarray(xyz_radar_m, dtype=float)
        velocity = estimate_ego_velocity(xyz, radial_mps, self.rng, sampling="fast")
        yaw_rate = yaw_sigma = static_xy = None
        if velocity is not None:
            near = velocity.static & (np.linalg.norm(xyz[:, :2], axis=1) < _MAX_RANGE_M)
            static_xy = xyz[near, :2]
        previous = self._previous
        dt_s = (stamp_ns - previous[0]) / 1e9 if previous is not None else 0.0
        index, self._index = self._index, self._index + 1
        if self.register and previous is not None and static_xy is not None and previous[1] is not None and dt_s > 0:
            # the mean of the two velocities, in the previous frame (the current one turned by about half the yaw)
            translation = (previous[2].velocity.velocity_radar_mps[:2] + velocity.velocity_radar_mps[:2]) / 2 * dt_s
            rate_before = previous[2].yaw_rate_rad_s
            predicted = None if rate_before is None or index % FULL_SEARCH_EVERY == 0 else rate_before * dt_s
            found = yaw_between(previous[1], static_xy, translation, previous[3], predicted)
            if found is not None and np.isfinite(found[1]):  # fewer than three static points matched: no yaw rate
                yaw_rate, yaw_sigma = found[0] / dt_s, found[1] / dt_s
        motion = ScanMotion(velocity, yaw_rate, yaw_sigma)
        pose = self._reckoning.advance(dt_s, previous[2], motion) if previous is not None else self._reckoning.pose
        tree = cKDTree(static_xy) if static_xy is not None and len(static_xy) >= _MIN_POINTS else None
        self._previous = (stamp_ns, static_xy, motion, tree)
        return motion, pose


def scan_motions(scans, rng: np.random.Generator | None = None) -> list[ScanMotion]:
    """Per scan of ``scans`` ([(stamp_ns, points (N, 3) m radar frame, raw radial velocity (N,) m/s)], in time
    order): its velocity from Doppler and its yaw rate from registration on the scan before it."""
    estimator = EgoMotion(rng)
    return [estimator.step(stamp_ns, xyz, radial)[0] for stamp_ns, xyz, radial in scans]


def integrate_poses(stamps_ns: list[int], motions: list[ScanMotion]) -> np.ndarray:
    """(K, 4, 4) each scan's radar pose in the world (:class:`DeadReckoning` over ``motions``, one per stamp)."""
    reckoning = DeadReckoning()
    poses = [reckoning.pose]
    for k in range(1, len(stamps_ns)):
        poses.append(reckoning.advance((stamps_ns[k] - stamps_ns[k - 1]) / 1e9, motions[k - 1], motions[k]))
    return np.array(poses)
