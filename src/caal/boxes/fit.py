"""A 3D box per labeled instance, in the radar frame (x forward, y left, z up).

Radar alone gives too few points for a box, and a camera alone no depth; together they do. A box's seven
parameters (centre x y z, yaw about z, length, width, height) are the least-squares fit (soft-L1 on the
measurements, squares on the priors; Levenberg-Marquardt with reweighting, all instances of a frame at once:
:func:`fit_boxes`) of:

- **the radar points**: a radar sees a car's near faces, so each point's range is where its ray enters the box
  (``_ENTRY_SIGMA_M``) — for a pedestrian or a cyclist, whose returns come from the whole body, that far into the
  box along the ray (:attr:`caal.boxes.priors.SizePrior.depth`: half of it) — and a point the box misses lies
  outside it by at most noise (``_OUTSIDE_SIGMA_M``);
- **the mask's frustum**: the box's projection spans the mask's columns and rows (its bounding box, in
  undistorted normalised image coordinates; ``_EDGE_SIGMA_PX`` plus what the calibration's covariance moves a
  pixel by); an edge where the mask touches the image border is left out (the object is cut there);
- **the class's size prior** (:mod:`caal.boxes.priors`), as a measurement with the class's sigma;
- **the heading**: a track's direction of motion when one is given (``heading_rad``); otherwise a weak pull
  towards lying along or across the radar's x axis (most objects on a road do), which the frustum and the
  points overrule where they see otherwise.

The fit starts from the points' median pushed back along the ray by the rest of the prior's depth, at yaws along and
across the x axis and along the ray, once for each size the class comes in (a car class's vans:
:meth:`caal.boxes.priors.SizePrior.modes`), and keeps the start whose cost plus ``-2 ln(weight)`` of its size is
lowest. The score is the mask's score times how much the
instance has to fit on (``1 - exp(-points / 2)``); the sigmas are the fit's (Gauss-Newton, residuals scaled to
unit variance), inflated by the residuals' spread when it exceeds one.

The baseline (:func:`baseline_box`) is what a tool without the fit gives: the class's prior box at the points'
centroid, its length along the camera ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from caal.boxes.priors import SizePrior
from caal.geometry import undistort_pixels, wrap_angle

#: 1-sigma of a point's range about where its ray enters the box, m (the radar's range noise, the object's
#: surface not being its box, returns from its inside and far side)
_ENTRY_SIGMA_M = 0.35
#: 1-sigma of how far outside the box a point may lie, m (angle noise at range)
_OUTSIDE_SIGMA_M = 0.25
#: 1-sigma of a projected box edge about the mask's edge, px (mask boundary error, boxes are not silhouettes)
_EDGE_SIGMA_PX = 6.0
#: the pull of the heading towards the radar's x axis or across it without a track: sigma of sin(2 yaw) / 2
_ROAD_SIGMA = 0.35
#: 1-sigma of a track's heading, rad
_TRACK_HEADING_SIGMA_RAD = np.radians(8.0)
#: the smallest box side the fit may reach, m
_MIN_SIDE_M = 0.2
#: points nearer the radar than this are left out of a fit (no ray to enter a box along), m
_MIN_RANGE_M = 0.1


@dataclass
class FittedBox:
    """One box, radar frame.

    Attributes
    ----------
    centre_m : (3,) the box's centre
    size_m : (3,) length (along the heading), width, height
    yaw_rad : the heading about the radar's z axis, from its x axis (counter-clockwise)
    class_name : the instance's class
    instance_id : the label's instance id
    score : in [0, 1], for ranking (average precision)
    sigma : 1-sigma of ``centre_m`` (3,), ``size_m`` (3,) and ``yaw_rad``
    points : radar points the instance has
    heading_from : "track", or "fit" (frustum, points and the road prior)
    truncated : the mask touches the image border
    track_id : the instance's track (0: none)
    """

    centre_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    class_name: str
    instance_id: int
    score: float
    sigma: dict = field(default_factory=dict)
    points: int = 0
    heading_from: str = "fit"
    truncated: bool = False
    track_id: int = 0

    def corners_m(self) -> np.ndarray:
        """(8, 3) the corners: x, y, z signs of (length, width, height) / 2 in the order of ``_SIGNS``."""
        return box_corners(self.centre_m, self.size_m, self.yaw_rad)


#: corner signs along (length, width, height)
_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def box_corners(centre_m: np.ndarray, size_m: np.ndarray, yaw_rad: float) -> np.ndarray:
    """(8, 3) corners of a box (centre (3,), size l w h (3,), yaw about z)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    local = _SIGNS * (np.asarray(size_m, dtype=float) / 2)
    return np.column_stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]]) + centre_m


