// Python bindings of the egoga core: the one file that knows both C++ and Python.

#include <algorithm>
#include <cmath>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <limits>
#include <optional>

#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "egoga/backend.hpp"
#include "egoga/camera.hpp"
#include "egoga/cost.hpp"
#include "egoga/errors.hpp"
#include "egoga/ga_ops.hpp"
#include "egoga/odometry.hpp"
#include "egoga/philox.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using U8Image = nb::ndarray<const std::uint8_t, nb::ndim<2>, nb::device::cpu>;
using MotionArray = nb::ndarray<const float, nb::ndim<2>, nb::device::cpu, nb::c_contig>;

template <typename T>
nb::ndarray<nb::numpy, T> to_numpy(std::vector<T> v, std::vector<size_t> shape) {
  auto* heap = new std::vector<T>(std::move(v));
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::ndarray<nb::numpy, T>(heap->data(), shape.size(), shape.data(), owner);
}

egoga::Motion motion_of(const float* p, size_t n) {
  egoga::Motion m{p[0], p[1], p[2]};
  if (n == 7) {
    m.pitch = p[3];
    m.dpitch = p[4];
    m.roll = p[5];
    m.droll = p[6];
  }
  return m;
}

/// (N, 3) planar motions, or (N, 7) with the plane genes (pitch, dpitch, roll, droll).
std::vector<egoga::Motion> motions_from(const MotionArray& a) {
  if (a.ndim() != 2 || (a.shape(1) != 3 && a.shape(1) != 7))
    throw egoga::ConfigError("motions must be an (N, 3) array of (dx, dy, dtheta) or (N, 7) with (pitch, dpitch, roll, droll)");
  const size_t w = a.shape(1);
  std::vector<egoga::Motion> out(a.shape(0));
  const float* p = a.data();
  for (size_t i = 0; i < out.size(); ++i) out[i] = motion_of(p + w * i, w);
  return out;
}

/// A sequence of numbers as floats; anything else (a string, a bare number, None) is a ConfigError that
/// gives the expected `form` (nb::cast threw std::bad_cast, a RuntimeError without a word of what was wrong).
std::vector<float> floats_of(nb::handle h, const char* form) {
  std::vector<float> v;
  if (!nb::try_cast(h, v)) throw egoga::ConfigError(std::string(form) + ", got " + nb::repr(h).c_str());
  return v;
}

/// None, or a (dtheta, dpitch, droll[, stationary[, distance]]) sequence [rad, m]: a RotationPrior.
std::optional<egoga::RotationPrior> rotation_from(nb::handle h) {
  if (h.is_none()) return std::nullopt;
  const char* form = "a rotation prior is (dtheta, dpitch, droll[, stationary[, distance]]) or None";
  const std::vector<float> v = floats_of(h, form);
  if (v.size() < 3 || v.size() > 5) throw egoga::ConfigError(form);
  egoga::RotationPrior r{v[0], v[1], v[2]};
  if (v.size() >= 4) {
    if (v[3] != 0.0f && v[3] != 1.0f) throw egoga::ConfigError("a rotation prior's stationary entry is 0 or 1 (False or True)");
    r.stationary = v[3] == 1.0f;
  }
  if (v.size() == 5) r.distance = v[4];  // checked by the core (check_rotation), as the angles
  return r;
}

/// None (every cell), (kappa, half_width) or (kappa, half_width, tight_kappa): a Corridor.
/// A corridor's lever [m] (Corridor::lever), checked.
float checked_lever(float lever) {
  if (!(std::isfinite(lever) && std::abs(lever) <= 10.0f))
    throw egoga::ConfigError("a corridor's lever must be a number in [-10, 10] (m)");
  return lever;
}

egoga::Corridor corridor_from(nb::handle h) {
  if (h.is_none()) return egoga::Corridor{};
  const char* form =
      "a corridor is (kappa, half_width), (kappa, half_width, tight_kappa), (kappa, half_width, tight_kappa, lever) "
      "or None";
  const std::vector<float> v = floats_of(h, form);
  if (v.size() < 2 || v.size() > 4) throw egoga::ConfigError(form);
  egoga::Corridor c{v[0], v[1]};
  if (v.size() >= 3) {
    if (!(std::isfinite(v[2]) && v[2] >= 0.0f)) throw egoga::ConfigError("a corridor's tight_kappa must be >= 0");
    c.tight_kappa = v[2];
  }
  if (v.size() == 4) c.lever = checked_lever(v[3]);
  return c;
}

/// (N, 7) array of motions with their plane genes.
nb::ndarray<nb::numpy, float> genes_array(const std::vector<egoga::Motion>& ms) {
  std::vector<float> out(7 * ms.size());
  for (size_t i = 0; i < ms.size(); ++i) {
    const egoga::Motion& m = ms[i];
    const float g[7] = {m.dx, m.dy, m.dtheta, m.pitch, m.dpitch, m.roll, m.droll};
    for (int j = 0; j < 7; ++j) out[7 * i + j] = g[j];
  }
  return to_numpy(std::move(out), {ms.size(), 7});
}

