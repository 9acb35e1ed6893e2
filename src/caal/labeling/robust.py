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
from scipy.spatial import cKDTree

from caal.config import LabelingConfig
from caal.geometry import transform_points
from caal.io.masks import InstanceMasks
from caal.labeling.association import project_to_image
from caal.labeling.classes import ClassMap, canonical_class
from caal.labeling.pipeline import STAGE_COARSE, STAGE_NONE, FrameLabels, check_mask_size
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


def soft_membership(masks: InstanceMasks, pixels: np.ndarray, valid: np.ndarray, sigma_px: np.ndarray, size: tuple[int, int],
                    boxes: np.ndarray | None = None) -> np.ndarray:
    """(N, M) float: probability that point i's true pixel lies in mask j (``boxes``: the masks' bounding boxes, if known).

    The pixel's uncertainty is a Gaussian of ``sigma_px`` (N,) px, or (N, 2) px along the image's columns and
    rows. Its mass inside a mask is read from the mask at the pixel and at 8 points on each of the ellipses of
    1 and 2 sigma, each sample standing for its share of the Gaussian (:data:`_MASS`: 0.12, 0.58, 0.29).
    Samples that fall outside the image are left out and the rest renormalised: the camera cannot tell
    what lies beyond its border, so a point inside a mask that runs off the image is not penalised.
    """
    width, height = size
    prob = np.zeros((len(pixels), len(masks)))
    if len(masks) == 0 or not valid.any():
        return prob
    # only points whose samples can reach a mask's bounding box need looking up
    boxes = masks.bounding_boxes() if boxes is None else boxes
    sigma_px = np.broadcast_to(np.asarray(sigma_px, dtype=float).reshape(len(pixels), -1), (len(pixels), 2))
    reach = 2.0 * sigma_px + 1.0
    near = np.zeros(len(pixels), dtype=bool)
    for u0, v0, u1, v1 in boxes[boxes[:, 0] >= 0]:
        near |= ((pixels[:, 0] >= u0 - reach[:, 0]) & (pixels[:, 0] <= u1 + reach[:, 0])
                 & (pixels[:, 1] >= v0 - reach[:, 1]) & (pixels[:, 1] <= v1 + reach[:, 1]))
    index = np.flatnonzero(valid & near)
    if len(index) == 0:
        return prob
    # every sample of every point in one lookup: (S, K, 2) for S samples of the K valid points
    offsets = np.vstack([np.zeros((1, 2)), _RING, 2.0 * _RING])
    weights = np.concatenate([[_MASS[0]], np.full(len(_RING), _MASS[1] / len(_RING)), np.full(len(_RING), _MASS[2] / len(_RING))])
    # the same rounding as project_to_image: pixel (0, 0) is the centre of the top-left pixel
    samples = np.floor(pixels[index][None, :, :] + offsets[:, None, :] * sigma_px[index][None, :, :] + 0.5).astype(np.int64)
    samples[0] = pixels[index]
    inside = (samples[..., 0] >= 0) & (samples[..., 0] < width) & (samples[..., 1] >= 0) & (samples[..., 1] < height)
    seen = np.einsum("s,sk->k", weights, inside.astype(float))  # > 0: the centre sample of a valid point is inside
    sample_weight = np.broadcast_to(weights[:, None], inside.shape)
    point_of = np.broadcast_to(np.arange(len(index))[None, :], inside.shape)
    u, v = samples[..., 0], samples[..., 1]
    for j, (u0, v0, u1, v1) in enumerate(boxes):
        if u0 < 0:
            continue
        # only the samples inside the mask's bounding box can hit it
        near_box = inside & (u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)
        if near_box.any():
            hit = masks.lookup_one(j, u[near_box], v[near_box])
            prob[index, j] = np.bincount(point_of[near_box][hit], weights=sample_weight[near_box][hit], minlength=len(index))
    prob[index] /= seen[:, None]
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


