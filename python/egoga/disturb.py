"""Seeded image disturbances, applied to any dataset: the robustness the paper claims, made measurable.

:class:`DisturbedDataset` wraps a dataset and returns the same camera, timestamps and ground truth with
modified frames. Each disturbance is switched on by a non-zero value in the config's ``disturb`` section
(:data:`DEFAULTS`), and every frame is a pure function of ``(seed, source frame index)``, so a run is
reproducible and frame ``i`` is disturbed alike whatever else is switched on.

Disturbances, applied in this order (the scene, then the optics, then the sensor; a washed-out frame
replaces all of them):

``drop_every`` (int, 0 = off, else >= 2)
    Dropped frames: every ``drop_every``-th frame (source indices ``n-1, 2n-1, ...``) is removed.
    The kept frames keep their own timestamps and ground truth, so the estimator sees a motion of
    twice the length across each gap (its constant-velocity prior is rescaled by the frame
    interval), and evaluation compares against the ground truth of the kept frames.
``speedup`` (int, 0 = off, else >= 2)
    A faster vehicle: only every ``speedup``-th frame is kept (source indices ``0, n, 2n, ...``) and
    the kept frames are retimed at the source's own frame interval (``t_0 + (t_src - t_0) / n``), so
    the same road passes ``speedup`` times as fast (KITTI 06's 12 m/s at ``speedup = 3``: 36 m/s,
    3.6 m a pair at 10 Hz). The ground truth is the kept frames'. Applied before ``drop_every``.
``blur_px`` (float, pixels)
    Motion blur along the flow of a forward-moving camera: each pixel is averaged over a segment of
    the ray from the focus of expansion (FOE, the image of the vehicle's forward axis) through it, of
    length proportional to its distance from the FOE (zero at the FOE, ``blur_px`` at the image
    point farthest from it), as a forward translation smears the image radially. For a camera
    whose optical axis is nearly perpendicular to the direction of travel (``bev_mode = image``,
    a camera looking down at a floor) the flow is a translation and the blur is linear, ``blur_px``
    long, along the projected direction of travel. ``ceil(blur_px) + 1`` bilinear samples.
``occluder_fraction`` (float in [0, 0.5])
    Three moving occluders (dark, bright, dark: grey levels 20 / 235), axis-aligned rectangles that
    together cover ``occluder_fraction`` of the frame. Each lives in its own third of the image
    rows, so they never overlap, and slides sideways by 2-6 px per frame, wrapping around the
    image's left and right edges: the covered fraction is the same in every frame (to the pixel
    rounding), and the occluders move against the scene.
``gain_jitter``, ``offset_jitter`` (float; fraction, grey levels)
    Brightness and exposure changes between frames: frame ``i`` becomes ``g_i * I + o_i`` with
    ``g_i = 1 + gain_jitter * u`` and ``o_i = offset_jitter * v``, ``u, v`` uniform in [-1, 1] and drawn
    independently per frame (consecutive frames differ by up to twice the jitter).
``noise_sigma`` (float, grey levels)
    Additive zero-mean Gaussian sensor noise of standard deviation ``noise_sigma``, independent per
    pixel and frame.

``bonnet_rows`` (int, 0 = off)
    The vehicle's own bonnet in view: the bottom ``bonnet_rows`` rows of every frame are one fixed textured
    surface (grey levels about 60 +- 25 in 4-pixel blocks, drawn once from ``seed``), which moves with the
    camera. ``camera.vehicle_rows`` tells egoga to read none of them.

``bonnet_curve`` (float in [0, 1), 0 = a band of rows)
    A curved bonnet: its edge is ``bonnet_rows`` high at the image's centre column and drops along a parabola
    by this share of it at the image's left and right edges, as a bonnet's rounded front does in view. Its
    pixels (:meth:`DisturbedDataset.bonnet_scene`) are what ``camera.scene_mask`` tells egoga to read none of;
    ``camera.vehicle_rows = bonnet_rows`` masks its whole band, the road beside it too.

``washout_every`` (int, 0 = off, else >= 2), ``washout_frames`` (int in [1, washout_every), default 1)
    A saturated sensor (a tunnel's exit, the low sun in the lens): in every ``washout_every`` source
    frames the last ``washout_frames`` (source indices ``i`` with ``i % washout_every >= washout_every
    - washout_frames``) are replaced by uniform white, 255 (checked first: the other disturbances do
    not reach such a frame). The pairs that touch one have no texture, so the estimator measures
    nothing over such a stretch and carries its constant velocity on. Source frame 0 is never washed
    out. The rule is on the source index, so with ``speedup`` or ``drop_every`` a period can wash out
    none of the kept frames (``speedup = 3, washout_every = 3``: only sources ``3k + 2``, none kept);
    choose ``washout_every`` a multiple of ``speedup``.
``washout_sky`` (float in [0, 0.9], default 0)
    A washed-out frame keeps the top ``washout_sky`` of its rows as the source frame shows them (the
    sky, trees and facades that the glare on the road leaves dark): its whole image then has texture,
    its road none. Needs ``washout_every``.
``washout_noise`` (float, grey levels, default 0)
    A washed-out frame is ``255 - 3 washout_noise`` plus Gaussian noise of that standard deviation,
    independent per pixel and frame, instead of uniform white: a sensor just short of saturation, its
    noise left (3: 246 +- 3). Its whole image's std is then the noise's, over ``min_texture_std``, with
    no texture in it. Needs ``washout_every``.

The result is rounded and clipped to 8 bits once, at the end. ``seed`` (int >= 0) keys every draw.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from egoga.datasets import _io
from egoga.datasets.base import Dataset, Frame
from egoga.errors import ConfigError

#: The config's ``disturb`` section: every disturbance off.
DEFAULTS: dict[str, Any] = {
    "noise_sigma": 0.0,
    "blur_px": 0.0,
    "occluder_fraction": 0.0,
    "gain_jitter": 0.0,
    "offset_jitter": 0.0,
    "drop_every": 0,
    "speedup": 0,
    "washout_every": 0,
    "washout_frames": 1,
    "washout_sky": 0.0,
    "washout_noise": 0.0,
    "bonnet_rows": 0,
    "bonnet_curve": 0.0,
    "seed": 0,
}

#: Grey levels of the three occluders (dark, bright, dark).
OCCLUDER_LEVELS = (20.0, 235.0, 20.0)
MAX_OCCLUDER_FRACTION = 0.5

# Purposes of the random streams (one Philox-like SeedSequence key per purpose).
_NOISE, _PHOTO, _OCCL, _WASH, _BONNET = 1, 2, 3, 4, 5


def _number(spec: dict[str, Any], key: str, lo: float, hi: float, unit: str) -> float:
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        rng = f"[{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"
        raise ConfigError(f"disturb.{key} must be a number in {rng} {unit}, got {v!r}".rstrip())
    return float(v)


def check_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """The ``disturb`` section validated and normalised (floats, ints); ConfigError names the key."""
    unknown = sorted(set(spec) - set(DEFAULTS))
    if unknown:
        raise ConfigError(f"disturb: unknown key {unknown[0]!r} (known: {', '.join(sorted(DEFAULTS))})")
    s = {**DEFAULTS, **spec}
    out: dict[str, Any] = {
        "noise_sigma": _number(s, "noise_sigma", 0.0, 255.0, "[grey levels]"),
        "blur_px": _number(s, "blur_px", 0.0, 200.0, "[px]"),
        "occluder_fraction": _number(s, "occluder_fraction", 0.0, MAX_OCCLUDER_FRACTION, "(of the frame)"),
        "gain_jitter": _number(s, "gain_jitter", 0.0, 0.9, "(relative gain)"),
        "offset_jitter": _number(s, "offset_jitter", 0.0, 255.0, "[grey levels]"),
        "washout_sky": _number(s, "washout_sky", 0.0, 0.9, "(of the rows, from the top)"),
        "washout_noise": _number(s, "washout_noise", 0.0, 40.0, "[grey levels]"),
        "bonnet_curve": _number(s, "bonnet_curve", 0.0, 0.99, "(of bonnet_rows, dropped at the image's sides)"),
    }
    for key in ("drop_every", "speedup", "washout_every", "washout_frames", "bonnet_rows", "seed"):
        v = s[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"disturb.{key} must be an integer, got {v!r}")
    if s["drop_every"] == 1 or s["drop_every"] < 0:
        raise ConfigError(f"disturb.drop_every must be 0 (off) or >= 2 (drop every n-th frame), "
                          f"got {s['drop_every']!r}")
    if s["speedup"] == 1 or s["speedup"] < 0:
        raise ConfigError(f"disturb.speedup must be 0 (off) or >= 2 (keep every n-th frame at the source's "
                          f"frame interval), got {s['speedup']!r}")
    if s["washout_every"] == 1 or s["washout_every"] < 0:
        raise ConfigError(f"disturb.washout_every must be 0 (off) or >= 2 (wash out the last washout_frames of "
                          f"every n frames), got {s['washout_every']!r}")
    if s["washout_every"] >= 2 and not 1 <= s["washout_frames"] < s["washout_every"]:
        raise ConfigError(f"disturb.washout_frames must be in [1, washout_every) = [1, {s['washout_every']}), "
                          f"got {s['washout_frames']!r}")
    if s["washout_every"] == 0 and s["washout_frames"] != DEFAULTS["washout_frames"]:
        raise ConfigError(f"disturb.washout_frames is set ({s['washout_frames']!r}) but disturb.washout_every is 0 "
                          f"(off): set washout_every too")
    for key in ("washout_sky", "washout_noise"):
        if s["washout_every"] == 0 and out[key] > 0:
            raise ConfigError(f"disturb.{key} is set ({s[key]!r}) but disturb.washout_every is 0 (off): set "
                              f"washout_every too")
    if s["seed"] < 0:
        raise ConfigError(f"disturb.seed must be >= 0, got {s['seed']!r}")
    if s["bonnet_rows"] < 0:
        raise ConfigError(f"disturb.bonnet_rows must be >= 0 (rows at the frame's bottom), got {s['bonnet_rows']!r}")
    out["drop_every"] = int(s["drop_every"])
    out["speedup"] = int(s["speedup"])
    out["washout_every"] = int(s["washout_every"])
    out["washout_frames"] = int(s["washout_frames"])
    if s["bonnet_rows"] == 0 and out["bonnet_curve"] > 0:
        raise ConfigError(f"disturb.bonnet_curve is set ({s['bonnet_curve']!r}) but disturb.bonnet_rows is 0 (off): "
                          f"set bonnet_rows too")
    out["bonnet_rows"] = int(s["bonnet_rows"])
    out["seed"] = int(s["seed"])
    return out


def is_active(spec: dict[str, Any] | None) -> bool:
    """True when a ``disturb`` section switches any disturbance on (the seed alone does not)."""
    if not spec:
        return False
    return any(spec.get(k, 0) for k in DEFAULTS if k not in ("seed", "washout_frames"))


def kept_indices(n: int, drop_every: int) -> np.ndarray:
    """Source indices kept when every ``drop_every``-th of ``n`` frames is dropped (0: all kept)."""
    idx = np.arange(n)
    if drop_every >= 2:
        idx = idx[idx % drop_every != drop_every - 1]
    return idx


def source_indices(n: int, spec: dict[str, Any]) -> np.ndarray:
    """The source frames (of ``n``) a disturbed dataset keeps: every ``speedup``-th, then every
    ``drop_every``-th of those dropped."""
    up = spec["speedup"]
    frames = np.arange(n)[::up] if up >= 2 else np.arange(n)
    return frames[kept_indices(len(frames), spec["drop_every"])]


def retimed(timestamps: np.ndarray, speedup: int) -> np.ndarray:
    """Timestamps of every ``speedup``-th frame at the source's own interval: ``t_0 + (t - t_0) / speedup``."""
    t = np.asarray(timestamps, float)[::speedup]
    return t[0] + (t - t[0]) / speedup if len(t) else t


