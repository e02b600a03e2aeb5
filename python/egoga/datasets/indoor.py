"""Indoor sequences: a downward-looking camera over a planar, textured floor (the paper's second set).

The paper's indoor set (130 sequences of a camera moving in x, y and yaw over a floor, one of them
a closed loop, its Fig. 5) is not public; this module renders equivalent sequences with exact
ground truth.

The camera looks straight down from ``height`` metres: a pinhole with square pixels (fx == fy) whose
image plane is parallel to the floor. The floor then maps onto the image by a similarity, so the
image itself is the bird's-eye view (``bev_mode: image``): pixel ``(u, v)`` sees the floor point
``x = (cy - v) res``, ``y = (cx - u) res`` of the vehicle frame (x forward = image up, y left = image
left, origin below the principal point), ``res = height / fx``. A planar motion of the camera is a
rotation about the principal point plus a shift of the image, which is eq. 9 exactly.

Each frame is rendered by sampling the floor texture (defined in world metres) at
``supersample x supersample`` points spread over every pixel's footprint and averaging them (a box
filter: anti-aliasing), then adding optional Gaussian sensor noise.

Textures:

* procedural: :func:`egoga.datasets.synthetic.road_texture` (multi-octave value noise) with world
  coordinates scaled down to floor size (``noise``: blotches of 8.5, 3.1 and 1.35 cm;
  ``fine_noise``: half of those);
* photographs that ship with scikit-image (:data:`PHOTO_TEXTURES`), converted to grey (ITU-R 601
  luma) and tiled over the floor by mirroring, one texel = ``texel`` metres.

Motions (:data:`MOTIONS`), each starting and ending at rest with a smooth speed profile:
``straight`` (forward runs in x), ``sideways`` (runs in y, as a holonomic robot can), ``spin``
(turns on the spot), ``arc`` (forward along a circle), ``loop`` (a holonomic closed loop: the camera
travels around an ellipse while its heading swings and returns) and ``square`` (drive, turn 90 deg
on the spot, four times: a closed loop with turns). Closed loops end at the start pose exactly (up
to rounding, ~1e-15 m).

A sequence is named ``<motion>[-<texture>][-<seed>]`` (e.g. ``loop``, ``square-brick-3``); the seed
draws the speeds, sizes and directions of the motion and where the floor texture lies. The same
seed gives the same frames, byte for byte.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

import numpy as np

from egoga.datasets.base import CameraSpec, Dataset, Frame, LutSource, to_frame_image
from egoga.datasets.synthetic import road_texture
from egoga.errors import ConfigError, DataError

#: A downward camera 0.5 m above the floor, 160x120 pixels, fx = fy = 125 px: one pixel is 4 mm of
#: floor and the image covers 0.64 m x 0.48 m. ``pitch = pi/2`` is the mounting of a camera looking
#: straight down (its optical axis along -z, image up = forward; see ``trajectory.T_vehicle_camera``),
#: through which the ground-truth camera poses of a written sequence are converted.
DEFAULT_CAMERA = CameraSpec(width=160, height_px=120, fx=125.0, fy=125.0, cx=79.5, cy=59.5,
                            height=0.5, pitch=math.pi / 2, roll=0.0, bev_mode="image", floor_res=0.004)
#: Frame interval [s] (10 Hz).
DT = 0.1
#: The motion types, in suite order.
MOTIONS = ("straight", "sideways", "spin", "arc", "loop", "square")
#: Motion types whose trajectory returns to its start pose.
CLOSED_MOTIONS = ("loop", "square")
#: Default number of frames of each motion type (about 4-10 s at 10 Hz).
DEFAULT_FRAMES = {"straight": 40, "sideways": 40, "spin": 40, "arc": 40, "loop": 60, "square": 160}
#: Fewest frames of each motion type (the square needs 18 frames per turn and 12 per side).
MIN_FRAMES = {"straight": 4, "sideways": 4, "spin": 4, "arc": 4, "loop": 16, "square": 121}
#: Procedural textures: world coordinates are multiplied by this before ``road_texture``.
PROCEDURAL_TEXTURES = {"noise": 20.0, "fine_noise": 40.0}
#: Photographs of ``skimage.data`` used as floor textures (all ship with scikit-image, no download).
PHOTO_TEXTURES = ("brick", "grass", "gravel", "camera", "coins", "moon", "text", "astronaut", "coffee", "rocket")
#: Every texture name.
TEXTURES = tuple(PROCEDURAL_TEXTURES) + PHOTO_TEXTURES
#: Seeds of the LUT source lie at ``seed + LUT_SEED_OFFSET + i``: disjoint from any suite's seeds.
LUT_SEED_OFFSET = 100_000
#: Texture (grey-level std) every tenth frame of a sequence must see where the floor is placed.
PLACEMENT_MIN_STD = 12.0
#: Number of other seeds whose motions (every motion type) make up the LUT source.
LUT_SOURCE_SEEDS = 4


# --------------------------------------------------------------------------------------------------
# Trajectories


def _ease(u: np.ndarray, ramp: float = 0.25) -> np.ndarray:
    """Progress 0 -> 1 over u in [0, 1] at rest at both ends: the speed rises along a raised cosine over
    the first ``ramp`` of the run, stays constant and falls symmetrically (peak = mean / (1 - ramp))."""
    u = np.asarray(u, dtype=float)
    w = 1.0 - u
    up = 0.5 * (u - ramp / np.pi * np.sin(np.pi * u / ramp))
    down = (1.0 - ramp) - 0.5 * (w - ramp / np.pi * np.sin(np.pi * w / ramp))
    s = np.where(u < ramp, up, np.where(w < ramp, down, 0.5 * ramp + (u - ramp)))
    return s / (1.0 - ramp)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) composition ``a * b`` of a pose (3,) with poses (N, 3)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.stack([a[0] + c * b[:, 0] - s * b[:, 1], a[1] + s * b[:, 0] + c * b[:, 1], a[2] + b[:, 2]], axis=1)


def _segment(kind: str, n: int, amount: float) -> np.ndarray:
    """Poses (n + 1, 3) of one segment in its own start frame, its speed a raised cosine (peak twice the
    mean): a run of ``amount`` m forward (``kind == "x"``) or a turn of ``amount`` rad on the spot."""
    s = _ease(np.arange(n + 1) / n, ramp=0.5) * amount
    s[-1] = amount
    z = np.zeros(n + 1)
    return np.stack([s, z, z] if kind == "x" else [z, z, s], axis=1)


def indoor_poses(motion: str, frames: int, seed: int) -> np.ndarray:
    """Ground-truth poses (frames, 3) ``(x, y, yaw)`` of a motion type, in the first frame's vehicle frame.

    Every segment starts and ends at rest; per-frame steps stay below 8 cm (0.8 m/s at 10 Hz) and
    10 deg (100 deg/s). The seed draws speeds, sizes and directions. See the module docstring for the motion types.
    """
    if motion not in MOTIONS:
        raise ConfigError(f"unknown indoor motion {motion!r}; choose one of {', '.join(MOTIONS)}")
    if isinstance(frames, bool) or int(frames) != frames or frames < MIN_FRAMES[motion]:
        raise ConfigError(f"the indoor {motion!r} motion needs at least {MIN_FRAMES[motion]} frames, got {frames!r}")
    n = int(frames)
    rng = np.random.default_rng([int(seed), MOTIONS.index(motion), 20261212])
    u = np.arange(n) / (n - 1)
    e = _ease(u)
    steps = n - 1
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if motion in ("straight", "sideways"):
        # mean step 2.5-4.5 cm (peak 4/3 of it), a small wobble across the run and in heading
        length = rng.uniform(0.025, 0.045) * steps
        wobble = rng.uniform(-0.02, 0.02) * np.sin(np.pi * e)
        yaw = np.radians(rng.uniform(-3.0, 3.0)) * np.sin(np.pi * e)
        along = sign * length * e
        x, y = (along, wobble) if motion == "straight" else (wobble, along)
        return np.stack([x, y, yaw], axis=1)
    if motion == "spin":
        # mean 2.5-5 deg per frame about the camera's own axis
        yaw = sign * np.radians(rng.uniform(2.5, 5.0)) * steps * e
        return np.stack([np.zeros(n), np.zeros(n), yaw], axis=1)
    if motion == "arc":
        # forward along a circle of radius 0.6-1.5 m, the heading tangent to it
        length = rng.uniform(0.025, 0.045) * steps
        kappa = sign / rng.uniform(0.6, 1.5)
        s = length * e
        return np.stack([np.sin(kappa * s) / kappa, (1.0 - np.cos(kappa * s)) / kappa, kappa * s], axis=1)
    if motion == "loop":
        # around an ellipse (through the start, semi-axes a, b) with the heading swinging +-psi
        phi = 2.0 * np.pi * e
        phi[-1] = 2.0 * np.pi
        ratio = rng.uniform(0.5, 1.0)
        psi = np.radians(rng.uniform(10.0, 25.0)) * sign
        tilt = rng.uniform(-np.pi, np.pi)
        px, py = np.sin(phi), ratio * (1.0 - np.cos(phi))
        ct, st = math.cos(tilt), math.sin(tilt)
        px, py = ct * px - st * py, st * px + ct * py
        # scale to a mean step of 2.5-4 cm (the unit ellipse's length, measured on a fine polyline)
        fine = np.linspace(0.0, 2.0 * np.pi, 4097)
        unit_len = np.sum(np.hypot(np.diff(np.sin(fine)), np.diff(ratio * (1.0 - np.cos(fine)))))
        a = rng.uniform(0.025, 0.04) * steps / unit_len
        yaw = psi * np.sin(phi)
        poses = np.stack([a * px, a * py, yaw], axis=1)
        poses[-1] = 0.0  # closed: phi = 2 pi is the start (sin(2 pi) is 2e-16, not 0)
        return poses
    # square: four sides, each followed by a 90 deg turn on the spot in the same direction
    per_side = steps // 4
    n_turn = max(18, int(round(per_side * 0.45)))  # mean <= 5 deg per frame, peak <= 10
    n_run = per_side - n_turn
    side = rng.uniform(0.025, 0.04) * n_run  # mean step 2.5-4 cm along a side
    pieces = [np.zeros((1, 3))]
    pose = np.zeros(3)
    for _ in range(4):
        for kind, m, amount in (("x", n_run, side), ("yaw", n_turn, sign * np.pi / 2)):
            seg = _compose(pose, _segment(kind, m, amount))[1:]
            pieces.append(seg)
            pose = seg[-1].copy()
    rest = steps - 4 * per_side  # left-over frames at rest at the start pose
    poses = np.concatenate(pieces + [np.repeat(pieces[-1][-1:], rest, axis=0)])
    poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
    return poses


# --------------------------------------------------------------------------------------------------
# Textures


@cache
def _photo(name: str) -> np.ndarray:
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.ndim == 3:  # ITU-R 601 luma, as egoga decodes colour frames
        img = img[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    out = np.ascontiguousarray(img, dtype=np.float32)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class FloorTexture:
    """Grey level of the floor at world points (metres), from a photograph or procedural noise.

    Args:
        name: one of :data:`TEXTURES`.
        seed: selects the noise (procedural) and where the photograph lies on the floor.
        texel: metres per photograph texel (photographs only).
    """
    name: str
    seed: int = 0
    texel: float = 0.004

    def __post_init__(self):
        if self.name not in TEXTURES:
            raise ConfigError(f"unknown floor texture {self.name!r}; choose one of {', '.join(TEXTURES)}")
        if not (math.isfinite(self.texel) and self.texel > 0):
            raise ConfigError(f"texel must be a positive size in metres, got {self.texel!r}")

    def sample(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Grey levels (float32, 0-255) at world points ``(X, Y)`` [m]."""
        if self.name in PROCEDURAL_TEXTURES:
            k = np.float32(PROCEDURAL_TEXTURES[self.name])
            return road_texture(X * k, Y * k, self.seed).astype(np.float32)
        img = _photo(self.name)
        # texel coordinates, mirrored at the photograph's edges (period 2 (size - 1), continuous)
        r = _mirror(Y / self.texel, img.shape[0])
        c = _mirror(X / self.texel, img.shape[1])
        r0 = np.minimum(np.floor(r).astype(np.int64), img.shape[0] - 2)
        c0 = np.minimum(np.floor(c).astype(np.int64), img.shape[1] - 2)
        fr = (r - r0).astype(np.float32)
        fc = (c - c0).astype(np.float32)
        a = img[r0, c0]
        b = img[r0, c0 + 1]
        top = a + fc * (b - a)
        c_ = img[r0 + 1, c0]
        d = img[r0 + 1, c0 + 1]
        bottom = c_ + fc * (d - c_)
        return top + fr * (bottom - top)


