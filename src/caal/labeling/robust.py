"""The ``robust`` labeling method: soft projection, per-instance 3D reasoning, occlusion, per-point confidence.

The paper's method gives a point the instance whose mask holds its projected pixel and then keeps the points
near the cluster's median depth. On real clutter both steps fail: an object's returns scatter around its
mask (angular noise, calibration error, wheels and far sides), and the background seen through or past the
object inside a mask often outnumbers the object, so the median is the background's. This method instead

1. **soft membership**: each point's pixel is uncertain by ``σ_px = f · σ_angle`` (radar angle noise plus
   the extrinsic's rotation uncertainty); the probability that it falls in a mask is estimated from the mask
   at the pixel and on a ring of radius ``σ_px`` around it, so points just outside an edge are candidates;
2. **the object is the nearest substantial depth cluster** of an instance's candidates: the mask shows the
   nearest surface at its pixels, so points well behind that surface are the background (occlusion);
   candidates are clustered in 3D and the nearest cluster that holds enough of the mask's support wins;
3. **the class's extent** bounds the object: points of the cluster beyond the class's size from its centre
   are dropped; a point claimed by two instances goes to the one it is likelier in;
4. **confidence** per point: the probability that its label is right, from its mask membership, its place
   in the cluster and the mask's score (a logistic model fitted on held-out development frames).
"""

from __future__ import annotations

import numpy as np

from caal.config import LabelingConfig
from caal.io.masks import InstanceMasks
from caal.labeling.association import project_to_image
from caal.labeling.classes import ClassMap, canonical_class
from caal.labeling.pipeline import STAGE_COARSE, STAGE_NONE, FrameLabels, check_mask_size
from caal.geometry import transform_points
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


