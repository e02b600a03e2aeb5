#include "egoga/odometry.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "egoga/errors.hpp"

namespace egoga {

Pose2 compose(const Pose2& a, const Pose2& b) {
  const double c = std::cos(a.yaw), s = std::sin(a.yaw);
  Pose2 r;
  r.x = a.x + c * b.x - s * b.y;
  r.y = a.y + s * b.x + c * b.y;
  r.yaw = std::remainder(a.yaw + b.yaw, 2.0 * M_PI);
  return r;
}

namespace {

[[noreturn]] void fail(const std::string& what) { throw ConfigError(what); }

/// Expected clamped squared difference E[min(d^2, c^2)] of two independent Gaussian grey levels of
/// standard deviations s1 and s2 (d ~ N(0, s1^2 + s2^2)); c <= 0: no clamp, E[d^2].
double unrelated_cost(double s1, double s2, double c) {
  const double v = s1 * s1 + s2 * s2;
  if (c <= 0.0) return v;
  if (v <= 0.0) return 0.0;
  const double sd = std::sqrt(v);
  const double a = c / sd;
  const double inside = std::erf(a / std::sqrt(2.0));                  // P(|d| < c)
  const double pdf = std::exp(-0.5 * a * a) / std::sqrt(2.0 * M_PI);  // phi(a)
  return v * inside - 2.0 * c * sd * pdf + c * c * (1.0 - inside);
}

}  // namespace

void GaConfig::check() const {
  check_ga_params(*this);
  if (!(plane_smoothing >= 0.0 && plane_smoothing <= 1.0)) fail("ga.plane_smoothing must be in [0, 1]");
  if (!(plane_leak >= 0.0 && plane_leak < 1.0)) fail("ga.plane_leak must be in [0, 1)");
  if (!(plane_motion_ref >= 0.0 && plane_motion_ref <= 100.0))
    fail("ga.plane_motion_ref must be in [0, 100] m (0: every pair weighs plane_smoothing)");
  if (!(corridor_half_width >= 0.0 && corridor_half_width <= 1000.0))
    fail("ga.corridor_half_width must be in [0, 1000] m (0: the whole BEV)");
  if (!(corridor_tight_radius >= 0.0 && corridor_tight_radius <= 1000.0))
    fail("ga.corridor_tight_radius must be in [0, 1000] m (0: no turn keeps a corridor that leaves the BEV)");
  if (!(min_overlap > 0.0 && min_overlap <= 1.0)) fail("ga.min_overlap must be in (0, 1]");
  if (!(std::isfinite(residual_clamp) && residual_clamp >= 0.0 && residual_clamp <= kMaxResidualClamp))
    fail("ga.residual_clamp must be finite and >= 0, at most 1e6 (grey levels; 0: the paper's plain MSE)");
}

GaParams GaConfig::params(std::size_t n_cells) const {
  GaParams p = *this;
  const double need = std::ceil(min_overlap * static_cast<double>(n_cells));
  p.min_count = static_cast<std::uint32_t>(need < 1.0 ? 1.0 : need);
  p.clamp_sq = (residual_clamp > 0.0) ? static_cast<float>(residual_clamp * residual_clamp) : 1.0e30f;
  return p;
}

void OdometryConfig::check() const {
  camera.check();
  bev.check();
  ga.check();
  if (!std::isfinite(min_texture_std) || min_texture_std < 0.0) fail("min_texture_std must be finite and >= 0");
  if (!(min_confidence >= 0.0 && min_confidence < 1.0)) fail("min_confidence must be in [0, 1)");
  if (!std::isfinite(lut_dt) || lut_dt < 0.0) fail("lut_dt must be finite and >= 0 (s; 0: none)");
  if (!(std::abs(accel_scale) <= 0.1)) fail("accel_scale must be a number in [-0.1, 0.1] (s^2/m; 0: none)");
  if (!(distance_weight >= 0.0 && distance_weight <= 1.0)) fail("distance_weight must be a number in [0, 1] (0: none)");
  if (!(accel_window >= 0.05 && accel_window <= 10.0)) fail("accel_window must be in [0.05, 10] (s)");
  if (!(std::abs(lever_arm) <= 10.0)) fail("lever_arm must be a number in [-10, 10] (m)");
  if (!(std::abs(crab_angle) <= 0.1)) fail("crab_angle must be a number in [-0.1, 0.1] (rad)");
  if (!(max_accel >= 0.0 && max_accel <= 1000.0)) fail("max_accel must be in [0, 1000] (m/s^2; 0: no speed gate)");
  if (!(speed_slack >= 0.0 && speed_slack <= 100.0)) fail("speed_slack must be in [0, 100] (m)");
  if (cuda_device < -1) fail("cuda_device must be a device ordinal >= 0, or -1 (the current device)");
  if (cuda_device >= 0 && device == Device::kCpu) fail("cuda_device names a CUDA device, but device is cpu");
}

double attitude_weight(double plane_smoothing, double plane_motion_ref, double distance) {
  if (!(plane_motion_ref > 0.0) || distance >= plane_motion_ref) return plane_smoothing;
  const double f = distance / plane_motion_ref;
  return plane_smoothing * f * f;
}

double kinematic_dy(double dx, double dtheta, double lever_arm, double crab_angle) {
  return (dx + lever_arm * (1.0 - std::cos(dtheta))) * std::tan(0.5 * dtheta) + lever_arm * std::sin(dtheta) +
         crab_angle * dx;
}

Odometry::Odometry(const OdometryConfig& config, const std::vector<Motion>& lut) : Odometry(config, lut, nullptr) {}

Odometry::Odometry(const OdometryConfig& config, const std::vector<Motion>& lut, std::unique_ptr<Backend> custom)
    : config_(config) {
  config_.check();
  for (const Motion& m : lut)
    if (!std::isfinite(m.dx) || !std::isfinite(m.dy) || !std::isfinite(m.dtheta))
      throw ConfigError("the LUT holds a non-finite motion");
  map_ = build_bev_map(config_.camera, config_.bev);
  cells_per_pixel_ = bev_cells_per_pixel(map_);
  if (cells_per_pixel_ > kMaxBevCellsPerPixel) {
    const double per_px = cells_per_pixel_;
    std::ostringstream s;
    s.precision(3);
    s << "the image is too coarse for the BEV grid: its " << map_.cells.size() << " cells read "
      << static_cast<double>(map_.cells.size()) / per_px << " pixels (" << per_px << " cells a pixel, more than "
      << kMaxBevCellsPerPixel << "): set bev.res to at least " << bev_res_for_image(config_.bev.res, per_px)
      << " m, or a smaller grid";
    throw ConfigError(s.str());
  }
  footprint_ = bev_footprint(map_);
  scene_ = scene_pixels(config_.camera);
  if (map_.grid.plane_h <= 0.0f) {  // the image is the BEV: no road plane to re-project
    config_.ga.plane_seed_sigma = PlaneSigma{};
    config_.ga.plane_mutation_sigma = PlaneSigma{};
  }
  if (custom) {
    backend_ = std::move(custom);
    backend_->configure(map_, config_.ga.params(map_.cells.size()), lut);
    return;
  }
  backend_ = make_backend(config_.device, &device_note_, config_.cuda_device);
  try {
    backend_->configure(map_, config_.ga.params(map_.cells.size()), lut);
  } catch (const BackendError& e) {
    // device=auto: a GPU that cannot take the job (out of memory, ...) falls back to the CPU.
    if (config_.device != Device::kAuto || backend_->name() == "cpu") throw;
    device_note_ = e.what();
    backend_ = make_cpu_backend();
    backend_->configure(map_, config_.ga.params(map_.cells.size()), lut);
  }
}

Odometry::~Odometry() = default;

void Odometry::reset() {
  const Exclusive hold(*this);
  // Nothing of the old stream may still run: a prefetch (register_frames' next frame) reads a staging
  // buffer and writes a slot that the new stream's first frames reuse.
  backend_->quiesce();
  frames_ = 0;
  last_result_.reset();
  cur_slot_ = 0;
  next_uploaded_ = false;
  pose_ = Pose2{};
  prior_ = Motion{};
  prior_dt_ = 0.0;
  last_timestamp_ = 0.0;
  last_std_ = 0.0;
  last_texture_std_ = 0.0;
  grey_ref_ = GreyMoments{};
  speeds_.clear();
  gate_speeds_.clear();
  gate_time_ = 0.0;
  gated_run_ = 0;
  speed_known_ = false;
  distance_ratios_.clear();
}

namespace {

/// The median of `v` (non-empty; reordered): the mean of the two middle values for an even count.
double median(std::vector<double>& v) {
  const std::size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid), v.end());
  double m = v[mid];
  if (v.size() % 2 == 0) {  // the mean of the two middle values: the lower is the max of the lower half
    const double lo = *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid));
    m = 0.5 * (m + lo);
  }
  return m;
}

}  // namespace

