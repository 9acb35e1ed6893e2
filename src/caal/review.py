"""``caal view``: what a person reviews of written labels, frame by frame, as a Rerun recording or a static page.

Per frame (:class:`ReviewFrame`): the radar points with their written class, instance and confidence; where
they project; and what the method changed against a plain projection into the masks: points **removed**
(inside a mask, left unlabeled) and points **added** (labeled, but outside their instance's mask). The
labels are read back from the files ``caal label`` wrote, so the review shows what a training job will read.

- :func:`write_recording`: a Rerun ``.rrd`` (optional extra ``caal[view]``): the image (JPEG logged encoded),
  the masks as a segmentation image, the points in 3D (radar frame) and projected into the image, coloured by
  class through an AnnotationContext and, on a second entity, by instance; confidence and instance id ride
  along each point.
- :func:`write_html`: a static page of overlay images for a few frames, with a table of counts (no extra).
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from caal.errors import CaalError
from caal.geometry import invert_transform
from caal.io.atomic import write_bytes_atomic, write_text_atomic
from caal.io.labels import read_confidence_file, read_label_file
from caal.io.masks import InstanceMasks, read_frame_masks
from caal.labeling.association import project_to_image
from caal.labeling.report import WrittenLabels, attach_images, overlay_bgr, palette_bgr, spread
from caal.model import LabelingFrame


@dataclass
class ReviewFrame:
    """One frame's written labels, ready to look at.

    Attributes
    ----------
    frame : the source's frame (points in the radar frame, rig, image)
    masks : its instance masks
    class_id, instance_id : (N,) uint16, as written (0 = unlabeled)
    confidence : (N,) float32 or None (a method without confidence)
    pixels : (N, 2) int projected pixel (column, row); valid : (N,) bool, in the image
    removed : (N,) bool, in the image inside a mask but unlabeled
    added : (N,) bool, labeled but not inside its own instance's mask
    written : the labels as :func:`~caal.labeling.report.overlay_bgr` draws them
    boxes : the 3D boxes written beside the labels (``boxes/<frame_id>.json`` entries; empty without)
    """

    frame: LabelingFrame
    masks: InstanceMasks
    class_id: np.ndarray
    instance_id: np.ndarray
    confidence: np.ndarray | None
    pixels: np.ndarray
    valid: np.ndarray
    removed: np.ndarray
    added: np.ndarray
    written: WrittenLabels
    boxes: list = field(default_factory=list)


def review_frame(frame: LabelingFrame, masks: InstanceMasks, labels_dir: Path) -> ReviewFrame:
    """Read a frame's ``.label`` (and ``.conf``, if any) from ``labels_dir`` and compare them with its masks."""
    class_id, instance_id = read_label_file(labels_dir / f"{frame.frame_id}.label", frame.num_points)
    conf_path = labels_dir / f"{frame.frame_id}.conf"
    confidence = read_confidence_file(conf_path, frame.num_points) if conf_path.exists() else None
    height, width = masks.size if len(masks) else (frame.rig.camera.height_px, frame.rig.camera.width_px)
    if frame.image_size is not None:
        width, height = frame.image_size
    if not width or not height:
        raise CaalError("the image size is unknown (no image, no camera size): give --masks, the masks the labels were made from", frame.scan.source)
    pixels, _, valid = project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, (width, height))
    written = WrittenLabels.of(instance_id, masks, confidence)
    index = written.instance_index
    in_any = np.zeros(frame.num_points, dtype=bool)
    in_own = np.zeros(frame.num_points, dtype=bool)
    if len(masks) and valid.any():
        inside = np.flatnonzero(valid)
        member = masks.lookup(pixels[inside, 0], pixels[inside, 1])
        in_any[inside] = member.any(axis=1)
        mine = index[inside] >= 0
        in_own[inside[mine]] = member[np.flatnonzero(mine), index[inside[mine]]]
    removed = valid & in_any & (instance_id == 0)
    added = (instance_id > 0) & ~in_own if len(masks) else np.zeros(frame.num_points, dtype=bool)  # no masks: nothing to tell
    boxes_path = labels_dir / "boxes" / f"{frame.frame_id}.json"
    try:
        boxes = json.loads(boxes_path.read_text(encoding="utf-8"))["boxes"] if boxes_path.exists() else []
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CaalError(f"cannot read the boxes: {exc}", boxes_path) from exc
    return ReviewFrame(frame, masks, class_id, instance_id, confidence, pixels, valid, removed, added, written, boxes)


#: frames read (and their images fetched from a stream source) together
_REVIEW_BLOCK = 64