def _mirror(t: np.ndarray, size: int) -> np.ndarray:
    period = 2.0 * (size - 1)
    t = np.mod(t, period)
    return np.where(t > size - 1, period - t, t)


# --------------------------------------------------------------------------------------------------
# The dataset


def parse_sequence(name: str) -> tuple[str, str | None, int | None]:
    """``"<motion>[-<texture>][-<seed>]"`` -> (motion, texture or None, seed or None)."""
    parts = str(name).split("-")
    motion, rest = parts[0], parts[1:]
    seed = None
    if rest and rest[-1].isdigit():
        seed = int(rest.pop())
    texture = rest.pop(0) if rest else None
    if rest or motion not in MOTIONS or (texture is not None and texture not in TEXTURES):
        raise ConfigError(f"indoor sequence {name!r} is not <motion>[-<texture>][-<seed>] with motion one of "
                          f"{', '.join(MOTIONS)} and texture one of {', '.join(TEXTURES)}")
    return motion, texture, seed


def sequence_name(motion: str, texture: str, seed: int) -> str:
    """The canonical name ``<motion>-<texture>-<seed>`` (seed two digits at least)."""
    return f"{motion}-{texture}-{int(seed):02d}"


def default_texture(seed: int) -> str:
    """The texture a sequence gets when none is named: the textures in turn by seed."""
    return TEXTURES[int(seed) % len(TEXTURES)]