bool Odometry::recent_motion(double dt, double* centre, double* bound) const {
  if (!(dt > 0.0) || gate_speeds_.size() < kSpeedGateHistory) return false;
  std::vector<double> v(gate_speeds_.begin(), gate_speeds_.end());
  *centre = median(v) * dt;
  // The speed can have changed by max_accel over the time since the last pair that measured anything:
  // one pair's interval where the pairs follow each other (max_accel dt^2), more after pairs that
  // measured nothing (textureless, no overlap, low in confidence; step sets gate_time_). Otherwise
  // speeds measured before such a stretch would refuse the first pairs after it wherever the car changed
  // its speed over it, and those pairs would carry the stale speed on (a tunnel's glare, a washed-out
  // lens). A pair the gate refused or scanned did measure, against these speeds, and kSpeedGateMaxRun
  // bounds a run of those, so they do not age them. Nothing caps the bound: after a long stretch a stop
  // is as plausible as any speed, and the gate refuses little until three new speeds are in.
  *bound = speed_bound(dt, dt + (last_timestamp_ - gate_time_));
  return true;
}

double Odometry::speed_bound(double dt, double since) const {
  return config_.max_accel * dt * since + config_.speed_slack;
}

bool Odometry::expected_motion(double dt, double distance, double* centre, double* bound, bool* measured) const {
  double ch = 0.0, bh = 0.0;
  const bool history = recent_motion(dt, &ch, &bh);
  // The distance counts where it and the recent speeds hold each other: it within their bound, and they
  // within its own (distance_bound). Their bound carries the searches' slack and the car's acceleration,
  // so at a low speed it is wide against the motion: at 10 Hz a bound of 0.35 m against 0.45 m a pair,
  // which held a road-point outlier a third of the motion long (KITTI 07, pair 145 of its first 160
  // frames: 0.155 m for 0.542); the recent speeds lay outside the outlier's own tolerance. Where both
  // hold, the overlap of the two bounds below holds the distance and the recent speeds alike.
  const double tol = distance_bound(distance);
  const double gap = history ? std::abs(distance - ch) : 0.0;
  *measured = std::isfinite(distance) && (!history || (gap <= bh && gap <= tol));
  if (*measured) {
    double lo = distance - tol;
    double hi = distance + tol;
    if (history) {  // both hold the motion (and both hold d): it lies where their bounds overlap
      lo = std::max(lo, ch - bh);
      hi = std::min(hi, ch + bh);
    }
    *centre = 0.5 * (lo + hi);
    *bound = 0.5 * (hi - lo);
    return true;
  }
  *centre = ch;
  *bound = bh;
  return history;
}

