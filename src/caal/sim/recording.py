"""A continuous calibration recording: the target held still at each pose and carried between them.

The rig, the target placements and the static scene are drawn exactly as :mod:`caal.sim.calibration_session`
draws them for the same seed, so a recording and a session of one seed share their truth. The camera
runs at its frame rate (30 Hz) and the radar at its own (15 Hz) over the whole recording; between
holds the board moves along a smooth path (position and orientation interpolated), and the radar sees
the moving reflector with its Doppler velocity. Exposure drifts slowly, as auto-exposure does; on request
each image also gets its own focus (blur) and noise level, and people or cars cross the view (in front of
the background, behind the board).
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Iterator

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from caal.geometry import invert_transform, make_transform, transform_points
from caal.sim.calibration_session import START_NS, SessionSpec, read_backdrop
from caal.sim.camera_render import SceneRenderer
from caal.sim.radar_scene import make_static_scene, simulate_radar_frame
from caal.sim.rig import make_rig
from caal.sim.target_poses import TargetPlacement, place_targets

#: stamp jitter of the camera and the radar, ns (drivers stamp on arrival)
_STAMP_JITTER_NS = 1_000_000
#: the radar's first scan comes this long after the camera's first image, ns
_RADAR_PHASE_NS = 7_000_000


@dataclass
class RecordingSpec:
    """A continuous recording of ``session.num_poses`` poses: hold, move, hold, ..."""

    session: SessionSpec = field(default_factory=SessionSpec)
    #: how long the target is held still at each pose, s
    hold_s: float = 1.0
    #: how long carrying it to the next pose takes, s
    move_s: float = 0.6
    #: per-frame standard deviation of the log exposure (a random walk, as auto-exposure drifts)
    exposure_walk: float = 0.004
    #: the radar's clock against the camera's, s: a scan captured at camera time t is stamped
    #: t - time_offset_s (DESIGN.md: t_camera = t_radar_stamp + time_offset_s)
    time_offset_s: float = 0.0
    #: each image's blur sigma is drawn from this range (autofocus hunting), px; equal ends: one focus
    blur_sigma_px: tuple[float, float] = (0.75, 0.75)
    #: each image's noise is scaled by a factor drawn from this range (gain changes)
    noise_scale: tuple[float, float] = (1.0, 1.0)
    #: people or cars that cross the view during the recording, never occluding the board
    distractors: int = 0


@dataclass
class RecordingEvent:
    """One message of the recording: an image (BGR) or a radar scan (N, 5) with its truth tags."""

    kind: str  # "image" or "radar"
    stamp_ns: int
    image_bgr: np.ndarray | None = None
    #: the image JPEG-encoded, when the producer encoded it already
    jpeg: bytes | None = None
    radar_frame: np.ndarray | None = None
    radar_sources: np.ndarray | None = None


#: blur sigmas an image may take within RecordingSpec.blur_sigma_px (each needs its own processed background)
_BLUR_LEVELS = 4


@dataclass
class Distractor:
    """A person or car crossing the view at constant speed, two-toned (a shirt and trousers, a body and wheels)."""

    center_v_px: float
    size_px: tuple[float, float]  # (width, height)
    speed_px_s: float
    start_u_px: float
    colours: tuple[float, float]  # gamma-encoded grey levels of the upper and lower half

    @staticmethod
    def draw(rng: np.random.Generator, width: int, height: int) -> "Distractor":
        person = rng.random() < 0.5
        size = (rng.uniform(40, 80), rng.uniform(140, 260)) if person else (rng.uniform(220, 420), rng.uniform(90, 160))
        speed = rng.uniform(60, 160) if person else rng.uniform(250, 600)
        return Distractor(rng.uniform(0.45, 0.85) * height, size, speed * rng.choice([-1.0, 1.0]), rng.uniform(0, width), tuple(rng.uniform(20, 220, 2)))

    def paint(self, frame: np.ndarray, t_s: float, board_mask: np.ndarray | None) -> None:
        """Draw into ``frame`` (H, W, 3) float32 at time ``t_s``, except where ``board_mask`` is set."""
        height, width = frame.shape[:2]
        w, h = self.size_px
        span = width + 2 * w
        u = (self.start_u_px + self.speed_px_s * t_s) % span - w
        u0, u1 = int(max(u - w / 2, 0)), int(min(u + w / 2 + 1, width))
        v0, v1 = int(max(self.center_v_px - h / 2, 0)), int(min(self.center_v_px + h / 2 + 1, height))
        if u1 <= u0 or v1 <= v0:
            return
        shape = np.zeros((v1 - v0, u1 - u0), np.uint8)
        cv2.ellipse(shape, (int(round(u - u0)), int(round(self.center_v_px - v0))), (int(w / 2), int(h / 2)), 0, 0, 360, 1, -1)
        if board_mask is not None:
            shape[board_mask[v0:v1, u0:u1]] = 0
        rows = np.arange(v0, v1)[:, None] < self.center_v_px
        colour = np.where(rows, self.colours[0], self.colours[1]).astype(np.float32)
        region = frame[v0:v1, u0:u1]
        inside = shape.astype(bool)
        region[inside] = np.broadcast_to(colour, inside.shape)[inside][:, None]


def _smoothstep(tau: float) -> float:
    return tau * tau * (3.0 - 2.0 * tau)


class TargetPath:
    """The board's pose over time: still during each hold, moved smoothly between holds."""

    def __init__(self, placements: list[TargetPlacement], spec: RecordingSpec, T_radar_cam: np.ndarray, offset_m: float):
        self.placements = placements
        self.period_s = spec.hold_s + spec.move_s
        self.hold_s, self.move_s = spec.hold_s, spec.move_s
        self.T_radar_cam = T_radar_cam
        self.offset_m = offset_m
        self.duration_s = (len(placements) - 1) * self.period_s + spec.hold_s

    def pose_at(self, t_s: float) -> tuple[TargetPlacement, bool]:
        """The placement at time ``t_s`` and whether the board is still then."""
        k = min(int(t_s // self.period_s), len(self.placements) - 1)
        within = t_s - k * self.period_s
        if within <= self.hold_s or k == len(self.placements) - 1:
            return self.placements[k], True
        tau = _smoothstep(min((within - self.hold_s) / self.move_s, 1.0))
        a, b = self.placements[k].T_cam_board, self.placements[k + 1].T_cam_board
        rotation = Slerp([0.0, 1.0], Rotation.from_matrix([a[:3, :3], b[:3, :3]]))(tau).as_matrix()
        T_cam_board = make_transform(rotation, (1 - tau) * a[:3, 3] + tau * b[:3, 3])
        apex_cam = transform_points(T_cam_board, np.array([[0.0, 0.0, self.offset_m]]))[0]
        return TargetPlacement(T_cam_board, transform_points(self.T_radar_cam, apex_cam[None])[0]), False

    def apex_velocity_radar(self, t_s: float, dt_s: float = 1e-3) -> np.ndarray:
        """(3,) the apex's velocity in the radar frame, m/s (central difference)."""
        before, _ = self.pose_at(max(t_s - dt_s, 0.0))
        after, _ = self.pose_at(min(t_s + dt_s, self.duration_s))
        return (after.apex_radar_m - before.apex_radar_m) / (2 * dt_s)

    def window_ns(self, k: int) -> tuple[int, int]:
        start = START_NS + int(round(k * self.period_s * 1e9))
        return start, start + int(round(self.hold_s * 1e9))


class Recording:
    """A simulated continuous recording: ``rig``, ``target``, ``truth`` and the time-ordered :meth:`events`."""

    def __init__(self, seed: int, spec: RecordingSpec | None = None):
        self.spec = spec or RecordingSpec()
        session = self.spec.session
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        # the same draws in the same order as simulate_calibration_session: same rig, poses and scene
        self.rig = make_rig(self.rng, session.radar, session.camera)
        self.target = session.target
        self.placements = place_targets(self.rig, self.target, session.num_poses, self.rng, session.range_m, session.max_tilt_deg)
        self.scene = make_static_scene(self.rig, self.rng, session.scene)
        self.renderer = SceneRenderer(self.rig, self.rng, read_backdrop(session))
        self.path = TargetPath(self.placements, self.spec, invert_transform(self.rig.T_cam_radar), self.target.reflector_offset_m)

    def truth(self) -> dict:
        """The recording's truth: ``T_cam_radar`` and each pose's window, board pose and apex."""
        poses = []
        for k, placement in enumerate(self.placements):
            start, end = self.path.window_ns(k)
            poses.append({"pose_id": f"{k:03d}", "start_ns": start, "end_ns": end, "apex_radar_m": placement.apex_radar_m.tolist(), "T_cam_board": placement.T_cam_board.tolist()})
        return {"seed": self.seed, "T_cam_radar": self.rig.T_cam_radar.tolist(), "poses": poses, "hold_s": self.spec.hold_s, "move_s": self.spec.move_s,
                "time_offset_s": float(self.spec.time_offset_s)}

    def stamps(self) -> list[tuple[str, int, float]]:
        """(kind, stamp_ns, capture time s on the camera's clock) of every image and scan, in stamp order."""
        rng = np.random.default_rng(self.seed + 1)  # stamps do not consume the scene's draws
        duration = self.path.duration_s
        session = self.spec.session
        events = []
        for kind, rate, phase in (("image", session.camera.frame_rate_hz, 0), ("radar", session.radar.frame_rate_hz, _RADAR_PHASE_NS)):
            count = int(duration * rate) + 1
            for j in range(count):
                t_ns = phase + int(round(j * 1e9 / rate)) + int(rng.integers(-_STAMP_JITTER_NS, _STAMP_JITTER_NS + 1))
                t_ns = max(t_ns, 0)
                if t_ns / 1e9 <= duration:
                    clock_ns = int(round(self.spec.time_offset_s * 1e9)) if kind == "radar" else 0
                    events.append((kind, START_NS + t_ns - clock_ns, t_ns / 1e9))
        return sorted(events, key=lambda e: e[1])

    def events(self, workers: int = 1, jpeg_quality: int | None = None) -> Iterator[RecordingEvent]:
        """Every image and radar scan, in stamp order (rendered on the fly: memory stays flat).

        ``workers`` > 1 renders the images in that many threads, a few ahead of the one yielded (OpenCV and
        numpy release the GIL); every random draw is made here, in the same order, so the events are the
        same. ``jpeg_quality``: images come JPEG-encoded (``jpeg``, no ``image_bgr``), encoded in those threads.
        """
        if workers <= 1:
            for item in self._event_stream(jpeg_quality):
                yield item() if callable(item) else item
            return
        pending: deque = deque()
        with ThreadPoolExecutor(max_workers=workers) as pool:
            try:
                for item in self._event_stream(jpeg_quality):
                    pending.append(pool.submit(item) if callable(item) else item)
                    while pending and (not isinstance(pending[0], Future) or len(pending) > 2 * workers):
                        head = pending.popleft()
                        yield head.result() if isinstance(head, Future) else head
                while pending:
                    head = pending.popleft()
                    yield head.result() if isinstance(head, Future) else head
            finally:  # a consumer that stops early does not wait for frames nobody will read
                for job in pending:
                    if isinstance(job, Future):
                        job.cancel()

    def _event_stream(self, jpeg_quality: int | None):
        """:meth:`events` in order: radar events, and for images a call that renders one (its draws made already)."""
        session = self.spec.session
        rng = self.rng
        # focus, noise and passers-by draw from their own generator: the scene's draws stay as without them
        looks = np.random.default_rng([self.seed, 3])
        low, high = self.spec.blur_sigma_px
        levels = np.linspace(low, high, _BLUR_LEVELS) if high > low else np.array([low])
        self.renderer.prepare_video(rng, blur_sigma=float(levels[0]), blur_levels=tuple(levels))
        camera = session.camera
        walkers = [Distractor.draw(looks, camera.width_px, camera.height_px) for _ in range(self.spec.distractors)]
        exposure = rng.uniform(0.8, 1.2)
        light = rng.uniform(0.9, 1.1)
        for kind, stamp, t_s in self.stamps():
            placement, still = self.path.pose_at(t_s)
            if kind == "image":
                exposure = float(np.clip(exposure * np.exp(rng.normal(0.0, self.spec.exposure_walk)), 0.6, 1.4))
                blur = float(levels[looks.integers(len(levels))]) if len(levels) > 1 else None
                noise = float(looks.uniform(*self.spec.noise_scale)) if self.spec.noise_scale[1] > self.spec.noise_scale[0] else self.spec.noise_scale[0]

                def overlay(frame, board_mask, t_s=t_s):
                    for walker in walkers:
                        walker.paint(frame, t_s, board_mask)

                noise_offset = tuple(rng.integers(0, self.renderer.video_margin, 2))

                def render(stamp=stamp, placement=placement, exposure=exposure, blur=blur, noise=noise, overlay=overlay, noise_offset=noise_offset):
                    image = self.renderer.render_video_frame(placement, self.target, None, exposure, light, blur, noise, overlay if walkers else None,
                                                             noise_offset)
                    if jpeg_quality is None:
                        return RecordingEvent("image", stamp, image_bgr=image)
                    return RecordingEvent("image", stamp, jpeg=encode_jpeg(image, jpeg_quality))

                yield render
            else:
                velocity = None if still else self.path.apex_velocity_radar(t_s)
                frame, sources = simulate_radar_frame(self.rig, placement, self.scene, session.scene, rng, velocity)
                yield RecordingEvent("radar", stamp, radar_frame=frame, radar_sources=sources)


def encode_jpeg(image_bgr: np.ndarray, quality: int) -> bytes:
    ok, data = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return data.tobytes()
