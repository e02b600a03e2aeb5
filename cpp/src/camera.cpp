#include "egoga/camera.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <vector>

#include "egoga/errors.hpp"
#include "egoga/types.hpp"

namespace egoga {

namespace {

[[noreturn]] void fail(const std::string& what) { throw ConfigError(what); }

bool finite_positive(double v) { return std::isfinite(v) && v > 0.0; }

}  // namespace

void CameraConfig::check() const {
  if (width < 2 || height_px < 2) {
    std::ostringstream s;
    s << "camera image size must be at least 2x2 pixels, got " << width << "x" << height_px;
    fail(s.str());
  }
  if (!finite_positive(fx) || !finite_positive(fy)) {
    std::ostringstream s;
    s << "camera focal lengths must be finite and positive, got fx=" << fx << " fy=" << fy;
    fail(s.str());
  }
  if (!std::isfinite(cx) || !std::isfinite(cy)) fail("camera principal point must be finite");
  if (!finite_positive(height)) fail("camera height above the road must be finite and positive");
  if (!std::isfinite(pitch) || std::fabs(pitch) > 1.5708) fail("camera pitch must be finite, |pitch| <= pi/2");
  if (!std::isfinite(roll) || std::fabs(roll) > 0.8) fail("camera roll must be finite, |roll| <= 0.8 rad");
  if (vehicle_rows < 0 || vehicle_rows > height_px - 2) {
    std::ostringstream s;
    s << "camera vehicle_rows (the rows at the image's bottom that show the vehicle) must be in [0, " << height_px - 2
      << "] for an image " << height_px << " px high, got " << vehicle_rows;
    fail(s.str());
  }
  if (!scene_mask.empty()) {
    const std::size_t n = static_cast<std::size_t>(width) * static_cast<std::size_t>(height_px);
    if (scene_mask.size() != n) {
      std::ostringstream s;
      s << "camera scene_mask must hold one byte per pixel of the " << width << "x" << height_px << " image (" << n
        << "), got " << scene_mask.size();
      fail(s.str());
    }
    if (std::find_if(scene_mask.begin(), scene_mask.end(), [](std::uint8_t b) { return b != 0; }) ==
        scene_mask.end())
      fail("camera scene_mask marks every pixel as the vehicle (0): nothing of the scene is left to read");
  }
}

std::vector<std::uint8_t> scene_pixels(const CameraConfig& cam) {
  if (cam.vehicle_rows <= 0 && cam.scene_mask.empty()) return {};
  const std::size_t w = static_cast<std::size_t>(cam.width), h = static_cast<std::size_t>(cam.height_px);
  std::vector<std::uint8_t> scene(w * h, 1);
  if (!cam.scene_mask.empty())
    for (std::size_t i = 0; i < w * h; ++i) scene[i] = cam.scene_mask[i] != 0;
  const std::size_t rows = static_cast<std::size_t>(std::max(0, std::min(cam.vehicle_rows, cam.height_px)));
  std::fill(scene.begin() + static_cast<std::ptrdiff_t>((h - rows) * w), scene.end(), std::uint8_t{0});
  return scene;
}

void BevConfig::check() const {
  if (mode == BevMode::kImage) {
    if (!std::isfinite(floor_res) || floor_res < 0.0) fail("bev.floor_res must be finite and >= 0");
    return;
  }
  if (!finite_positive(res)) fail("bev.res must be finite and positive");
  if (!std::isfinite(x_min) || !std::isfinite(x_max) || !(x_max > x_min))
    fail("bev.x_max must be greater than bev.x_min");
  if (!std::isfinite(y_min) || !std::isfinite(y_max) || !(y_max > y_min))
    fail("bev.y_max must be greater than bev.y_min");
  if (x_min <= 0.0) fail("bev.x_min must be positive: the road is seen ahead of the camera");
  if (supersample < 1 || supersample > 8) fail("bev.supersample must be in [1, 8]");
  const double rows = std::round((x_max - x_min) / res);
  const double cols = std::round((y_max - y_min) / res);
  if (rows < 4 || cols < 4) fail("bev grid must be at least 4x4 cells; decrease bev.res");
  if (rows * cols > kMaxBevCells) fail("bev grid exceeds 16 M cells; increase bev.res");
}

void mounting_rotation(const CameraConfig& cam, double R[9]) {
  // R_vehicle_camera = Ry(pitch) * Rx(roll) * R_base, R_base mapping camera (x right, y down,
  // z forward) to vehicle (x forward, y left, z up) for a level camera.
  const double cp = std::cos(cam.pitch), sp = std::sin(cam.pitch);
  const double cr = std::cos(cam.roll), sr = std::sin(cam.roll);
  const double Ry[9] = {cp, 0, sp, 0, 1, 0, -sp, 0, cp};
  const double Rx[9] = {1, 0, 0, 0, cr, -sr, 0, sr, cr};
  const double Rb[9] = {0, 0, 1, -1, 0, 0, 0, -1, 0};
  double T[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double acc = 0.0;
      for (int k = 0; k < 3; ++k) acc += Ry[3 * i + k] * Rx[3 * k + j];
      T[3 * i + j] = acc;
    }
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double acc = 0.0;
      for (int k = 0; k < 3; ++k) acc += T[3 * i + k] * Rb[3 * k + j];
      R[3 * i + j] = acc;
    }
}