void Odometry::fuse_distance(double distance, FrameResult* r) {
  const double dx = static_cast<double>(r->motion.dx);
  if (!(config_.distance_weight > 0.0) || !std::isfinite(distance) || !(distance > kDistanceFuseMin) ||
      !(dx > kDistanceFuseMin))
    return;
  if (distance_ratios_.size() >= kDistanceScaleMinPairs) {
    std::vector<double> v(distance_ratios_.begin(), distance_ratios_.end());
    const double d = median(v) * distance;  // the distance on the search's scale
    if (std::abs(d - dx) < kDistanceFuseGate * dx) {
      const double f = 1.0 + config_.distance_weight * (d - dx) / dx;
      r->motion.dx = static_cast<float>(dx * f);
      r->motion.dy = static_cast<float>(static_cast<double>(r->motion.dy) * f);
      r->flags |= kFlagDistanceFused;
    }
  }
  distance_ratios_.push_back(dx / distance);
  while (distance_ratios_.size() > kDistanceScalePairs) distance_ratios_.pop_front();
}

double Odometry::distance_bound(double distance) const {
  return kDistanceTolerance * std::abs(distance) + config_.speed_slack;
}

bool Odometry::implausible(double dx, double dt, double distance) {
  if (!(config_.max_accel > 0.0)) return false;
  if (gated_run_ >= kSpeedGateMaxRun) {  // the recent speeds no longer hold: start them again from here
    gate_speeds_.clear();
    gated_run_ = 0;
    if (!std::isfinite(distance)) return false;  // a measured distance still holds: it decides alone
  }
  double ch = 0.0, bh = 0.0;
  const bool history = recent_motion(dt, &ch, &bh);
  const bool off_history = history && std::abs(dx - ch) > bh;
  if (!std::isfinite(distance)) return off_history;
  const bool off_distance = std::abs(dx - distance) > distance_bound(distance);
  if (!history) return off_distance;
  // With both references a search that agrees with the recent speeds is kept whatever the distance
  // says: the road points have outliers too (0.80-1.16 of the truth, 5-95 %). One that leaves them is
  // kept only when the distance vouches for it: near it, and the distance itself off the recent
  // speeds (the speed did change). A distance that agrees with the recent speeds vouches for nothing
  // they did not: where its tolerance is the wider (0.2 |d| > max_accel dt^2: above 5 m/s at 10 Hz),
  // a lure inside it is still a lure.
  const bool distance_off_history = std::abs(distance - ch) > bh;
  return off_history && (off_distance || !distance_off_history);
}

namespace {

/// Theil-Sen slope of (time, speed) points [m/s^2]: the median of the slopes between every two
/// points, so that one speed far off (a duplicated frame, a stop, a bad search) does not tilt it.
/// 0 with fewer than 5 points (with 4, one point far off holds half the slopes) or no spread in time.
double speed_slope(const std::deque<std::pair<double, double>>& pts) {
  const std::size_t n = pts.size();
  if (n < 5) return 0.0;
  std::vector<double> slopes;
  slopes.reserve(n * (n - 1) / 2);
  for (std::size_t i = 0; i < n; ++i)
    for (std::size_t j = i + 1; j < n; ++j) {
      const double dt = pts[j].first - pts[i].first;
      if (dt > 0.0) slopes.push_back((pts[j].second - pts[i].second) / dt);
    }
  if (slopes.empty()) return 0.0;
  return median(slopes);
}

PixelBox resolved(const PixelBox& b, const ImageView& in) {
  if (b.u1 <= b.u0 || b.v1 <= b.v0) return PixelBox{0, 0, in.width, in.height};
  PixelBox r{std::max(b.u0, 0), std::max(b.v0, 0), std::min(b.u1, in.width), std::min(b.v1, in.height)};
  if (r.u1 <= r.u0 || r.v1 <= r.v0) return PixelBox{0, 0, in.width, in.height};
  return r;
}

}  // namespace

bool Odometry::near_expected(int ref_slot, int cur_slot, const Corridor& corridor, const Motion& prior, double dt,
                             double distance, double cur_std, SearchResult* s, FrameResult* r) {
  // The forward motions the gate allows, the other genes the prior's (the measured rotation, the
  // attitude's running mean): one scan of the cost along dx.
  double centre = 0.0, bound = 0.0;
  bool measured = false;
  if (!expected_motion(dt, distance, &centre, &bound, &measured)) return false;
  // What moves with the camera holds still on the BEV: a scan that reached zero motion could take it.
  if (!(std::abs(centre) > bound)) return false;
  const int n = kNearExpectedSamples;
  const double step = 2.0 * bound / static_cast<double>(n - 1);
  std::vector<Motion> scan(n, prior);
  for (int i = 0; i < n; ++i) scan[i].dx = static_cast<float>(centre - bound + step * static_cast<double>(i));
  const std::vector<double> cost = backend_->evaluate(ref_slot, cur_slot, scan, nullptr, corridor);
  int best = 0;
  for (int i = 1; i < n; ++i)
    if (cost[i] < cost[best]) best = i;
  // A minimum inside the bound, not on the slope down to one of its ends (a lure just outside it).
  if (best < 2 || best > n - 3 || !(cost[best] < kInvalidCost)) return false;
  Motion m = scan[best];
  double c = cost[best];
  // A parabola through the minimum and its neighbours puts it between the samples.
  const double y0 = cost[best - 1], y1 = cost[best], y2 = cost[best + 1];
  const double curv = y0 - 2.0 * y1 + y2;
  if (y0 < kInvalidCost && y2 < kInvalidCost && curv > 0.0) {
    Motion fine = m;
    fine.dx = static_cast<float>(static_cast<double>(m.dx) + 0.5 * (y0 - y2) / curv * step);
    const double cf = backend_->evaluate(ref_slot, cur_slot, {fine}, nullptr, corridor)[0];
    if (cf < c) {
      m = fine;
      c = cf;
    }
  }
  const double confidence = pair_confidence(c, cur_std);
  if (confidence < config_.min_confidence) return false;
  r->flags |= kFlagImplausible;  // the search's minimum was not plausible; this one, near the expected motion, is
  s->motion = m;
  s->cost = c;
  r->motion = m;
  r->cost = c;
  r->confidence = confidence;
  r->evaluations += static_cast<std::uint64_t>(n) + 1u;
  return true;
}

double Odometry::pair_confidence(double cost, double cur_std) const {
  const double unrelated = unrelated_cost(last_std_, cur_std, config_.ga.residual_clamp);
  return unrelated > 0.0 ? std::max(0.0, 1.0 - cost / unrelated) : 0.0;
}