class IndoorDataset(Dataset):
    """A rendered indoor sequence: a downward camera over a textured floor, with exact ground truth.

    Args:
        sequence: ``<motion>[-<texture>][-<seed>]`` (default ``loop``); the keyword arguments below
            override its parts.
        motion: one of :data:`MOTIONS`.
        texture: one of :data:`TEXTURES` (default: :func:`default_texture` of the seed).
        seed: draws the motion's parameters and the floor's placement (default 0).
        frames: number of frames (default :data:`DEFAULT_FRAMES` of the motion).
        noise: standard deviation of per-frame Gaussian sensor noise [grey levels].
        supersample: samples per pixel side averaged into each pixel (anti-aliasing).
        camera: the camera (image mode, square pixels); default :data:`DEFAULT_CAMERA`.
        texel: metres per photograph texel (default: the camera's floor pixel size).
        max_frames: keep only the first N frames of the same trajectory.
    """
    name = "indoor"

    @property
    def config_defaults(self) -> dict:
        """The indoor search settings (:data:`INDOOR_CONFIG`), layered under a run's config file."""
        return INDOOR_CONFIG

    def __init__(self, root=None, sequence: str | None = None, motion: str | None = None,
                 texture: str | None = None, seed: int | None = None, frames: int | None = None,
                 noise: float = 1.0, supersample: int = 4, camera: CameraSpec | None = None,
                 texel: float | None = None, max_frames=None):
        if root is not None:
            raise ConfigError("the indoor dataset takes no --root (use `egoga synth indoor` to write one to disk)")
        m, t, s = parse_sequence(sequence) if sequence is not None else ("loop", None, None)
        self.motion = motion or m
        if self.motion not in MOTIONS:
            raise ConfigError(f"unknown indoor motion {self.motion!r}; choose one of {', '.join(MOTIONS)}")
        self.seed = int(seed if seed is not None else (s if s is not None else 0))
        self.texture_name = texture or t or default_texture(self.seed)
        self.camera = camera or DEFAULT_CAMERA
        cam = self.camera
        if cam.bev_mode != "image" or cam.fx != cam.fy:
            raise ConfigError("the indoor camera must look straight down (bev_mode 'image') with square pixels "
                              f"(fx == fy), got bev_mode {cam.bev_mode!r}, fx={cam.fx}, fy={cam.fy}")
        if not (cam.height > 0 and math.isfinite(cam.height)):
            raise ConfigError(f"the indoor camera height must be positive, got {cam.height}")
        if abs(cam.pitch - math.pi / 2) > 1e-9 or cam.roll != 0.0:
            raise ConfigError("the indoor camera looks straight down: its mounting is pitch = pi/2, roll = 0, "
                              f"got pitch={cam.pitch}, roll={cam.roll}")
        if cam.floor_res == 0.0:
            self.camera = cam = replace(cam, floor_res=cam.height / cam.fx)
        elif not math.isclose(cam.floor_res, cam.height / cam.fx, rel_tol=1e-9):
            raise ConfigError(f"the indoor camera's floor_res must be height / fx = {cam.height / cam.fx!r} m "
                              f"(or 0), got {cam.floor_res!r}")
        if not (math.isfinite(noise) and noise >= 0):
            raise ConfigError(f"noise must be >= 0 grey levels, got {noise!r}")
        if isinstance(supersample, bool) or int(supersample) != supersample or not 1 <= supersample <= 8:
            raise ConfigError(f"supersample must be an integer in [1, 8], got {supersample!r}")
        self.frames_total = int(frames) if frames is not None else DEFAULT_FRAMES[self.motion]
        self.noise = float(noise)
        self.supersample = int(supersample)
        self.texture = FloorTexture(self.texture_name, self.seed, float(texel) if texel else cam.floor_res)
        self.sequence = sequence_name(self.motion, self.texture_name, self.seed)
        poses = indoor_poses(self.motion, self.frames_total, self.seed)
        n = len(poses) if max_frames is None else min(len(poses), int(max_frames))
        if n < 2:
            raise ConfigError("an indoor sequence needs at least 2 frames")
        self.gt_vehicle_poses = poses[:n]
        self.timestamps = np.arange(n, dtype=float) * DT
        self._px, self._py = self._pixel_samples()
        self.T_world_first = self._placement()
        self._world = _compose(self.T_world_first, self.gt_vehicle_poses)

    def _placement(self, candidates: int = 16, min_std: float = PLACEMENT_MIN_STD) -> np.ndarray:
        """Where the first frame lies on the floor (x, y, heading): the first of ``candidates`` seeded
        draws under which every tenth frame sees texture (grey-level std >= ``min_std`` on a coarse
        grid; photographs hold flat sky, table and paper), else the draw whose least textured frame is
        the most textured."""
        rng = np.random.default_rng([self.seed, 7, 20261212])
        px, py = self._px[::8, ::8, 0, 0], self._py[::8, ::8, 0, 0]
        best, best_score = None, -1.0
        for _ in range(candidates):
            cand = np.array([rng.uniform(-50.0, 50.0), rng.uniform(-50.0, 50.0), rng.uniform(-np.pi, np.pi)])
            score = math.inf
            for x, y, th in _compose(cand, self.gt_vehicle_poses[::10]):
                c, s = math.cos(th), math.sin(th)
                g = self.texture.sample((x + c * px - s * py).astype(np.float32),
                                        (y + s * px + c * py).astype(np.float32))
                score = min(score, float(np.std(g)))
            if score >= min_std:
                return cand
            if score > best_score:
                best, best_score = cand, score
        return best

    @property
    def closed(self) -> bool:
        """True when the whole trajectory returns to its start pose (a loop, not truncated)."""
        return self.motion in CLOSED_MOTIONS and len(self) == self.frames_total

    @property
    def motions(self) -> np.ndarray:
        """(N-1, 3) ground-truth per-frame motions ``(dx, dy, dtheta)``."""
        from egoga.trajectory import relative_motions

        return relative_motions(self.gt_vehicle_poses)

    def _pixel_samples(self):
        """Floor points (vehicle frame, m) of every pixel's sub-samples: arrays (H, W, s, s)."""
        cam, s = self.camera, self.supersample
        off = (np.arange(s) + 0.5) / s - 0.5
        u = np.arange(cam.width)[None, :, None, None] + off[None, None, None, :]
        v = np.arange(cam.height_px)[:, None, None, None] + off[None, None, :, None]
        u, v = np.broadcast_arrays(u, v)
        # the image is the BEV: image up is forward (x), image left is left (y), origin at (cx, cy)
        return (cam.cy - v) * (cam.height / cam.fy), (cam.cx - u) * (cam.height / cam.fx)

    def render(self, index: int) -> np.ndarray:
        """Render frame ``index`` (uint8, H x W)."""
        return self.render_at(self._world[index], noise_key=index)

    def render_at(self, pose_world, noise_key: int | None = None) -> np.ndarray:
        """The floor seen from the world pose ``(x, y, yaw)`` (uint8, H x W); sensor noise is added when
        ``noise_key`` (the frame index keying its random draws) is given."""
        x, y, th = (float(v) for v in pose_world)
        c, s = math.cos(th), math.sin(th)
        X = (x + c * self._px - s * self._py).astype(np.float32)
        Y = (y + s * self._px + c * self._py).astype(np.float32)
        img = self.texture.sample(X, Y).mean(axis=(2, 3), dtype=np.float64)
        return to_frame_image(img, self.noise, None if noise_key is None else [self.seed, int(noise_key), 11])

    def __getitem__(self, index: int) -> Frame:
        if not 0 <= index < len(self):
            raise IndexError(index)
        return Frame(image=self.render(index), timestamp=float(self.timestamps[index]),
                     path=f"<indoor {self.sequence} frame {index}>")

    def lut_source(self, T_vehicle_camera: np.ndarray) -> LutSource:
        """Motions of every motion type at :data:`LUT_SOURCE_SEEDS` other seeds (never this sequence's)."""
        return indoor_lut_source(self.seed)