def review_frames(source, labels_dir: Path, masks_dir: Path | None, frame_ids: list[str]) -> Iterator[ReviewFrame | tuple[str, CaalError]]:
    """:class:`ReviewFrame` of each frame id, or (frame id, the error) for a frame that cannot be read; frames
    of bags and recordings get their paired image (:func:`~caal.labeling.report.attach_images`)."""
    for start in range(0, len(frame_ids), _REVIEW_BLOCK):
        block = list(source.read_frames(frame_ids[start : start + _REVIEW_BLOCK]))
        attach_images(source, [frame for _, frame in block if not isinstance(frame, CaalError)])
        for frame_id, frame in block:
            try:
                if isinstance(frame, CaalError):
                    raise frame
                masks = read_frame_masks(masks_dir, frame.image_id, frame.image_size) if masks_dir is not None else InstanceMasks(
                    np.zeros(0, np.int64), [], np.zeros(0), (0, 0))
                yield review_frame(frame, masks, labels_dir)
            except CaalError as exc:
                yield frame_id, exc


def pick_frames(frame_ids: list[str], count: int | None) -> list[str]:
    """All frames (``count`` None), or ``count`` of them spread over the sequence."""
    return list(frame_ids) if count is None else spread(frame_ids, count)


def _id_image(masks: InstanceMasks) -> np.ndarray:
    """(H, W) uint16 instance index + 1 per pixel (0 = none; a later mask over an earlier one)."""
    image = np.zeros(masks.size, dtype=np.uint16)
    for j in range(len(masks)):
        image[masks.decode(j) > 0] = j + 1
    return image


#: colour of unlabeled points (class 0) in a recording
_UNLABELED_RGB = (150, 150, 150)


def _class_colours(names_by_id: dict[int, str]) -> list[tuple[int, str, tuple[int, int, int]]]:
    """AnnotationContext entries (class id, name, RGB): class 0 (unlabeled) grey, the others from the palette."""
    colours = palette_bgr(max(names_by_id) + 1 if names_by_id else 1)
    return [(class_id, name, _UNLABELED_RGB if class_id == 0 else tuple(int(c) for c in colours[class_id][::-1]))
            for class_id, name in sorted(names_by_id.items())]


def write_recording(frames: Iterator, out: Path, names_by_id: dict[int, str], application_id: str = "caal") -> tuple[int, dict[str, str]]:
    """Write the frames' review to the Rerun recording ``out`` (.rrd); returns (frames written, frames failed: why).

    Entities: ``world/radar`` holds the points (radar frame, metres), ``world/camera`` the camera's pose in
    it (``T_radar_cam``) and its pinhole, ``world/camera/image`` the image, its ``masks`` and the projected
    points; timeline ``frame`` (sequence) and, where the scan has one, ``time`` (the scan's stamp).
    """
    import rerun as rr

    recording, tmp = _open_recording(rr, out, application_id)
    try:
        return _log_frames(rr, recording, frames, names_by_id, out, tmp)
    finally:
        recording.disconnect()
        Path(tmp).unlink(missing_ok=True)  # renamed onto ``out`` when all went well