bool Odometry::acquire_speed(int ref_slot, int cur_slot, const SearchControl& control, const Motion& prior,
                             double dt, double cur_std, std::uint32_t frame, SearchResult* s, FrameResult* r) {
  if (!(dt > 0.0) || !(s->cost < kInvalidCost)) return false;
  const BevGrid& g = map_.grid;
  const double reach = static_cast<double>(g.rows) * static_cast<double>(g.res) * (1.0 - config_.ga.min_overlap);
  const double top = std::min(kAcquireMaxSpeed * dt, reach);
  if (!(top > 2.0 * kAcquireMinShift)) return false;
  const int n = kAcquireSamples;
  // Without a measured yaw the scan also spans the yaw: at 2 m a pair a turn of 2 degrees leaves the
  // road ahead too far off for the dx alone to find its basin.
  const int turns = (control.locked & kLockDtheta) ? 0 : kAcquireYawSteps;
  std::vector<Motion> scan;
  scan.reserve(static_cast<std::size_t>(n * (2 * turns + 1)));
  for (int k = -turns; k <= turns; ++k)
    for (int i = 0; i < n; ++i) {
      Motion m = prior;
      m.dx = static_cast<float>(top * static_cast<double>(i + 1) / static_cast<double>(n));
      m.dtheta = static_cast<float>(static_cast<double>(prior.dtheta) + kAcquireYawStep * static_cast<double>(k));
      scan.push_back(m);
    }
  const std::vector<double> cost = backend_->evaluate(ref_slot, cur_slot, scan, nullptr, control.corridor);
  r->evaluations += static_cast<std::uint64_t>(scan.size());
  std::size_t best = 0;
  for (std::size_t i = 1; i < scan.size(); ++i)
    if (cost[i] < cost[best]) best = i;
  // A minimum inside the scan (not the slope into a stop or out of the grid), in another basin than
  // the search's and away from a stop (the zero-motion seed holds that one, and what moves with the
  // camera sits there): search again from it, and keep whichever costs less.
  const double found = static_cast<double>(scan[best].dx);
  if (static_cast<int>(best % static_cast<std::size_t>(n)) == n - 1 || !(cost[best] < kInvalidCost) ||
      !(found >= kAcquireMinShift) ||
      !(std::abs(found - static_cast<double>(s->motion.dx)) >= kAcquireMinShift))
    return false;
  const SearchResult t = backend_->search(ref_slot, cur_slot, scan[best], frame, control);
  r->evaluations += t.evaluations;
  // The scan searches wider than the seeds, so it finds more of the shallow minima two unrelated frames
  // have: what it finds must be clearly better than those (kAcquireMinConfidence), not just better
  // than the search's.
  if (!(t.cost < s->cost) || !(pair_confidence(t.cost, cur_std) >= kAcquireMinConfidence)) return false;
  *s = t;
  r->flags |= kFlagSpeedScan;
  return true;
}

bool Odometry::recheck_attitude(int ref_slot, int cur_slot, const SearchControl& control, const Motion& prior,
                                std::uint32_t frame, SearchResult* s, FrameResult* r) {
  SearchControl free = control;
  free.locked = control.locked & ~(kLockDpitch | kLockDroll);
  Motion start = prior;
  start.dpitch = 0.0f;
  start.droll = 0.0f;
  const SearchResult t = backend_->search(ref_slot, cur_slot, start, frame, free);
  r->evaluations += t.evaluations;
  if (!(t.cost < s->cost)) return false;
  *s = t;
  r->flags |= kFlagAttitudeFree;
  return true;
}

double Odometry::accept_speed(double dx, double dt, double timestamp, FrameResult* r, bool history) {
  if (!(dt > 0.0)) return 1.0;
  if (config_.max_accel > 0.0) {
    if (history) {
      // A speed off the recent ones by more than consecutive pairs allow, taken after pairs that measured
      // nothing (recent_motion's grown bound, a distance that vouched for it, a stop): the speeds before
      // that stretch no longer hold, and their median would refuse the next pairs. They start again from
      // this one, as after kSpeedGateMaxRun refused pairs (the gate then waits for three speeds again).
      double ch = 0.0, bh = 0.0;
      if (gate_time_ < last_timestamp_ && recent_motion(dt, &ch, &bh) && std::abs(dx - ch) > speed_bound(dt, dt))
        gate_speeds_.clear();
      gate_speeds_.push_back(dx / dt);
      if (gate_speeds_.size() > kSpeedGateHistory) gate_speeds_.pop_front();
    }
    gated_run_ = 0;
  }
  if (config_.accel_scale == 0.0) return 1.0;
  speeds_.emplace_back(timestamp, dx / dt);
  while (speeds_.front().first < timestamp - config_.accel_window - 1e-9 || speeds_.size() > kAccelMaxPoints)
    speeds_.pop_front();
  r->accel = speed_slope(speeds_);
  return std::min(1.0 + kAccelScaleMax, std::max(1.0 - kAccelScaleMax, 1.0 + config_.accel_scale * r->accel));
}

PixelBox bev_footprint(const BevMap& map) {
  const int w = map.image_width, h = map.image_height;
  const PixelBox whole{0, 0, w, h};
  if (map.map_u.empty() || w < 2 || h < 2) return whole;
  int u0 = w, v0 = h, u1 = 0, v1 = 0;
  const std::size_t n = map.valid.size();  // both backends resample the valid cells only
  if (n == 0 || map.map_u.size() != n * static_cast<std::size_t>(map.taps)) return whole;
  for (std::size_t k = 0; k < map.map_u.size(); ++k) {
    if (!map.valid[k % n]) continue;
    const float u = map.map_u[k], v = map.map_v[k];
    if (!(u >= 0.0f && v >= 0.0f && u <= static_cast<float>(w - 1) && v <= static_cast<float>(h - 1))) return whole;
    // sample_u8: rows/columns int(x) and int(x) + 1, int(x) clamped to size - 2
    const int iu = std::min(static_cast<int>(u), w - 2), iv = std::min(static_cast<int>(v), h - 2);
    u0 = std::min(u0, iu);
    v0 = std::min(v0, iv);
    u1 = std::max(u1, iu + 2);
    v1 = std::max(v1, iv + 2);
  }
  if (u1 <= u0 || v1 <= v0) return whole;  // no valid cell
  return PixelBox{u0, v0, u1, v1};
}