@dataclass
class _Frustum:
    """The mask's bounding box in undistorted normalised camera coordinates and which edges count."""

    bounds: np.ndarray  # (4,) x_left, y_top, x_right, y_bottom
    used: np.ndarray  # (4,) bool
    sigma: np.ndarray  # (4,) normalised units


def mask_frustum(bbox_px: np.ndarray, image_size: tuple[int, int], camera_matrix: np.ndarray, dist_coeffs: np.ndarray,
                 pixel_sigma_px: float = 0.0) -> _Frustum:
    """The frustum of a mask's bounding box ``[u0, v0, u1, v1]`` (px, inclusive) in an image (width, height):
    its edges undistorted (the box's corners and edge midpoints, outermost kept), those at the border unused."""
    u0, v0, u1, v1 = (float(v) for v in bbox_px)
    u0, u1, v0, v1 = u0 - 0.5, u1 + 0.5, v0 - 0.5, v1 + 0.5  # pixel edges, not centres
    um, vm = (u0 + u1) / 2, (v0 + v1) / 2
    samples = np.array([[u0, v0], [um, v0], [u1, v0], [u1, vm], [u1, v1], [um, v1], [u0, v1], [u0, vm]])
    normalised = undistort_pixels(samples, camera_matrix, dist_coeffs)
    bounds = np.array([normalised[[0, 6, 7], 0].min(), normalised[[0, 1, 2], 1].min(), normalised[[2, 3, 4], 0].max(), normalised[[4, 5, 6], 1].max()])
    width, height = image_size
    used = np.array([bbox_px[0] > 1, bbox_px[1] > 1, bbox_px[2] < width - 2, bbox_px[3] < height - 2])
    focal = float(np.mean(np.diag(camera_matrix)[:2]))
    sigma = np.full(4, np.hypot(_EDGE_SIGMA_PX, pixel_sigma_px) / focal)
    return _Frustum(bounds, used, sigma)