class DisturbedDataset(Dataset):
    """``dataset`` with its frames disturbed as ``spec`` (the config's ``disturb`` section) says.

    Same name, sequence, camera and LUT source as the wrapped dataset; timestamps and ground truth
    are those of the kept frames. Frame ``i`` is source frame ``source_index[i]`` disturbed by a pure
    function of ``(spec["seed"], source_index[i])``; a decode error of the source names its file.
    """

    def __init__(self, dataset: Dataset, spec: dict[str, Any]):
        self.base = dataset
        self.spec = check_spec(spec)
        self.name = dataset.name
        self.sequence = dataset.sequence
        self.camera = dataset.camera
        self.pitch_source = dataset.pitch_source
        self.height_source = dataset.height_source
        self.lateral_source = dataset.lateral_source
        self.axes_source = dataset.axes_source
        self.T_reference_camera = dataset.T_reference_camera
        if hasattr(dataset, "root"):
            self.root = dataset.root
        up = self.spec["speedup"]
        # the sped-up frames (every up-th, retimed), then every drop_every-th of those dropped
        times = retimed(dataset.timestamps, up) if up >= 2 else np.asarray(dataset.timestamps, float)
        self.source_index = source_indices(len(dataset), self.spec)
        self.timestamps = times[kept_indices(len(times), self.spec["drop_every"])]
        if dataset.gt_T_world_cam is not None:
            self.gt_T_world_cam = np.asarray(dataset.gt_T_world_cam)[self.source_index]
        if dataset.gt_vehicle_poses is not None:
            # source frame 0 is always kept, so these stay relative to the first kept frame
            self.gt_vehicle_poses = np.asarray(dataset.gt_vehicle_poses, float)[self.source_index]
        self._occluders = self._make_occluders() if self.spec["occluder_fraction"] > 0 else None

    def __len__(self) -> int:
        return int(len(self.source_index))

    def pitch_past(self, images, camera):
        """The wrapped dataset's (``Dataset.pitch_past``), from these disturbed frames ``images``."""
        return self.base.pitch_past(images, camera)

    def __getitem__(self, index: int) -> Frame:
        if not 0 <= index < len(self):
            raise IndexError(index)
        src = int(self.source_index[index])
        f = self.base[src]
        image = _io.checked_grey(f.image, self.camera, f.path)  # as the pipeline checks a frame
        return Frame(image=self.disturb(image, src), timestamp=float(self.timestamps[index]), path=f.path)

    def lut_source(self, T_vehicle_camera: np.ndarray):
        """The wrapped dataset's LUT source (the estimator is not told about the disturbance)."""
        return self.base.lut_source(T_vehicle_camera)

    # -- the disturbances ------------------------------------------------------------------------
    def washed_out(self, src: int) -> bool:
        """True when source frame ``src`` is one of the saturated frames (``washout_every``)."""
        n = self.spec["washout_every"]
        return n >= 2 and src % n >= n - self.spec["washout_frames"]

    def disturb(self, image: np.ndarray, src: int) -> np.ndarray:
        """Source frame ``src``'s image (uint8) disturbed: blur, occluders, gain/offset, noise; where it is
        washed out uniform white (or white less ``washout_noise``'s noise), but for its top ``washout_sky`` of
        the rows, as the source shows them."""
        s = self.spec
        if self.washed_out(src):
            out = np.full_like(image, 255)
            sigma = s["washout_noise"]
            if sigma > 0:
                rng = np.random.default_rng([s["seed"], src, _WASH])
                noise = rng.standard_normal(image.shape, dtype=np.float32) * np.float32(sigma)
                out = np.clip(np.rint(np.float32(255.0 - 3.0 * sigma) + noise), 0, 255).astype(np.uint8)
            rows = int(round(s["washout_sky"] * image.shape[0]))
            out[:rows] = image[:rows]
            return out
        img = image.astype(np.float32)
        if s["bonnet_rows"] > 0:  # the scene's nearest part: the optics and the sensor act on it too
            top = max(img.shape[0] - s["bonnet_rows"], 0)
            on = self.bonnet_scene(img.shape)[top:] == 0
            img[top:][on] = self.bonnet(img.shape)[on]
        if s["blur_px"] > 0:
            img = self.blur(img)
        if self._occluders is not None:
            mask_vals = self.occluder_layer(src)
            m = ~np.isnan(mask_vals)
            img[m] = mask_vals[m]
        if s["gain_jitter"] > 0 or s["offset_jitter"] > 0:
            g, o = self.photometric(src)
            img = img * np.float32(g) + np.float32(o)
        if s["noise_sigma"] > 0:
            rng = np.random.default_rng([s["seed"], src, _NOISE])
            img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(s["noise_sigma"])
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def bonnet(self, shape: tuple[int, int]) -> np.ndarray:
        """The ``bonnet_rows`` x width surface that ``bonnet_rows`` pastes over the bottom of every frame (float32
        grey levels, drawn once from ``seed``; fewer rows where the frame is shorter; read-only, made once a
        frame size)."""
        return self._bonnet(int(shape[0]), int(shape[1]))[0]

    def bonnet_scene(self, shape: tuple[int, int]) -> np.ndarray:
        """The frame's scene mask under ``bonnet_rows`` and ``bonnet_curve``: uint8 of `shape`, 0 on the bonnet,
        255 elsewhere (what ``camera.scene_mask`` takes; read-only, made once a frame size)."""
        return self._bonnet(int(shape[0]), int(shape[1]))[1]

    def _bonnet(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        made = self.__dict__.setdefault("_bonnets", {})  # by frame size
        if (h, w) not in made:
            made[(h, w)] = self._make_bonnet(h, w)
        return made[(h, w)]

    def _make_bonnet(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.spec["seed"], _BONNET])
        blocks = rng.normal(60.0, 25.0, (self.spec["bonnet_rows"] // 4 + 1, w // 4 + 1)).clip(0, 255)
        surface = np.kron(blocks, np.ones((4, 4)))[:min(self.spec["bonnet_rows"], h), :w].astype(np.float32)
        u = (np.arange(w) + 0.5 - w / 2.0) / (w / 2.0)  # -1 .. 1 across the image
        high = np.rint(self.spec["bonnet_rows"] * (1.0 - self.spec["bonnet_curve"] * u * u)).astype(int)
        mask = np.full((h, w), 255, np.uint8)
        mask[np.arange(h)[:, None] >= h - high[None, :]] = 0
        surface.setflags(write=False)
        mask.setflags(write=False)
        return surface, mask

    def photometric(self, src: int) -> tuple[float, float]:
        """(gain, offset [grey levels]) of source frame ``src``."""
        u, v = np.random.default_rng([self.spec["seed"], src, _PHOTO]).uniform(-1.0, 1.0, 2)
        return 1.0 + self.spec["gain_jitter"] * float(u), self.spec["offset_jitter"] * float(v)

    def focus_of_expansion(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(FOE (u, v) px, None) for a forward camera, else (None, unit flow direction in the image)."""
        from egoga import config as config_mod

        cam = self.camera
        R_vc = config_mod.T_vehicle_camera(cam)[:3, :3]
        d = R_vc.T @ np.array([1.0, 0.0, 0.0])  # the direction of travel in the camera frame
        if cam.bev_mode == "project" and d[2] > 0.3:
            return np.array([cam.fx * d[0] / d[2] + cam.cx, cam.fy * d[1] / d[2] + cam.cy]), None
        flow = np.array([cam.fx * d[0], cam.fy * d[1]])
        n = np.linalg.norm(flow)
        return None, (flow / n if n > 0 else np.array([0.0, -1.0]))

    def blur(self, img: np.ndarray) -> np.ndarray:
        """Radial (forward camera) or linear (downward camera) motion blur of ``blur_px`` (float32 image)."""
        import cv2

        L = self.spec["blur_px"]
        h, w = img.shape
        n = int(math.ceil(L)) + 1
        ts = np.linspace(-0.5, 0.5, n, dtype=np.float32)
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        foe, direction = self.focus_of_expansion()
        acc = np.zeros_like(img)
        if foe is not None:
            corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
            r_max = float(np.max(np.linalg.norm(corners - foe, axis=1)))
            du, dv = u - np.float32(foe[0]), v - np.float32(foe[1])
            for t in ts:  # a point at distance r from the FOE is smeared over t * L * r / r_max
                k = np.float32(t * L / r_max)
                acc += cv2.remap(img, u + k * du, v + k * dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        else:
            for t in ts:
                acc += cv2.remap(img, u + np.float32(t * L * direction[0]), v + np.float32(t * L * direction[1]),
                                 cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        return acc / np.float32(n)

    def _make_occluders(self) -> list[dict[str, float]]:
        cam = self.camera
        h, w = cam.height_px, cam.width
        rng = np.random.default_rng([self.spec["seed"], _OCCL])
        area = self.spec["occluder_fraction"] * w * h / 3.0
        out = []
        for i in range(3):
            band0, band1 = round(i * h / 3), round((i + 1) * h / 3)
            bh = band1 - band0
            rh = max(1, min(bh, round(bh * rng.uniform(0.7, 1.0))))
            rw = min(w, max(1, round(area / rh)))
            if rw == w:  # too wide for the band's height: use the whole band
                rh = min(bh, max(1, round(area / w)))
            out.append({
                "row0": band0 + int(rng.integers(0, bh - rh + 1)), "rows": rh, "cols": rw,
                "x0": float(rng.uniform(0, w)), "speed": float(rng.uniform(2.0, 6.0) * rng.choice([-1, 1])),
                "level": OCCLUDER_LEVELS[i],
            })
        return out

    def occluder_layer(self, src: int) -> np.ndarray:
        """(H, W) float32: the occluders' grey level where they cover source frame ``src``, NaN elsewhere."""
        cam = self.camera
        layer = np.full((cam.height_px, cam.width), np.nan, np.float32)
        for oc in self._occluders or []:
            x = int(math.floor(oc["x0"] + oc["speed"] * src)) % cam.width
            cols = (x + np.arange(oc["cols"])) % cam.width  # wraps around the side edges
            layer[oc["row0"]:oc["row0"] + oc["rows"], cols] = oc["level"]
        return layer


__all__ = ["DEFAULTS", "DisturbedDataset", "check_spec", "is_active", "kept_indices", "source_indices"]