/// An image argument: a 2-D uint8 array, taken as it is. Nothing is converted: a float frame in [0, 1]
/// cast to uint8 is all black (textureless), a 16-bit one wraps round, and either gave a run of flagged
/// or wrong pairs without an error.
U8Image image_arg(nb::handle h) {
  U8Image img;
  if (nb::try_cast(h, img, /*convert=*/false)) return img;
  std::string got = std::string("a ") + nb::inst_name(h).c_str();
  const nb::object dtype = nb::getattr(h, "dtype", nb::none());
  const nb::object shape = nb::getattr(h, "shape", nb::none());
  if (!dtype.is_none() && !shape.is_none())
    got = std::string("dtype ") + nb::str(dtype).c_str() + " of shape " + nb::str(shape).c_str();
  throw egoga::FrameError("a frame must be a 2-D uint8 array (8-bit grey levels) in host memory, got " + got +
                          ": convert it explicitly (egoga does not rescale grey levels)");
}

/// The ImageView of an image argument, refused unless every size and stride fits the core's int and
/// the rows follow each other without overlap (a stride of 2^31 or more read wrong rows, or outside
/// the array, where it was truncated to int).
egoga::ImageView view_of(const U8Image& img) {
  const std::size_t h = img.shape(0), w = img.shape(1);
  const std::size_t max = static_cast<std::size_t>(std::numeric_limits<int>::max());
  if (h == 0 || w == 0)
    throw egoga::FrameError("empty frame (" + std::to_string(w) + "x" + std::to_string(h) + " pixels)");
  if (h > max || w > max) throw egoga::FrameError("frame is larger than 2^31 - 1 pixels along a side");
  if (img.stride(1) != 1) throw egoga::FrameError("frame rows must be contiguous (a C-ordered uint8 array)");
  const std::int64_t stride = img.stride(0);
  if (stride <= 0)
    throw egoga::FrameError("negative or zero row stride (flipped or broadcast rows): pass np.ascontiguousarray(frame)");
  if (static_cast<std::uint64_t>(stride) < w) throw egoga::FrameError("row stride smaller than the frame's width (overlapping rows)");
  if (static_cast<std::uint64_t>(stride) > max) throw egoga::FrameError("row stride of 2^31 bytes or more: pass np.ascontiguousarray(frame)");
  egoga::ImageView v;
  v.data = img.data();
  v.height = static_cast<int>(h);
  v.width = static_cast<int>(w);
  v.stride = static_cast<int>(stride);
  return v;
}

/// The pixels of `v` row after row without padding (a copy).
std::vector<std::uint8_t> packed(const egoga::ImageView& v) {
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(v.width) * static_cast<std::size_t>(v.height));
  for (int r = 0; r < v.height; ++r)
    std::copy_n(v.data + static_cast<std::int64_t>(r) * v.stride, v.width,
                bytes.data() + static_cast<std::size_t>(r) * static_cast<std::size_t>(v.width));
  return bytes;
}

nb::tuple motion_tuple(const egoga::Motion& m) { return nb::make_tuple(m.dx, m.dy, m.dtheta); }

egoga::Motion motion_from(nb::handle h) {
  const char* form = "a motion is three numbers (dx, dy, dtheta), or seven with (pitch, dpitch, roll, droll)";
  const std::vector<float> t = floats_of(h, form);
  if (t.size() != 3 && t.size() != 7) throw egoga::ConfigError(form);
  return motion_of(t.data(), t.size());
}

/// A search's generation: 0 (the seeds) to cfg.max_iter.
void check_generation(const egoga::GaConfig& cfg, int generation) {
  if (generation < 0 || generation > cfg.max_iter)
    throw egoga::ConfigError("generation must be in [0, max_iter] = [0, " + std::to_string(cfg.max_iter) + "], got " +
                             std::to_string(generation));
}