@dataclass
class _Batch:
    """Instances fitted together: their points flattened (owner: the instance of each) and per-instance terms."""

    points: np.ndarray  # (P, 3)
    owner: np.ndarray  # (P,)
    ranges: np.ndarray  # (P,)
    directions: np.ndarray  # (P, 3)
    bounds: np.ndarray  # (M, 4) the frustums' edges
    used: np.ndarray  # (M, 4)
    edge_sigma: np.ndarray  # (M, 4)
    size: np.ndarray  # (M, 3) the priors
    size_sigma: np.ndarray  # (M, 3)
    heading: np.ndarray  # (M,) NaN: none
    T_cam_radar: np.ndarray
    depth: np.ndarray | None = None  # (M,) where along the box's depth the returns lie (SizePrior.depth); None: 0

    @property
    def count(self) -> int:
        return len(self.bounds)

    def tiled(self, copies: int) -> "_Batch":
        """The batch ``copies`` times over (instance m of copy c is instance c M + m): one evaluation for a
        finite-difference Jacobian's columns."""
        M = self.count
        return _Batch(np.tile(self.points, (copies, 1)), (self.owner[None] + M * np.arange(copies)[:, None]).ravel(), np.tile(self.ranges, copies),
                      np.tile(self.directions, (copies, 1)), np.tile(self.bounds, (copies, 1)), np.tile(self.used, (copies, 1)),
                      np.tile(self.edge_sigma, (copies, 1)), np.tile(self.size, (copies, 1)), np.tile(self.size_sigma, (copies, 1)),
                      np.tile(self.heading, copies), self.T_cam_radar, None if self.depth is None else np.tile(self.depth, copies))

    def row_owner(self) -> np.ndarray:
        """(R,) the instance each residual belongs to (the layout of :meth:`residuals`)."""
        m = np.arange(self.count)
        return np.concatenate([self.owner, np.repeat(m, 4), np.repeat(m, 3), m, m])

    def measured_rows(self) -> np.ndarray:
        """(R,) bool: the residuals of measurements (points, frustum edges), robust to outliers; the priors' are not
        (a prior is not an outlier: the soft-L1 loss would let a wide mask overrule a held size)."""
        return np.concatenate([np.ones(len(self.owner) + 4 * self.count, dtype=bool), np.zeros(5 * self.count, dtype=bool)])

    def residuals(self, X: np.ndarray) -> np.ndarray:
        """(R,) every instance's residuals (module docstring) at parameters ``X`` (M, 7): points, frustum
        edges, size, heading, in front of the camera."""
        centre, yaw, size = X[:, :3], X[:, 3], X[:, 4:7]
        c, s = np.cos(yaw), np.sin(yaw)
        # the points in their boxes' frames, and their rays from the radar (slab method)
        cp, sp, half = c[self.owner], s[self.owner], size[self.owner] / 2
        relative = self.points - centre[self.owner]
        local = np.column_stack([cp * relative[:, 0] + sp * relative[:, 1], -sp * relative[:, 0] + cp * relative[:, 1], relative[:, 2]])
        origin = local - self.ranges[:, None] * np.column_stack([cp * self.directions[:, 0] + sp * self.directions[:, 1],
                                                                   -sp * self.directions[:, 0] + cp * self.directions[:, 1], self.directions[:, 2]])
        d = (local - origin) / self.ranges[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - origin) / d, (half - origin) / d
            near = np.nanmax(np.minimum(t1, t2), axis=1)
            far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (far > 0)
        outside = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1)
        entry = np.maximum(near, 0.0)
        if self.depth is not None:  # returns from within the object: that far into the box along the ray
            entry = entry + self.depth[self.owner] * np.maximum(far - entry, 0.0)
        point_terms = np.where(hit, (self.ranges - np.where(hit, entry, 0.0)) / _ENTRY_SIGMA_M, outside / _OUTSIDE_SIGMA_M)
        point_terms = np.where(np.isfinite(point_terms), point_terms, 0.0)  # a degenerate ray (on the box's surface plane) tells nothing
        # the boxes' corners in the camera, projected (normalised coordinates)
        local_corners = _SIGNS[None] * (size[:, None, :] / 2)  # (M, 8, 3)
        corners = np.stack([c[:, None] * local_corners[..., 0] - s[:, None] * local_corners[..., 1],
                            s[:, None] * local_corners[..., 0] + c[:, None] * local_corners[..., 1], local_corners[..., 2]], axis=-1) + centre[:, None, :]
        camera = corners @ self.T_cam_radar[:3, :3].T + self.T_cam_radar[:3, 3]
        depth = np.maximum(camera[..., 2], 0.05)
        u, v = camera[..., 0] / depth, camera[..., 1] / depth
        spans = np.column_stack([u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1)])
        frustum_terms = np.where(self.used, (spans - self.bounds) / self.edge_sigma, 0.0).ravel()
        size_terms = ((size - self.size) / self.size_sigma).ravel()
        tracked = np.isfinite(self.heading)
        heading_terms = np.where(tracked, wrap_angle(yaw - np.where(tracked, self.heading, 0.0)) / _TRACK_HEADING_SIGMA_RAD, 0.5 * np.sin(2 * yaw) / _ROAD_SIGMA)
        behind = 100.0 * np.maximum(0.05 - camera[..., 2], 0.0).sum(axis=1)
        return np.concatenate([point_terms, frustum_terms, size_terms, heading_terms, behind])


#: finite-difference steps of the parameters (x, y, z m, yaw rad, l, w, h m)
_FD_STEP = np.array([1e-3, 1e-3, 1e-3, 2e-4, 1e-3, 1e-3, 1e-3])
_ITERATIONS = 12
#: an instance is done when no parameter moves by more than this (m, rad) in a step
_DONE_STEP = 1e-3