def indoor_lut_source(seed: int) -> LutSource:
    """The LUT source of the sequences of ``seed``: each motion type at its default length, drawn at
    seeds ``seed + LUT_SEED_OFFSET + i`` (disjoint from every suite seed below LUT_SEED_OFFSET)."""
    from egoga.trajectory import relative_motions

    seeds = [int(seed) + LUT_SEED_OFFSET + i for i in range(LUT_SOURCE_SEEDS)]
    motions = np.concatenate([relative_motions(indoor_poses(m, DEFAULT_FRAMES[m], s))
                              for s in seeds for m in MOTIONS])
    return LutSource(motions=motions, dt=np.full(len(motions), DT), sources=[f"indoor seed {s}" for s in seeds])


# --------------------------------------------------------------------------------------------------
# Configuration and files

#: Search settings for the indoor camera (merged over the defaults by :func:`indoor_config`).
#: The defaults are sized for a car on 0.1 m cells; here a cell is 4 mm. Seeds spread +-10 mm in x
#: and y (about the largest change of motion between two frames, 10-12 mm on the steepest speed
#: ramps) and +-0.04 rad in yaw (the turn rate changes by up to 1.7 deg per frame); mutations start at half
#: that. The LUT's features (direction, speed) do not tell turns on the spot apart, so turns are
#: tracked from the constant-velocity prior: 16 of the 64 seeds sit on it instead of 8. A search
#: stops after 10 generations without improvement instead of 5: with mutations this wide, 5 often
#: end the search on the prior itself and carry its error on while the motion is steady. Measured on
#: five sequences (16-121 frames, docs/PERFORMANCE.md "Indoor suite"): mean yaw error per pair
#: 0.002-0.009 deg against 0.004-0.015 deg with 5 stall generations, at 1.4x the generations;
#: square-gravel-01 (121 frames, four 90 deg turns on the spot): loop-closure gap 0.08 mm over
#: 1.37 m (1.8 mm with 5 stall generations), against 1.29 m with the default settings.
INDOOR_CONFIG = {"ga": {"seed_sigma": [0.01, 0.01, 0.04], "mutation_sigma": [0.005, 0.005, 0.02],
                        "prior_seeds": 16, "stall_generations": 10}}