nb::tuple genes_tuple(const egoga::Motion& m) {
  return nb::make_tuple(m.dx, m.dy, m.dtheta, m.pitch, m.dpitch, m.roll, m.droll);
}

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "egoga C++ core: BEV warp, GA search and the per-frame odometry step";

  // Typed errors: the Python classes live in egoga.errors (pure Python, importable first).
  nb::module_ errors = nb::module_::import_("egoga.errors");
  static nb::object py_config_error = errors.attr("ConfigError");
  static nb::object py_frame_error = errors.attr("FrameError");
  static nb::object py_backend_error = errors.attr("BackendError");
  static nb::object py_usage_error = errors.attr("UsageError");
  static nb::object py_core_error = errors.attr("EgogaError");
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const egoga::ConfigError& e) {
      PyErr_SetString(py_config_error.ptr(), e.what());
    } catch (const egoga::FrameError& e) {
      PyErr_SetString(py_frame_error.ptr(), e.what());
    } catch (const egoga::BackendError& e) {
      PyErr_SetString(py_backend_error.ptr(), e.what());
    } catch (const egoga::UsageError& e) {
      PyErr_SetString(py_usage_error.ptr(), e.what());
    } catch (const egoga::Error& e) {
      PyErr_SetString(py_core_error.ptr(), e.what());
    }
  });

  nb::enum_<egoga::Device>(m, "Device")
      .value("auto", egoga::Device::kAuto)
      .value("cpu", egoga::Device::kCpu)
      .value("cuda", egoga::Device::kCuda);
  nb::enum_<egoga::BevMode>(m, "BevMode")
      .value("project", egoga::BevMode::kProject)
      .value("image", egoga::BevMode::kImage);

  m.attr("FLAG_FIRST_FRAME") = static_cast<int>(egoga::kFlagFirstFrame);
  m.attr("FLAG_TEXTURELESS") = static_cast<int>(egoga::kFlagTextureless);
  m.attr("FLAG_NO_OVERLAP") = static_cast<int>(egoga::kFlagNoOverlap);
  m.attr("FLAG_FALLBACK") = static_cast<int>(egoga::kFlagFallback);
  m.attr("FLAG_LOW_CONFIDENCE") = static_cast<int>(egoga::kFlagLowConfidence);
  m.attr("FLAG_ROTATION_PRIOR") = static_cast<int>(egoga::kFlagRotationPrior);
  m.attr("FLAG_IMPLAUSIBLE") = static_cast<int>(egoga::kFlagImplausible);
  m.attr("FLAG_STATIONARY") = static_cast<int>(egoga::kFlagStationary);
  m.attr("FLAG_SPEED_SCAN") = static_cast<int>(egoga::kFlagSpeedScan);
  m.attr("FLAG_ATTITUDE_FREE") = static_cast<int>(egoga::kFlagAttitudeFree);
  m.attr("FLAG_DISTANCE_FUSED") = static_cast<int>(egoga::kFlagDistanceFused);
  m.attr("SPEED_GATE_HISTORY") = static_cast<int>(egoga::kSpeedGateHistory);
  m.attr("SPEED_GATE_MAX_RUN") = egoga::kSpeedGateMaxRun;
  m.attr("ACQUIRE_SAMPLES") = egoga::kAcquireSamples;
  m.attr("LOCK_DTHETA") = static_cast<int>(egoga::kLockDtheta);
  m.attr("LOCK_DPITCH") = static_cast<int>(egoga::kLockDpitch);
  m.attr("LOCK_DROLL") = static_cast<int>(egoga::kLockDroll);
  m.attr("INVALID_COST") = egoga::kInvalidCost;
  m.attr("COST_SCALE") = egoga::kCostScale;

  nb::class_<egoga::CameraConfig>(m, "CameraConfig")
      .def(nb::init<>())
      .def_rw("width", &egoga::CameraConfig::width)
      .def_rw("height_px", &egoga::CameraConfig::height_px)
      .def_rw("fx", &egoga::CameraConfig::fx)
      .def_rw("fy", &egoga::CameraConfig::fy)
      .def_rw("cx", &egoga::CameraConfig::cx)
      .def_rw("cy", &egoga::CameraConfig::cy)
      .def_rw("height", &egoga::CameraConfig::height)
      .def_rw("pitch", &egoga::CameraConfig::pitch)
      .def_rw("roll", &egoga::CameraConfig::roll)
      .def_rw("vehicle_rows", &egoga::CameraConfig::vehicle_rows)
      .def_prop_rw(
          "scene_mask",
          [](const egoga::CameraConfig& c) -> nb::object {
            if (c.scene_mask.empty()) return nb::none();
            const std::size_t w = static_cast<std::size_t>(std::max(c.width, 1));
            return nb::cast(to_numpy(c.scene_mask, {c.scene_mask.size() / w, w}));
          },
          [](egoga::CameraConfig& c, nb::handle mask) {
            if (mask.is_none()) {
              c.scene_mask.clear();
              return;
            }
            c.scene_mask = packed(view_of(image_arg(mask)));
          },
          nb::arg("mask").none(),
          "The vehicle anywhere in the image: a (height_px, width) uint8 array, 0 where a pixel shows the vehicle, "
          "non-zero where it shows the scene; None: none (a copy either way).")
      .def("check", &egoga::CameraConfig::check);

  nb::class_<egoga::BevConfig>(m, "BevConfig")
      .def(nb::init<>())
      .def_rw("mode", &egoga::BevConfig::mode)
      .def_rw("res", &egoga::BevConfig::res)
      .def_rw("x_min", &egoga::BevConfig::x_min)
      .def_rw("x_max", &egoga::BevConfig::x_max)
      .def_rw("y_min", &egoga::BevConfig::y_min)
      .def_rw("y_max", &egoga::BevConfig::y_max)
      .def_rw("floor_res", &egoga::BevConfig::floor_res)
      .def_rw("supersample", &egoga::BevConfig::supersample)
      .def("check", &egoga::BevConfig::check);

  auto motion_prop = [](auto member) {
    return std::make_pair([member](const egoga::GaConfig& c) { return motion_tuple(c.*member); },
                          [member](egoga::GaConfig& c, nb::handle h) { c.*member = motion_from(h); });
  };
  auto plane_prop = [](auto member) {
    return std::make_pair(
        [member](const egoga::GaConfig& c) {
          const egoga::PlaneSigma& p = c.*member;
          return nb::make_tuple(p.pitch, p.dpitch, p.roll, p.droll);
        },
        [member](egoga::GaConfig& c, nb::handle h) {
          const char* form = "plane sigmas are four numbers (pitch, dpitch, roll, droll)";
          const std::vector<float> t = floats_of(h, form);
          if (t.size() != 4) throw egoga::ConfigError(form);
          c.*member = egoga::PlaneSigma{t[0], t[1], t[2], t[3]};
        });
  };
  auto plane_seed_sigma = plane_prop(&egoga::GaConfig::plane_seed_sigma);
  auto plane_mutation_sigma = plane_prop(&egoga::GaConfig::plane_mutation_sigma);
  auto seed_sigma = motion_prop(&egoga::GaConfig::seed_sigma);
  auto mutation_sigma = motion_prop(&egoga::GaConfig::mutation_sigma);
  nb::class_<egoga::GaConfig>(m, "GaConfig")
      .def(nb::init<>())
      .def_rw("population", &egoga::GaConfig::population)
      .def_rw("max_iter", &egoga::GaConfig::max_iter)
      .def_rw("cost_threshold", &egoga::GaConfig::cost_threshold)
      .def_rw("stall_generations", &egoga::GaConfig::stall_generations)
      .def_rw("stall_rel_tol", &egoga::GaConfig::stall_rel_tol)
      .def_rw("prior_seeds", &egoga::GaConfig::prior_seeds)
      .def_prop_rw("seed_sigma", seed_sigma.first, seed_sigma.second)
      .def_prop_rw("mutation_sigma", mutation_sigma.first, mutation_sigma.second)
      .def_prop_rw("plane_seed_sigma", plane_seed_sigma.first, plane_seed_sigma.second)
      .def_prop_rw("plane_mutation_sigma", plane_mutation_sigma.first, plane_mutation_sigma.second)
      .def_rw("plane_smoothing", &egoga::GaConfig::plane_smoothing)
      .def_rw("plane_leak", &egoga::GaConfig::plane_leak)
      .def_rw("plane_motion_ref", &egoga::GaConfig::plane_motion_ref)
      .def_rw("corridor_half_width", &egoga::GaConfig::corridor_half_width)
      .def_rw("corridor_tight_radius", &egoga::GaConfig::corridor_tight_radius)
      .def_rw("mutation_decay", &egoga::GaConfig::mutation_decay)
      .def_rw("mutation_min_scale", &egoga::GaConfig::mutation_min_scale)
      .def_rw("crossover_rate", &egoga::GaConfig::crossover_rate)
      .def_rw("min_overlap", &egoga::GaConfig::min_overlap)
      .def_rw("residual_clamp", &egoga::GaConfig::residual_clamp)
      .def_rw("seed", &egoga::GaConfig::seed)
      .def("check", &egoga::GaConfig::check);

  nb::class_<egoga::OdometryConfig>(m, "OdometryConfig")
      .def(nb::init<>())
      .def_rw("camera", &egoga::OdometryConfig::camera)
      .def_rw("bev", &egoga::OdometryConfig::bev)
      .def_rw("ga", &egoga::OdometryConfig::ga)
      .def_rw("min_texture_std", &egoga::OdometryConfig::min_texture_std)
      .def_rw("min_confidence", &egoga::OdometryConfig::min_confidence)
      .def_rw("normalize_intensity", &egoga::OdometryConfig::normalize_intensity)
      .def_rw("accel_scale", &egoga::OdometryConfig::accel_scale)
      .def_rw("accel_window", &egoga::OdometryConfig::accel_window)
      .def_rw("distance_weight", &egoga::OdometryConfig::distance_weight)
      .def_rw("lut_dt", &egoga::OdometryConfig::lut_dt)
      .def_rw("nonholonomic", &egoga::OdometryConfig::nonholonomic)
      .def_rw("lever_arm", &egoga::OdometryConfig::lever_arm)
      .def_rw("crab_angle", &egoga::OdometryConfig::crab_angle)
      .def_rw("max_accel", &egoga::OdometryConfig::max_accel)
      .def_rw("speed_slack", &egoga::OdometryConfig::speed_slack)
      .def_rw("device", &egoga::OdometryConfig::device)
      .def_rw("cuda_device", &egoga::OdometryConfig::cuda_device,
              "The CUDA device's ordinal among the visible ones; -1: the calling thread's current device.")
      .def("check", &egoga::OdometryConfig::check);

  nb::class_<egoga::FrameResult>(m, "FrameResult")
      .def_ro("index", &egoga::FrameResult::index)
      .def_ro("timestamp", &egoga::FrameResult::timestamp)
      .def_prop_ro("motion", [](const egoga::FrameResult& r) { return motion_tuple(r.motion); })
      .def_prop_ro("genes", [](const egoga::FrameResult& r) { return genes_tuple(r.motion); },
                   "(dx, dy, dtheta, pitch, dpitch, roll, droll) of the search's best candidate")
      .def_prop_ro("pose", [](const egoga::FrameResult& r) { return nb::make_tuple(r.pose.x, r.pose.y, r.pose.yaw); })
      .def_ro("cost", &egoga::FrameResult::cost)
      .def_ro("overlap", &egoga::FrameResult::overlap)
      .def_ro("generations", &egoga::FrameResult::generations)
      .def_ro("evaluations", &egoga::FrameResult::evaluations)
      .def_ro("texture_std", &egoga::FrameResult::texture_std)
      .def_ro("confidence", &egoga::FrameResult::confidence)
      .def_ro("pitch", &egoga::FrameResult::pitch)
      .def_ro("roll", &egoga::FrameResult::roll)
      .def_ro("dpitch", &egoga::FrameResult::dpitch)
      .def_ro("droll", &egoga::FrameResult::droll)
      .def_ro("accel", &egoga::FrameResult::accel)
      .def_ro("corridor_kappa", &egoga::FrameResult::corridor_kappa)
      .def_ro("flags", &egoga::FrameResult::flags);

  nb::class_<egoga::Odometry>(m, "Odometry")
      .def(
          "__init__",
          [](egoga::Odometry* self, const egoga::OdometryConfig& cfg, const MotionArray& lut) {
            const std::vector<egoga::Motion> motions = motions_from(lut);
            nb::gil_scoped_release release;  // the BEV map's build, and a card's set-up
            new (self) egoga::Odometry(cfg, motions);
          },
          "config"_a, "lut"_a)
      .def(
          "register_frame",
          [](egoga::Odometry& o, nb::handle image, double timestamp, nb::handle rotation) {
            const U8Image img = image_arg(image);
            const egoga::ImageView v = view_of(img);
            const std::optional<egoga::RotationPrior> rot = rotation_from(rotation);
            nb::gil_scoped_release release;
            return o.register_frame(v, timestamp, rot);
          },
          "image"_a, "timestamp"_a, "rotation"_a = nb::none(),
          "Estimate the motion from the previous frame to this one. rotation: None, or the measured "
          "(dtheta, dpitch, droll) from the previous frame [rad], which the search then keeps; a fourth "
          "entry True says the camera did not translate (the pair is taken as at rest, flag stationary), a fifth is the "
          "translation's measured length [m] (NaN: none), which the speed gate then measures the search against.")
      .def(
          "texture_std",
          [](const egoga::Odometry& o, nb::handle image) {
            const U8Image img = image_arg(image);
            const egoga::ImageView v = view_of(img);
            nb::gil_scoped_release release;
            return o.texture_std(v);
          },
          "image"_a,
          "Grey-level standard deviation of the frame's BEV as the frame is (without normalize_intensity's "
          "map): 0 for a frame washed out wherever the BEV reads it, whatever the rest of the image holds. "
          "Changes nothing; safe from another thread while a frame registers.")
      .def(
          "register_frames",
          [](egoga::Odometry& o, const std::vector<nb::object>& images, const std::vector<double>& timestamps,
             nb::handle rotations) {
            std::vector<U8Image> arrays;  // hold the frames while the GIL is released
            std::vector<egoga::ImageView> views;
            arrays.reserve(images.size());
            views.reserve(images.size());
            for (std::size_t i = 0; i < images.size(); ++i) {
              try {
                arrays.push_back(image_arg(images[i]));
                views.push_back(view_of(arrays.back()));
              } catch (const egoga::FrameError& e) {
                throw egoga::FrameError("frame " + std::to_string(i) + " of the batch: " + e.what());
              }
            }
            std::vector<std::optional<egoga::RotationPrior>> rots;
            if (!rotations.is_none())
              for (nb::handle h : rotations) rots.push_back(rotation_from(h));
            nb::gil_scoped_release release;
            return o.register_frames(views, timestamps, rots);
          },
          "images"_a, "timestamps"_a, "rotations"_a = nb::none(),
          "register_frame for consecutive frames; the CUDA backend overlaps the next frame's upload with the search.")
      .def("reset", &egoga::Odometry::reset)
      .def_prop_ro("device", &egoga::Odometry::device)
      .def_prop_ro("cuda_device", &egoga::Odometry::cuda_device,
                   "The CUDA device ordinal the backend runs on; -1 on the CPU.")
      .def_prop_ro("device_note", &egoga::Odometry::device_note)
      // The stream's state is read under the estimator's hold, as every call takes it: register_frame runs
      // with the GIL released, and a read from another thread meanwhile raced with its writes.
      .def_prop_ro("frames", [](const egoga::Odometry& o) {
        const egoga::Odometry::Exclusive hold(o);
        return o.frames();
      })
      .def_prop_ro(
          "last_result",
          [](const egoga::Odometry& o) {
            const egoga::Odometry::Exclusive hold(o);
            return o.last_result();
          },
          "The last registered frame's FrameResult (None before the first frame and after reset): where a "
          "Ctrl-C after register_frame returned lost it, `frames` tells that the frame was taken.")
      .def_prop_ro(
          "prior",
          [](const egoga::Odometry& o) {
            const egoga::Odometry::Exclusive hold(o);
            return genes_tuple(o.prior());
          },
          "The next search's prior (dx, dy, dtheta, pitch, dpitch, roll, droll): the last searched "
          "motion with the attitude's running mean.")
      .def_prop_ro("pose", [](const egoga::Odometry& o) {
        const egoga::Odometry::Exclusive hold(o);
        const egoga::Pose2 p = o.pose();
        return nb::make_tuple(p.x, p.y, p.yaw);
      })
      .def_prop_ro("n_cells", [](const egoga::Odometry& o) { return o.bev_map().cells.size(); })
      .def_prop_ro("cells_per_pixel", &egoga::Odometry::cells_per_pixel,
                   "BEV cells over the image pixels they read (the constructor refuses more than MAX_BEV_CELLS_PER_PIXEL).")
      .def(
          "load_frame",
          [](egoga::Odometry& o, nb::handle image, int slot) {
            const U8Image img = image_arg(image);
            const egoga::ImageView v = view_of(img);
            nb::gil_scoped_release release;  // the diagnostics run without the GIL, as register_frame does
            const egoga::Odometry::Exclusive hold(o);
            // Every slot holds the stream's frames (the reference, the current one, the next): a diagnostic
            // frame in one made the next register_frame measure against it, without an error.
            if (o.frames() > 0)
              throw egoga::UsageError("load_frame would overwrite the BEV slots of this estimator's stream (" +
                                      std::to_string(o.frames()) +
                                      " frames registered): call reset() first, or use another Odometry");
            const egoga::FrameStats s = o.backend().load_frame(v, slot);
            return std::make_pair(s.mean, s.stddev);
          },
          "image"_a, "slot"_a,
          "Resample a frame into BEV slot 0, 1 or 2 (diagnostics, with evaluate, search and bev); returns (mean, "
          "std). Only on an estimator with no frames registered (new or reset): UsageError otherwise, as the "
          "slots hold its stream's frames. evaluate, search and bev only read the slots.")
      .def(
          "evaluate",
          [](egoga::Odometry& o, int ref_slot, int cur_slot, const MotionArray& cands, nb::handle corridor) {
            const std::vector<egoga::Motion> motions = motions_from(cands);
            const auto band = corridor_from(corridor);
            std::vector<std::uint32_t> overlap;
            std::vector<double> cost;
            {
              nb::gil_scoped_release release;
              const egoga::Odometry::Exclusive hold(o);
              cost = o.backend().evaluate(ref_slot, cur_slot, motions, &overlap, band);
            }
            const size_t n = cost.size();
            return nb::make_tuple(to_numpy(std::move(cost), {n}), to_numpy(std::move(overlap), {n}));
          },
          "ref_slot"_a, "cur_slot"_a, "candidates"_a, "corridor"_a = nb::none(),
          "Eq. 10 cost of explicit candidates between two BEV slots; corridor: None (every cell), "
          "(kappa [1/m], half_width [m]), (kappa, half_width, tight_kappa [1/m]) or (kappa, half_width, tight_kappa, "
          "lever [m]), the cells a search with that corridor would use.")
      .def(
          "search",
          [](egoga::Odometry& o, int ref_slot, int cur_slot, nb::handle prior, std::uint32_t frame, std::uint32_t locked,
             nb::handle corridor, float lut_scale) {
            if (!(std::isfinite(lut_scale) && lut_scale > 0.0f)) throw egoga::ConfigError("lut_scale must be finite and > 0");
            egoga::SearchControl control;
            control.locked = locked;
            control.lut_scale = lut_scale;
            control.corridor = corridor_from(corridor);
            const egoga::Motion start = motion_from(prior);
            egoga::SearchResult r;
            {
              nb::gil_scoped_release release;
              const egoga::Odometry::Exclusive hold(o);
              r = o.backend().search(ref_slot, cur_slot, start, frame, control);
            }
            nb::dict d;
            d["motion"] = motion_tuple(r.motion);
            d["genes"] = genes_tuple(r.motion);
            d["cost"] = r.cost;
            d["overlap"] = r.overlap;
            d["generations"] = r.generations;
            d["evaluations"] = r.evaluations;
            return d;
          },
          "ref_slot"_a, "cur_slot"_a, "prior"_a, "frame"_a, "locked"_a = 0, "corridor"_a = nb::none(), "lut_scale"_a = 1.0f,
          "One GA search between two BEV slots (diagnostics); locked: mask of genes kept from the prior (1 dtheta, 2 dpitch, 4 droll); "
          "lut_scale: the LUT's motions seed it times this.")
      .def(
          "bev",
          [](egoga::Odometry& o, int slot) {
            const egoga::BevGrid& g = o.bev_map().grid;
            std::vector<float> cells;
            {
              nb::gil_scoped_release release;
              const egoga::Odometry::Exclusive hold(o);
              cells = o.backend().bev(slot);
            }
            return to_numpy(std::move(cells), {size_t(g.rows), size_t(g.cols)});
          },
          "slot"_a);

  m.def(
      "build_bev_map",
      [](const egoga::CameraConfig& cam, const egoga::BevConfig& bev) {
        egoga::BevMap map = egoga::build_bev_map(cam, bev);
        const size_t rows = map.grid.rows, cols = map.grid.cols;
        nb::dict d;
        d["rows"] = map.grid.rows;
        d["cols"] = map.grid.cols;
        d["res"] = map.grid.res;
        d["x_max"] = map.grid.x_max;
        d["y_max"] = map.grid.y_max;
        const size_t taps = map.taps;
        d["taps"] = map.taps;
        d["map_u"] = to_numpy(std::move(map.map_u), {taps, rows, cols});
        d["map_v"] = to_numpy(std::move(map.map_v), {taps, rows, cols});
        d["valid"] = to_numpy(std::move(map.valid), {rows, cols});
        d["valid4"] = to_numpy(std::move(map.valid4), {rows, cols});
        const size_t n = map.cells.size();
        d["cells"] = to_numpy(std::move(map.cells), {n});
        return d;
      },
      "camera"_a, "bev"_a, "The inverse-perspective map of a camera onto the BEV grid.");
  m.def("bev_res_for_image", &egoga::bev_res_for_image, "res"_a, "cells_per_pixel"_a,
        "The cell size [m] at which the grid would read about WARN_BEV_CELLS_PER_PIXEL cells a pixel.");
  m.attr("MAX_BEV_CELLS_PER_PIXEL") = egoga::kMaxBevCellsPerPixel;
  m.attr("WARN_BEV_CELLS_PER_PIXEL") = egoga::kWarnBevCellsPerPixel;
  m.def(
      "project_road_point",
      [](const egoga::CameraConfig& cam, double x, double y) -> nb::object {
        double u, v;
        if (!egoga::project_road_point(cam, x, y, &u, &v)) return nb::none();
        return nb::make_tuple(u, v);
      },
      "camera"_a, "x"_a, "y"_a, "Image (u, v) of road point (x, y) in the vehicle frame, None behind the camera.");
  m.def(
      "mounting_rotation",
      [](const egoga::CameraConfig& cam) {
        std::vector<double> R(9);
        egoga::mounting_rotation(cam, R.data());
        return to_numpy(std::move(R), {3, 3});
      },
      "camera"_a, "R_vehicle_camera of the mounting (3x3).");

  // The shared host-device operators, exposed for unit tests against numpy references.
  m.def(
      "philox4x32_10",
      [](std::uint32_t c0, std::uint32_t c1, std::uint32_t c2, std::uint32_t c3, std::uint32_t k0, std::uint32_t k1) {
        const egoga::Philox4 r = egoga::philox4x32_10(c0, c1, c2, c3, k0, k1);
        return nb::make_tuple(r.v[0], r.v[1], r.v[2], r.v[3]);
      });
  m.def("portable_sincos", [](double a) {
    double s, c;
    egoga::portable_sincos(a, &s, &c);
    return nb::make_tuple(s, c);
  });
  m.def(
      "seed_population",
      [](const egoga::GaConfig& cfg, const MotionArray& lut, nb::handle prior, std::uint32_t frame,
         std::uint32_t locked, float lut_scale) {
        cfg.check();
        const std::vector<egoga::Motion> l = motions_from(lut);
        egoga::GaParams p = cfg.params(1);
        p.locked = locked;
        p.lut_scale = lut_scale;
        egoga::check_ga_params(p);  // the lut_scale with the rest
        std::vector<egoga::Motion> out;
        for (int i = 0; i < p.population; ++i)
          out.push_back(egoga::seed_candidate(i, p, l.data(), static_cast<int>(l.size()), motion_from(prior), frame));
        return genes_array(out);
      },
      "config"_a, "lut"_a, "prior"_a, "frame"_a, "locked"_a = 0, "lut_scale"_a = 1.0f,
      "Eq. 7 seed population, (population, 7) with the plane genes; locked: LockedGenes mask "
      "(1 dtheta, 2 dpitch, 4 droll) kept from the prior; lut_scale: the LUT's motions times this.");
  m.def(
      "breed",
      [](const egoga::GaConfig& cfg, const MotionArray& elite, int generation, std::uint32_t frame,
         std::uint32_t locked) {
        cfg.check();
        check_generation(cfg, generation);
        const std::vector<egoga::Motion> e = motions_from(elite);
        egoga::GaParams p = cfg.params(1);
        p.locked = locked;
        const int half = static_cast<int>(e.size());
        if (2 * half != p.population) throw egoga::ConfigError("elite must hold population / 2 motions");
        std::vector<egoga::Motion> out;
        for (int s = half; s < p.population; ++s) out.push_back(egoga::make_child(s, generation, p, e.data(), half, frame));
        return genes_array(out);
      },
      "config"_a, "elite"_a, "generation"_a, "frame"_a, "locked"_a = 0,
      "Eq. 12-13 children of a sorted elite half, (population / 2, 7) with the plane genes.");
  m.def("attitude_weight", &egoga::attitude_weight, "plane_smoothing"_a, "plane_motion_ref"_a, "distance"_a,
        "Weight of a pair of searched translation `distance` [m] in the attitude's running mean.");
  m.def(
      "kinematic_dy",
      [](double dx, double dtheta, double lever_arm, double crab_angle) {
        return egoga::kinematic_dy(dx, dtheta, lever_arm, crab_angle);
      },
      "dx"_a, "dtheta"_a, "lever_arm"_a, "crab_angle"_a = 0.0,
      "Lateral motion [m] of a car's vehicle origin that does not slide sideways (odometry.hpp: kinematic_dy).");
  m.def(
      "warp_coeffs",
      [](const egoga::OdometryConfig& cfg, nb::handle motion) {
        const egoga::BevMap map = egoga::build_bev_map(cfg.camera, cfg.bev);
        const egoga::WarpCoeffs w = egoga::warp_coeffs(map.grid, motion_from(motion));
        return nb::make_tuple(w.h[0], w.h[1], w.h[2], w.h[3], w.h[4], w.h[5], w.h[6], w.h[7]);
      },
      "config"_a, "motion"_a, "Eq. 9 homography (h0..h7) of a motion (3 or 7 genes) on the config's BEV grid.");
  m.def(
      "in_corridor",
      [](const egoga::OdometryConfig& cfg, float kappa, float half_width, float lever) {
        egoga::Corridor corridor{kappa, half_width};
        corridor.lever = checked_lever(lever);
        const egoga::BevMap map = egoga::build_bev_map(cfg.camera, cfg.bev);
        std::vector<std::uint8_t> out(map.cells.size());
        for (std::size_t i = 0; i < map.cells.size(); ++i) {
          const int r = map.cells[i] / map.grid.cols;
          out[i] = egoga::in_corridor(map.grid, corridor, static_cast<float>(r),
                                      static_cast<float>(map.cells[i] - r * map.grid.cols)) ? 1 : 0;
        }
        const size_t n = out.size();
        return to_numpy(std::move(out), {n});
      },
      "config"_a, "kappa"_a, "half_width"_a, "lever"_a = 0.0f,
      "Per valid BEV cell (build_bev_map's cells): 1 inside the corridor (lever: its turn's centre that far behind "
      "the origin, Corridor::lever).");
  m.def(
      "lut_seed_count", [](const egoga::GaConfig& cfg, int lut_size) { return egoga::lut_seed_count(cfg.params(1), lut_size); },
      "config"_a, "lut_size"_a, "Number of LUT entries that seed a search (eq. 7).");
  m.def("mutation_scale", [](const egoga::GaConfig& cfg, int generation) {
    cfg.check();
    check_generation(cfg, generation);
    return egoga::mutation_scale(cfg.params(1), generation);
  });
  m.def(
      "selection_order",
      [](const std::vector<double>& cost) { return egoga::selection_order(cost); },
      "cost"_a, "Ranking of a population by the GA's selection order (best first).");
  m.def(
      "scene_pixels",
      [](const egoga::CameraConfig& c) -> nb::object {
        if (c.width < 1 || c.height_px < 1) throw egoga::ConfigError("scene_pixels: the camera's image size is unset");
        if (!c.scene_mask.empty() &&
            c.scene_mask.size() != static_cast<std::size_t>(c.width) * static_cast<std::size_t>(c.height_px))
          throw egoga::ConfigError("scene_pixels: the camera's scene_mask is not one byte per pixel of its image");
        std::vector<std::uint8_t> scene = egoga::scene_pixels(c);
        if (scene.empty()) return nb::none();
        for (std::uint8_t& b : scene) b = b ? 255 : 0;
        return nb::cast(to_numpy(std::move(scene), {static_cast<std::size_t>(c.height_px), static_cast<std::size_t>(c.width)}));
      },
      "camera"_a,
      "The pixels of the camera's image that show the scene, as the core joins vehicle_rows and scene_mask: a "
      "(height_px, width) uint8 array, 255 on the scene and 0 on the vehicle; None where neither marks a pixel.");
  m.def(
      "grey_moments",
      [](nb::handle image, nb::handle scene) {
        const egoga::ImageView v = view_of(image_arg(image));
        if (scene.is_none()) {
          const egoga::GreyMoments g = egoga::grey_moments(v);
          return nb::make_tuple(g.mean, g.stddev);
        }
        const egoga::ImageView s = view_of(image_arg(scene));
        if (s.width != v.width || s.height != v.height)
          throw egoga::ConfigError("grey_moments: the scene mask must be the frame's size, " + std::to_string(v.width) +
                                   "x" + std::to_string(v.height) + ", got " + std::to_string(s.width) + "x" +
                                   std::to_string(s.height));
        // the core reads the mask row after row: a packed array as it is, another one packed first
        std::vector<std::uint8_t> keep;
        if (s.stride != s.width) keep = packed(s);
        const egoga::GreyMoments g = egoga::grey_moments(v, egoga::PixelBox{}, keep.empty() ? s.data : keep.data());
        return nb::make_tuple(g.mean, g.stddev);
      },
      "image"_a, "scene"_a = nb::none(),
      "(mean, standard deviation) of a frame's grey levels; with `scene` (a uint8 mask of its size), over the "
      "pixels where the mask is non-zero only.");
  m.def(
      "map_grey_levels",
      [](nb::handle image, std::pair<double, double> from, std::pair<double, double> to) {
        const U8Image img = image_arg(image);
        const egoga::ImageView v = view_of(img);
        std::vector<std::uint8_t> buf;
        egoga::map_grey_levels(v, egoga::GreyMoments{from.first, from.second},
                               egoga::GreyMoments{to.first, to.second}, &buf);
        return to_numpy(std::move(buf), {size_t(v.height), size_t(v.width)});
      },
      "image"_a, "source"_a, "target"_a,
      "The affine grey-level map taking moments source = (mean, std) to target, rounded and clipped to 8 "
      "bits: what OdometryConfig.normalize_intensity applies to each frame, onto its running reference.");
  m.attr("GREY_REFERENCE_RATE") = egoga::kGreyReferenceRate;
  m.def(
      "bev_footprint",
      [](const egoga::CameraConfig& cam, const egoga::BevConfig& bev) {
        const egoga::PixelBox b = egoga::bev_footprint(egoga::build_bev_map(cam, bev));
        return nb::make_tuple(b.u0, b.v0, b.u1, b.v1);
      },
      "camera"_a, "bev"_a,
      "(u0, v0, u1, v1), half-open: the pixels the BEV resampling reads, where normalize_intensity "
      "maps a frame.");
  m.def("has_cuda", &egoga::has_cuda, "True when a CUDA device is usable by egoga.");
  m.def("cuda_device_count", &egoga::cuda_device_count,
        "The number of CUDA devices visible to the process (0 without the CUDA backend or a driver).");
  m.def("built_with_cuda", &egoga::built_with_cuda, "True when egoga was compiled with the CUDA backend.");
}
