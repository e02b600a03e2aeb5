"""A built-in synthetic forward-camera sequence with known motion (the embedded default).

A procedurally textured road plane (multi-octave value noise, deterministic in world
coordinates) is rendered by exact ray casting from a camera at a known height and pitch, moved
along a car-like trajectory (smoothly varying speed and yaw rate, chord-of-arc motions). No file
or network is needed; the same seed gives the same frames.
"""

from __future__ import annotations

import numpy as np

from egoga.datasets.base import CameraSpec, Dataset, Frame, LutSource, to_frame_image
from egoga.errors import ConfigError
from egoga.trajectory import T_vehicle_camera, compose_motions, invert_se3, level_mounting_rotation, se3_from_se2

#: Half-resolution KITTI-like camera (fx, fy, cx, cy at 620x188), 1.65 m high, pitched 0.02 rad down,
#: rigidly on a body that does not pitch as it accelerates (accel_scale 0), on a car that drives
#: circular arcs about the vehicle origin (:func:`car_motions`: lever arm 0, no crab angle). Its rendered
#: road is one exact plane, whose searched yaw (0.016 deg a pair) beats what its smooth texture gives the
#: tracked corners (first-order sigma 0.017-0.035 deg), so the image rotation's gate stays at 0.01 deg.
DEFAULT_CAMERA = CameraSpec(width=620, height_px=188, fx=359.4, fy=359.4, cx=303.6, cy=92.6,
                            height=1.65, pitch=0.02, roll=0.0, accel_scale=0.0, lever_arm=0.0, crab_angle=0.0,
                            max_sigma_deg=0.01)
#: Road beyond this distance is rendered as flat haze (it would only alias) [m].
MAX_RENDER_DISTANCE = 60.0
DT = 0.1


def _hash01(ix: np.ndarray, iy: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic lattice hash in [0, 1) (integer mixing; identical on every platform)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h = h & 0xFFFFFFFF
    h = (h ^ (h >> 13)) * 1274126177 & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float32) / np.float32(65536.0)


def _value_noise(X: np.ndarray, Y: np.ndarray, cell: float, salt: int) -> np.ndarray:
    """Smooth value noise of lattice spacing ``cell`` metres, in [0, 1)."""
    x = X / cell
    y = Y / cell
    ix = np.floor(x)
    iy = np.floor(y)
    fx = x - ix
    fy = y - iy
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    ix = ix.astype(np.int64)
    iy = iy.astype(np.int64)
    a = _hash01(ix, iy, salt)
    b = _hash01(ix + 1, iy, salt)
    c = _hash01(ix, iy + 1, salt)
    d = _hash01(ix + 1, iy + 1, salt)
    return (a + fx * (b - a)) + fy * ((c + fx * (d - c)) - (a + fx * (b - a)))


def road_texture(X: np.ndarray, Y: np.ndarray, seed: int) -> np.ndarray:
    """Grey level of the road at world point (X, Y) [m]: asphalt-like blotches at 3 scales."""
    t = 128.0 + 90.0 * (_value_noise(X, Y, 1.7, seed * 3 + 1) - 0.5)
    t += 70.0 * (_value_noise(X, Y, 0.62, seed * 3 + 2) - 0.5)
    t += 45.0 * (_value_noise(X, Y, 0.27, seed * 3 + 3) - 0.5)
    return t


def car_motions(n: int, seed: int, dt: float = DT) -> np.ndarray:
    """(n, 3) per-frame motions of a car-like trajectory: speed 4-14 m/s, yaw rate up to ~0.25 rad/s."""
    rng = np.random.default_rng(seed)
    k = np.arange(n, dtype=float)
    v0 = rng.uniform(6.0, 11.0)
    v = v0 + rng.uniform(1.0, 3.0) * np.sin(2 * np.pi * k / rng.uniform(60, 140) + rng.uniform(0, 6.3))
    w = rng.uniform(0.1, 0.25) * np.sin(2 * np.pi * k / rng.uniform(40, 90) + rng.uniform(0, 6.3))
    w += rng.uniform(-0.03, 0.03)
    dtheta = w * dt
    d = v * dt
    # Chord of a circular arc: the car moves along its heading rotated by half the yaw change.
    return np.stack([d * np.cos(dtheta / 2), d * np.sin(dtheta / 2), dtheta], axis=1)