def _open_recording(rr, out: Path, application_id: str):
    """A recording streaming into a temporary file beside ``out`` (its folder made if needed)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    recording = rr.RecordingStream(application_id)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    recording.save(str(tmp))
    return recording, tmp


def _image_archetype(rr, image):
    """The archetype that logs a :class:`~caal.model.CameraImage` (a JPEG file or bytes encoded, else pixels)."""
    if image.path is not None and Path(image.path).suffix.lower() in (".jpg", ".jpeg"):
        try:
            return rr.EncodedImage(contents=Path(image.path).read_bytes(), media_type="image/jpeg")
        except OSError as exc:
            raise CaalError(f"cannot read the image: {exc.strerror}", image.path) from exc
    if image.encoded is not None:
        data = bytes(image.encoded)
        media_type = "image/jpeg" if data[:2] == b"\xff\xd8" else "image/png" if data[:4] == b"\x89PNG" else None
        if media_type is not None:
            return rr.EncodedImage(contents=data, media_type=media_type)
    return rr.Image(image.bgr(), color_model="BGR")


def _log_frames(rr, recording, frames: Iterator, names_by_id: dict[int, str], out: Path, tmp: Path) -> tuple[int, dict[str, str]]:
    recording.log("/", rr.AnnotationContext(_class_colours(names_by_id)), static=True)
    recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # the radar frame: x forward, z up
    done, failed = 0, {}
    for k, item in enumerate(frames):
        if isinstance(item, tuple):
            failed[item[0]] = str(item[1])
            continue
        frame = item.frame
        recording.set_time("frame", sequence=k)
        if frame.scan.stamp_ns is not None:
            recording.set_time("time", timestamp=np.datetime64(int(frame.scan.stamp_ns), "ns"))
        T_radar_cam = invert_transform(frame.rig.T_cam_radar)
        recording.log("world/camera", rr.Transform3D(translation=T_radar_cam[:3, 3], mat3x3=T_radar_cam[:3, :3]))
        height, width = item.masks.size if len(item.masks) else (frame.rig.camera.height_px, frame.rig.camera.width_px)
        if frame.image_size is not None:
            width, height = frame.image_size
        recording.log("world/camera/image", rr.Pinhole(image_from_camera=frame.rig.camera.camera_matrix, resolution=[width, height]))
        if frame.image is not None:
            try:
                recording.log("world/camera/image", _image_archetype(rr, frame.image))
            except CaalError as exc:
                failed[frame.frame_id] = str(exc)
                continue
        if len(item.masks):
            recording.log("world/camera/image/masks", rr.SegmentationImage(_id_image(item.masks)),
                          rr.AnnotationContext([(0, "no instance", (0, 0, 0, 0))]  # transparent: the image shows through
                                               + [(j + 1, f"{item.masks.labels[j]} #{item.masks.ids[j]}") for j in range(len(item.masks))]))
        xyz = frame.scan.xyz_radar_m
        extras = {"instance_id": item.instance_id.astype(np.int64)}
        if item.confidence is not None:
            extras["confidence"] = item.confidence.astype(np.float64)
        recording.log("world/radar/by_class", rr.Points3D(xyz, class_ids=item.class_id.astype(np.int64), radii=0.12), rr.AnyValues(**extras))
        palette = palette_bgr(max(int(item.instance_id.max()) + 1, 1))[:, ::-1]
        colours = np.where(item.instance_id[:, None] > 0, palette[item.instance_id], 160).astype(np.uint8)
        recording.log("world/radar/by_instance", rr.Points3D(xyz, colors=colours, radii=0.12), rr.AnyValues(**extras))
        recording.log("world/radar/removed", rr.Points3D(xyz[item.removed], colors=(255, 140, 0), radii=0.2))
        recording.log("world/radar/added", rr.Points3D(xyz[item.added], colors=(0, 230, 255), radii=0.2))
        if item.boxes:
            recording.log("world/radar/boxes", rr.Boxes3D(
                centers=[b["centre_m"] for b in item.boxes], half_sizes=[[v / 2 for v in b["size_m"]] for b in item.boxes],
                rotation_axis_angles=[rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=b["yaw_rad"]) for b in item.boxes],
                labels=[f"{b['class']}" + (f" track {b['track_id']}" if b.get("track_id") else "") for b in item.boxes],
                colors=[tuple(int(c) for c in palette[b["instance_id"] % len(palette)]) for b in item.boxes]))
        else:
            recording.log("world/radar/boxes", rr.Clear(recursive=False))
        seen = item.valid
        recording.log("world/camera/image/radar", rr.Points2D(item.pixels[seen], class_ids=item.class_id[seen].astype(np.int64), radii=3.0),
                      rr.AnyValues(**{name: value[seen] for name, value in extras.items()}))
        done += 1
    recording.flush()
    recording.disconnect()
    tmp.replace(out)
    return done, failed


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>caal review: {title}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em; background: #111; color: #ddd; }}
h1 {{ font-size: 1.3em; }} h2 {{ font-size: 1.1em; }} table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #444; padding: 0.25em 0.6em; text-align: right; }}
figure {{ display: inline-block; margin: 0.4em; }} img {{ width: {width}px; display: block; }}
figcaption {{ font-size: 0.85em; color: #aaa; }} .legend span {{ margin-right: 1.2em; }}
</style></head><body>
<h1>caal review: {title}</h1>
<p class="legend"><span>● coloured: labeled, by instance</span><span>● grey: unlabeled</span>
<span>○ yellow ring: confidence &lt; 0.5</span><span>tinted: the instance masks</span></p>
{figures}
<h2>Counts per frame</h2>
<table><tr><th>frame</th><th>points in view</th><th>labeled</th><th>removed (in a mask, unlabeled)</th>
<th>added (labeled off its mask)</th><th>confidence &ge; 0.9</th></tr>
{rows}
</table>
{failed}
</body></html>
"""


