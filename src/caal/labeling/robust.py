"""The ``robust`` labeling method: soft projection, per-instance 3D clusters, occlusion, per-point confidence.

The paper's method gives a point the instance whose mask holds its projected pixel and then keeps the points
near the cluster's median depth. On real clutter both steps fail: an object's returns scatter around its
mask (angular noise, calibration error, wheels and far sides), and the background seen through or past the
object inside a mask often outnumbers the object, so the median is the background's. This method instead

1. **soft membership**: each point's pixel is uncertain by ``f * robust.azimuth_sigma_deg`` along the columns
   and ``f * robust.elevation_sigma_deg`` along the rows (:func:`pixel_sigma`); the probability that it falls
   in a mask is read from the mask at the pixel and on the 1- and 2-sigma ellipses around it
   (:func:`soft_membership`), so points just outside an edge are candidates;
   candidates projecting more than ``robust.below_mask_sigmas`` sigma below the mask's bottom row are
   dropped (ground clutter, mirror images);
2. **the object is the nearest substantial 3D cluster** of an instance's candidates: candidates are linked
   within ``robust.cluster_eps_m``; a cluster qualifies with enough membership and when it is no farther than
   ``robust.max_depth_factor`` times the depth at which the class's typical height fills the mask's rows;
   the nearest cluster holding a fair share of the qualifying weight wins (the mask shows the nearest
   surface, so points well behind it are background: occlusion);
3. **growth**: points within ``robust.grow_radius_m`` of the cluster join it weakly wherever they project
   (a partial mask misses parts of its object); a point claimed by several instances goes to the largest
   membership x score;
4. **confidence** per point (:func:`confidence_of`): the probability that its label is right, a logistic
   model of its membership, the mask's score, its instance's size, its distance to the instance's centre, a
   rival instance's claim and its depth, fitted on development frames that no reported figure uses.

Measured and left off by default (``benchmarks/labeling_robust.py``): keeping only the class's extent about the
cluster (``robust.use_class_extent``) and joining off-mask points only near on-mask ones
(``robust.core_membership``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.config import LabelingConfig
from caal.geometry import transform_points
from caal.io.masks import InstanceMasks
from caal.labeling.association import project_to_image
from caal.labeling.classes import ClassMap, canonical_class
from caal.labeling.groups import group_medians
from caal.labeling.pipeline import STAGE_COARSE, STAGE_COMPLETED, STAGE_NONE, FrameLabels, check_mask_size
from caal.labeling.robust_kernels import candidate_pairs, choose_clusters, final_choice, grown_pairs, linked_components, nearest_distance, soft_membership_kernel
from caal.model import LabelingFrame

#: class -> largest horizontal extent (m) of its returns about the object's centre, and its height (m)
CLASS_EXTENT_M = {
    "car": (2.6, 2.0),
    "truck": (6.0, 4.0),
    "bus": (6.5, 3.8),
    "pedestrian": (0.7, 2.1),
    "cyclist": (1.2, 2.1),
    "motorcycle": (1.3, 1.9),
    "other": (2.6, 2.5),
}
#: class -> typical height (m): with a mask's pixel height it bounds how far the object can be
CLASS_HEIGHT_M = {"car": 1.5, "truck": 3.0, "bus": 3.0, "pedestrian": 1.7, "cyclist": 1.7, "motorcycle": 1.5}
#: ring offsets (unit circle, 8 directions) for the soft membership
_RING = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)


#: sample radii (in sigma) and the Gaussian mass each stands for: the disc r < 0.5, the annuli 0.5-1.5 and
#: 1.5-2.5 (2D normal: 1 - exp(-r^2 / 2)), normalised to the 95.6 % they cover together
_RADII = (0.0, 1.0, 2.0)
_MASS = np.diff(1.0 - np.exp(-np.array([0.0, 0.5, 1.5, 2.5]) ** 2 / 2)) / (1.0 - np.exp(-2.5**2 / 2))
#: the 17 samples (in sigma: the pixel, then the 1- and 2-sigma rings) and the mass each stands for
_SAMPLE_OFFSETS = np.vstack([np.zeros((1, 2)), _RING, 2.0 * _RING])
_SAMPLE_WEIGHTS = np.concatenate([[_MASS[0]], np.full(len(_RING), _MASS[1] / len(_RING)), np.full(len(_RING), _MASS[2] / len(_RING))])


@dataclass
class Membership:
    """A frame's soft memberships that are > 0, in row-major order (points ascending, masks ascending in each).

    Attributes
    ----------
    point, mask : (K,) int64 the pair's point and mask
    prob : (K,) float64 the probability that the point's true pixel lies in the mask (> 0)
    shape : (N, M) points and masks
    """

    point: np.ndarray
    mask: np.ndarray
    prob: np.ndarray
    shape: tuple[int, int]

    def starts(self) -> np.ndarray:
        """(N + 1,) point i's pairs are ``starts[i]:starts[i + 1]``."""
        return np.concatenate([[0], np.cumsum(np.bincount(self.point, minlength=self.shape[0]))])

    def dense(self) -> np.ndarray:
        """(N, M) float: every pair's membership, 0 where none."""
        prob = np.zeros(self.shape)
        prob[self.point, self.mask] = self.prob
        return prob

    def at(self, point: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(Q,) the membership of the pairs (``point``, ``mask``), 0 where there is none."""
        wanted = np.asarray(point, dtype=np.int64) * self.shape[1] + np.asarray(mask, dtype=np.int64)
        if len(self.prob) == 0:
            return np.zeros(len(wanted))
        keys = self.point * self.shape[1] + self.mask  # sorted: row-major
        at = np.minimum(np.searchsorted(keys, wanted), len(keys) - 1)
        return np.where(keys[at] == wanted, self.prob[at], 0.0)


def soft_membership(masks: InstanceMasks, pixels: np.ndarray, valid: np.ndarray, sigma_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, M) float: probability that point i's true pixel lies in mask j (:func:`membership_pairs`, dense)."""
    return membership_pairs(masks, pixels, valid, sigma_px, size).dense()


def membership_pairs(masks: InstanceMasks, pixels: np.ndarray, valid: np.ndarray, sigma_px: np.ndarray, size: tuple[int, int]) -> Membership:
    """The probability that point i's true pixel lies in mask j, for the pairs where it is > 0.

    The pixel's uncertainty is a Gaussian of ``sigma_px`` (N,) px, or (N, 2) px along the image's columns and
    rows. Its mass inside a mask is read from the mask at the pixel and at 8 points on each of the ellipses of
    1 and 2 sigma, each sample standing for its share of the Gaussian (:data:`_MASS`: 0.12, 0.58, 0.29).
    Samples that fall outside the image are left out and the rest renormalised: the camera cannot tell
    what lies beyond its border, so a point inside a mask that runs off the image is not penalised.
    Only the valid points are looked at; no (N, M) table is made (10^5 points and 80 masks would be 64 MB).
    """
    width, height = size
    count = len(pixels)
    shape = (count, len(masks))
    if len(masks) == 0 or not valid.any():
        return Membership(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), shape)
    sigma_px = np.ascontiguousarray(np.broadcast_to(np.asarray(sigma_px, dtype=float).reshape(count, -1), (count, 2)))
    if masks.id_map is not None:
        prob = _soft_membership_id_map(masks, pixels, valid, sigma_px, size)
        flat = np.flatnonzero(prob > 0)
        return Membership(flat // len(masks), flat % len(masks), prob.ravel()[flat], shape)
    flat, run_offsets = masks._flat_run_ends()
    table, start = masks._column_table()
    point, mask, prob = soft_membership_kernel(np.ascontiguousarray(pixels, dtype=np.int64), np.flatnonzero(valid), sigma_px, int(width), int(height),
                                               _SAMPLE_OFFSETS, _SAMPLE_WEIGHTS, masks.bounding_boxes(), flat, run_offsets, table, start)
    return Membership(point, mask, prob, shape)


def _soft_membership_id_map(masks: InstanceMasks, pixels: np.ndarray, valid: np.ndarray, sigma_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """:func:`soft_membership` of masks given as an instance-id image (every sample read from it)."""
    width, height = size
    index = np.flatnonzero(valid)
    samples = np.floor(pixels[index][None, :, :] + _SAMPLE_OFFSETS[:, None, :] * sigma_px[index][None, :, :] + 0.5).astype(np.int64)
    samples[0] = pixels[index]
    inside = (samples[..., 0] >= 0) & (samples[..., 0] < width) & (samples[..., 1] >= 0) & (samples[..., 1] < height)
    seen = np.einsum("s,sk->k", _SAMPLE_WEIGHTS, inside.astype(float))  # (V,) > 0: the centre sample of a valid point is inside
    values = masks.id_map[np.where(inside, samples[..., 1], 0), np.where(inside, samples[..., 0], 0)]  # (S, V)
    prob = np.zeros((len(pixels), len(masks)))
    for j, instance_id in enumerate(masks.ids):
        prob[index, j] = np.einsum("s,sk->k", _SAMPLE_WEIGHTS, (inside & (values == instance_id)).astype(float)) / seen
    return prob


def pixel_sigma(rig, settings) -> np.ndarray:
    """(2,) a point's pixel uncertainty (px, 1 sigma) along the image's columns and rows: the focal lengths times
    the radar's azimuth and elevation noise (``azimuth_sigma_deg``, ``elevation_sigma_deg``) and, when the
    calibration states it (``caal calibrate --method ml``), the extrinsic's rotation uncertainty about the
    camera's y and x axes, added in quadrature; clipped to [min, max]_sigma_px.
    (A rotation about the optical axis moves a point in proportion to its distance from the image centre; it is
    left out: the calibration's is typically under 0.1 deg, a pixel or two at the image's edge, small beside the
    angle noise.)"""
    focal = np.diag(rig.camera.camera_matrix)[:2]
    variance = np.radians([settings.azimuth_sigma_deg, settings.elevation_sigma_deg]) ** 2
    if rig.covariance is not None:
        variance = variance + np.array([rig.covariance[1, 1], rig.covariance[0, 0]])  # rad^2: about y moves columns, about x rows
    return np.clip(focal * np.sqrt(variance), settings.min_sigma_px, settings.max_sigma_px)


def _farthest_depths(rows: np.ndarray, classes: list[str], focal_y_px: float, factor: float) -> np.ndarray:
    """(M,) the farthest depth (m) at which each instance's mask (first and last row: ``rows`` (M, 2)) is plausible: ``factor`` times the depth at
    which the class's typical height spans the mask's rows. Occlusion and truncation only shorten a mask (the
    bound grows), so it errs towards allowing; inf for classes of no typical height or when ``factor`` is 0."""
    if factor <= 0:
        return np.full(len(rows), np.inf)
    height = np.array([CLASS_HEIGHT_M.get(name, np.nan) for name in classes], dtype=float).reshape(-1)
    known = np.isfinite(height) & (rows[:, 0] >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(known, factor * focal_y_px * height / (rows[:, 1] - rows[:, 0] + 1), np.inf)


def _attach_to_core(points_cam: np.ndarray, membership: Membership, point: np.ndarray, instance: np.ndarray, settings) -> tuple[np.ndarray, np.ndarray]:
    """``robust.core_membership`` (off by default): an instance's members off its mask (membership below the
    core's) stay only within ``attach_radius_m`` of a member on it (the cluster may have run into clutter)."""
    from scipy.spatial import cKDTree

    keep = np.ones(len(point), dtype=bool)
    for j in np.unique(instance):
        mine = np.flatnonzero(instance == j)
        core = membership.at(point[mine], np.full(len(mine), j)) >= settings.core_membership
        if core.any() and not core.all():
            gap, _ = cKDTree(points_cam[point[mine[core]]]).query(points_cam[point[mine]], distance_upper_bound=settings.attach_radius_m)
            keep[mine] = np.isfinite(gap)
    return point[keep], instance[keep]


@dataclass
class RobustAssignment:
    """What the robust method decided for one frame, before confidence.

    Attributes
    ----------
    instance_index : (N,) index into the frame's masks, -1 = unlabeled
    valid : (N,) bool, projects into the image
    features : (N, len(FEATURES)) the confidence model's inputs (:data:`FEATURES`)
    grown : (N,) bool, labeled by growth (step 3), not from the mask
    """

    instance_index: np.ndarray
    valid: np.ndarray
    features: np.ndarray
    grown: np.ndarray


#: the confidence model's inputs, per point (for a labeled point about its instance; for an unlabeled one
#: about the likeliest mask and the nearest labeled point)
FEATURES = ("membership", "score", "log_instance_points", "distance", "rival", "log_depth")


def assign_robust(frame: LabelingFrame, masks: InstanceMasks, config: LabelingConfig) -> RobustAssignment:
    """The robust method's labels (module docstring) and each point's confidence features."""
    settings = config.robust
    width, height = check_mask_size(frame, masks)
    scan = frame.scan
    count = scan.num_points
    xyz = scan.xyz_radar_m
    pixels, depth, valid = project_to_image(xyz, frame.rig.T_cam_radar, frame.rig.camera, (width, height))
    sigma_px = np.tile(pixel_sigma(frame.rig, settings), (count, 1))  # (N, 2): columns, rows
    boxes = masks.bounding_boxes()
    membership = membership_pairs(masks, pixels, valid, sigma_px, (width, height))
    points_cam = transform_points(frame.rig.T_cam_radar, xyz)
    classes = [canonical_class(label) for label in masks.labels]
    # per instance: which candidates are the object, and how likely each is in it (prob x score; a mask of
    # score 0 still labels, as in the paper's method, but loses every contested point); claims are kept per
    # (point, instance) pair, never as an (N, M) table
    score = np.maximum(masks.scores, 1e-6)
    rows = boxes[:, [1, 3]]  # first and last row of each mask
    farthest = _farthest_depths(rows, classes, float(frame.rig.camera.camera_matrix[1, 1]), settings.max_depth_factor)
    # the candidates: valid points of enough membership (min_membership > 0, a config rule), not clearly below the
    # mask's bottom edge (returns there are ground clutter or mirror images); in row-major order
    below = settings.below_mask_sigmas * sigma_px[:, 1] if settings.below_mask_sigmas > 0 else None
    pick = candidate_pairs(membership.point, membership.mask, membership.prob, pixels[:, 1], rows[:, 1], below, settings.min_membership)
    point, instance, p = membership.point[pick], membership.mask[pick], membership.prob[pick]
    cluster = linked_components(np.ascontiguousarray(points_cam[point]), instance, float(settings.cluster_eps_m))
    claims = [np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0, bool)]  # point, instance, claim, distance, grown
    if len(point):
        # per cluster: a cluster qualifies with enough membership in all (min_support); among those, its weight
        # favours points well inside the mask (membership ** support_power; numpy's power, outside the kernel)
        member = choose_clusters(cluster, instance, point, p, p**settings.support_power, depth[point], farthest,
                                 settings.min_support, settings.support_fraction)
        point, instance, p = point[member], instance[member], p[member]
        if settings.core_membership > 0:
            point, instance = _attach_to_core(points_cam, membership, point, instance, settings)
        # each instance's centre and its members' horizontal distance from it
        centre = group_medians(points_cam[point], instance, len(masks))
        horizontal = np.hypot(points_cam[point, 0] - centre[instance, 0], points_cam[point, 2] - centre[instance, 2])
        extent, tall = (np.array([CLASS_EXTENT_M.get(name, CLASS_EXTENT_M["other"])[axis] for name in classes]) for axis in (0, 1))
        if settings.use_class_extent:
            inside = (horizontal <= extent[instance]) & (np.abs(points_cam[point, 1] - centre[instance, 1]) <= tall[instance])
            point, instance, horizontal = point[inside], instance[inside], horizontal[inside]
        if settings.core_membership > 0 or settings.use_class_extent:
            p = membership.at(point, instance)
        claims = [point, instance, p * score[instance], horizontal / extent[instance], np.zeros(len(point), bool)]
        if settings.grow_radius_m > 0 and len(point):
            # an object's returns off a partial mask: points near its cluster in 3D, not below the mask, join weakly
            # (each (point, instance) once, not claimed from the mask already, not below it)
            reach = np.flatnonzero(valid)
            grown, to = grown_pairs(points_cam[reach], reach, points_cam[point], point, instance, len(masks), float(settings.grow_radius_m),
                                    pixels[:, 1], rows[:, 1], below)
            distance = np.hypot(points_cam[grown, 0] - centre[to, 0], points_cam[grown, 2] - centre[to, 2]) / extent[to]
            joined = [grown, to, settings.grow_weight * score[to], distance, np.ones(len(grown), bool)]
            claims = [np.concatenate([a, b]) for a, b in zip(claims, joined)]
    features = np.zeros((count, len(FEATURES)))
    features[:, 5] = np.log(np.clip(depth, 1.0, 300.0))
    if len(masks):
        final, grown_points = final_choice(*claims, membership, masks.scores, settings.min_membership, features)
        labelled = final >= 0
        sizes = np.bincount(final[labelled], minlength=len(masks))
        features[labelled, 2] = np.log1p(sizes[final[labelled]])
        asked = ~labelled & valid  # the confidence of a point outside the image does not use its features
        if labelled.any() and asked.any():
            # an unlabeled point near a labeled object may be a missed part of it
            features[asked, 3] = nearest_distance(points_cam[asked], points_cam[labelled], 5.0) / 5.0
    else:
        final, grown_points = np.full(count, -1, dtype=np.int64), np.zeros(count, dtype=bool)
        features[:, 3] = 1.0
    return RobustAssignment(final, valid, features, grown_points)


#: logistic confidence models (intercept, then one weight per FEATURES entry) for labeled and unlabeled points
#: in the image, and the share of points outside the image that are background; fitted by
#: ``benchmarks/labeling_robust.py --fit-confidence`` on the tuning frames (FITTED_ON)
CONFIDENCE_LABELED = np.array([-0.0966, 1.1502, 0.5488, 0.3081, -0.4319, -1.6050, -0.2689])  # 5655 points, 74.7 % right
CONFIDENCE_UNLABELED = np.array([-3.2011, -0.9411, -0.5585, 0.0000, 3.1892, -0.7186, 1.3573])  # 47897 points, 97.0 % right
CONFIDENCE_OUT_OF_IMAGE = 0.9793  # 30164 points outside the image
FITTED_ON = "the even-numbered astyx_extra frames (24), GrabCut silhouettes and perturbed masks, truth = inside a box + 0.25 m"


def confidence_of(features: np.ndarray, labelled: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(N,) float32 probability that each point's label is right, from its features (N, len(FEATURES)),
    whether it is labeled and whether it projects into the image."""
    logit = np.where(labelled, CONFIDENCE_LABELED[0] + features @ CONFIDENCE_LABELED[1:], CONFIDENCE_UNLABELED[0] + features @ CONFIDENCE_UNLABELED[1:])
    return np.where(valid, 1.0 / (1.0 + np.exp(-logit)), CONFIDENCE_OUT_OF_IMAGE).astype(np.float32)


def label_frame_robust(frame: LabelingFrame, masks: InstanceMasks, config: LabelingConfig, class_map: ClassMap) -> FrameLabels:
    """Label one frame's radar points with the robust method (module docstring); confidence in ``labels.confidence``."""
    assignment = assign_robust(frame, masks, config)
    final = assignment.instance_index
    count = len(final)
    instance_id = np.zeros(count, dtype=np.uint16)
    class_id = np.zeros(count, dtype=np.uint16)
    labelled = final >= 0
    if len(masks):
        mask_class = class_map.class_ids(masks.labels)
        instance_id[labelled] = masks.ids[final[labelled]]
        class_id[labelled] = mask_class[final[labelled]]
    # growth is this method's completion: points joined near the cluster wherever they project
    stage = np.where(labelled, np.where(assignment.grown, STAGE_COMPLETED, STAGE_COARSE), STAGE_NONE).astype(np.uint8)
    return FrameLabels(final, instance_id, class_id, stage, np.zeros(count, dtype=bool), assignment.valid,
                       confidence_of(assignment.features, labelled, assignment.valid))