GreyMoments grey_moments(const ImageView& in, const PixelBox& box, const std::uint8_t* scene) {
  const PixelBox b = resolved(box, in);
  // An integer histogram, rows spread over threads: the same moments whatever the thread count.
  std::uint64_t hist[256] = {};
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp parallel
#endif
  {
    std::uint64_t local[256] = {};
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp for nowait
#endif
    for (int v = b.v0; v < b.v1; ++v) {
      const std::uint8_t* row = in.data + static_cast<std::int64_t>(v) * in.stride;
      if (scene == nullptr) {
        for (int u = b.u0; u < b.u1; ++u) local[row[u]] += 1u;
      } else {
        const std::uint8_t* keep = scene + static_cast<std::int64_t>(v) * in.width;
        for (int u = b.u0; u < b.u1; ++u) local[row[u]] += keep[u] != 0;
      }
    }
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp critical(egoga_grey_hist)
#endif
    for (int g = 0; g < 256; ++g) hist[g] += local[g];
  }
  double n = static_cast<double>(b.u1 - b.u0) * static_cast<double>(b.v1 - b.v0);
  if (scene != nullptr) {
    n = 0.0;
    for (int g = 0; g < 256; ++g) n += static_cast<double>(hist[g]);
  }
  double sum = 0.0, sum2 = 0.0;
  for (int g = 0; g < 256; ++g) {
    sum += static_cast<double>(g) * static_cast<double>(hist[g]);
    sum2 += static_cast<double>(g) * static_cast<double>(g) * static_cast<double>(hist[g]);
  }
  GreyMoments m;
  if (!(n > 0.0)) return m;
  m.mean = sum / n;
  const double var = sum2 / n - m.mean * m.mean;
  m.stddev = var > 0.0 ? std::sqrt(var) : 0.0;
  return m;
}

ImageView map_grey_levels(const ImageView& in, const GreyMoments& from, const GreyMoments& to,
                          std::vector<std::uint8_t>* buf, const PixelBox& box) {
  if (!(from.stddev > 0.0)) throw ConfigError("map_grey_levels: the source standard deviation must be positive");
  const PixelBox b = resolved(box, in);
  const double gain = to.stddev / from.stddev;
  std::uint8_t lut[256];
  for (int g = 0; g < 256; ++g) {
    const double y = std::round(to.mean + gain * (static_cast<double>(g) - from.mean));
    lut[g] = static_cast<std::uint8_t>(y < 0.0 ? 0.0 : (y > 255.0 ? 255.0 : y));
  }
  buf->resize(static_cast<std::size_t>(in.width) * static_cast<std::size_t>(in.height));
#if defined(EGOGA_HAVE_OPENMP)
#pragma omp parallel for
#endif
  for (int v = b.v0; v < b.v1; ++v) {
    const std::uint8_t* row = in.data + static_cast<std::int64_t>(v) * in.stride;
    std::uint8_t* out = buf->data() + static_cast<std::size_t>(v) * static_cast<std::size_t>(in.width);
    for (int u = b.u0; u < b.u1; ++u) out[u] = lut[row[u]];
  }
  return ImageView{buf->data(), in.width, in.height, in.width};
}

ImageView Odometry::normalized(const ImageView& image, std::vector<std::uint8_t>* buf, double* gain) {
  // Moments over the whole frame (over the footprint only, the pooled KITTI t_err was 0.3 worse at
  // two GA seeds); the map only where the BEV reads.
  *gain = 1.0;
  // The scene's moments: the vehicle's own pixels (camera.vehicle_rows, scene_mask: a bonnet) are no exposure of it.
  const GreyMoments m = grey_moments(image, PixelBox{}, scene_.empty() ? nullptr : scene_.data());
  if (!(m.stddev >= config_.min_texture_std) || !(m.stddev > 0.0)) return image;  // nothing to map
  if (!(grey_ref_.stddev > 0.0)) {  // the first textured frame sets the reference
    grey_ref_ = m;
    return image;
  }
  const ImageView out = map_grey_levels(image, m, grey_ref_, buf, footprint_);
  *gain = grey_ref_.stddev / m.stddev;
  grey_ref_.mean = (1.0 - kGreyReferenceRate) * grey_ref_.mean + kGreyReferenceRate * m.mean;
  grey_ref_.stddev = (1.0 - kGreyReferenceRate) * grey_ref_.stddev + kGreyReferenceRate * m.stddev;
  return out;
}

namespace {

void check_rotation(const std::optional<RotationPrior>& r, const std::string& where) {
  if (!r) return;
  const float lim = 0.5f;  // rad per frame: 29 deg, far beyond any vehicle between two frames
  for (float v : {r->dtheta, r->dpitch, r->droll})
    if (!std::isnan(v) && !(std::fabs(v) <= lim))
      throw ConfigError(where + "rotation prior must be NaN (not measured) or below 0.5 rad per frame, got (" +
                        std::to_string(r->dtheta) + ", " + std::to_string(r->dpitch) + ", " +
                        std::to_string(r->droll) + ")");
  // A fallback takes a measured distance as the pair's forward motion: 3e38 m composed into the pose.
  if (!std::isnan(r->distance) && !(std::fabs(r->distance) < 1000.0f)) {
    std::ostringstream s;
    s << where << "a rotation prior's distance is NaN (not measured) or in (-1000, 1000) m (negative: backwards), got "
      << r->distance;
    throw ConfigError(s.str());
  }
}

}  // namespace

Odometry::Exclusive::Exclusive(const Odometry& o) : o_(o) {
  if (o_.busy_.exchange(true, std::memory_order_acquire))
    throw UsageError("this Odometry is in use by another thread: use one estimator per thread (per camera stream)");
}