def write_html(frames: Iterator, out_dir: Path, title: str, panel_width_px: int = 640) -> tuple[int, dict[str, str]]:
    """``out_dir/index.html`` and ``out_dir/frames/<frame_id>.jpg``: an overlay per frame and a table of counts."""
    rows, figures, failed, shown = [], [], {}, set()
    for item in frames:
        if isinstance(item, tuple):
            failed[item[0]] = str(item[1])
            continue
        frame_id = item.frame.frame_id
        picture = overlay_bgr(item.frame, item.masks, item.written, panel_width_px, boxes_3d=item.boxes)
        if picture is not None:
            ok, encoded = cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, 90])
            write_bytes_atomic(out_dir / "frames" / f"{frame_id}.jpg", encoded.tobytes())
            shown.add(f"{frame_id}.jpg")
        seen = item.valid
        sure = "-" if item.confidence is None else str(int((seen & (item.confidence >= 0.9)).sum()))
        rows.append(f"<tr><td>{html.escape(frame_id)}</td><td>{int(seen.sum())}</td><td>{int((seen & (item.instance_id > 0)).sum())}</td>"
                    f"<td>{int(item.removed.sum())}</td><td>{int(item.added.sum())}</td><td>{sure}</td></tr>")
        if picture is not None:
            figures.append(f'<figure><img src="frames/{html.escape(frame_id)}.jpg" alt="frame {html.escape(frame_id)}">'
                           f"<figcaption>{html.escape(frame_id)}</figcaption></figure>")
    failed_html = "" if not failed else "<h2>Frames that could not be shown</h2><ul>" + "".join(
        f"<li>{html.escape(f)}: {html.escape(r)}</li>" for f, r in sorted(failed.items())) + "</ul>"
    if not rows:
        return 0, failed  # nothing to show: no page
    for old in (out_dir / "frames").glob("*.jpg"):
        if old.name not in shown:
            old.unlink()  # an earlier page's pictures: this page does not show them
    if not figures:
        figures.append("<p>No pictures: the frames have no images and the image size is unknown (give --masks).</p>")
    write_text_atomic(out_dir / "index.html", _PAGE.format(title=html.escape(title), width=panel_width_px, rows="\n".join(rows),
                                                           failed=failed_html, figures="\n".join(figures)))
    return len(rows), failed


@dataclass
class PoseReview:
    """One calibration pose as a person checks it.

    Attributes
    ----------
    pose_id : the pose
    image : the image its features came from (None when the pose has none)
    corners_px : (N, 2) detected board corners, or None
    T_cam_board : (4, 4) the board's pose from its corners (PnP with the camera model), or None
    apex_cam_m : (3,) the reflector as the radar saw it, in the camera frame under the extrinsic, or None
    apex_px : (2,) that point projected into the image; target_px : (2,) where it should be (the board's centre)
    residual_px : |apex_px - target_px|, or None
    reason : why the pose gave no correspondence here (None when it did)
    calibration : what the calibration itself stated for the pose (extrinsics.yaml: used, reason, residual_px), or {}
    """

    pose_id: str
    image: object
    corners_px: np.ndarray | None
    T_cam_board: np.ndarray | None
    apex_cam_m: np.ndarray | None
    apex_px: np.ndarray | None
    target_px: np.ndarray | None
    residual_px: float | None
    reason: str | None
    calibration: dict = field(default_factory=dict)

    def status(self, method: str | None) -> str:
        """One line: the calibration's own result for the pose, then what was found here."""
        stated = self.calibration
        own = ""
        if stated:
            value, why = stated.get("residual_px"), stated.get("reason")
            own = f"calibration ({method or 'its method'}): {'used' if stated.get('used') else 'not used'}"
            own += f", {value:.2f} px" if isinstance(value, (int, float)) else ""
            own += f" ({why})" if why else ""
            own += "; "
        if self.residual_px is not None:
            here = f"{self.residual_px:.2f} px"
        else:
            here = self.reason or "no correspondence"
        return f"pose {self.pose_id}: {own}re-detected from its first frames: {here}"