def indoor_config(path=None, overrides: dict | None = None) -> dict:
    """The resolved configuration of an indoor run: defaults, :data:`INDOOR_CONFIG`, the file at
    ``path`` (TOML or JSON), then ``overrides``."""
    from egoga import config as config_mod

    cfg = config_mod.merge(config_mod.default_config(), INDOOR_CONFIG)
    if path is not None:
        cfg = config_mod.merge(cfg, _config_file(path), str(path))
    if overrides:
        cfg = config_mod.merge(cfg, overrides, "override")
    config_mod.validate(cfg)
    return cfg


def _config_file(path) -> dict:
    from egoga import config as config_mod

    full = config_mod.load_config(path)  # parses and validates the file against the defaults
    base = config_mod.default_config()
    return _diff(full, base)


def _diff(cfg: dict, base: dict) -> dict:
    out = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            d = _diff(v, base[k])
            if d:
                out[k] = d
        elif v != base[k]:
            out[k] = v
    return out


def calib_text(camera: CameraSpec, title: str = "") -> str:
    """calib.txt of an indoor camera, as :class:`~egoga.datasets.FolderDataset` reads it."""
    c = camera
    lines = [f"# egoga indoor sequence {title}".rstrip(),
             "# a camera looking straight down at a planar floor: the image is the bird's-eye view",
             f"K: {c.fx!r} 0 {c.cx!r} 0 {c.fy!r} {c.cy!r} 0 0 1",
             f"camera_height: {c.height!r}",
             "# pitch pi/2: the optical axis points down, image up is forward (the mounting of poses.txt)",
             f"pitch: {c.pitch!r}",
             f"roll: {c.roll!r}",
             "bev_mode: image",
             f"floor_res: {c.floor_res!r}"]
    return "\n".join(lines) + "\n"