Odometry::Exclusive::~Exclusive() { o_.busy_.store(false, std::memory_order_release); }

namespace {

// A frame's timestamp: finite, and later than the previous frame's (`last`, when there is one).
void check_timestamp(double t, const double* last, const std::string& where) {
  if (!std::isfinite(t)) throw FrameError(where + "timestamp is not finite (" + std::to_string(t) + ")");
  if (last && !(t > *last)) {
    std::ostringstream s;
    s.precision(17);
    s << where << "timestamp " << t << " s is not later than the previous frame's (" << *last << " s)";
    throw FrameError(s.str());
  }
}

}  // namespace

double Odometry::texture_std(const ImageView& image) const {
  return resample_bev(map_, image, nullptr).stddev;
}

FrameResult Odometry::register_frame(const ImageView& image, double timestamp,
                                     const std::optional<RotationPrior>& rotation) {
  const Exclusive hold(*this);
  check_frame(image, map_);
  check_rotation(rotation, "");
  check_timestamp(timestamp, frames_ > 0 ? &last_timestamp_ : nullptr, "");
  next_uploaded_ = false;
  // normalized() moves the running grey reference on before the step: put back, with the step's own
  // state (step), when the step throws.
  const GreyMoments grey = grey_ref_;
  try {
    // One buffer across calls: each step uploads its frame before it returns (no prefetch here).
    double gain = 1.0;
    const ImageView view = config_.normalize_intensity ? normalized(image, &norm_buf_, &gain) : image;
    return step(view, timestamp, nullptr, rotation, gain);
  } catch (...) {
    grey_ref_ = grey;
    throw;
  }
}

std::vector<FrameResult> Odometry::register_frames(const std::vector<ImageView>& images,
                                                   const std::vector<double>& timestamps,
                                                   const std::vector<std::optional<RotationPrior>>& rotations) {
  const Exclusive hold(*this);
  if (images.size() != timestamps.size()) throw FrameError("register_frames: one timestamp per frame");
  if (!rotations.empty() && rotations.size() != images.size())
    throw ConfigError("register_frames: rotations must be empty or hold one entry per frame");
  for (std::size_t i = 0; i < images.size(); ++i) {
    try {
      check_frame(images[i], map_);
    } catch (const FrameError& e) {
      throw FrameError("frame " + std::to_string(i) + " of the batch: " + e.what());
    }
    if (!rotations.empty()) check_rotation(rotations[i], "frame " + std::to_string(i) + " of the batch: ");
    const double* last = i > 0 ? &timestamps[i - 1] : (frames_ > 0 ? &last_timestamp_ : nullptr);
    check_timestamp(timestamps[i], last, "frame " + std::to_string(i) + " of the batch: ");
  }
  // Normalised just in time, in frame order (the running reference's order): frame i + 1 before
  // frame i's step, which uploads it during its search. Three buffers: frame i + 1's overwrites
  // frame i - 2's, which no step uses any more.
  const bool norm = config_.normalize_intensity;
  std::vector<std::uint8_t> ring[3];
  std::vector<FrameResult> out;
  out.reserve(images.size());
  next_uploaded_ = false;
  // A step that throws is undone (step); the grey reference goes back to before the failed frame's own
  // normalisation (frame i + 1's runs before frame i's step): the estimator is as after frame i - 1.
  GreyMoments grey = grey_ref_;  // before the current frame's normalisation
  try {
    double gain = 1.0, next_gain = 1.0;
    ImageView cur = images.empty() ? ImageView{} : (norm ? normalized(images[0], &ring[0], &gain) : images[0]);
    for (std::size_t i = 0; i < images.size(); ++i) {
      const GreyMoments grey_next = grey_ref_;
      ImageView next{};
      next_gain = 1.0;
      if (i + 1 < images.size())
        next = norm ? normalized(images[i + 1], &ring[(i + 1) % 3], &next_gain) : images[i + 1];
      out.push_back(step(cur, timestamps[i], i + 1 < images.size() ? &next : nullptr,
                         rotations.empty() ? std::nullopt : rotations[i], gain));
      grey = grey_next;
      cur = next;
      gain = next_gain;
    }
  } catch (...) {
    grey_ref_ = grey;
    next_uploaded_ = false;
    throw;
  }
  next_uploaded_ = false;
  return out;
}

Odometry::StepState Odometry::step_state() const {
  return StepState{frames_,   cur_slot_,   next_uploaded_, pose_,          prior_,      prior_dt_,
                   last_timestamp_, last_std_, last_texture_std_, speeds_, gate_speeds_, gate_time_,
                   gated_run_, speed_known_, distance_ratios_};
}

void Odometry::restore(StepState&& s) {
  frames_ = s.frames;
  cur_slot_ = s.cur_slot;
  next_uploaded_ = s.next_uploaded;
  pose_ = s.pose;
  prior_ = s.prior;
  prior_dt_ = s.prior_dt;
  last_timestamp_ = s.last_timestamp;
  last_std_ = s.last_std;
  last_texture_std_ = s.last_texture_std;
  speeds_ = std::move(s.speeds);
  gate_speeds_ = std::move(s.gate_speeds);
  gate_time_ = s.gate_time;
  gated_run_ = s.gated_run;
  speed_known_ = s.speed_known;
  distance_ratios_ = std::move(s.distance_ratios);
}

FrameResult Odometry::step(const ImageView& image, double timestamp, const ImageView* next,
                           const std::optional<RotationPrior>& rotation, double gain) {
  // Any backend call of a step can throw (the CUDA backend: an allocation or a launch that fails), and
  // some come after the step has changed the estimator: implausible() restarts the speed gate's history
  // before near_expected's scan, next_uploaded_ is set after process(). Put back, a step that throws
  // leaves the estimator as it was (the slots it wrote are not the reference's), and the frame can be
  // registered again.
  StepState before = step_state();
  try {
    return advance(image, timestamp, next, rotation, gain);
  } catch (...) {
    restore(std::move(before));
    throw;
  }
}