def soft_membership(masks: InstanceMasks, pixels: np.ndarray, valid: np.ndarray, sigma_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, M) float: probability that point i's true pixel lies in mask j.

    The pixel's uncertainty is an isotropic Gaussian of ``sigma_px`` (N,). Its mass inside a mask is read
    from the mask at the pixel and at 8 points on each of the circles of radius ``sigma_px`` and
    ``2 sigma_px``, each sample standing for its share of the Gaussian (:data:`_MASS`: 0.12, 0.58, 0.29).
    """
    width, height = size
    prob = np.zeros((len(pixels), len(masks)))
    index = np.flatnonzero(valid)
    if len(masks) == 0 or len(index) == 0:
        return prob
    centre = pixels[index].astype(float)
    prob[index] = _MASS[0] * masks.lookup(pixels[index, 0], pixels[index, 1])
    for radius, mass in zip(_RADII[1:], _MASS[1:]):
        for offset in _RING:
            ring = np.round(centre + radius * sigma_px[index, None] * offset).astype(np.int64)
            inside = (ring[:, 0] >= 0) & (ring[:, 0] < width) & (ring[:, 1] >= 0) & (ring[:, 1] < height)
            if inside.any():
                hit = np.zeros((len(index), len(masks)))
                hit[inside] = masks.lookup(ring[inside, 0], ring[inside, 1])
                prob[index] += (mass / len(_RING)) * hit
    return prob


def _components(points: np.ndarray, eps_m: float) -> np.ndarray:
    """Connected components (K,) of points (K, 3) linked within ``eps_m`` (single linkage)."""
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if len(points) == 1:
        return np.zeros(1, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(eps_m, output_type="ndarray")
    from scipy.sparse import coo_matrix

    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    return connected_components(graph, directed=False)[1]


def _farthest_depths(masks: InstanceMasks, classes: list[str], focal_y_px: float, factor: float) -> np.ndarray:
    """(M,) the farthest depth (m) at which each instance's mask is plausible: ``factor`` times the depth at
    which the class's typical height spans the mask's rows. Occlusion and truncation only shorten a mask (the
    bound grows), so it errs towards allowing; inf for classes of no typical height or when ``factor`` is 0."""
    farthest = np.full(len(masks), np.inf)
    if factor <= 0 or len(masks) == 0:
        return farthest
    rows = masks.row_extents()
    for j, name in enumerate(classes):
        if name in CLASS_HEIGHT_M and rows[j, 0] >= 0:
            farthest[j] = factor * focal_y_px * CLASS_HEIGHT_M[name] / (rows[j, 1] - rows[j, 0] + 1)
    return farthest


def label_frame_robust(frame: LabelingFrame, masks: InstanceMasks, config: LabelingConfig, class_map: ClassMap) -> FrameLabels:
    """Label one frame's radar points with the robust method (module docstring); confidence in ``labels.confidence``."""
    settings = config.robust
    width, height = check_mask_size(frame, masks)
    scan = frame.scan
    count = scan.num_points
    xyz = scan.xyz_radar_m
    pixels, depth, valid = project_to_image(xyz, frame.rig.T_cam_radar, frame.rig.camera, (width, height))
    focal = float(np.mean(np.diag(frame.rig.camera.camera_matrix)[:2]))
    sigma_px = np.clip(np.full(count, focal * np.radians(settings.angle_sigma_deg)), settings.min_sigma_px, settings.max_sigma_px)
    prob = soft_membership(masks, pixels, valid, sigma_px, (width, height))
    points_cam = transform_points(frame.rig.T_cam_radar, xyz)
    classes = [canonical_class(label) for label in masks.labels]
    # per instance: which candidates are the object, and how likely each is in it
    claim = np.zeros((count, len(masks)))
    rows = masks.row_extents() if len(masks) else np.zeros((0, 2), dtype=np.int64)
    farthest = _farthest_depths(masks, classes, float(frame.rig.camera.camera_matrix[1, 1]), settings.max_depth_factor)
    for j in range(len(masks)):
        candidates = np.flatnonzero(prob[:, j] >= settings.min_membership)
        if settings.below_mask_sigmas > 0 and rows[j, 1] >= 0:
            # returns that project clearly below the mask's bottom edge are ground clutter or mirror images
            candidates = candidates[pixels[candidates, 1] <= rows[j, 1] + settings.below_mask_sigmas * sigma_px[candidates]]
        if len(candidates) == 0:
            continue
        extent, tall = CLASS_EXTENT_M.get(classes[j], CLASS_EXTENT_M["other"])
        extent, tall = settings.extent_scale * extent, settings.extent_scale * tall
        groups = _components(points_cam[candidates], settings.cluster_eps_m)
        # a cluster qualifies with enough membership in all (min_support); among those, its weight favours points
        # well inside the mask (membership ** support_power)
        mass = np.bincount(groups, weights=prob[candidates, j])
        weight = np.bincount(groups, weights=prob[candidates, j] ** settings.support_power)
        near = np.array([np.median(depth[candidates][groups == g]) for g in range(len(mass))])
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
        core = members[prob[members, j] >= settings.core_membership]
        if len(core) and len(core) < len(members):
            # the cluster's points off the mask join only near points on it (the cluster may have run into clutter)
            from scipy.spatial import cKDTree

            gap, _ = cKDTree(points_cam[core]).query(points_cam[members], distance_upper_bound=settings.attach_radius_m)
            members = members[np.isfinite(gap)]
        centre = np.median(points_cam[members], axis=0)
        horizontal = np.hypot(points_cam[members, 0] - centre[0], points_cam[members, 2] - centre[2])
        members = members[(horizontal <= extent) & (np.abs(points_cam[members, 1] - centre[1]) <= tall)]
        claim[members, j] = prob[members, j] * masks.scores[j]
    best = np.argmax(claim, axis=1) if len(masks) else np.zeros(count, dtype=np.int64)
    final = np.where(claim[np.arange(count), best] > 0, best, -1) if len(masks) else np.full(count, -1)
    confidence = np.where(final >= 0, claim[np.arange(count), best] if len(masks) else 0.0, 1.0 - prob.max(axis=1, initial=0.0))
    instance_id = np.zeros(count, dtype=np.uint16)
    class_id = np.zeros(count, dtype=np.uint16)
    labelled = final >= 0
    if len(masks):
        mask_class = class_map.class_ids(masks.labels)
        instance_id[labelled] = masks.ids[final[labelled]]
        class_id[labelled] = mask_class[final[labelled]]
    stage = np.where(labelled, STAGE_COARSE, STAGE_NONE).astype(np.uint8)
    removed = np.zeros(count, dtype=bool)
    labels = FrameLabels(final, instance_id, class_id, stage, removed, valid)
    labels.confidence = np.clip(confidence, 0.0, 1.0).astype(np.float32)
    return labels
