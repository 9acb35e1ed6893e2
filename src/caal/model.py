"""The in-memory data model: what every reader produces and every pipeline consumes.

No pipeline opens a file: readers (:mod:`caal.sources`) turn session folders, recordings, datasets and
ROS bags into these types, and writers turn results into files.

- :class:`RadarScan`: one radar scan in the radar frame (x forward, y left, z up), Cartesian and
  spherical, with radial velocity and return strength when the radar reports them.
- :class:`CameraImage`: one camera image, decoded lazily from a file, encoded bytes or raw pixels.
- :class:`CameraModel`: intrinsics (K, distortion model and coefficients, image size).
- :class:`RigCalibration`: a camera model, ``T_cam_radar`` and its covariance when known.
- :class:`PoseWindow`: when the calibration target was held still at one pose.
- :class:`LabelingFrame`: what labeling needs of one scan: the scan, the rig, the paired image.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from caal.errors import CaalError
from caal.geometry import cartesian_to_spherical, project_camera_points, spherical_to_cartesian, undistort_pixels

#: what a scan's ``strength`` column is
STRENGTH_KINDS = ("rcs_dbsm", "power_db", "intensity")

#: image files caal reads
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")

#: distortion models and the coefficient counts each accepts (ROS camera_info names)
DISTORTION_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "equidistant": (4,)}
#: the coefficients' names, in order, per distortion model (OpenCV's order)
DISTORTION_NAMES = {"plumb_bob": ("k1", "k2", "p1", "p2", "k3"), "rational_polynomial": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
                    "equidistant": ("k1", "k2", "k3", "k4")}


def _column(values, count: int, name: str, source) -> np.ndarray | None:
    if values is None:
        return None
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(array) != count:
        raise CaalError(f"{name} has {len(array)} values for {count} points", source)
    return array


@dataclass(eq=False)
class RadarScan:
    """One radar scan, radar frame (x forward, y left, z up), SI units.

    Build it with :meth:`from_cartesian` or :meth:`from_spherical`; the other coordinates are derived,
    so readers keep the values their sensor reports exactly.

    Attributes
    ----------
    frame_id : id of the scan: a file stem, or the header stamp in integer ns for bags and recordings
    stamp_ns : time stamp in integer ns, or None (datasets without stamps)
    xyz_radar_m : (N, 3) Cartesian points
    spherical : (N, 3) range_m, azimuth_rad = atan2(y, x), elevation_rad = asin(z / r) (a scan read as Cartesian
        points derives them when first asked: labeling never does)
    velocity_mps : (N,) radial (Doppler) velocity, positive away from the radar; None when the radar has none
    velocity_compensated_mps : (N,) ego-motion-compensated radial velocity, or None
    strength : (N,) return strength, or None
    strength_kind : what ``strength`` is: "rcs_dbsm", "power_db" or "intensity" (unknown scale)
    source : where the scan came from (a file, or "BAG:TOPIC"), for messages
    """

    frame_id: str
    stamp_ns: int | None
    xyz_radar_m: np.ndarray
    _spherical: np.ndarray | None  # None: derived from xyz_radar_m on first use (:attr:`spherical`)
    velocity_mps: np.ndarray | None = None
    velocity_compensated_mps: np.ndarray | None = None
    strength: np.ndarray | None = None
    strength_kind: str | None = None
    source: str | None = None

    def __post_init__(self):
        count = len(self.xyz_radar_m)
        self.velocity_mps = _column(self.velocity_mps, count, "velocity", self.source)
        self.velocity_compensated_mps = _column(self.velocity_compensated_mps, count, "compensated velocity", self.source)
        self.strength = _column(self.strength, count, "strength", self.source)
        if self.strength is not None and self.strength_kind not in STRENGTH_KINDS:
            raise ValueError(f"strength_kind must be one of {STRENGTH_KINDS}, got {self.strength_kind!r}")
        for name in ("xyz_radar_m", "_spherical"):  # finite points have finite spherical coordinates
            values = getattr(self, name)
            if values is not None and not np.isfinite(values).all():
                row = int(np.argwhere(~np.isfinite(values))[0, 0])
                raise CaalError(f"NaN or inf in point {row}", self.source)
        for name in ("velocity_mps", "velocity_compensated_mps", "strength"):
            values = getattr(self, name)
            if values is not None and not np.isfinite(values).all():
                raise CaalError(f"NaN or inf in the {name} of point {int(np.argmax(~np.isfinite(values)))}", self.source)

    @classmethod
    def from_cartesian(cls, frame_id: str, stamp_ns: int | None, xyz_radar_m, **columns) -> "RadarScan":
        """A scan from Cartesian points (N, 3); ``columns`` are the optional attributes."""
        xyz = np.asarray(xyz_radar_m, dtype=np.float64).reshape(-1, 3)
        return cls(frame_id, stamp_ns, xyz, None, **columns)

    @classmethod
    def from_spherical(cls, frame_id: str, stamp_ns: int | None, spherical, **columns) -> "RadarScan":
        """A scan from spherical coordinates (N, 3): range_m, azimuth_rad, elevation_rad."""
        spherical = np.asarray(spherical, dtype=np.float64).reshape(-1, 3)
        if np.any(spherical[:, 0] < 0):
            raise CaalError("negative range", columns.get("source"))
        azimuth, elevation = np.abs(spherical[:, 1]), np.abs(spherical[:, 2])
        if len(spherical) and (azimuth.max() > 2 * np.pi + 1e-6 or elevation.max() > np.pi / 2 + 1e-6):
            which = "azimuth" if azimuth.max() > 2 * np.pi + 1e-6 else "elevation"
            largest = azimuth.max() if which == "azimuth" else elevation.max()
            raise CaalError(f"{which} values reach {largest:.4g}, more than {'2 pi' if which == 'azimuth' else 'pi/2'} radians can be: "
                            f"they look like degrees, and the {which} must be in radians (multiply by pi/180)", columns.get("source"))
        return cls(frame_id, stamp_ns, spherical_to_cartesian(*spherical.T).reshape(-1, 3), spherical, **columns)

    @property
    def spherical(self) -> np.ndarray:
        """(N, 3) range_m, azimuth_rad, elevation_rad (derived from the Cartesian points when the scan was read as those)."""
        if self._spherical is None:
            self._spherical = cartesian_to_spherical(self.xyz_radar_m)
        return self._spherical

    @property
    def num_points(self) -> int:
        return len(self.xyz_radar_m)

    @property
    def has_doppler(self) -> bool:
        return self.velocity_mps is not None

    def velocity_or_zero(self, compensated: bool = False) -> np.ndarray:
        """(N,) the compensated velocity when asked for and present, else the radial one; zeros without Doppler."""
        if compensated and self.velocity_compensated_mps is not None:
            return self.velocity_compensated_mps
        return self.velocity_mps if self.velocity_mps is not None else np.zeros(self.num_points)

    def strength_or_zero(self) -> np.ndarray:
        """(N,) the strength column as the radar reports it (any scale); zeros when there is none."""
        return self.strength if self.strength is not None else np.zeros(self.num_points)

    def rcs_like_dbsm(self) -> np.ndarray:
        """(N,) strength on an RCS-like dB scale.

        RCS in dBsm is returned as is; received power in dB is range-compensated (radar equation:
        power ~ RCS / r^4, so ``power_db + 40 log10(r)`` is the RCS up to a constant of the radar);
        intensity of unknown scale is returned as is; zeros without a strength column.
        """
        if self.strength is None:
            return np.zeros(self.num_points)
        if self.strength_kind == "power_db":
            return self.strength + 40.0 * np.log10(np.maximum(self.spherical[:, 0], 1e-3))
        return self.strength

    def calibration_columns(self) -> np.ndarray:
        """(N, 5) range_m, azimuth_rad, elevation_rad, velocity_mps, RCS-like dBsm, for the calibration features."""
        return np.column_stack([self.spherical, self.velocity_or_zero(), self.rcs_like_dbsm()])


@dataclass(eq=False)
class RawPixels:
    """Uncompressed pixels as ``sensor_msgs/Image`` carries them."""

    encoding: str
    height: int
    width: int
    step: int
    data: bytes | np.ndarray
    big_endian: bool = False


#: sensor_msgs/Image encodings -> (numpy dtype, channels, OpenCV conversion to BGR or None)
_RAW_ENCODINGS = {
    "mono8": (np.uint8, 1, None),
    "8uc1": (np.uint8, 1, None),
    "mono16": (np.uint16, 1, None),
    "16uc1": (np.uint16, 1, None),
    "bgr8": (np.uint8, 3, None),
    "8uc3": (np.uint8, 3, None),
    "rgb8": (np.uint8, 3, cv2.COLOR_RGB2BGR),
    "bgra8": (np.uint8, 4, cv2.COLOR_BGRA2BGR),
    "rgba8": (np.uint8, 4, cv2.COLOR_RGBA2BGR),
    "bayer_rggb8": (np.uint8, 1, cv2.COLOR_BayerBG2BGR),
    "bayer_bggr8": (np.uint8, 1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": (np.uint8, 1, cv2.COLOR_BayerGR2BGR),
    "bayer_grbg8": (np.uint8, 1, cv2.COLOR_BayerGB2BGR),
    "yuv422": (np.uint8, 2, cv2.COLOR_YUV2BGR_UYVY),
    "uyvy": (np.uint8, 2, cv2.COLOR_YUV2BGR_UYVY),
    "yuyv": (np.uint8, 2, cv2.COLOR_YUV2BGR_YUYV),
    "yuv422_yuy2": (np.uint8, 2, cv2.COLOR_YUV2BGR_YUYV),
}

#: JPEG decoders scale by 1/2, 1/4 and 1/8 while decoding (the DCT does it), far cheaper than full decodes
_REDUCED_FLAGS = {2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


def raw_pixels_to_array(raw: RawPixels, source=None) -> np.ndarray:
    """Raw ``sensor_msgs/Image`` pixels -> (H, W) gray or (H, W, 3) BGR array (uint8, or uint16 for mono16)."""
    encoding = raw.encoding.lower()
    if encoding not in _RAW_ENCODINGS:
        raise CaalError(f"image encoding {raw.encoding!r} is not supported (known: {', '.join(sorted(_RAW_ENCODINGS))})", source)
    dtype, channels, conversion = _RAW_ENCODINGS[encoding]
    dtype = np.dtype(dtype).newbyteorder(">" if raw.big_endian else "<")
    row_bytes = raw.width * channels * dtype.itemsize
    buffer = np.frombuffer(raw.data, dtype=np.uint8)
    if raw.step < row_bytes or len(buffer) < raw.step * raw.height or raw.height <= 0 or raw.width <= 0:
        raise CaalError(f"image data ({len(buffer)} bytes, step {raw.step}) does not hold {raw.height}x{raw.width} {raw.encoding}", source)
    rows = buffer[: raw.step * raw.height].reshape(raw.height, raw.step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(raw.height, raw.width, channels).astype(dtype.newbyteorder("="))
    if conversion is not None:
        return cv2.cvtColor(pixels, conversion)
    return pixels[..., 0] if channels == 1 else pixels


@dataclass(eq=False)
class CameraImage:
    """One camera image, decoded only when asked.

    Exactly one of ``path`` (an image file), ``encoded`` (JPEG/PNG/... bytes, as
    ``sensor_msgs/CompressedImage`` carries them) or ``raw`` (uncompressed pixels) is set.

    Attributes
    ----------
    frame_id : id of the image: a file stem, or the header stamp in integer ns (masks are named after it)
    stamp_ns : time stamp in integer ns, or None
    """

    frame_id: str
    stamp_ns: int | None
    path: Path | None = None
    encoded: bytes | None = None
    raw: RawPixels | None = None
    source: str | None = None

    @property
    def where(self) -> str:
        """The file, or the message, for error messages."""
        return str(self.path) if self.path is not None else (self.source or f"image {self.frame_id}")

    def _bytes(self) -> np.ndarray:
        if self.encoded is not None:
            return np.frombuffer(self.encoded, dtype=np.uint8)
        if self.path is None or not Path(self.path).is_file():
            raise CaalError("image not found", self.where)
        return np.fromfile(str(self.path), dtype=np.uint8)

    def _decode(self, flag: int) -> np.ndarray:
        data = self._bytes()
        if data[:2].tobytes() == b"\xff\xd8":  # a JPEG: libjpeg's complaints say it is damaged
            image, damage = _decode_jpeg(data, flag)
            if damage:
                raise UnreadableImage(f"corrupt JPEG (libjpeg: {damage})", self.where)
        else:
            image = cv2.imdecode(data, flag) if data.size else None
        if image is None:
            raise UnreadableImage("image cannot be decoded", self.where)
        return image

    def gray(self, reduction: int = 1) -> np.ndarray:
        """(H / reduction, W / reduction) uint8 grayscale; ``reduction`` 1, 2, 4 or 8.

        Encoded JPEGs decode straight at the reduced size; other images are decoded, then shrunk.
        """
        if self.raw is not None:
            image = raw_pixels_to_array(self.raw, self.where)
            if image.dtype != np.uint8:
                image = (image >> 8).astype(np.uint8)
            if image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        else:
            image = self._decode(_REDUCED_FLAGS.get(reduction, cv2.IMREAD_GRAYSCALE))
            if reduction in _REDUCED_FLAGS:
                return image
        if reduction > 1:
            return cv2.resize(image, (image.shape[1] // reduction, image.shape[0] // reduction), interpolation=cv2.INTER_AREA)
        return image

    def bgr(self) -> np.ndarray:
        """(H, W, 3) uint8 BGR."""
        if self.raw is not None:
            image = raw_pixels_to_array(self.raw, self.where)
            if image.dtype != np.uint8:
                image = (image >> 8).astype(np.uint8)
            return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image
        return self._decode(cv2.IMREAD_COLOR)

    def size(self) -> tuple[int, int]:
        """(width, height), from the file header only (no decode)."""
        if self.raw is not None:
            return int(self.raw.width), int(self.raw.height)
        import io

        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(io.BytesIO(self.encoded) if self.encoded is not None else self.path) as image:
                return image.size
        except FileNotFoundError as exc:
            raise CaalError("image not found", self.where) from exc
        except (OSError, UnidentifiedImageError) as exc:
            raise CaalError("image header cannot be read", self.where) from exc


@dataclass(eq=False)
class CameraModel:
    """Pinhole camera with a ROS camera_info distortion model.

    Attributes
    ----------
    camera_matrix : (3, 3) K in px
    dist_coeffs : (D,) distortion coefficients: plumb_bob k1 k2 p1 p2 [k3], rational_polynomial
        k1 k2 p1 p2 k3 k4 k5 k6, equidistant (fisheye) k1 k2 k3 k4
    width_px, height_px : image size; 0 when unknown (a data-set frame without its image)
    name : camera_name
    distortion_model : "plumb_bob", "rational_polynomial" or "equidistant"
    intrinsics_sigma : 1-sigma of some of :attr:`parameter_names` (fx, fy, cx, cy in px; k1 ... unitless), when the calibration
        that produced the model states them (camera.yaml ``intrinsics_sigma``); None when unknown
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    width_px: int
    height_px: int
    name: str = "camera"
    distortion_model: str = "plumb_bob"
    intrinsics_sigma: dict | None = None

    def __post_init__(self):
        self.camera_matrix = np.asarray(self.camera_matrix, dtype=np.float64).reshape(3, 3)
        self.dist_coeffs = np.asarray(self.dist_coeffs, dtype=np.float64).reshape(-1)
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"unknown distortion model {self.distortion_model!r} (known: {', '.join(DISTORTION_MODELS)})")
        if len(self.dist_coeffs) not in DISTORTION_MODELS[self.distortion_model]:
            raise ValueError(f"{self.distortion_model} takes {' or '.join(map(str, DISTORTION_MODELS[self.distortion_model]))} coefficients, got {len(self.dist_coeffs)}")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in px."""
        return int(self.width_px), int(self.height_px)

    @property
    def is_fisheye(self) -> bool:
        return self.distortion_model == "equidistant"

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """fx, fy, cx, cy, then the distortion coefficients' names (k1 k2 p1 p2 k3 for plumb_bob)."""
        return ("fx", "fy", "cx", "cy") + DISTORTION_NAMES[self.distortion_model][: len(self.dist_coeffs)]

    @property
    def parameters(self) -> np.ndarray:
        """(4 + D,) fx, fy, cx, cy (px) and the distortion coefficients, in :attr:`parameter_names` order."""
        K = self.camera_matrix
        return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], self.dist_coeffs])

    def with_parameters(self, values: np.ndarray, intrinsics_sigma: dict | None = None) -> "CameraModel":
        """A copy with :attr:`parameters` replaced by ``values`` (4 + D,) (the skew stays) and the given sigmas."""
        values = np.asarray(values, dtype=float)
        K = self.camera_matrix.copy()
        K[0, 0], K[1, 1], K[0, 2], K[1, 2] = values[:4]
        return CameraModel(K, values[4:], self.width_px, self.height_px, self.name, self.distortion_model, intrinsics_sigma)

    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> distorted pixels (N, 2) with this model (OpenCV's projection)."""
        points = np.ascontiguousarray(points_cam_m, dtype=np.float64).reshape(-1, 1, 3)
        if len(points) == 0:
            return np.zeros((0, 2))
        zero = np.zeros(3)
        if self.is_fisheye:
            pixels, _ = cv2.fisheye.projectPoints(points, zero, zero, self.camera_matrix, self.dist_coeffs)
        else:  # OpenCV's projection without its Jacobians: the same pixels, bit for bit
            return project_camera_points(points, self.camera_matrix, self.dist_coeffs)
        return pixels.reshape(-1, 2)

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> normalised undistorted coordinates (N, 2) on the z = 1 plane."""
        pixels = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if len(pixels) == 0:
            return np.zeros((0, 2))
        if self.is_fisheye:
            return cv2.fisheye.undistortPoints(pixels, self.camera_matrix, self.dist_coeffs).reshape(-1, 2)
        return undistort_pixels(pixels, self.camera_matrix, self.dist_coeffs)


class UnreadableImage(CaalError):
    """An image file or message that cannot be decoded (truncated, corrupt): a batch skips and lists it."""


#: what libjpeg writes to stderr (fd 2) for damaged data, which OpenCV does not turn into an error
_LIBJPEG_DAMAGE = (b"Corrupt JPEG data", b"Premature end of JPEG file", b"Invalid JPEG", b"Bogus", b"Huffman", b"Not a JPEG")
#: libjpeg's messages go to fd 2: one decode at a time redirects it (per process: a forked worker makes its own pipe)
_JPEG_LOCK = threading.Lock()
_JPEG_PIPE: dict[int, tuple[int, int]] = {}


def _decode_jpeg(data: np.ndarray, flag: int) -> tuple[np.ndarray | None, str | None]:
    """``cv2.imdecode`` of a JPEG with libjpeg's stderr lines caught: (image, the first damage line or None).
    Lines that are not libjpeg's (another thread's output in the same moment) are passed on to stderr."""
    with _JPEG_LOCK:
        pid = os.getpid()
        if pid not in _JPEG_PIPE:
            read_end, write_end = os.pipe()
            os.set_blocking(read_end, False)
            _JPEG_PIPE[pid] = (read_end, write_end)
        read_end, write_end = _JPEG_PIPE[pid]
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(write_end, 2)
            image = cv2.imdecode(data, flag)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured = b""
        with contextlib.suppress(BlockingIOError):
            while chunk := os.read(read_end, 65536):
                captured += chunk
    damage = [line for line in captured.splitlines() if any(word in line for word in _LIBJPEG_DAMAGE)]
    other = [line for line in captured.splitlines() if line not in damage]
    if other:
        os.write(2, b"\n".join(other) + b"\n")
    return image, damage[0].decode("utf-8", "replace").strip() if damage else None


@dataclass(eq=False)
class RigCalibration:
    """A radar-camera rig: the camera model and ``T_cam_radar`` (radar points -> camera frame).

    Attributes
    ----------
    camera : CameraModel, or None while only ``T_cam_radar`` is known (a hand-written extrinsics.yaml)
    T_cam_radar : (4, 4) ``p_cam = R p_radar + t``
    covariance : (6, 6) rotation about the camera axes [rad] then translation [m], or None
    source : the folder or file it was read from
    time_offset_s : ``t_camera = t_radar_stamp + time_offset_s`` (0 when the calibration did not estimate it)
    """

    camera: CameraModel | None
    T_cam_radar: np.ndarray
    covariance: np.ndarray | None = None
    source: Path | None = None
    time_offset_s: float = 0.0

    def __post_init__(self):
        from caal.geometry import rigid_transform_problem

        problem = rigid_transform_problem(self.T_cam_radar)
        if problem is not None:
            raise CaalError(f"T_cam_radar is not a rigid transform: {problem}", self.source)


@dataclass(frozen=True)
class PoseWindow:
    """A static target pose: every image and scan stamped in [start_ns, end_ns] belongs to it."""

    pose_id: str
    start_ns: int
    end_ns: int


@dataclass(eq=False)
class LabelingFrame:
    """One radar scan and what labeling needs with it.

    Attributes
    ----------
    frame_id : id of the labels (``LABELS/<frame_id>.label``): the scan's id
    scan : the radar scan
    rig : the calibration to project it with
    image_id : id of the paired image (``MASKS/<image_id>.json``)
    image_size : (width, height) of the paired image, or None when it is not known
    image : the paired image (for pictures), or None
    boxes : ground-truth 3D boxes in the radar frame (empty when the data set has none)
    """

    frame_id: str
    scan: RadarScan
    rig: RigCalibration
    image_id: str
    image_size: tuple[int, int] | None = None
    image: CameraImage | None = None
    boxes: list = field(default_factory=list)

    @property
    def num_points(self) -> int:
        return self.scan.num_points