void check_frame(const ImageView& image, const BevMap& map) {
  if (image.data == nullptr) throw FrameError("frame has no pixel data");
  if (image.width != map.image_width || image.height != map.image_height) {
    std::ostringstream s;
    s << "frame is " << image.width << "x" << image.height << " pixels, the camera expects " << map.image_width
      << "x" << map.image_height;
    throw FrameError(s.str());
  }
  if (image.stride < image.width) throw FrameError("frame stride is smaller than its width");
}

bool project_road_point(const CameraConfig& cam, double x, double y, double* u, double* v) {
  double R[9];
  mounting_rotation(cam, R);
  // p_cam = R^T (p_vehicle - (0, 0, h)).
  const double d[3] = {x, y, -cam.height};
  double pc[3];
  for (int j = 0; j < 3; ++j) pc[j] = R[0 * 3 + j] * d[0] + R[1 * 3 + j] * d[1] + R[2 * 3 + j] * d[2];
  if (pc[2] < 1e-3) return false;
  *u = cam.fx * pc[0] / pc[2] + cam.cx;
  *v = cam.fy * pc[1] / pc[2] + cam.cy;
  return true;
}

BevMap build_bev_map(const CameraConfig& cam, const BevConfig& bev) {
  cam.check();
  bev.check();
  BevMap m;
  m.image_width = cam.width;
  m.image_height = cam.height_px;
  BevGrid& g = m.grid;
  if (bev.mode == BevMode::kImage) {
    // The image is the BEV: row r = image row, column c = image column; image up is forward and
    // image right is vehicle right; the principal point is the vehicle origin. So the image's size is the
    // grid's, held to the projected grid's cell limit: a larger one overflowed the backends' int cell counts.
    if (static_cast<double>(cam.width) * static_cast<double>(cam.height_px) > kMaxBevCells) {
      std::ostringstream s;
      s << "image mode: the image is the BEV grid, and " << cam.width << "x" << cam.height_px
        << " px exceeds its 16 M cells; downscale the frames";
      fail(s.str());
    }
    const double res = (bev.floor_res > 0.0) ? bev.floor_res : cam.height / cam.fx;
    // The cost runs on the float grid: a cell size that is 0 or inf there (floor_res 1e-50 or 1e300,
    // height / fx out of float's range), or an extent that overflows it, flagged every pair no_overlap or
    // gave (0, 0, 0) motions; an edge farther than kMaxImageGridOffset pixels from the origin (the
    // principal point) leaves the warp's float coordinates too coarse to resolve a motion of a cell.
    const double far = std::max(std::max(std::fabs(cam.cx + 0.5), std::fabs(cam.width - cam.cx - 0.5)),
                                std::max(std::fabs(cam.cy + 0.5), std::fabs(cam.height_px - cam.cy - 0.5)));
    if (!(far <= kMaxImageGridOffset)) {
      std::ostringstream s;
      s << "image mode: the principal point (" << cam.cx << ", " << cam.cy << ") px is the vehicle origin; the image's "
        << "edges must lie within " << kMaxImageGridOffset << " px of it";
      fail(s.str());
    }
    const double flt_min = std::numeric_limits<float>::min(), flt_max = std::numeric_limits<float>::max();
    if (!(res >= flt_min && res * std::max(far, 1.0) <= flt_max)) {
      std::ostringstream s;
      s << "image mode: the floor's cell size (bev.floor_res, or camera height / fx when 0) must be a normal "
           "float, and the grid's extent finite in float, got "
        << res << " m";
      fail(s.str());
    }
    g.rows = cam.height_px;
    g.cols = cam.width;
    g.res = static_cast<float>(res);
    g.x_max = static_cast<float>((cam.cy + 0.5) * res);
    g.y_max = static_cast<float>((cam.cx + 0.5) * res);
  } else {
    g.rows = static_cast<int>(std::round((bev.x_max - bev.x_min) / bev.res));
    g.cols = static_cast<int>(std::round((bev.y_max - bev.y_min) / bev.res));
    g.res = static_cast<float>(bev.res);
    g.x_max = static_cast<float>(bev.x_max);
    g.y_max = static_cast<float>(bev.y_max);
    g.plane_h = static_cast<float>(cam.height);  // the plane genes apply to a projected road
  }
  g.inv_res = 1.0 / static_cast<double>(g.res);
  const std::size_t n = static_cast<std::size_t>(g.rows) * static_cast<std::size_t>(g.cols);
  const int ss = (bev.mode == BevMode::kImage) ? 1 : bev.supersample;
  m.taps = ss * ss;
  m.map_u.assign(n * m.taps, 0.0f);
  m.map_v.assign(n * m.taps, 0.0f);
  m.valid.assign(n, 0);
  m.valid4.assign(n, 0);
  const double umax = cam.width - 1, vmax = cam.height_px - 1;
  // The vehicle's own pixels (vehicle_rows, scene_mask): a cell is valid only where none of its taps' bilinear
  // samples reads one (rows and columns int(x) and int(x) + 1, int(x) clamped to size - 2, as sample_u8 reads).
  const std::vector<std::uint8_t> scene = scene_pixels(cam);
  const int w = cam.width, h = cam.height_px;
  auto scene_only = [&](double u, double v) {
    if (scene.empty()) return true;
    const int iu = std::min(static_cast<int>(u), w - 2), iv = std::min(static_cast<int>(v), h - 2);
    const std::uint8_t* p = scene.data() + static_cast<std::size_t>(iv) * static_cast<std::size_t>(w) + iu;
    return (p[0] & p[1] & p[w] & p[w + 1]) != 0;
  };
  auto clamp = [](double a, double lo, double hi) { return a < lo ? lo : (a > hi ? hi : a); };
  for (int r = 0; r < g.rows; ++r) {
    for (int c = 0; c < g.cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * g.cols + c;
      double u, v;
      if (bev.mode == BevMode::kImage) {
        m.map_u[i] = static_cast<float>(c);
        m.map_v[i] = static_cast<float>(r);
        m.valid[i] = scene_only(c, r) ? 1 : 0;
        continue;
      }
      const double x = g.x_max - (r + 0.5) * g.res;
      const double y = g.y_max - (c + 0.5) * g.res;
      // A cell is valid when its centre sees the road inside the image.
      if (!project_road_point(cam, x, y, &u, &v)) continue;
      if (!(u >= 0.0 && u <= umax && v >= 0.0 && v <= vmax)) continue;
      bool reads_scene = true;
      for (int a = 0; a < ss; ++a)
        for (int b = 0; b < ss; ++b) {
          const double xt = x + ((a + 0.5) / ss - 0.5) * g.res;
          const double yt = y + ((b + 0.5) / ss - 0.5) * g.res;
          double ut = u, vt = v;
          if (!project_road_point(cam, xt, yt, &ut, &vt)) {
            ut = u;
            vt = v;
          }
          const std::size_t t = static_cast<std::size_t>(a * ss + b);
          m.map_u[t * n + i] = static_cast<float>(clamp(ut, 0.0, umax));
          m.map_v[t * n + i] = static_cast<float>(clamp(vt, 0.0, vmax));
          reads_scene = reads_scene && scene_only(m.map_u[t * n + i], m.map_v[t * n + i]);
        }
      if (reads_scene) {
        m.valid[i] = 1;
      } else {  // an invalid cell's map stays zero, as one that sees no road
        for (std::size_t t = 0; t < static_cast<std::size_t>(m.taps); ++t) m.map_u[t * n + i] = m.map_v[t * n + i] = 0.0f;
      }
    }
  }
  for (int r = 0; r + 1 < g.rows; ++r)
    for (int c = 0; c + 1 < g.cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * g.cols + c;
      m.valid4[i] = m.valid[i] & m.valid[i + 1] & m.valid[i + g.cols] & m.valid[i + g.cols + 1];
    }
  for (std::size_t i = 0; i < n; ++i)
    if (m.valid[i]) m.cells.push_back(static_cast<std::int32_t>(i));
  if (m.cells.empty())
    throw ConfigError("the BEV grid sees no road inside the image: check camera height, pitch and bev extent");
  return m;
}

double bev_cells_per_pixel(const BevMap& m) {
  if (m.cells.empty() || m.image_width <= 0 || m.image_height <= 0) return 0.0;
  std::vector<std::uint8_t> seen(static_cast<std::size_t>(m.image_width) * static_cast<std::size_t>(m.image_height), 0);
  const std::size_t n = m.valid.size();
  std::size_t pixels = 0;
  for (int t = 0; t < m.taps; ++t)
    for (const std::int32_t c : m.cells) {
      const std::size_t k = static_cast<std::size_t>(t) * n + static_cast<std::size_t>(c);
      const int u = std::min(m.image_width - 1, std::max(0, static_cast<int>(m.map_u[k])));
      const int v = std::min(m.image_height - 1, std::max(0, static_cast<int>(m.map_v[k])));
      std::uint8_t& s = seen[static_cast<std::size_t>(v) * static_cast<std::size_t>(m.image_width) + static_cast<std::size_t>(u)];
      pixels += s == 0;
      s = 1;
    }
  return static_cast<double>(m.cells.size()) / static_cast<double>(pixels);
}

}  // namespace egoga