def calibration_poses(session, T_cam_radar: np.ndarray, config=None) -> list[PoseReview]:
    """:class:`PoseReview` of every pose of a session (features found as ``caal calibrate --method paper``
    finds them: the first frames where they are) under the extrinsic ``T_cam_radar``."""
    from caal.calibration.observations import extract_first_frames
    from caal.calibration.pipeline import TIMING_STAGES
    from caal.config import CalibrationConfig

    config = config or CalibrationConfig()
    camera, target = session.camera, session.target
    timings = {stage: 0.0 for stage in TIMING_STAGES}
    reviews = []
    for pose in session.poses:
        observation = extract_first_frames(pose, session, config, timings)
        corners = None if observation.chessboard is None else observation.chessboard.corners_px
        T_cam_board = None
        if corners is not None:
            ids = observation.chessboard.corner_ids  # a ChArUco board may be seen in part
            grid = target.corner_grid_board_m() if ids is None else target.corner_grid_board_m()[ids]
            ok, rvec, tvec = cv2.solvePnP(grid, corners.astype(np.float64), camera.camera_matrix, camera.dist_coeffs)
            if ok:
                T_cam_board = np.eye(4)
                T_cam_board[:3, :3], T_cam_board[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        apex_cam = apex_px = residual = None
        if observation.radar_point_m is not None:
            apex_cam = T_cam_radar[:3, :3] @ observation.radar_point_m + T_cam_radar[:3, 3]
            apex_px = camera.project(apex_cam[None])[0] if apex_cam[2] > 0 else None
        target_px = observation.image_point_px
        if apex_px is not None and target_px is not None:
            residual = float(np.linalg.norm(apex_px - target_px))
        reviews.append(PoseReview(pose.pose_id, observation.image, corners, T_cam_board, apex_cam, apex_px, target_px, residual, observation.reason))
    return reviews


def write_calibration_recording(session, reviews: list[PoseReview], T_cam_radar: np.ndarray, out: Path, application_id: str = "caal",
                                method: str | None = None) -> None:
    """A Rerun recording of a calibration: the camera at the origin of ``world`` (its optical frame), every
    board (its outline and corners, from PnP) and every reflector apex (under the extrinsic) in 3D, the radar's
    origin; per pose (timeline ``pose``) its image, detected corners, the board centre and the projected apex
    with the residual between them."""
    import rerun as rr

    recording, tmp = _open_recording(rr, out, application_id)
    try:
        _log_calibration(rr, recording, session, reviews, T_cam_radar, method)
        recording.flush()
        recording.disconnect()
        tmp.replace(out)
    finally:
        recording.disconnect()
        Path(tmp).unlink(missing_ok=True)


def _log_calibration(rr, recording, session, reviews: list[PoseReview], T_cam_radar: np.ndarray, method: str | None) -> None:
    camera, target = session.camera, session.target
    recording.log("world", rr.ViewCoordinates.RDF, static=True)  # the camera's optical frame: x right, y down, z forward
    recording.log("world/camera/image", rr.Pinhole(image_from_camera=camera.camera_matrix, resolution=[camera.width_px, camera.height_px]), static=True)
    # the radar's frame in the camera's: T_cam_radar maps radar points into it
    recording.log("world/radar", rr.Transform3D(translation=T_cam_radar[:3, 3], mat3x3=T_cam_radar[:3, :3]), rr.TransformAxes3D(0.3), static=True)
    half_w, half_h = (s / 2 for s in target.board_size_m)
    outline_board = np.array([[-half_w, -half_h, 0], [half_w, -half_h, 0], [half_w, half_h, 0], [-half_w, half_h, 0], [-half_w, -half_h, 0]])
    for review in reviews:
        path = f"world/boards/{review.pose_id}"
        if review.T_cam_board is not None:
            outline = outline_board @ review.T_cam_board[:3, :3].T + review.T_cam_board[:3, 3]
            corners = target.corner_grid_board_m() @ review.T_cam_board[:3, :3].T + review.T_cam_board[:3, 3]
            recording.log(f"{path}/outline", rr.LineStrips3D([outline], colors=(230, 230, 230)), static=True)
            recording.log(f"{path}/corners", rr.Points3D(corners, radii=0.004, colors=(255, 255, 0)), static=True)
        if review.apex_cam_m is not None:
            colour = (0, 200, 255) if review.reason is None else (255, 80, 80)
            recording.log(f"{path}/apex", rr.Points3D([review.apex_cam_m], radii=0.02, colors=colour, labels=[review.pose_id]),
                          rr.AnyValues(residual_px=[review.residual_px if review.residual_px is not None else float("nan")]), static=True)
    for k, review in enumerate(reviews):
        recording.set_time("pose", sequence=k)
        if review.image is not None:
            recording.log("world/camera/image", _image_archetype(rr, review.image))
        if review.corners_px is not None:
            recording.log("world/camera/image/corners", rr.Points2D(review.corners_px, radii=2.0, colors=(255, 255, 0)))
        if review.target_px is not None and review.apex_px is not None:
            recording.log("world/camera/image/residual", rr.LineStrips2D([[review.target_px, review.apex_px]], colors=(255, 80, 80)),
                          rr.Points2D([review.target_px, review.apex_px], radii=4.0, colors=[(255, 255, 0), (0, 200, 255)],
                                      labels=["board centre", f"reflector {review.residual_px:.1f} px"]))
        recording.log("world/camera/image/status", rr.TextLog(review.status(method)))