def _write_sequence(ds: IndoorDataset, folder, cfg: dict) -> dict:
    """Write one sequence into the (new, empty) ``folder``; returns its description."""
    from PIL import Image

    from egoga import config as config_mod
    from egoga import formats, trajectory
    from egoga.pipeline import OdometryPipeline

    folder = Path(folder)
    for i in range(len(ds)):
        Image.fromarray(ds.render(i)).save(folder / f"{i:06d}.png", format="PNG")
    formats.atomic_write_text(folder / "calib.txt", calib_text(ds.camera, ds.sequence))
    formats.atomic_write_text(folder / "times.txt", "".join(f"{t!r}\n" for t in ds.timestamps.tolist()))
    # KITTI camera poses of the downward camera, through the same mounting the pipeline converts them back with
    T_vc = config_mod.T_vehicle_camera(ds.camera)
    formats.write_kitti_poses(folder / "poses.txt", trajectory.vehicle_to_kitti(ds.gt_vehicle_poses, T_vc))
    lut = OdometryPipeline(ds, cfg).build_lut()  # the LUT an in-memory run of this sequence builds
    if lut is not None:
        lut.save(folder / "lut.csv")
    info = {"sequence": ds.sequence, "motion": ds.motion, "texture": ds.texture_name, "seed": ds.seed,
            "frames": len(ds), "closed": ds.closed, "noise": ds.noise, "supersample": ds.supersample,
            "texel_m": ds.texture.texel, "dt_s": DT, "lut": "lut.csv" if lut is not None else None}
    formats.atomic_write_text(folder / "sequence.json", json.dumps(info, indent=2) + "\n")
    return info