def _group_medians(values: np.ndarray, groups: np.ndarray, count: int) -> np.ndarray:
    """(count,) median of ``values`` within each group id 0..count-1 (the lower middle for even sizes)."""
    order = np.lexsort((values, groups))
    sizes = np.bincount(groups, minlength=count)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return values[order][starts + (sizes - 1) // 2]


def _components(points: np.ndarray, eps_m: float) -> np.ndarray:
    """Connected components (K,) of points (K, D) linked within ``eps_m`` (single linkage), numbered in the
    order of their first point (as scipy's ``connected_components``; min-label propagation with pointer
    jumping, ~10x faster than building a sparse graph for the few dozen points of a mask)."""
    if len(points) == 1 or np.linalg.norm(np.ptp(points, axis=0)) <= eps_m:
        return np.zeros(len(points), dtype=np.int64)  # all within reach of each other: one component
    pairs = cKDTree(points).query_pairs(eps_m, output_type="ndarray")
    labels = np.arange(len(points))
    if len(pairs) == 0:
        return labels
    while True:
        low = np.minimum(labels[pairs[:, 0]], labels[pairs[:, 1]])
        new = labels.copy()
        np.minimum.at(new, pairs[:, 0], low)
        np.minimum.at(new, pairs[:, 1], low)
        new = new[new]
        if np.array_equal(new, labels):
            return np.unique(labels, return_inverse=True)[1]
        labels = new


def _farthest_depths(rows: np.ndarray, classes: list[str], focal_y_px: float, factor: float) -> np.ndarray:
    """(M,) the farthest depth (m) at which each instance's mask (first and last row: ``rows`` (M, 2)) is plausible: ``factor`` times the depth at
    which the class's typical height spans the mask's rows. Occlusion and truncation only shorten a mask (the
    bound grows), so it errs towards allowing; inf for classes of no typical height or when ``factor`` is 0."""
    farthest = np.full(len(rows), np.inf)
    if factor <= 0:
        return farthest
    for j, name in enumerate(classes):
        if name in CLASS_HEIGHT_M and rows[j, 0] >= 0:
            farthest[j] = factor * focal_y_px * CLASS_HEIGHT_M[name] / (rows[j, 1] - rows[j, 0] + 1)
    return farthest


@dataclass
class RobustAssignment:
    """What the robust method decided for one frame, before confidence.

    Attributes
    ----------
    instance_index : (N,) index into the frame's masks, -1 = unlabeled
    valid : (N,) bool, projects into the image
    features : (N, len(FEATURES)) the confidence model's inputs (:data:`FEATURES`)
    """

    instance_index: np.ndarray
    valid: np.ndarray
    features: np.ndarray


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
    prob = soft_membership(masks, pixels, valid, sigma_px, (width, height), boxes)
    points_cam = transform_points(frame.rig.T_cam_radar, xyz)
    classes = [canonical_class(label) for label in masks.labels]
    # per instance: which candidates are the object, and how likely each is in it (prob x score; a mask of
    # score 0 still labels, as in the paper's method, but loses every contested point)
    score = np.maximum(masks.scores, 1e-6)
    claim = np.zeros((count, len(masks)))
    distance = np.zeros((count, len(masks)))  # horizontal distance to the instance's centre / its extent
    rows = boxes[:, [1, 3]]  # first and last row of each mask
    farthest = _farthest_depths(rows, classes, float(frame.rig.camera.camera_matrix[1, 1]), settings.max_depth_factor)
    for j in range(len(masks)):
        candidates = np.flatnonzero(valid & (prob[:, j] >= settings.min_membership))  # min_membership > 0 (config rule)
        if settings.below_mask_sigmas > 0 and rows[j, 1] >= 0:
            # returns that project clearly below the mask's bottom edge are ground clutter or mirror images
            candidates = candidates[pixels[candidates, 1] <= rows[j, 1] + settings.below_mask_sigmas * sigma_px[candidates, 1]]
        if len(candidates) == 0:
            continue
        extent, tall = CLASS_EXTENT_M.get(classes[j], CLASS_EXTENT_M["other"])
        groups = _components(points_cam[candidates], settings.cluster_eps_m)
        # a cluster qualifies with enough membership in all (min_support); among those, its weight favours points
        # well inside the mask (membership ** support_power)
        mass = np.bincount(groups, weights=prob[candidates, j])
        weight = np.bincount(groups, weights=prob[candidates, j] ** settings.support_power)
        near = _group_medians(depth[candidates], groups, len(mass))
        eligible = (mass >= settings.min_support) & (near <= farthest[j])
        if not eligible.any():
            eligible = mass >= settings.min_support  # nothing fits the mask's size: keep the choice by support alone
        if not eligible.any():
            continue
        weight = np.where(eligible, weight, 0.0)
        # the nearest cluster holding a fair share of the weight: the surface the mask shows
        strong = eligible & (weight >= settings.support_fraction * weight.max())
        chosen = np.flatnonzero(strong)[np.argmin(near[strong])]
        members = candidates[groups == chosen]
        if settings.core_membership > 0:
            core = members[prob[members, j] >= settings.core_membership]
            if len(core) and len(core) < len(members):
                # the cluster's points off the mask join only near points on it (the cluster may have run into clutter)
                gap, _ = cKDTree(points_cam[core]).query(points_cam[members], distance_upper_bound=settings.attach_radius_m)
                members = members[np.isfinite(gap)]
        centre = np.median(points_cam[members], axis=0)
        horizontal = np.hypot(points_cam[members, 0] - centre[0], points_cam[members, 2] - centre[2])
        if settings.use_class_extent:
            inside = (horizontal <= extent) & (np.abs(points_cam[members, 1] - centre[1]) <= tall)
            members, horizontal = members[inside], horizontal[inside]
        claim[members, j] = prob[members, j] * score[j]
        distance[members, j] = horizontal / extent
        if settings.grow_radius_m > 0 and len(members):
            # an object's returns off a partial mask: points near its cluster in 3D, not below the mask, join weakly
            low, high = points_cam[members].min(axis=0) - settings.grow_radius_m, points_cam[members].max(axis=0) + settings.grow_radius_m
            in_reach = np.all((points_cam >= low) & (points_cam <= high), axis=1)  # a cheap box first, then the exact distance
            above = pixels[:, 1] <= rows[j, 1] + settings.below_mask_sigmas * sigma_px[:, 1] if settings.below_mask_sigmas > 0 else True
            others = np.flatnonzero(in_reach & valid & (claim[:, j] == 0) & above)
            if len(others):
                gap, _ = cKDTree(points_cam[members]).query(points_cam[others], distance_upper_bound=settings.grow_radius_m)
                grown = others[np.isfinite(gap)]
                claim[grown, j] = settings.grow_weight * score[j]
                distance[grown, j] = np.hypot(points_cam[grown, 0] - centre[0], points_cam[grown, 2] - centre[2]) / extent
    rank = np.arange(count)
    if len(masks):
        best = np.argmax(claim, axis=1)
        final = np.where(claim[rank, best] > 0, best, -1)
        likeliest = np.argmax(prob, axis=1)
    else:
        best = likeliest = np.zeros(count, dtype=np.int64)
        final = np.full(count, -1, dtype=np.int64)
    labelled = final >= 0
    features = np.zeros((count, len(FEATURES)))
    features[:, 5] = np.log(np.clip(depth, 1.0, 300.0))
    if len(masks):
        features[:, 0] = np.where(labelled, prob[rank, best], prob[rank, likeliest])
        features[:, 1] = np.where(labelled, masks.scores[best], np.where(prob[rank, likeliest] > 0, masks.scores[likeliest], 0.0))
        sizes = np.bincount(final[labelled], minlength=len(masks))
        features[labelled, 2] = np.log1p(sizes[final[labelled]])
        features[labelled, 3] = distance[rank, best][labelled]
        second = np.sort(claim, axis=1)[:, -2] if len(masks) > 1 else np.zeros(count)
        features[labelled, 4] = second[labelled] / claim[rank, best][labelled]
        if labelled.any() and (~labelled).any():
            # an unlabeled point near a labeled object may be a missed part of it
            gap, _ = cKDTree(points_cam[labelled]).query(points_cam[~labelled], distance_upper_bound=5.0)
            features[~labelled, 3] = np.minimum(gap, 5.0) / 5.0
        else:
            features[~labelled, 3] = 1.0
        features[~labelled, 4] = (prob[~labelled] >= settings.min_membership).any(axis=1)
    else:
        features[:, 3] = 1.0
    return RobustAssignment(final, valid, features)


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
    stage = np.where(labelled, STAGE_COARSE, STAGE_NONE).astype(np.uint8)
    return FrameLabels(final, instance_id, class_id, stage, np.zeros(count, dtype=bool), assignment.valid,
                       confidence_of(assignment.features, labelled, assignment.valid))