FrameResult Odometry::advance(const ImageView& image, double timestamp, const ImageView* next,
                              const std::optional<RotationPrior>& rotation, double gain) {
  FrameResult r;
  r.index = frames_;
  r.timestamp = timestamp;
  // Slots rotate over three: previous frame (reference), this frame, the next one (prefetch).
  const int slot = (frames_ == 0) ? 0 : (cur_slot_ + 1) % kSlots;
  // Constant-velocity prior: the last accepted motion at this pair's own interval (a dropped frame, a
  // pause, a fallback in between: prior_ keeps the interval it was measured over, prior_dt_). The scale
  // stops at kPriorScaleMax: unbounded, a clock glitch (two frames 1 us apart) made a textureless frame's
  // fallback 5 km long, a gap of 1e300 s an infinite one and the pose NaN from then on. prior_ is an
  // accepted search's motion (inside the grid) or a stop, so the scaled prior, and with it every
  // fallback, stays finite. Below 1 it is left alone: it only shrinks the prior towards a stop.
  Motion prior = prior_;
  const double dt = timestamp - last_timestamp_;
  if (frames_ > 0 && prior_dt_ > 0.0 && dt > 0.0) {
    const double k = std::min(kPriorScaleMax, dt / prior_dt_);
    prior.dx = static_cast<float>(prior.dx * k);
    prior.dy = static_cast<float>(prior.dy * k);
    prior.dtheta = static_cast<float>(prior.dtheta * k);
  }
  // Measured outside the search (NaN: not measured): the seeds, the search and any fallback keep it.
  std::uint32_t locked = 0u;
  if (rotation.has_value() && frames_ > 0) {
    if (!std::isnan(rotation->dtheta)) {
      prior.dtheta = rotation->dtheta;
      locked |= kLockDtheta;
    }
    if (!std::isnan(rotation->dpitch)) {
      prior.dpitch = rotation->dpitch;
      locked |= kLockDpitch;
    }
    if (!std::isnan(rotation->droll)) {
      prior.droll = rotation->droll;
      locked |= kLockDroll;
    }
  }
  StepRequest q;
  q.control.locked = locked;
  if (config_.lut_dt > 0.0 && frames_ > 0 && dt > 0.0) {
    // The LUT's motions at this pair's own frame interval (a camera at another rate than the LUT's,
    // a dropped frame); timestamp jitter of a few per cent (KITTI's: under 1 %) leaves them alone.
    const double k = std::min(kLutScaleMax, std::max(1.0 / kLutScaleMax, dt / config_.lut_dt));
    if (std::abs(k - 1.0) > kLutRescaleTolerance) q.control.lut_scale = static_cast<float>(k);
  }
  if (config_.ga.corridor_half_width > 0.0 && map_.grid.plane_h > 0.0f) {
    // The path ahead bends as the vehicle turns now: curvature dtheta / dx of this pair's prior.
    q.control.corridor.half_width = static_cast<float>(config_.ga.corridor_half_width);
    q.control.corridor.kappa = (prior.dx > 0.2f) ? prior.dtheta / prior.dx : 0.0f;
    if (config_.ga.corridor_tight_radius > 0.0)
      q.control.corridor.tight_kappa = static_cast<float>(1.0 / config_.ga.corridor_tight_radius);
    // With the car's kinematics on, the corridor is the car's path: the rear axle lever_arm behind the
    // origin does not slide sideways, so the turn's centre lies beside it, not beside the origin, and
    // the arc bends into the turn by about lever_arm * kappa (07: 0.85 m, 5-8 degrees in a junction).
    if (config_.nonholonomic) q.control.corridor.lever = static_cast<float>(config_.lever_arm);
    if (frames_ > 0) r.corridor_kappa = static_cast<double>(q.control.corridor.kappa);
  }
  q.image = image;
  q.slot = slot;
  q.uploaded = next_uploaded_ && frames_ > 0;
  q.ref_slot = frames_ == 0 ? -1 : cur_slot_;
  // The textureless test on the grey levels the camera gave: normalize_intensity's gain would lift a
  // frame of sensor noise alone (a washed-out or black frame, 245 +- 3 grey levels) over the threshold,
  // and the search would run on noise. The backends compare the mapped BEV's std, so the threshold
  // and the reference's raw std are put on this frame's scale.
  q.ref_std = last_texture_std_ * gain;
  q.prior = prior;
  q.frame = static_cast<std::uint32_t>(frames_);
  q.min_texture_std = config_.min_texture_std * gain;
  q.next = next;
  q.next_slot = (slot + 1) % kSlots;
  const StepResult step = backend_->process(q);
  next_uploaded_ = next != nullptr;
  r.texture_std = step.stats.stddev / gain;
  if (frames_ == 0) {
    r.flags = kFlagFirstFrame;
    if (step.stats.stddev < q.min_texture_std) r.flags |= kFlagTextureless;
    r.pose = pose_;
  } else {
    SearchResult s = step.search;
    if (locked != 0u) r.flags |= kFlagRotationPrior;
    r.generations = s.generations;
    r.evaluations = s.evaluations;
    const bool still = rotation.has_value() && rotation->stationary;
    if (!speed_known_ && step.searched && !step.textureless && !still &&
        acquire_speed(q.ref_slot, slot, q.control, prior, dt, step.stats.stddev, q.frame, &s, &r))
      r.generations += s.generations;  // both searches of the pair, as its evaluations
    if (step.textureless) {
      r.flags |= kFlagTextureless | kFlagFallback;  // fall back on the constant-velocity motion
      r.motion = prior;
      r.cost = kInvalidCost;
    } else if (!step.searched || s.cost >= kInvalidCost) {
      r.flags |= kFlagNoOverlap | kFlagFallback;
      r.motion = prior;
      r.cost = kInvalidCost;
    } else {
      r.confidence = pair_confidence(s.cost, step.stats.stddev);
      if (!still && (locked & (kLockDpitch | kLockDroll)) != 0u && r.confidence < kAttitudeRecheckConfidence &&
          recheck_attitude(q.ref_slot, slot, q.control, prior, q.frame, &s, &r)) {
        r.generations += s.generations;
        r.confidence = pair_confidence(s.cost, step.stats.stddev);
      }
      r.motion = s.motion;
      r.cost = s.cost;
      r.overlap = static_cast<double>(s.overlap) / static_cast<double>(map_.cells.size());
    }
    // A measured translation length (the image's road points): the speed gate's reference when given.
    const double distance = (rotation.has_value() && std::isfinite(rotation->distance))
                                ? static_cast<double>(rotation->distance)
                                : std::numeric_limits<double>::quiet_NaN();
    bool at_rest = false;
    if (still) {
      // The image showed the camera at rest: no translation, the measured rotation, the attitude's
      // running mean; whatever the search found (or failed to) is what moved in the scene.
      r.flags = (r.flags & ~kFlagFallback) | kFlagStationary;
      Motion m = prior;
      m.dx = 0.0f;
      m.dy = 0.0f;
      if (std::isnan(rotation->dtheta)) m.dtheta = 0.0f;
      if (implausible(0.0, dt, std::numeric_limits<double>::quiet_NaN())) {
        r.flags |= kFlagImplausible | kFlagFallback;  // a camera that froze at speed
        r.motion = prior;
        gated_run_ += 1;
      } else {
        accept_speed(0.0, dt, timestamp, &r);
        speed_known_ = true;
        at_rest = true;
        r.motion = m;
        prior_ = m;
        prior_.dpitch = 0.0f;
        prior_.droll = 0.0f;
        prior_dt_ = dt;
      }
    } else if (r.cost < kInvalidCost && r.confidence < config_.min_confidence) {
      r.flags |= kFlagLowConfidence | kFlagFallback;  // nothing like the previous frame was found
      r.motion = prior;
    } else if (r.cost < kInvalidCost && implausible(static_cast<double>(s.motion.dx), dt, distance) &&
               !near_expected(q.ref_slot, slot, q.control.corridor, prior, dt, distance, step.stats.stddev, &s, &r)) {
      r.flags |= kFlagImplausible | kFlagFallback;  // faster than a car changes its speed, and no minimum near
      r.motion = prior;
    } else if (r.cost < kInvalidCost) {
      // A pair the scan found (refused, then taken near the expected motion) is not a speed of its own
      // for the gate: it leans on the expected motion, and near a lure it leans towards it.
      const bool scanned = (r.flags & kFlagImplausible) != 0u;
      // The body pitches with the acceleration: the searched speeds' recent slope scales this
      // pair's translation (OdometryConfig::accel_scale).
      const double f = accept_speed(static_cast<double>(s.motion.dx), dt, timestamp, &r, !scanned);
      speed_known_ = true;
      if (f != 1.0) {
        r.motion.dx = static_cast<float>(static_cast<double>(r.motion.dx) * f);
        r.motion.dy = static_cast<float>(static_cast<double>(r.motion.dy) * f);
      }
      if (!scanned) fuse_distance(distance, &r);
      // Constant velocity for the motion; the running mean of the attitude seeds the next search.
      const float w = static_cast<float>(attitude_weight(
          config_.ga.plane_smoothing, config_.ga.plane_motion_ref,
          std::hypot(static_cast<double>(s.motion.dx), static_cast<double>(s.motion.dy))));
      const float pitch = (1.0f - w) * prior_.pitch + w * (s.motion.pitch + s.motion.dpitch);
      const float roll = (1.0f - w) * prior_.roll + w * (s.motion.roll + s.motion.droll);
      const float keep = 1.0f - static_cast<float>(config_.ga.plane_leak);  // back towards the mounting
      prior_ = s.motion;  // the search's own motion: a corrected prior would lean the next search its way
      prior_.pitch = pitch * keep;
      prior_.dpitch = 0.0f;
      prior_.roll = roll * keep;
      prior_.droll = 0.0f;
      prior_dt_ = dt;
    }
    if ((r.flags & kFlagFallback) != 0u && (r.flags & kFlagStationary) == 0u) {
      // A fallback with a measured distance takes it where it and the recent speeds (if any) hold each
      // other (expected_motion): a measurement of this pair beats carrying the last speed on. Otherwise a
      // pair the gate refused counts towards kSpeedGateMaxRun.
      double centre = 0.0, bound = 0.0;
      bool measured = false;
      expected_motion(dt, distance, &centre, &bound, &measured);
      if (measured) {
        r.motion.dx = static_cast<float>(distance);
      } else if ((r.flags & kFlagImplausible) != 0u) {
        gated_run_ += 1;
      }
    }
    if (config_.nonholonomic && !at_rest) {
      // The car's kinematics give the lateral motion of the output, a fallback's included (a car at
      // rest does not move sideways either).
      r.motion.dy = static_cast<float>(kinematic_dy(r.motion.dx, r.motion.dtheta, config_.lever_arm, config_.crab_angle));
    }
    r.pitch = static_cast<double>(r.motion.pitch) + static_cast<double>(r.motion.dpitch);
    r.roll = static_cast<double>(r.motion.roll) + static_cast<double>(r.motion.droll);
    r.dpitch = static_cast<double>(r.motion.dpitch);
    r.droll = static_cast<double>(r.motion.droll);
    pose_ = compose(pose_, Pose2{r.motion.dx, r.motion.dy, r.motion.dtheta});
    r.pose = pose_;
  }
  // The recent speeds' age (recent_motion) runs on over the pairs that measured nothing (a pair at rest
  // measured its stop, on a textureless frame too).
  if ((r.flags & kFlagStationary) != 0u || (r.flags & (kFlagTextureless | kFlagNoOverlap | kFlagLowConfidence)) == 0u)
    gate_time_ = timestamp;
  last_timestamp_ = timestamp;
  last_std_ = step.stats.stddev;
  last_texture_std_ = r.texture_std;
  cur_slot_ = slot;
  frames_ += 1;
  last_result_ = r;
  return r;
}

}  // namespace egoga