def _robust(r: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each residual's cost and its IRLS weight: soft-L1 (2 (sqrt(1 + r^2) - 1), 1 / sqrt(1 + r^2)) where
    ``measured``, squares (r^2, 1) elsewhere."""
    root = np.sqrt(1.0 + r * r)
    return np.where(measured, 2.0 * (root - 1.0), r * r), np.where(measured, 1.0 / root, 1.0)


def _solve(batch: _Batch, X0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on all instances at once (each its own damping; the Jacobian by finite differences,
    seven evaluations for the whole batch: a residual depends on its own instance only). Returns the
    parameters (M, 7), the robust costs (M,) and the parameters' covariance (M, 7, 7)."""
    owner = batch.row_owner()
    M = batch.count
    X, damping = X0.copy(), np.full(M, 1e-3)
    r = batch.residuals(X)
    measured = batch.measured_rows()
    rho, weight = _robust(r, measured)
    cost = np.bincount(owner, rho, minlength=M)
    lower = np.full(7, -np.inf)
    lower[4:] = _MIN_SIDE_M
    eye = np.eye(7)
    shifted_batch = batch.tiled(7)
    # the tiled residuals reordered copy by copy: column k of the Jacobian is copy k's rows, in the layout of ``r``
    columns = np.argsort(shifted_batch.row_owner() // M, kind="stable")
    for _ in range(_ITERATIONS):
        shifted = np.tile(X, (7, 1))
        shifted[np.arange(7 * M), np.repeat(np.arange(7), M)] += np.repeat(_FD_STEP, M)
        J = ((shifted_batch.residuals(shifted)[columns].reshape(7, -1) - r[None]) / _FD_STEP[:, None]).T
        root_w = np.sqrt(weight)
        Jw, rw = J * root_w[:, None], r * root_w
        A = np.zeros((M, 7, 7))
        np.add.at(A, owner, Jw[:, :, None] * Jw[:, None, :])
        g = np.zeros((M, 7))
        np.add.at(g, owner, Jw * rw[:, None])
        diagonal = np.einsum("mkk->mk", A)
        step = -np.linalg.solve(A + (damping[:, None] * (diagonal + 1e-9))[:, :, None] * eye, g[:, :, None])[..., 0]
        candidate = np.maximum(X + step, lower)
        r_new = batch.residuals(candidate)
        rho_new, weight_new = _robust(r_new, measured)
        cost_new = np.bincount(owner, rho_new, minlength=M)
        better = cost_new < cost
        X[better] = candidate[better]
        rows = better[owner]
        r, weight = np.where(rows, r_new, r), np.where(rows, weight_new, weight)
        cost = np.where(better, cost_new, cost)
        damping = np.clip(np.where(better, damping * 0.3, damping * 10.0), 1e-7, 1e7)
        if np.all((np.abs(step).max(axis=1) < _DONE_STEP) | (damping >= 1e7)):
            break
    rows_per = np.bincount(owner, minlength=M)
    spread = np.maximum(1.0, cost / np.maximum(rows_per - 7, 1))  # the cost is a sum of squares (about) already
    try:
        covariance = np.linalg.pinv(A) * spread[:, None, None]
    except np.linalg.LinAlgError:
        covariance = np.full((M, 7, 7), np.inf)
    return X, cost, covariance


def usable_points(xyz_radar_m: np.ndarray) -> np.ndarray:
    """(N,) bool: the points (N, 3) a fit can use (finite, at least ``_MIN_RANGE_M`` from the radar)."""
    points = np.asarray(xyz_radar_m, dtype=float).reshape(-1, 3)
    return np.all(np.isfinite(points), axis=1) & (np.linalg.norm(np.nan_to_num(points), axis=1) >= _MIN_RANGE_M)


def fit_boxes(instances: list[dict], image_size: tuple[int, int], camera_matrix: np.ndarray, dist_coeffs: np.ndarray,
              T_cam_radar: np.ndarray, pixel_sigma_px: float = 0.0) -> list[FittedBox]:
    """The boxes of several instances of one frame, fitted together (module docstring). Each instance is a dict:
    ``points`` (N, 3) radar frame (N >= 1), ``bbox_px`` its mask's ``[u0, v0, u1, v1]``, ``prior``
    (:class:`~caal.boxes.priors.SizePrior`), and optionally ``heading_rad`` (a track's), ``class_name``,
    ``instance_id``, ``score`` (the mask's), ``pixel_sigma_px`` (what the calibration's uncertainty moves the
    instance's pixels by; default ``pixel_sigma_px``); the image is ``image_size`` (width, height) through the
    camera (K (3, 3), distortion) at ``T_cam_radar`` (4, 4)."""
    if not instances:
        return []
    # points at the radar itself (a driver's padding) have no ray to enter a box along: left out of the fit; an
    # instance with no other point gets the baseline's box at the origin, score 0 (frame_boxes skips such instances)
    cleaned, usable = [], []
    for item in instances:
        points = np.asarray(item["points"], dtype=float).reshape(-1, 3)
        keep = usable_points(points)
        usable.append(bool(keep.any()))
        cleaned.append(item | {"points": points[keep]} if keep.any() and not keep.all() else item)
    if not all(usable):
        fitted = iter(fit_boxes([i for i, u in zip(cleaned, usable) if u], image_size, camera_matrix, dist_coeffs, T_cam_radar, pixel_sigma_px))
        return [next(fitted) if u else baseline_box(np.zeros((1, 3)), i["prior"], i.get("class_name", ""), int(i.get("instance_id", 0)), 0.0)
                for i, u in zip(cleaned, usable)]
    instances = cleaned
    frustums = [mask_frustum(i["bbox_px"], image_size, camera_matrix, dist_coeffs, i.get("pixel_sigma_px", pixel_sigma_px)) for i in instances]
    headings = [i.get("heading_rad") for i in instances]
    starts = [[h] if h is not None else [0.0, np.pi / 2, None] for h in headings]  # None: along the ray
    # every instance once per start yaw and size mode; the best of its starts is kept
    order = [(m, yaw, mode) for m, yaws in enumerate(starts) for mode in instances[m]["prior"].modes() for yaw in yaws]
    pts = [np.asarray(instances[m]["points"], dtype=float).reshape(-1, 3) for m, _, _ in order]
    points = np.concatenate(pts)
    ranges = np.maximum(np.linalg.norm(points, axis=1), 1e-6)
    priors = [mode for _, _, mode in order]
    batch = _Batch(points, np.repeat(np.arange(len(order)), [len(p) for p in pts]), ranges, points / ranges[:, None],
                   np.array([frustums[m].bounds for m, _, _ in order]), np.array([frustums[m].used for m, _, _ in order]),
                   np.array([frustums[m].sigma for m, _, _ in order]), np.array([p.size_m for p in priors], dtype=float),
                   np.array([p.sigma_m for p in priors], dtype=float), np.array([np.nan if headings[m] is None else headings[m] for m, _, _ in order]),
                   np.asarray(T_cam_radar, dtype=float), np.array([p.depth for p in priors], dtype=float))
    X0 = np.zeros((len(order), 7))
    for k, ((m, yaw, _), p) in enumerate(zip(order, pts)):
        median = np.median(p, axis=0)
        ray_yaw = float(np.arctan2(median[1], median[0]))
        yaw = ray_yaw if yaw is None else yaw
        size = np.asarray(priors[k].size_m, dtype=float)
        # the points lie on the near faces (or, SizePrior.depth, that far into the object): the centre lies the
        # rest of half the box's depth along the ray behind them
        depth = abs(np.cos(yaw - ray_yaw)) * size[0] + abs(np.sin(yaw - ray_yaw)) * size[1]
        direction = median / max(np.linalg.norm(median), 1e-6)
        X0[k] = [*(median + direction * depth * (0.5 - priors[k].depth)), yaw, *size]
    X, cost, covariance = _solve(batch, X0)
    chosen = cost - 2.0 * np.log([p.weight for p in priors])  # a rarer size needs a better fit to be chosen
    boxes = []
    for m, instance in enumerate(instances):
        candidates = [k for k, (owner, _, _) in enumerate(order) if owner == m]
        k = min(candidates, key=lambda c: chosen[c])
        sigma = np.sqrt(np.clip(np.diag(covariance[k]), 0.0, None))
        count = len(pts[k])
        boxes.append(FittedBox(X[k, :3].copy(), X[k, 4:7].copy(), float(wrap_angle(X[k, 3])), instance.get("class_name", ""),
                               int(instance.get("instance_id", 0)), float(instance.get("score", 1.0)) * (1.0 - np.exp(-count / 2.0)),
                               {"centre_m": sigma[:3], "size_m": sigma[4:7], "yaw_rad": float(sigma[3])}, count,
                               "track" if headings[m] is not None else "fit", bool(not frustums[m].used.all())))
    return boxes


def fit_box(xyz_radar_m: np.ndarray, bbox_px: np.ndarray, image_size: tuple[int, int], camera_matrix: np.ndarray, dist_coeffs: np.ndarray,
            T_cam_radar: np.ndarray, prior: SizePrior, class_name: str = "", instance_id: int = 0, mask_score: float = 1.0,
            heading_rad: float | None = None, pixel_sigma_px: float = 0.0) -> FittedBox:
    """The box of one instance (:func:`fit_boxes`)."""
    return fit_boxes([{"points": xyz_radar_m, "bbox_px": bbox_px, "prior": prior, "heading_rad": heading_rad, "class_name": class_name,
                       "instance_id": instance_id, "score": mask_score}], image_size, camera_matrix, dist_coeffs, T_cam_radar, pixel_sigma_px)[0]


def baseline_box(xyz_radar_m: np.ndarray, prior: SizePrior, class_name: str = "", instance_id: int = 0, mask_score: float = 1.0) -> FittedBox:
    """The plain baseline: the class's prior box at the points' centroid (N, 3), its length along the ray."""
    points = np.asarray(xyz_radar_m, dtype=float).reshape(-1, 3)
    centre = points.mean(axis=0)
    score = float(mask_score) * (1.0 - np.exp(-len(points) / 2.0))
    return FittedBox(centre, np.asarray(prior.size_m, dtype=float), float(np.arctan2(centre[1], centre[0])), class_name, int(instance_id), score,
                     {}, len(points), "ray")


def frame_boxes(xyz_radar_m: np.ndarray, instance_id: np.ndarray, class_names: dict[int, str], masks, image_size: tuple[int, int],
                camera_matrix: np.ndarray, dist_coeffs: np.ndarray, T_cam_radar: np.ndarray, priors: dict[str, SizePrior] | None = None,
                baseline: bool = False, headings: dict[int, float] | None = None, covariance: np.ndarray | None = None) -> list[FittedBox]:
    """The boxes of one frame's labeled instances: points (N, 3), their instance ids (N,) (0: none), each
    instance's class name (``class_names``: instance id -> name), the frame's masks
    (:class:`caal.io.masks.InstanceMasks`; an instance's mask is the one with its id), the camera and
    ``T_cam_radar`` with its ``covariance`` (6, 6) (rotation rad, translation m; None: exact);
    ``baseline``: :func:`baseline_box` instead of :func:`fit_box`; ``headings``: instance id -> its track's
    heading (rad)."""
    from caal.boxes.priors import size_prior

    focal = float(np.mean(np.diag(camera_matrix)[:2]))
    if covariance is not None and np.all(np.isfinite(covariance)):
        rotation_var = float(np.linalg.eigvalsh(covariance[:3, :3]).max())
        translation_var = float(np.linalg.eigvalsh(covariance[3:, 3:]).max())
    else:
        rotation_var = translation_var = 0.0

    ids = np.asarray(masks.ids)
    bounding = masks.bounding_boxes()
    instances = []
    for key in np.unique(instance_id[instance_id > 0]):
        key = int(key)
        found = np.flatnonzero(ids == key)
        if not len(found) or bounding[found[0], 0] < 0:
            continue  # an instance without its mask (refinement's fills): no frustum to fit
        j = int(found[0])
        name = class_names.get(key, "other")
        points = xyz_radar_m[instance_id == key]
        if not usable_points(points).any():
            continue  # only points at the radar itself: nothing to fit
        # the calibration moves a pixel by its rotation's sigma, and by its translation's over the range
        range_m = max(float(np.median(np.linalg.norm(points, axis=1))), 1.0)
        pixel_sigma = focal * np.sqrt(rotation_var + translation_var / range_m**2)
        instances.append({"points": points, "bbox_px": bounding[j], "prior": size_prior(name, priors), "class_name": name, "instance_id": key,
                          "score": float(masks.scores[j]), "heading_rad": None if headings is None else headings.get(key), "pixel_sigma_px": pixel_sigma})
    if baseline:
        return [baseline_box(i["points"], i["prior"], i["class_name"], i["instance_id"], i["score"]) for i in instances]
    return fit_boxes(instances, image_size, camera_matrix, dist_coeffs, T_cam_radar)