def _check_free(out, overwrite: bool) -> None:
    out = Path(out)
    if not overwrite and out.exists() and not (out.is_dir() and not any(out.iterdir())):
        raise ConfigError(f"{out} exists and is not empty; remove it or pass overwrite (--force)")


def _publish(tmp, out, overwrite: bool) -> None:
    """Move the finished folder ``tmp`` to ``out`` in one rename (replacing ``out`` when allowed)."""
    out = Path(out)
    if out.exists() and not (out.is_dir() and not any(out.iterdir())):
        if not overwrite:
            raise ConfigError(f"{out} exists and is not empty; remove it or pass overwrite (--force)")
        trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, trash / out.name)
        os.replace(tmp, out)
        shutil.rmtree(trash, ignore_errors=True)
        return
    if out.exists():
        out.rmdir()
    os.replace(tmp, out)


def _staging(out):
    """A new temporary folder next to ``out`` (same filesystem: the final rename is atomic)."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as e:
        raise DataError(out, f"cannot create the output folder: {e.strerror or e}") from None


def write_indoor_dataset(ds: IndoorDataset, out_dir, config: dict | None = None, overwrite: bool = False):
    """Write one indoor sequence as a folder dataset (whole or not at all) and return its path.

    ``out_dir`` receives ``000000.png ...`` (lossless 8-bit frames), ``calib.txt`` (K, camera height,
    the downward mounting, ``bev_mode: image``, ``floor_res``), ``times.txt``, ``poses.txt`` (KITTI
    3x4 camera poses, camera 0 = identity), ``lut.csv`` (the LUT the in-memory run of the sequence
    builds from other seeds' motions), ``config.json`` (:data:`INDOOR_CONFIG`) and ``sequence.json``.
    ``egoga run --dataset folder --root OUT --lut OUT/lut.csv --config OUT/config.json`` then gives
    the same estimate as ``egoga run --dataset indoor --sequence NAME --config OUT/config.json``.
    """
    from egoga import formats

    _check_free(out_dir, overwrite)
    cfg = config if config is not None else indoor_config()
    tmp = _staging(out_dir)
    try:
        _write_sequence(ds, tmp, cfg)
        formats.atomic_write_text(tmp / "config.json", json.dumps(INDOOR_CONFIG, indent=2) + "\n")
        _publish(tmp, out_dir, overwrite)
    except OSError as e:
        raise DataError(out_dir, f"cannot write the sequence: {e.strerror or e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Path(out_dir)


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of a suite: motion type, texture, seed and frame count (None: the motion's default)."""
    motion: str
    texture: str
    seed: int
    frames: int | None = None

    @property
    def name(self) -> str:
        """The sequence's canonical name."""
        return sequence_name(self.motion, self.texture, self.seed)

    def dataset(self, **options) -> IndoorDataset:
        """The in-memory dataset of this sequence."""
        return IndoorDataset(motion=self.motion, texture=self.texture, seed=self.seed, frames=self.frames, **options)


#: Size of the default suite: four sequences of each motion type, on four different textures each.
DEFAULT_SUITE_SIZE = 24


def default_suite(n: int | None = None, frames: int | None = None) -> list[SequenceSpec]:
    """The default suite's first ``n`` sequences (default :data:`DEFAULT_SUITE_SIZE`).

    Sequence i has motion ``MOTIONS[i % 6]``, seed i and a texture that differs between the sequences
    of a motion type; the first six hold one of each motion type. ``frames`` overrides every length.
    """
    n = DEFAULT_SUITE_SIZE if n is None else n
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ConfigError(f"the number of sequences must be a positive integer, got {n!r}")
    specs = []
    offsets = (0, 5, 10, 3)  # per round of six: four different textures for each motion type
    for i in range(int(n)):
        m, k = i % len(MOTIONS), i // len(MOTIONS)
        texture = TEXTURES[(m + offsets[k % 4] + 6 * (k // 4)) % len(TEXTURES)]
        specs.append(SequenceSpec(MOTIONS[m], texture, i, frames))
    return specs


#: The CI-sized suite of ``--quick``: one of each motion type but the square (its turns need 121 frames).
#: The loop keeps 40 frames: in 30 its motion changes by up to 13 mm per frame, past the indoor seed
#: spread, and single pairs fail (brick's periodic pattern then locks onto the next brick).
QUICK_SUITE = (SequenceSpec("straight", "gravel", 0, 16), SequenceSpec("sideways", "brick", 1, 16),
               SequenceSpec("spin", "grass", 2, 16), SequenceSpec("loop", "brick", 3, 40))


def write_indoor_suite(out, specs=None, config: dict | None = None, overwrite: bool = False, **options):
    """Write a suite of indoor sequences into ``out/<sequence>/`` (whole or not at all).

    Each sequence folder is as :func:`write_indoor_dataset` writes it; ``out/config.json`` holds
    :data:`INDOOR_CONFIG` and ``out/suite.json`` the list of sequences. ``options`` go to every
    :class:`IndoorDataset` (noise, supersample, camera, texel). Returns the list of descriptions.
    """
    from egoga import formats

    specs = list(default_suite() if specs is None else specs)
    if not specs:
        raise ConfigError("an indoor suite needs at least one sequence")
    _check_free(out, overwrite)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ConfigError("an indoor suite lists a sequence twice")
    cfg = config if config is not None else indoor_config()
    datasets = [s.dataset(**options) for s in specs]  # check every spec before writing anything
    tmp = _staging(out)
    try:
        infos = []
        for ds in datasets:
            (tmp / ds.sequence).mkdir()
            infos.append(_write_sequence(ds, tmp / ds.sequence, cfg))
            formats.atomic_write_text(tmp / ds.sequence / "config.json", json.dumps(INDOOR_CONFIG, indent=2) + "\n")
        formats.atomic_write_text(tmp / "config.json", json.dumps(INDOOR_CONFIG, indent=2) + "\n")
        formats.atomic_write_text(tmp / "suite.json", json.dumps({"sequences": infos}, indent=2) + "\n")
        _publish(tmp, out, overwrite)
        return infos
    except OSError as e:
        raise DataError(out, f"cannot write the suite: {e.strerror or e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
