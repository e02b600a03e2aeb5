"""Configuration: one nested dict of sections, defaults taken from the C++ options structs.

A config file (TOML or JSON) overrides any subset of it; unknown keys are errors. The resolved
config (defaults + file + command line + the dataset's calibration) is written next to every
result, and can be fed back with ``--config``.

Sections:
    camera:   height [m], pitch [rad, positive down], roll [rad], vehicle_rows (rows at the image's bottom that
              show the vehicle itself, its bonnet: neither the BEV nor the front end reads them), scene_mask (an
              image file of the frames' size, black where a pixel shows the vehicle, a bonnet's curved edge or a
              mount, and read as vehicle_rows are; in a config file relative to its folder, in overrides to the
              working directory, and absolute once loaded): ``null`` keeps the dataset's value
    bev:      mode ("project" | "image" | null = dataset's), res, x_min, x_max, y_min, y_max [m], floor_res
    ga:       the genetic search (egoga._core.GaConfig fields)
    odometry: min_texture_std [grey levels], min_confidence (below it a pair falls back, flagged low_confidence),
              normalize_intensity (each frame's grey levels mapped onto a running mean and standard deviation
              before the cost: invariant to per-frame gain and offset; false = the paper's raw grey levels;
              null = true for a projecting camera, false for a camera looking down at a floor),
              accel_scale and accel_window (the body's pitch under acceleration), distance_weight (a
              pair's road distance weighed into its forward motion, on the search's scale), max_accel [m/s^2] and
              speed_slack [m] (the speed gate: a pair whose searched forward motion is more than
              max_accel dt^2 + speed_slack off the recent speeds falls back, flagged implausible, with dt^2
              growing to dt times the time since the last pair that measured anything; max_accel
              0 = off, null = MAX_ACCEL_ROAD for a projecting camera, 0 otherwise; speed_slack null = 2.5
              BEV cells),
              lateral ("kinematic": each pair's lateral motion from its forward motion and turn by the car's
              lever_arm [m] and crab_angle [rad], null = the dataset's; "search": the search's own; null =
              kinematic where the dataset knows its car and the camera projects, see lateral_model)
    lut:      alpha (K = 2^alpha, null = log2(ga.population)), seed, path (a LUT file, null = build; in a config
              file relative to its folder, in overrides to the working directory, and absolute once loaded)
    rotation: source ("image": measured from tracked corners and kept by the search, see
              egoga.rotation; "none": searched by the GA; null = "image" for a projecting camera,
              "none" for a camera looking down at a floor), lock (the measured genes the search keeps,
              out of dtheta, dpitch, droll; the others it searches), max_sigma_deg (a pair whose measured
              yaw has a first-order standard deviation above this is searched instead; null = the camera's,
              else MAX_SIGMA_DEG_ROAD), standstill (true: a pair the image shows as a pure rotation, the
              camera at rest, is taken as no translation whatever the BEV search finds; flag
              "stationary"), road_distance (true: each pair's translation length from the tracks on the
              road ahead at the camera height, the speed gate's reference where it is found; frames.csv
              road_distance), features,
              min_inliers, ransac_px, window_px and levels (the Lucas-Kanade window, odd, and pyramid levels),
              workers (threads over the pairs of a chunk; 0: one per core)
    disturb:  seeded frame disturbances for robustness runs, all off by default (see egoga.disturb)
    output:   roll_leak_per_m (the written 3-D trajectory's summed roll decays to level by this per metre),
              axes_pitch (the written poses' camera axes pitched against the image's [rad], each pair's
              rotation re-expressed in them; null = the dataset's, KITTI: its ground truth's, see
              egoga.calibration)
    device:   "auto" | "cpu" | "cuda" | "cuda:N" (CUDA device N of the visible ones; "cuda": the current one,
              device 0 unless the thread set another)
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

from egoga import _core
from egoga import disturb as disturb_mod
from egoga._values import plain
from egoga.datasets.base import CameraSpec, camera_field
from egoga.errors import ConfigError

DEVICES = ("auto", "cpu", "cuda")  # and "cuda:N" (parse_device)
ROTATION_SOURCES = (None, "image", "none")
ROTATION_GENES = ("dtheta", "dpitch", "droll")
BEV_MODES = {"project": _core.BevMode.project, "image": _core.BevMode.image}


def _fields(obj) -> dict[str, Any]:
    out = {}
    for name in dir(obj):
        if name.startswith("_") or name == "check":
            continue
        value = getattr(obj, name)
        if callable(value):
            continue
        if isinstance(value, tuple):
            value = [_short(v) for v in value]
        out[name] = _short(value)
    return out


def _short(value):
    # float32 fields of the C++ structs read back as e.g. 0.30000001192092896: keep 7 digits.
    return float(f"{value:.7g}") if isinstance(value, float) else value


#: Decay of the written trajectory's accumulated roll towards level, per metre driven
#: (:func:`egoga.trajectory.lift_to_kitti`): chosen on the ground truth of KITTI 00-10 with the front
#: end's per-pair roll noise and the range of biases measured on the shared subsets once the rotations
#: are written in the ground truth's axes (benchmarks/bench_lift.py; docs/PERFORMANCE.md, "The 3-D lift
#: over whole sequences" and "The axes of the written poses").
ROLL_LEAK_PER_M = 0.0005


def default_config() -> dict[str, Any]:
    """The default configuration (a fresh dict)."""
    bev = _fields(_core.BevConfig())
    bev["mode"] = None
    ga = _fields(_core.GaConfig())
    core = _core.OdometryConfig()
    return {
        "camera": {"height": None, "pitch": None, "roll": None, "vehicle_rows": None, "scene_mask": None},
        "bev": bev,
        "ga": ga,
        "odometry": {"min_texture_std": core.min_texture_std, "min_confidence": _short(core.min_confidence),
                     "normalize_intensity": None, "accel_scale": None, "accel_window": _short(core.accel_window),
                     "distance_weight": DISTANCE_WEIGHT_ROAD,
                     "max_accel": None, "speed_slack": None, "lateral": None, "lever_arm": None, "crab_angle": None},
        "lut": {"alpha": None, "seed": 0, "path": None},
        "rotation": {"source": None, "lock": ["dtheta", "dpitch", "droll"], "max_sigma_deg": None,
                     "standstill": True, "road_distance": True, "features": 1000, "min_inliers": 30,
                     "ransac_px": 0.5, "window_px": 11, "levels": 3, "workers": 0, "span_pairs": 5},
        "disturb": dict(disturb_mod.DEFAULTS),
        "output": {"roll_leak_per_m": ROLL_LEAK_PER_M, "axes_pitch": None},
        "device": "auto",
    }


def merge(base: dict[str, Any], overrides: dict[str, Any], where: str = "config") -> dict[str, Any]:
    """``base`` updated by ``overrides``; a key absent from ``base`` raises ConfigError.

    A numpy scalar or array among the overrides becomes the Python value it holds
    (:func:`egoga._values.plain`: ``np.int64(64)`` is 64, ``np.float32(0.02)`` is 0.02, ``np.True_`` is
    True), so that validation judges it as the number or switch it is and the resolved config is
    plain JSON."""
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        if key not in out:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(sorted(out))})")
        if isinstance(out[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.{key} must be a table of options")
            out[key] = merge(out[key], value, f"{where}.{key}")
        else:
            out[key] = plain(copy.deepcopy(value))
    return out


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None,
                base: dict[str, Any] | None = None) -> dict[str, Any]:
    """Defaults, then ``base`` (a dataset's ``config_defaults``), then the file at ``path`` (TOML or
    JSON), then ``overrides``."""
    cfg = default_config()
    if base:
        cfg = merge(cfg, base, "dataset defaults")
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: config file not found")
        try:
            if p.suffix.lower() == ".json":
                data = json.loads(p.read_text())
            else:
                try:
                    import tomllib
                except ModuleNotFoundError:  # Python < 3.11
                    import tomli as tomllib
                data = tomllib.loads(p.read_text())
        except (ValueError, OSError) as e:
            raise ConfigError(f"{p}: cannot parse config file: {e}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: a config file is a table of sections")
        data.pop("resolved_camera", None)  # written for reference in resolved configs
        data.pop("egoga_version", None)
        for section, key in (("lut", "path"), ("camera", "scene_mask")):
            sec = data.get(section)
            if isinstance(sec, dict) and isinstance(sec.get(key), str) and sec[key].strip():
                # a file beside the config, wherever it is run from; absolute in the config.json written back
                sec[key] = str((p.parent / sec[key]).resolve())
        cfg = merge(cfg, data, str(p))
    if overrides:
        # a run's own resolved config (config.json, RunResult.config) as overrides: its reference keys go too
        overrides = {k: v for k, v in overrides.items() if k not in ("resolved_camera", "egoga_version")}
        cfg = merge(cfg, overrides, "override")
    for section, key in (("lut", "path"), ("camera", "scene_mask")):
        path = cfg[section][key]
        if isinstance(path, str) and path.strip():
            # a file named in the overrides (or the dataset's defaults) is the working directory's: absolute, so
            # that the config.json written back names it from wherever it is fed back (a file's is absolute already)
            cfg[section][key] = str(Path(path).resolve())
    validate(cfg)
    return cfg


def _int_range(cls, key: str) -> str:
    """The integers the C++ field ``key`` of a fresh ``cls()`` holds, as "an integer in [lo, hi)": its
    signedness and width, probed (ga.seed is a std::uint64_t, the counts ints)."""
    def holds(v: int) -> bool:
        try:
            setattr(cls(), key, v)
        except (TypeError, RuntimeError, ValueError):
            return False
        return True

    signed = holds(-1)
    # the first width whose bound the field refuses: 2^(bits-1) for a signed field, 2^bits for an unsigned one
    bits = next((b for b in (8, 16, 32) if not holds(2 ** (b - 1) if signed else 2**b)), 64)
    return f"an integer in [-2^{bits - 1}, 2^{bits - 1})" if signed else f"an integer in [0, 2^{bits})"


def _set_fields(obj, values: dict[str, Any], where: str) -> None:
    for key, value in values.items():
        items = value if isinstance(value, (list, tuple)) else [value]
        if any(isinstance(v, bool) for v in items) and not isinstance(getattr(obj, key, None), bool):
            # true / false would pass as 1 / 0 (bool is an int in Python and to nanobind)
            expected = type(getattr(obj, key, None)).__name__
            raise ConfigError(f"{where}.{key}: invalid value {value!r} (expected {expected}, not a boolean)")
        try:
            setattr(obj, key, value)
        except (TypeError, RuntimeError):  # nanobind: a multi-line overload list, or std::bad_cast
            expected = type(getattr(obj, key)).__name__
            if isinstance(value, int) and expected == "int":  # an integer the C++ field cannot hold
                expected = _int_range(type(obj), key)
            raise ConfigError(f"{where}.{key}: invalid value {value!r} (expected {expected})") from None
        except ValueError as e:
            raise ConfigError(f"{where}.{key}: invalid value {value!r} ({e})") from None


def parse_device(device) -> tuple[str, int]:
    """``(kind, ordinal)`` of a ``device`` setting: "auto", "cpu" and "cuda" with ordinal -1 (the thread's
    current CUDA device), "cuda:N" as ("cuda", N). ConfigError for anything else."""
    if isinstance(device, str):
        if device in DEVICES:
            return device, -1
        head, sep, tail = device.partition(":")
        if head == "cuda" and sep and tail.isascii() and tail.isdigit() and int(tail) < 2**31:
            return "cuda", int(tail)
    raise ConfigError(f"device must be one of {', '.join(DEVICES)} or cuda:N (N a CUDA device's ordinal), "
                      f"got {device!r}")


def resolved_device(requested: str, backend: str) -> str:
    """The ``device`` setting that gives again the backend a run with ``requested`` took (``backend``:
    ``Odometry.device``, "cpu" or "cuda:<card>"): "auto" becomes "cpu" or "cuda", a named device stays."""
    if requested != "auto":
        return requested
    return "cpu" if backend == "cpu" else "cuda"


def validate(cfg: dict[str, Any]) -> None:
    """Raise ConfigError if a value is out of range (the C++ ``check()`` does the numeric part)."""
    parse_device(cfg["device"])
    mode = cfg["bev"]["mode"]
    if mode is not None and (not isinstance(mode, str) or mode not in BEV_MODES):  # a list or table: unhashable
        raise ConfigError(f"bev.mode must be 'project', 'image' or null, got {mode!r}")
    ga = _core.GaConfig()
    _set_fields(ga, cfg["ga"], "ga")
    ga.check()
    bev = _core.BevConfig()
    _set_fields(bev, {k: v for k, v in cfg["bev"].items() if k != "mode"}, "bev")
    bev.check()
    alpha = cfg["lut"]["alpha"]
    if alpha is not None and (not isinstance(alpha, int) or isinstance(alpha, bool) or not 0 <= alpha <= 12):
        raise ConfigError(f"lut.alpha must be an integer in [0, 12] (K = 2^alpha), got {alpha!r}")
    for key in ("height", "pitch", "roll", "vehicle_rows"):  # CameraSpec's rules, met again by the resolved camera
        if cfg["camera"][key] is not None:
            camera_field(key, cfg["camera"][key], " or null (the dataset's)")
    mask = cfg["camera"]["scene_mask"]
    if mask is not None and (not isinstance(mask, str) or not mask.strip()):
        raise ConfigError(f"camera.scene_mask must be an image file's path or null (the dataset's), got {mask!r}")
    seed = cfg["lut"]["seed"]
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
        raise ConfigError(f"lut.seed must be an integer in [0, 2^32), got {seed!r}")
    path = cfg["lut"]["path"]
    if path is not None and (not isinstance(path, str) or not path.strip()):
        raise ConfigError(f"lut.path must be a file name or null, got {path!r}")
    v = cfg["odometry"]["min_texture_std"]
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ConfigError(f"odometry.min_texture_std must be a finite number >= 0 [grey levels], got {v!r}")
    v = cfg["odometry"]["min_confidence"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v < 1.0):
        raise ConfigError(f"odometry.min_confidence must be a number in [0, 1), got {v!r}")
    v = cfg["odometry"]["normalize_intensity"]
    if v is not None and not isinstance(v, bool):
        raise ConfigError(f"odometry.normalize_intensity must be true, false or null, got {v!r}")
    v = cfg["odometry"]["accel_scale"]
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and abs(v) <= 0.1)):
        raise ConfigError(f"odometry.accel_scale must be a number in [-0.1, 0.1] [s^2/m] or null, got {v!r}")
    v = cfg["odometry"]["distance_weight"]
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
        raise ConfigError(f"odometry.distance_weight must be a number in [0, 1] (0: none), got {v!r}")
    v = cfg["odometry"]["accel_window"]
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0.05 <= v <= 10):
        raise ConfigError(f"odometry.accel_window must be a number in [0.05, 10] [s], got {v!r}")
    v = cfg["odometry"]["max_accel"]
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and 0 <= v <= 1000)):
        raise ConfigError(f"odometry.max_accel must be a number in [0, 1000] [m/s^2] or null, got {v!r}")
    v = cfg["odometry"]["speed_slack"]
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and 0 <= v <= 100)):
        raise ConfigError(f"odometry.speed_slack must be a number in [0, 100] [m] or null, got {v!r}")
    v = cfg["odometry"]["lateral"]
    if v not in LATERAL_MODELS:
        raise ConfigError(f"odometry.lateral must be 'kinematic', 'search' or null, got {v!r}")
    v = cfg["odometry"]["lever_arm"]
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and abs(v) <= 10)):
        raise ConfigError(f"odometry.lever_arm must be a number in [-10, 10] [m] or null, got {v!r}")
    v = cfg["odometry"]["crab_angle"]
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and abs(v) <= 0.1)):
        raise ConfigError(f"odometry.crab_angle must be a number in [-0.1, 0.1] [rad] or null, got {v!r}")
    rot = cfg["rotation"]
    if rot["source"] not in ROTATION_SOURCES:
        raise ConfigError(f"rotation.source must be 'image', 'none' or null, got {rot['source']!r}")
    lock = rot["lock"]
    if not isinstance(lock, list) or any(g not in ROTATION_GENES for g in lock) or len(set(lock)) != len(lock):
        raise ConfigError(f"rotation.lock must be a list of distinct genes out of {', '.join(ROTATION_GENES)}, "
                          f"got {lock!r}")
    for key in ("standstill", "road_distance"):
        if not isinstance(rot[key], bool):
            raise ConfigError(f"rotation.{key} must be true or false, got {rot[key]!r}")
    v = rot["workers"]
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 1024:
        raise ConfigError(f"rotation.workers must be an integer in [0, 1024] (0: one per core), got {v!r}")
    for key in ("features", "min_inliers"):
        v = rot[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 8 <= v <= 100000:
            raise ConfigError(f"rotation.{key} must be an integer in [8, 100000], got {v!r}")
    v = rot["span_pairs"]
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 50:
        raise ConfigError(f"rotation.span_pairs must be an integer in [0, 50] (0 or 1: off), got {v!r}")
    v = rot["window_px"]
    if isinstance(v, bool) or not isinstance(v, int) or v < 5 or v > 101 or v % 2 == 0:
        raise ConfigError(f"rotation.window_px must be an odd integer in [5, 101] (pixels), got {v!r}")
    v = rot["levels"]
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 6:
        raise ConfigError(f"rotation.levels must be an integer in [0, 6], got {v!r}")
    for key, unit, nullable in (("ransac_px", "pixels", False), ("max_sigma_deg", "degrees", True)):
        v = rot[key]
        if (v is not None or not nullable) and (
                isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0)):
            raise ConfigError(f"rotation.{key} must be a positive number [{unit}]{' or null' if nullable else ''}, "
                              f"got {v!r}")
    if "disturb" in cfg:
        disturb_mod.check_spec(cfg["disturb"])
    v = cfg["output"]["roll_leak_per_m"]
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1):
        raise ConfigError(f"output.roll_leak_per_m must be a number in [0, 1] [1/m], got {v!r}")
    v = cfg["output"]["axes_pitch"]
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                                      and abs(v) <= 0.1)):
        raise ConfigError(f"output.axes_pitch must be null or a number in [-0.1, 0.1] [rad], got {v!r}")


def axes_pitch(cfg: dict[str, Any], spec: CameraSpec) -> float:
    """output.axes_pitch for this camera: the config's, else the dataset's (``CameraSpec.axes_pitch``)."""
    v = cfg["output"]["axes_pitch"]
    return float(spec.axes_pitch if v is None else v)


#: rotation.max_sigma_deg on a real road [deg]: a pair's measured yaw is kept up to this first-order
#: standard deviation. KITTI's pairs give 0.001-0.011 deg at 10 Hz, and up to 0.03 deg a pair when
#: frames are dropped (2.4 m a pair), where the BEV's searched yaw is off by 0.05-0.2 deg (and by 3.6 deg
#: once): with every second frame dropped the shared subsets' pooled t_err / r_err are 3.20 / 4.08 at
#: 0.01, 2.74 / 2.20 at 0.02, 2.68 / 2.06 at 0.03 and 2.58 / 2.37 at 0.05, and the clean subsets the same
#: at each (docs/PERFORMANCE.md, "The speed gate").
MAX_SIGMA_DEG_ROAD = 0.03


def max_sigma_deg(cfg: dict[str, Any], spec: CameraSpec) -> float:
    """rotation.max_sigma_deg for this camera: the config's choice, else the camera's own
    (``CameraSpec.max_sigma_deg``, the synthetic road's 0.01), else MAX_SIGMA_DEG_ROAD."""
    v = cfg["rotation"]["max_sigma_deg"]
    if v is not None:
        return float(v)
    return float(spec.max_sigma_deg) if spec.max_sigma_deg is not None else MAX_SIGMA_DEG_ROAD


def road_distance(cfg: dict[str, Any], spec: CameraSpec) -> bool:
    """rotation.road_distance for this camera: the config's switch, for a projecting camera only (one
    looking down at a floor has no road ahead; its rotation is searched anyway, see rotation_source)."""
    return bool(cfg["rotation"]["road_distance"]) and resolve_camera(cfg, spec).bev_mode == "project"


def rotation_source(cfg: dict[str, Any], spec: CameraSpec) -> str:
    """"image" or "none" for this camera: the config's choice, else by the BEV mode (a camera looking
    down at a floor sees one plane head-on, where the essential matrix is degenerate)."""
    src = cfg["rotation"]["source"]
    if src is not None:
        return src
    return "none" if resolve_camera(cfg, spec).bev_mode == "image" else "image"


def normalize_intensity(cfg: dict[str, Any], spec: CameraSpec) -> bool:
    """odometry.normalize_intensity for this camera: the config's choice, else by the BEV mode. On a
    road it takes out auto-exposure at no cost on clean frames; on a floor seen from above the view's
    content changes its global moments as it slides, and the indoor suite's loop-closure gap doubled
    (docs/PERFORMANCE.md)."""
    v = cfg["odometry"]["normalize_intensity"]
    if v is not None:
        return bool(v)
    return resolve_camera(cfg, spec).bev_mode != "image"


#: odometry.accel_scale of a projecting camera on a car [s^2/m]: the translation grows by 1 % per m/s²
#: of acceleration. Chosen leave-one-out on the shared KITTI subsets (each subset's best over the other
#: three: 0.0075-0.0125) and about a passenger car's pitch gradient, 0.05 deg per m/s² at the BEV's
#: 20 m (docs/PERFORMANCE.md, "Body pitch under acceleration").
ACCEL_SCALE_ROAD = 0.01


def accel_scale(cfg: dict[str, Any], spec: CameraSpec) -> float:
    """odometry.accel_scale for this camera: the config's choice, else the camera's own
    (``CameraSpec.accel_scale``), else ACCEL_SCALE_ROAD for a projecting camera and 0 for one looking
    down at a floor (the image is the BEV: a pitch hardly changes its scale)."""
    v = cfg["odometry"]["accel_scale"]
    if v is not None:
        return float(v)
    if spec.accel_scale is not None:
        return float(spec.accel_scale)
    return ACCEL_SCALE_ROAD if resolve_camera(cfg, spec).bev_mode != "image" else 0.0


#: odometry.distance_weight: a pair's road distance (rotation.road_distance, on the search's own scale)
#: weighs this much in its output forward motion. The two errors are nearly independent (correlation
#: -0.08 to +0.41 on the shared KITTI subsets) and the distance's per-pair scatter is 1.0-1.6 times the
#: search's (std 3.96 / 2.63, 6.22 / 6.09, 18.9 / 12.1, 4.42 / 3.80 % on 06 / 00 / 07 / 01 against the
#: ground truth): inverse-variance weights of 0.29-0.49, of which 0.3 (docs/PERFORMANCE.md, "The road
#: distance weighed in"). Only where a distance is measured: a projecting camera's.
DISTANCE_WEIGHT_ROAD = 0.3

#: odometry.max_accel of a projecting camera on a car [m/s^2]: what a car brakes or accelerates at, at most.
MAX_ACCEL_ROAD = 10.0
#: odometry.speed_slack of a projecting camera, in BEV cells (bev.res): the searched forward motion's own
#: noise, which the gate must hold at any frame rate (|dx - v dt| up to 0.16 m on the shared KITTI subsets
#: at 10 Hz and 0.1 m cells, where nothing is gated; a collapse under occluders is 1 m off;
#: docs/PERFORMANCE.md, "The speed gate").
SPEED_SLACK_CELLS = 2.5


def max_accel(cfg: dict[str, Any], spec: CameraSpec) -> float:
    """odometry.max_accel for this camera (OdometryConfig::max_accel): the config's choice, else
    MAX_ACCEL_ROAD for a projecting camera and 0 (off) for one looking down at a floor, whose robot
    and pixel size the gate was not measured for."""
    v = cfg["odometry"]["max_accel"]
    if v is not None:
        return float(v)
    return MAX_ACCEL_ROAD if resolve_camera(cfg, spec).bev_mode != "image" else 0.0


def speed_slack(cfg: dict[str, Any]) -> float:
    """odometry.speed_slack [m] (OdometryConfig::speed_slack): the config's choice, else
    SPEED_SLACK_CELLS BEV cells."""
    v = cfg["odometry"]["speed_slack"]
    return float(v) if v is not None else SPEED_SLACK_CELLS * float(cfg["bev"]["res"])


#: Values of odometry.lateral (None: by the camera, see lateral_model).
LATERAL_MODELS = (None, "kinematic", "search")


def lateral_model(cfg: dict[str, Any], spec: CameraSpec) -> tuple[bool, float, float]:
    """(kinematic, lever_arm [m], crab_angle [rad]) of this camera's vehicle (OdometryConfig::nonholonomic).

    The lever arm and crab angle are the config's (``odometry.lever_arm``, ``crab_angle``), else the
    dataset's (``CameraSpec.lever_arm``, ``crab_angle``). ``odometry.lateral`` "search" searches the
    lateral motion, "kinematic" derives it and needs a lever arm; null derives it where a lever arm is
    known and the camera projects (a floor camera's platform may move sideways).
    """
    mode = cfg["odometry"]["lateral"]
    lever = cfg["odometry"]["lever_arm"]
    if lever is None:
        lever = spec.lever_arm
    crab = cfg["odometry"]["crab_angle"]
    if crab is None:
        crab = spec.crab_angle
    if mode == "search":
        return False, 0.0, 0.0
    if lever is None:
        if mode == "kinematic":
            raise ConfigError("odometry.lateral = 'kinematic' needs the vehicle's lever arm: set odometry.lever_arm "
                              "(the rear axle's distance behind the point below the camera, in metres)")
        return False, 0.0, 0.0
    if mode is None and resolve_camera(cfg, spec).bev_mode == "image":
        return False, 0.0, 0.0
    return True, float(lever), float(crab)


def lut_size(cfg: dict[str, Any]) -> int:
    """K = 2^alpha entries (alpha defaults to log2 of the population: one seed per LUT entry)."""
    alpha = cfg["lut"]["alpha"]
    if alpha is None:
        return int(cfg["ga"]["population"])
    return 1 << int(alpha)


def resolve_camera(cfg: dict[str, Any], spec: CameraSpec) -> CameraSpec:
    """The dataset's calibration with the config's camera and BEV-mode overrides applied."""
    from dataclasses import replace

    kw = {k: v for k, v in cfg["camera"].items() if v is not None}
    if cfg["bev"]["mode"] is not None:
        kw["bev_mode"] = cfg["bev"]["mode"]
    return replace(spec, **kw)


def dataset_camera(cfg: dict[str, Any], dataset) -> tuple[CameraSpec, str]:
    """``(camera, pitch_source)``: the dataset's camera as a run under ``cfg`` takes it, and where its pitch came from.

    A dataset whose camera's pitch comes from its own frames (a folder without ``pitch:`` reads it; KITTI checks
    its other sequences' pitch against them) took it where it opened, before this config: vehicle pixels the
    config names (``camera.vehicle_rows``, ``scene_mask``) and the dataset did not were in those frames' tracks,
    and a bonnet's do not move (on the built-in road under a curved bonnet 40 rows high: no pitch at all, so a
    level camera, for 0.0172 rad past it). Such a pitch is taken again from the run's own frames (``dataset``: a
    disturbed one's, if so) past those pixels (``Dataset.pitch_past``), and warned where it changes. A dataset
    whose pitch came from its frames and that cannot take it again keeps it, warned, naming where to put the
    pixels; so does one whose frames stop decoding during the read. Otherwise the dataset's camera."""
    import warnings
    from dataclasses import replace

    spec, source = dataset.camera, str(getattr(dataset, "pitch_source", ""))
    cam = cfg["camera"]
    rows = cam["vehicle_rows"] is not None and cam["vehicle_rows"] != spec.vehicle_rows
    mask = cam["scene_mask"] is not None and cam["scene_mask"] != spec.scene_mask_record()
    if cam["pitch"] is not None or not (rows or mask):
        return spec, source
    key = "vehicle_rows and scene_mask" if rows and mask else "vehicle_rows" if rows else "scene_mask"
    from egoga.datasets.kitti import FRAMES_PITCH_PAIRS
    from egoga.errors import DataError

    failed: list[DataError] = []

    def images():  # a frame that does not decode ends the read (the run names it when it reaches it)
        for i in range(min(len(dataset), FRAMES_PITCH_PAIRS + 1)):
            try:
                image = dataset[i].image
            except DataError as e:
                failed.append(e)
                return
            yield image

    past = dataset.pitch_past(images(), resolve_camera(cfg, spec)) if hasattr(dataset, "pitch_past") else None
    if failed:
        warnings.warn(f"the camera's pitch ({source}) could not be taken again from the frames past the config's "
                      f"camera.{key}: {failed[0]}; it is kept as the dataset read it, the vehicle's pixels in its "
                      "tracks; set camera.pitch", UserWarning, stacklevel=3)
        return spec, source
    if past is None:
        if source.startswith(("the frames'", "level camera")):
            warnings.warn(f"the camera's pitch ({source}) was read from the frames before the config's camera."
                          f"{key} applied, so the vehicle's own pixels were in its tracks: name them in the "
                          "dataset's calibration (calib.txt's vehicle_rows: or scene_mask:), or set camera.pitch",
                          UserWarning, stacklevel=3)
        return spec, source
    pitch, source = float(past[0]), f"{past[1]}, read past the config's camera.{key}"
    if pitch != spec.pitch:
        warnings.warn(f"the camera's pitch, taken again from the frames past the config's camera.{key}: {pitch:.4f} "
                      f"rad ({source}; {spec.pitch:.4f} with the vehicle's pixels in their tracks); camera.pitch "
                      "overrides it", UserWarning, stacklevel=3)
    return replace(spec, pitch=pitch), source


def core_config(cfg: dict[str, Any], spec: CameraSpec) -> _core.OdometryConfig:
    """The C++ options struct for a dataset's camera (checked)."""
    cam = resolve_camera(cfg, spec)
    oc = _core.OdometryConfig()
    c = _core.CameraConfig()
    _set_fields(c, {"width": cam.width, "height_px": cam.height_px, "fx": cam.fx, "fy": cam.fy,
                    "cx": cam.cx, "cy": cam.cy, "height": cam.height, "pitch": cam.pitch,
                    "roll": cam.roll, "vehicle_rows": cam.vehicle_rows}, "camera")
    if cam.scene_mask is not None:
        c.scene_mask = cam.scene_mask_pixels()
    oc.camera = c
    b = _core.BevConfig()
    _set_fields(b, {k: v for k, v in cfg["bev"].items() if k not in ("mode", "floor_res")}, "bev")
    b.mode = BEV_MODES[cam.bev_mode]
    b.floor_res = cfg["bev"]["floor_res"] or cam.floor_res
    oc.bev = b
    g = _core.GaConfig()
    _set_fields(g, cfg["ga"], "ga")
    oc.ga = g
    oc.min_texture_std = float(cfg["odometry"]["min_texture_std"])
    oc.min_confidence = float(cfg["odometry"]["min_confidence"])
    oc.normalize_intensity = normalize_intensity(cfg, spec)
    oc.accel_scale = accel_scale(cfg, spec)
    oc.accel_window = float(cfg["odometry"]["accel_window"])
    oc.distance_weight = float(cfg["odometry"]["distance_weight"])
    oc.max_accel = max_accel(cfg, spec)
    oc.speed_slack = speed_slack(cfg)
    oc.nonholonomic, oc.lever_arm, oc.crab_angle = lateral_model(cfg, spec)
    kind, oc.cuda_device = parse_device(cfg["device"])
    oc.device = getattr(_core.Device, kind)
    oc.check()
    return oc


def T_vehicle_camera(spec: CameraSpec):
    """4x4 transform camera -> vehicle of a calibration (origin on the road below the camera)."""
    from egoga.trajectory import T_vehicle_camera as T_vc

    c = _core.CameraConfig()
    c.pitch, c.roll, c.height = spec.pitch, spec.roll, spec.height
    return T_vc(_core.mounting_rotation(c), spec.height)  # the core's mounting rotation
