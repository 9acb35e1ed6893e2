"""Camera images of the calibration scene, rendered through the real lens model.

Rays for every pixel come from OpenCV's undistortion of the simulated camera, so the board is drawn
with exactly the distortion that camera.yaml states. The board is anti-aliased by 4x4 supersampling
of the analytic checkerboard; the image then gets optical blur, vignetting, exposure changes, shot +
read noise and 8-bit quantisation; the caller writes it as JPEG, adding compression artefacts.
"""

from __future__ import annotations

import cv2
import numpy as np

from caal.geometry import invert_transform, project_points, transform_points, undistort_pixels
from caal.io.target import TargetSpec
from caal.sim.rig import Rig
from caal.sim.target_poses import TargetPlacement

SUPERSAMPLE = 4
PAPER_WHITE, PRINT_BLACK = 0.82, 0.05
#: resolution of a ChArUco board's texture, px per m (a marker bit of a few mm gets several pixels)
_CHARUCO_TEXTURE_PX_PER_M = 4000.0


def _value_noise(shape: tuple[int, int], cells: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Smooth random field in [0, 1] (shape), from a coarse random grid upsampled with cubic interpolation."""
    coarse = rng.uniform(0.0, 1.0, size=cells).astype(np.float32)
    return np.clip(cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


class SceneRenderer:
    """Renders the static background once per session and composites a target for each pose."""

    def __init__(self, rig: Rig, rng: np.random.Generator, backdrop_bgr: np.ndarray | None = None):
        """``backdrop_bgr`` (h, w, 3) uint8: a photograph to use as the static scene (scaled to cover the
        frame and centre-cropped) instead of the procedural street; None draws the procedural one."""
        self.rig = rig
        camera = rig.camera
        height, width = camera.height_px, camera.width_px
        grid_u, grid_v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        pixels = np.stack([grid_u.ravel(), grid_v.ravel()], axis=1)
        #: (H, W, 2) float32 normalised undistorted coordinates of each pixel centre
        self.rays = undistort_pixels(pixels, camera.camera_matrix, camera.dist_coeffs).reshape(height, width, 2).astype(np.float32)
        radius2 = ((grid_u - width / 2) ** 2 + (grid_v - height / 2) ** 2) / (width / 2) ** 2
        self.vignette = (1.0 - 0.25 * radius2).astype(np.float32)[..., None]
        self.background = self._background(rng) if backdrop_bgr is None else self._photo_background(backdrop_bgr)

    def _photo_background(self, photo_bgr: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 linear BGR from an 8-bit photograph, scaled to cover the frame, centre-cropped."""
        height, width = self.rays.shape[:2]
        if photo_bgr.ndim != 3 or photo_bgr.shape[2] != 3:
            raise ValueError(f"a backdrop must be an (h, w, 3) BGR image, got shape {photo_bgr.shape}")
        scale = max(width / photo_bgr.shape[1], height / photo_bgr.shape[0])
        size = (max(width, int(np.ceil(photo_bgr.shape[1] * scale))), max(height, int(np.ceil(photo_bgr.shape[0] * scale))))
        resized = cv2.resize(photo_bgr, size, interpolation=cv2.INTER_CUBIC if scale > 1 else cv2.INTER_AREA)
        top, left = (size[1] - height) // 2, (size[0] - width) // 2
        crop = resized[top : top + height, left : left + width].astype(np.float32) / 255.0
        # undo the photo's gamma: render() applies exposure and vignetting in linear light and encodes again
        return np.power(crop, 2.2).astype(np.float32)

    def _background(self, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) float32 linear BGR: sky with clouds, paved ground, building facades with windows."""
        rig = self.rig
        height, width = self.rays.shape[:2]
        T_radar_cam = invert_transform(rig.T_cam_radar)
        dirs_cam = np.concatenate([self.rays.reshape(-1, 2), np.ones((height * width, 1), np.float32)], axis=1)
        dirs = dirs_cam @ T_radar_cam[:3, :3].T.astype(np.float32)  # ray directions in the radar frame
        origin = T_radar_cam[:3, 3]
        ground_z = -rig.radar.height_above_ground_m
        image = np.zeros((height * width, 3), np.float32)

        # sky: brighter towards the horizon, with clouds
        elevation = np.arctan2(dirs[:, 2], np.hypot(dirs[:, 0], dirs[:, 1]))
        clouds = _value_noise((height, width), (6, 12), rng).ravel() * _value_noise((height, width), (18, 36), rng).ravel()
        sky_blue = np.array([0.85, 0.62, 0.45], np.float32)
        sky = sky_blue + (1 - sky_blue) * np.exp(-np.clip(elevation, 0, None) / 0.25)[:, None] * 0.8
        image[:] = np.clip(sky + clouds[:, None] * 0.6, 0, 1)
        depth = np.full(height * width, np.inf, np.float32)

        # ground: staggered paving bricks, contrast fading with distance (no aliasing far away)
        with np.errstate(divide="ignore", invalid="ignore"):
            s_ground = (ground_z - origin[2]) / dirs[:, 2]
        hit = (dirs[:, 2] < 0) & (s_ground > 0) & (s_ground < 200)
        gx = origin[0] + s_ground[hit] * dirs[hit, 0]
        gy = origin[1] + s_ground[hit] * dirs[hit, 1]
        row = np.floor(gx / 0.1)
        col = np.floor(gy / 0.2 + 0.5 * (row % 2))
        fx_local = gx / 0.1 - row
        fy_local = gy / 0.2 + 0.5 * (row % 2) - col
        mortar = (np.minimum(fx_local, 1 - fx_local) < 0.08) | (np.minimum(fy_local, 1 - fy_local) < 0.04)
        brick_shade = (np.sin(row * 12.9898 + col * 78.233) * 43758.5453) % 1.0
        footprint = s_ground[hit] / rig.camera.camera_matrix[0, 0]
        contrast = np.exp(-footprint / 0.01).astype(np.float32)
        base = np.array([0.33, 0.36, 0.40], np.float32)
        value = 1.0 + contrast * (0.25 * (brick_shade - 0.5) - 0.35 * mortar)
        image[hit] = base * value[:, None].astype(np.float32)
        depth[hit] = s_ground[hit]

        # buildings: facades facing the radar, with a grid of dark windows
        for _ in range(3):
            facade_x = rng.uniform(22.0, 45.0)
            y0 = rng.uniform(-35.0, 20.0)
            y1 = y0 + rng.uniform(10.0, 25.0)
            top = ground_z + rng.uniform(6.0, 15.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                s_wall = (facade_x - origin[0]) / dirs[:, 0]
            wy = origin[1] + s_wall * dirs[:, 1]
            wz = origin[2] + s_wall * dirs[:, 2]
            hit = (s_wall > 0) & (s_wall < depth) & (wy > y0) & (wy < y1) & (wz > ground_z) & (wz < top)
            colour = rng.uniform(0.25, 0.7, 3).astype(np.float32)
            window = ((wy[hit] - y0) % 3.0 > 0.9) & ((wy[hit] - y0) % 3.0 < 2.1) & ((wz[hit] - ground_z) % 3.0 > 1.0) & (
                (wz[hit] - ground_z) % 3.0 < 2.4
            )
            image[hit] = colour
            image[np.flatnonzero(hit)[window]] = np.array([0.12, 0.10, 0.09], np.float32)
            depth[hit] = s_wall[hit]
        return image.reshape(height, width, 3)

    def _stand_pixels(self, placement: TargetPlacement, target: TargetSpec) -> tuple[np.ndarray, int]:
        """Pixels (12, 2) along the pole from the board's lower edge to the ground, and its thickness in px."""
        rig = self.rig
        T_radar_board = invert_transform(rig.T_cam_radar) @ placement.T_cam_board
        top_radar = transform_points(T_radar_board, np.array([[0.0, target.board_size_m[1] / 2, 0.03]]))[0]
        ground_z = -rig.radar.height_above_ground_m
        samples = np.array([[top_radar[0], top_radar[1], z] for z in np.linspace(top_radar[2], ground_z, 12)])
        samples_cam = transform_points(rig.T_cam_radar, samples)
        pixels = project_points(samples_cam, rig.camera.camera_matrix, rig.camera.dist_coeffs)
        return pixels, max(1, int(round(0.03 * rig.camera.camera_matrix[0, 0] / samples_cam[0, 2])))

    def _draw_stand(self, image: np.ndarray, placement: TargetPlacement, target: TargetSpec, origin=(0, 0)) -> None:
        """A dark pole from the board's lower edge to the ground; ``image`` starts at ``origin`` (u, v) of the frame."""
        pixels, thickness = self._stand_pixels(placement, target)
        pixels = pixels - np.asarray(origin, dtype=float)
        cv2.polylines(image, [np.round(pixels * 16).astype(np.int32)], False, (0.1, 0.1, 0.12), thickness, cv2.LINE_AA, shift=4)

    def _board_outline_pixels(self, placement: TargetPlacement, target: TargetSpec) -> np.ndarray:
        """Pixels (36, 2) along the board's edges."""
        camera = self.rig.camera
        half_w, half_h = target.board_size_m[0] / 2, target.board_size_m[1] / 2
        edge = np.linspace(-1, 1, 9)
        outline = np.concatenate(
            [np.stack([edge * half_w, np.full(9, sy * half_h)], 1) for sy in (-1, 1)]
            + [np.stack([np.full(9, sx * half_w), edge * half_h], 1) for sx in (-1, 1)]
        )
        outline_cam = transform_points(placement.T_cam_board, np.column_stack([outline, np.zeros(len(outline))]))
        return project_points(outline_cam, camera.camera_matrix, camera.dist_coeffs)

    def _composite_board(self, image: np.ndarray, placement: TargetPlacement, target: TargetSpec, light: float, origin=(0, 0)) -> None:
        """Draw the board with 4x4 supersampling of the analytic checkerboard; ``image`` starts at ``origin`` (u, v)."""
        camera = self.rig.camera
        half_w, half_h = target.board_size_m[0] / 2, target.board_size_m[1] / 2
        pixels = self._board_outline_pixels(placement, target)
        u0, v0 = np.maximum(np.floor(pixels.min(axis=0)).astype(int) - 2, 0)
        u1, v1 = np.minimum(np.ceil(pixels.max(axis=0)).astype(int) + 3, [camera.width_px, camera.height_px])
        offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
        sub_u = (np.arange(u0, u1)[:, None] + offsets[None]).ravel().astype(np.float32)
        sub_v = (np.arange(v0, v1)[:, None] + offsets[None]).ravel().astype(np.float32)
        map_u, map_v = np.meshgrid(sub_u, sub_v)
        rays = cv2.remap(self.rays, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        dirs = np.concatenate([rays, np.ones(rays.shape[:2] + (1,), np.float32)], axis=2).astype(np.float64)
        R_cam_board, center = placement.T_cam_board[:3, :3], placement.T_cam_board[:3, 3]
        normal = R_cam_board[:, 2]
        s = (normal @ center) / (dirs @ normal)
        local = (dirs * s[..., None] - center) @ R_cam_board  # board-frame coordinates of the hit point
        bx, by = local[..., 0], local[..., 1]
        inside = (s > 0) & (np.abs(bx) <= half_w) & (np.abs(by) <= half_h)
        cols, rows = target.inner_corners
        sq = target.square_size_m
        if target.is_charuco:
            # the printed ChArUco pattern as a texture (OpenCV draws it), sampled at each sub-pixel's board point
            texture, per_m = self._charuco_texture(target)
            u = ((bx + (cols + 1) * sq / 2) * per_m - 0.5).astype(np.float32)
            v = ((by + (rows + 1) * sq / 2) * per_m - 0.5).astype(np.float32)
            albedo = cv2.remap(texture, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=PAPER_WHITE) * inside
        else:
            ix = np.floor((bx + (cols + 1) * sq / 2) / sq)
            iy = np.floor((by + (rows + 1) * sq / 2) / sq)
            in_pattern = (ix >= 0) & (ix <= cols) & (iy >= 0) & (iy <= rows)
            black = in_pattern & ((ix + iy) % 2 == 0)
            albedo = np.where(black, PRINT_BLACK, PAPER_WHITE) * inside
        view_cos = abs(normal @ (center / np.linalg.norm(center)))
        shade = light * (0.75 + 0.25 * view_cos)
        h, w = v1 - v0, u1 - u0
        coverage = inside.reshape(h, SUPERSAMPLE, w, SUPERSAMPLE).mean(axis=(1, 3)).astype(np.float32)
        board = (albedo * shade).reshape(h, SUPERSAMPLE, w, SUPERSAMPLE).mean(axis=(1, 3)).astype(np.float32)
        roi = image[v0 - origin[1] : v1 - origin[1], u0 - origin[0] : u1 - origin[0]]
        tint = np.array([1.0, 1.0, 0.97], np.float32)  # slightly warm white
        roi[:] = roi * (1 - coverage[..., None]) + board[..., None] * tint

    def _charuco_texture(self, target: TargetSpec) -> tuple[np.ndarray, float]:
        """(H, W) float32 albedo of the ChArUco pattern area and its pixels per metre (made once)."""
        cached = getattr(self, "_charuco", None)
        if cached is None or cached[0] is not target:
            cols, rows = target.inner_corners
            per_m = _CHARUCO_TEXTURE_PX_PER_M
            size = (int(round((cols + 1) * target.square_size_m * per_m)), int(round((rows + 1) * target.square_size_m * per_m)))
            printed = target.charuco_board().generateImage(size, marginSize=0, borderBits=1).astype(np.float32) / 255.0
            self._charuco = (target, PRINT_BLACK + (PAPER_WHITE - PRINT_BLACK) * printed, per_m)
        return self._charuco[1], self._charuco[2]

    # --- video: frames that share the background, rendered in ~1/6 of the time of render() ------------
    def prepare_video(self, rng: np.random.Generator, blur_sigma: float = 0.75, gain: float = 0.5, margin: int = 64,
                      blur_levels: tuple[float, ...] = ()) -> None:
        """Precompute what every frame of a continuous recording shares: the processed background and a noise pool.

        A video's frames differ in the board's pose, the exposure (slowly) and the noise; the background
        is blurred, vignetted and gamma-encoded once and scaled by ``exposure ** (1 / 2.2)`` per frame
        (exact where it does not clip), and the noise comes from a pool at random offsets.
        ``blur_levels``: further blur sigmas a frame may be rendered at (autofocus hunting), each with its
        own processed background.
        """
        height, width = self.background.shape[:2]
        self.video_blur_sigma = blur_sigma
        self.video_bases = {}
        for sigma in {float(blur_sigma), *map(float, blur_levels)}:
            linear = cv2.GaussianBlur(self.background, (0, 0), sigma) * self.vignette
            self.video_bases[sigma] = (255.0 * np.power(np.clip(linear, 0, 1), 1 / 2.2)).astype(np.float32)
        self.video_base = self.video_bases[float(blur_sigma)]
        self.video_sigma = np.sqrt(gain * self.video_base + 2.0**2).astype(np.float32)
        self.video_margin = margin
        self.noise_pool = rng.standard_normal((height + margin, width + margin, 3), dtype=np.float32)

    def render_video_frame(self, placement: TargetPlacement | None, target: TargetSpec, rng: np.random.Generator, exposure: float, light: float,
                           blur_sigma: float | None = None, noise_scale: float = 1.0, overlay=None, noise_offset=None) -> np.ndarray:
        """One 8-bit BGR frame (H, W, 3) of a video (after :meth:`prepare_video`); ``placement`` None: no target.

        ``blur_sigma``: one of the prepared blur levels (default: the video's); ``noise_scale`` multiplies
        the noise; ``overlay(frame, board_mask)`` draws on the gamma-encoded float frame before the noise
        (moving people or cars; ``board_mask`` (H, W) bool, or None without a target, is where the board
        covers them). ``noise_offset``: the (row, column) offset into the noise pool, already drawn from
        ``rng`` (then ``rng`` is not used: frames can be rendered in other threads); None draws it.
        """
        sigma = self.video_blur_sigma if blur_sigma is None else float(blur_sigma)
        height, width = self.background.shape[:2]
        frame = cv2.multiply(self.video_bases[sigma], exposure ** (1 / 2.2))
        board_mask = None
        if placement is not None:
            stand, thickness = self._stand_pixels(placement, target)
            outline = self._board_outline_pixels(placement, target)
            corners = np.vstack([outline, stand])
            pad = int(3 * sigma) + thickness + 4
            u0, v0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - pad, 0)
            u1, v1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + pad + 1, [width, height])
            if u1 > u0 and v1 > v0:
                linear = self.background[v0:v1, u0:u1] * exposure
                self._draw_stand(linear, placement, target, (u0, v0))
                self._composite_board(linear, placement, target, exposure * light, (u0, v0))
                linear = cv2.GaussianBlur(linear, (0, 0), sigma) * self.vignette[v0:v1, u0:u1]
                frame[v0:v1, u0:u1] = 255.0 * np.power(np.clip(linear, 0, 1), 1 / 2.2)
            if overlay is not None:
                board_mask = np.zeros((height, width), np.uint8)
                cv2.fillConvexPoly(board_mask, np.round(cv2.convexHull(outline.astype(np.float32))).astype(np.int32), 1)
                board_mask = board_mask.astype(bool)
        if overlay is not None:
            overlay(frame, board_mask)
        dv, du = rng.integers(0, self.video_margin, 2) if noise_offset is None else noise_offset
        noise = self.noise_pool[dv : dv + height, du : du + width]
        frame = cv2.add(frame, cv2.multiply(noise, self.video_sigma * noise_scale if noise_scale != 1.0 else self.video_sigma))
        return cv2.convertScaleAbs(cv2.max(frame, 0.0))

    def render(self, placement: TargetPlacement, target: TargetSpec, rng: np.random.Generator) -> np.ndarray:
        """One 8-bit BGR frame (H, W, 3) with the target at ``placement``."""
        exposure = rng.uniform(0.65, 1.35)
        image = self.background * exposure
        self._draw_stand(image, placement, target)
        self._composite_board(image, placement, target, light=exposure * rng.uniform(0.85, 1.15))
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.5, 1.0)) * self.vignette
        encoded = 255.0 * np.power(np.clip(image, 0, 1), 1 / 2.2)
        gain = rng.uniform(0.3, 0.8)  # shot noise variance per grey level
        noise = rng.standard_normal(encoded.shape, dtype=np.float32)
        encoded += noise * np.sqrt(gain * encoded + 2.0**2)
        return np.clip(encoded + 0.5, 0, 255).astype(np.uint8)