class SyntheticDataset(Dataset):
    """Rendered road sequence with exact ground truth.

    Args:
        frames: number of frames.
        seed: selects the trajectory and the texture; the LUT is built from other seeds.
        noise: standard deviation of per-frame sensor noise [grey levels].
        black_frames: indices rendered all black (to exercise the textureless fallback).
        supersample: rays per pixel side (2: 4 rays averaged, against aliasing).
        body_pitch: amplitude [rad] of the camera's pitching on the suspension: frame k is rendered
            with the mounting pitch plus ``body_pitch * sin(2 pi k / 23) + body_pitch / 3 * sin(2 pi k / 7)``
            (``pitch_offsets``; KITTI's consecutive frames differ by 0.15 deg std, about what 0.003 gives).
            0 (the default): a fixed mounting, the world of the paper's eq. 9.
        motions, timestamps: the car's (frames - 1, 3) planar motions and (frames,) timestamps instead of
            :func:`car_motions` at 10 Hz (:class:`ReplayDataset` drives a recorded trajectory).
    """

    name = "synthetic"
    lateral_source = "the renderer's car (arcs about the vehicle origin)"

    def __init__(self, root=None, sequence: str | None = None, frames: int = 100, seed: int | None = None,
                 noise: float = 1.0, black_frames=(), supersample: int = 2, camera: CameraSpec | None = None,
                 max_frames=None, body_pitch: float = 0.0, motions=None, timestamps=None):
        if root is not None:
            raise ConfigError("the synthetic dataset takes no --root")
        if seed is None:
            seed = int(sequence) if sequence is not None and str(sequence).isdigit() else 0
        if max_frames is not None:
            frames = min(int(frames), int(max_frames))
        if frames < 2:
            raise ConfigError("the synthetic dataset needs at least 2 frames")
        self.seed = int(seed)
        self.sequence = sequence if sequence is not None else f"synthetic{self.seed:02d}"
        self.camera = camera or DEFAULT_CAMERA
        self.noise = float(noise)
        self.black_frames = {int(i) for i in black_frames}
        self.supersample = int(supersample)
        if motions is not None and (np.shape(motions)[1:] != (3,) or len(motions) < frames - 1):
            raise ConfigError(f"motions must be ({frames - 1}, 3) or longer, got shape {np.shape(motions)}")
        if timestamps is not None and (np.ndim(timestamps) != 1 or len(timestamps) < frames):
            raise ConfigError(f"timestamps must hold {frames} values or more, got shape {np.shape(timestamps)}")
        self.motions = car_motions(frames - 1, self.seed + 1000) if motions is None else \
            np.asarray(motions, dtype=float)[: frames - 1]
        self.gt_vehicle_poses = compose_motions(self.motions)
        self.timestamps = np.arange(frames, dtype=float) * DT if timestamps is None else \
            np.asarray(timestamps, dtype=float)[:frames]
        if not (np.isfinite(body_pitch) and abs(body_pitch) < 0.1):
            raise ConfigError(f"body_pitch must be finite and below 0.1 rad, got {body_pitch}")
        k = np.arange(frames, dtype=float)
        #: (N,) pitch of each frame's camera relative to the mounting [rad, down positive]
        self.pitch_offsets = float(body_pitch) * (np.sin(2 * np.pi * k / 23.0) + np.sin(2 * np.pi * k / 7.0) / 3.0)
        self._rays = self._make_rays(0.0) if body_pitch == 0 else None
        if body_pitch != 0:  # the camera poses pitch with the body (KITTI convention, first pose identity)
            p = self.gt_vehicle_poses
            C = np.array([T_vehicle_camera(level_mounting_rotation(self.camera.pitch + o, self.camera.roll),
                                           self.camera.height) for o in self.pitch_offsets])
            C = se3_from_se2(p[:, 0], p[:, 1], p[:, 2]) @ C
            self.gt_T_world_cam = (invert_se3(C[0]) @ C)[:, :3, :]

    def _make_rays(self, pitch_offset: float):
        cam, s = self.camera, self.supersample
        R_vc = level_mounting_rotation(cam.pitch + pitch_offset, cam.roll)
        off = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(cam.width)[None, :, None, None] + off[None, None, None, :])
        v = (np.arange(cam.height_px)[:, None, None, None] + off[None, None, :, None])
        u, v = np.broadcast_arrays(u, v)
        d_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
        d_veh = d_cam @ R_vc.T  # (H, W, s, s, 3)
        down = d_veh[..., 2] < -1e-6
        t = np.where(down, cam.height / np.where(down, -d_veh[..., 2], 1.0), np.inf)
        hit = down & (t * np.hypot(d_veh[..., 0], d_veh[..., 1]) < MAX_RENDER_DISTANCE)
        return (d_veh[..., 0] * np.where(hit, t, 0.0)).astype(np.float64), \
            (d_veh[..., 1] * np.where(hit, t, 0.0)).astype(np.float64), hit

    def render(self, index: int) -> np.ndarray:
        """Render frame ``index`` (uint8, H x W)."""
        cam = self.camera
        if index in self.black_frames:
            return np.zeros((cam.height_px, cam.width), dtype=np.uint8)
        px, py, hit = self._rays if self._rays is not None else self._make_rays(float(self.pitch_offsets[index]))
        x, y, th = self.gt_vehicle_poses[index]
        c, s = np.cos(th), np.sin(th)
        X = (x + c * px[hit] - s * py[hit]).astype(np.float32)
        Y = (y + s * px[hit] + c * py[hit]).astype(np.float32)
        samples = np.full(hit.shape, 128.0, dtype=np.float32)  # haze / sky
        samples[hit] = road_texture(X, Y, self.seed)
        return to_frame_image(samples.mean(axis=(2, 3)), self.noise, [self.seed, index])

    def __getitem__(self, index: int) -> Frame:
        if not 0 <= index < len(self):
            raise IndexError(index)
        return Frame(image=self.render(index), timestamp=float(self.timestamps[index]),
                     path=f"<synthetic seed {self.seed} frame {index}>")

    def lut_source(self, T_vehicle_camera: np.ndarray) -> LutSource:
        """Motions of eight other synthetic trajectories (never this sequence's own)."""
        seeds = [s for s in range(self.seed + 1, self.seed + 9)]
        motions = np.concatenate([car_motions(600, s + 1000) for s in seeds])
        return LutSource(motions=motions, dt=np.full(len(motions), DT),
                         sources=[f"synthetic seed {s}" for s in seeds])
