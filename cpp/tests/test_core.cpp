// Standalone test of the C++ core (no Python): built with -DEGOGA_BUILD_TESTS=ON, run by ctest and
// by tests/test_cpp_standalone.py. Exits non-zero on the first failed check.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <optional>
#include <string>
#include <type_traits>
#include <vector>

#include "egoga/backend.hpp"
#include "egoga/errors.hpp"
#include "egoga/odometry.hpp"
#include "egoga/philox.hpp"

#if defined(EGOGA_TEST_CUDA)
#include <cuda_runtime.h>
#endif

namespace {

int failures = 0;

void expect(bool ok, const char* what) {
  if (!ok) {
    std::printf("FAILED: %s\n", what);
    ++failures;
  }
}

// True when f() throws egoga::ConfigError.
template <class F>
bool throws_config_error(F&& f) {
  try {
    f();
  } catch (const egoga::ConfigError&) {
    return true;
  }
  return false;
}

// A smooth random floor texture (sum of sinusoids), 240 x 180, 1 cm per pixel.
std::vector<std::uint8_t> floor_image(double dx, double dy, double dth, int w, int h, double res, double cx,
                                      double cy) {
  std::vector<std::uint8_t> img(static_cast<std::size_t>(w) * h);
  const double c = std::cos(dth), s = std::sin(dth);
  for (int r = 0; r < h; ++r)
    for (int k = 0; k < w; ++k) {
      // pixel (r, k) of frame k+1 -> vehicle coords in frame k+1 -> in frame k (eq. 9)
      const double qx = (cy - r) * res, qy = (cx - k) * res;
      const double X = c * qx - s * qy + dx, Y = s * qx + c * qy + dy;
      const double v = 128 + 40 * std::sin(9.1 * X + 1.3) * std::cos(7.3 * Y) + 30 * std::sin(4.2 * X - 5.7 * Y) +
                       20 * std::cos(13.0 * Y + 2.0 * X);
      img[static_cast<std::size_t>(r) * w + k] = static_cast<std::uint8_t>(std::lround(std::fmin(255, std::fmax(0, v))));
    }
  return img;
}

// A CPU backend whose `fail_at`-th call of process, search or evaluate (counted in *calls from 1; 0: none)
// throws BackendError after it has done its work: a CUDA failure late in a call, as the estimator sees it.
class FlakyBackend final : public egoga::Backend {
 public:
  FlakyBackend(int* calls, int fail_at) : inner_(egoga::make_cpu_backend()), calls_(calls), fail_at_(fail_at) {}
  std::string name() const override { return "flaky"; }
  void configure(const egoga::BevMap& map, const egoga::GaParams& params,
                 const std::vector<egoga::Motion>& lut) override {
    inner_->configure(map, params, lut);
  }
  egoga::FrameStats load_frame(const egoga::ImageView& image, int slot) override {
    return inner_->load_frame(image, slot);
  }
  egoga::SearchResult search(int ref_slot, int cur_slot, const egoga::Motion& prior, std::uint32_t frame,
                             const egoga::SearchControl& control) override {
    const egoga::SearchResult r = inner_->search(ref_slot, cur_slot, prior, frame, control);
    tick();
    return r;
  }
  std::vector<double> evaluate(int ref_slot, int cur_slot, const std::vector<egoga::Motion>& candidates,
                               std::vector<std::uint32_t>* overlap, const egoga::Corridor& corridor) override {
    std::vector<double> r = inner_->evaluate(ref_slot, cur_slot, candidates, overlap, corridor);
    tick();
    return r;
  }
  std::vector<float> bev(int slot) const override { return inner_->bev(slot); }
  egoga::StepResult process(const egoga::StepRequest& q) override {
    const egoga::StepResult r = inner_->process(q);
    tick();
    return r;
  }

 private:
  void tick() {
    if (++*calls_ == fail_at_) throw egoga::BackendError("injected backend failure");
  }
  std::unique_ptr<egoga::Backend> inner_;
  int* calls_;
  int fail_at_;
};

bool same_result(const egoga::FrameResult& a, const egoga::FrameResult& b) {
  return a.index == b.index && a.motion.dx == b.motion.dx && a.motion.dy == b.motion.dy &&
         a.motion.dtheta == b.motion.dtheta && a.motion.pitch == b.motion.pitch && a.motion.roll == b.motion.roll &&
         a.cost == b.cost && a.flags == b.flags && a.generations == b.generations && a.evaluations == b.evaluations &&
         a.pose.x == b.pose.x && a.pose.y == b.pose.y && a.pose.yaw == b.pose.yaw;
}

}  // namespace

int main() {
  // Philox-4x32-10 known answer (Random123).
  const egoga::Philox4 p = egoga::philox4x32_10(0, 0, 0, 0, 0, 0);
  expect(p.v[0] == 0x6627E8D5u && p.v[1] == 0xE169C58Du && p.v[2] == 0xBC57AC4Cu && p.v[3] == 0x9B00DBD8u,
         "philox known answer");

  // A down-looking camera over a textured floor: the image is the BEV; recover a known motion.
  egoga::OdometryConfig cfg;
  cfg.camera.width = 240;
  cfg.camera.height_px = 180;
  cfg.camera.fx = cfg.camera.fy = 200.0;
  cfg.camera.cx = 120.0;
  cfg.camera.cy = 90.0;
  cfg.camera.height = 2.0;  // 1 cm per pixel
  cfg.bev.mode = egoga::BevMode::kImage;
  cfg.device = egoga::Device::kCpu;
  cfg.ga.max_iter = 60;
  std::vector<egoga::Motion> lut;
  for (int a = -2; a <= 2; ++a)
    for (int b = -2; b <= 2; ++b) lut.push_back(egoga::Motion{0.05f * a, 0.03f * b, 0.0f});
  egoga::Odometry odo(cfg, lut);
  const double res = 0.01;
  const auto f0 = floor_image(0, 0, 0, 240, 180, res, 120, 90);
  const auto f1 = floor_image(0.07, -0.02, 0.01, 240, 180, res, 120, 90);
  egoga::ImageView v0{f0.data(), 240, 180, 240}, v1{f1.data(), 240, 180, 240};
  const egoga::FrameResult r0 = odo.register_frame(v0, 0.0);
  const egoga::FrameResult r1 = odo.register_frame(v1, 0.1);
  expect((r0.flags & egoga::kFlagFirstFrame) != 0, "first frame flagged");
  expect(std::fabs(r1.motion.dx - 0.07) < 2e-3, "dx recovered to 2 mm");
  expect(std::fabs(r1.motion.dy + 0.02) < 2e-3, "dy recovered to 2 mm");
  // 3 mrad turns the image's corners (1.5 m out) by 4.5 mm, under half a pixel: about the resolution
  // an 8-bit 240 x 180 image of this texture allows.
  expect(std::fabs(r1.motion.dtheta - 0.01) < 3e-3, "dtheta recovered to 3 mrad");
  expect(std::fabs(odo.pose().x - r1.motion.dx) < 1e-6, "pose composed");
  // texture_std: the BEV's std as the step computes it (here the image is the BEV), changing nothing.
  expect(odo.texture_std(v1) == r1.texture_std && r1.texture_std > 10.0 && odo.frames() == 2,
         "texture_std: the step's BEV std");
  std::printf("motion %.4f %.4f %.5f cost %.2f generations %d\n", r1.motion.dx, r1.motion.dy, r1.motion.dtheta,
              r1.cost, r1.generations);
  // The last result is kept for a caller whose return was interrupted: register_frame's, register_frames'
  // last, nothing before the first frame and after reset.
  expect(odo.last_result().has_value() && same_result(*odo.last_result(), r1), "last_result: register_frame's");
  {
    egoga::Odometry b(cfg, lut);
    expect(!b.last_result().has_value(), "last_result: none before the first frame");
    const std::vector<egoga::FrameResult> rs = b.register_frames({v0, v1}, {0.0, 0.1});
    expect(b.last_result().has_value() && same_result(*b.last_result(), rs.back()), "last_result: the batch's last");
    b.reset();
    expect(!b.last_result().has_value(), "last_result: none after reset");
  }

  // Photometric normalisation: the pair at half contrast, and again with the second frame at
  // twice that contrast plus one level (exact in 8 bits): both are mapped onto the same reference,
  // so the two runs agree exactly; on raw grey levels they do not.
  std::vector<std::uint8_t> h0(f0.size()), h1(f1.size()), g1(f1.size());
  for (std::size_t i = 0; i < f0.size(); ++i) {
    h0[i] = static_cast<std::uint8_t>(f0[i] / 2);
    h1[i] = static_cast<std::uint8_t>(f1[i] / 2);
    g1[i] = static_cast<std::uint8_t>(2 * h1[i] + 1);
  }
  const egoga::ImageView vh0{h0.data(), 240, 180, 240}, vh1{h1.data(), 240, 180, 240}, vg1{g1.data(), 240, 180, 240};
  egoga::OdometryConfig ncfg = cfg, rcfg = cfg;
  ncfg.normalize_intensity = true;
  rcfg.normalize_intensity = false;
  egoga::FrameResult rn[2], rr[2];
  for (int k = 0; k < 2; ++k) {
    egoga::Odometry on(ncfg, lut), raw(rcfg, lut);
    on.register_frame(vh0, 0.0);
    raw.register_frame(vh0, 0.0);
    rn[k] = on.register_frame(k == 0 ? vh1 : vg1, 0.1);
    rr[k] = raw.register_frame(k == 0 ? vh1 : vg1, 0.1);
  }
  expect(rn[0].motion.dx == rn[1].motion.dx && rn[0].motion.dy == rn[1].motion.dy &&
             rn[0].motion.dtheta == rn[1].motion.dtheta && rn[0].cost == rn[1].cost,
         "normalize_intensity: an exposure change leaves the result unchanged");
  expect(std::fabs(rn[1].motion.dx - 0.07) < 3e-3 && std::fabs(rn[1].motion.dy + 0.02) < 3e-3,
         "normalize_intensity: translation recovered at half contrast");
  expect(rr[0].cost != rr[1].cost, "raw grey levels: the exposure change does change the cost");
  const egoga::GreyMoments m0 = egoga::grey_moments(v0);
  std::vector<std::uint8_t> back;
  egoga::map_grey_levels(vg1, egoga::grey_moments(vg1), m0, &back);
  const egoga::GreyMoments mb = egoga::grey_moments(egoga::ImageView{back.data(), 240, 180, 240});
  expect(std::fabs(mb.mean - m0.mean) < 0.5 && std::fabs(mb.stddev - m0.stddev) < 0.5,
         "map_grey_levels reaches the target moments");

  // The car's kinematics: a straight drive has no lateral motion but the crab angle's; a turn moves
  // the origin sideways by the lever arm's swing plus the arc's chord; on, the output follows it.
  expect(egoga::kinematic_dy(1.0, 0.0, 0.85, 0.0) == 0.0, "kinematic_dy: straight ahead");
  expect(std::fabs(egoga::kinematic_dy(1.0, 0.0, 0.85, 0.002) - 0.002) < 1e-12, "kinematic_dy: crab angle");
  expect(std::fabs(egoga::kinematic_dy(0.0, 0.1, 1.0, 0.0) -
                   ((1.0 - std::cos(0.1)) * std::tan(0.05) + std::sin(0.1))) < 1e-12,
         "kinematic_dy: a turn on the spot swings the origin about the axle");
  {
    egoga::OdometryConfig kcfg = cfg;
    kcfg.nonholonomic = true;
    kcfg.lever_arm = 0.5;
    egoga::Odometry k(kcfg, lut);
    k.register_frame(v0, 0.0);
    const egoga::FrameResult rk = k.register_frame(v1, 0.1);
    expect(rk.motion.dx == r1.motion.dx && rk.motion.dtheta == r1.motion.dtheta,
           "nonholonomic: the search is the same");
    expect(rk.motion.dy == static_cast<float>(egoga::kinematic_dy(rk.motion.dx, rk.motion.dtheta, 0.5, 0.0)),
           "nonholonomic: the output's dy is the kinematics'");
  }

  // The speed gate's drives: five frames 0.07 m apart, then a sixth (frame 4 again when `repeat`, else
  // 0.07 m on), registered with `last_prior`. Bound max_accel dt^2 + speed_slack = 0.01 + 0.02 m at 10 Hz.
  // Returns every result and the prior the sixth frame met.
  egoga::OdometryConfig gcfg = cfg;
  gcfg.max_accel = 1.0;
  gcfg.speed_slack = 0.02;
  auto gated_drive = [&](bool repeat, const std::optional<egoga::RotationPrior>& last_prior, egoga::Motion* prior) {
    egoga::Odometry g(gcfg, lut);
    std::vector<std::vector<std::uint8_t>> frames;
    for (int k = 0; k < 6; ++k) frames.push_back(floor_image(0.07 * k, 0, 0, 240, 180, res, 120, 90));
    if (repeat) frames.back() = frames[4];
    std::vector<egoga::FrameResult> out;
    for (std::size_t k = 0; k < frames.size(); ++k) {
      const bool last = k + 1 == frames.size();
      if (last) *prior = g.prior();
      out.push_back(g.register_frame(egoga::ImageView{frames[k].data(), 240, 180, 240}, 0.1 * static_cast<double>(k),
                                     last ? last_prior : std::nullopt));
    }
    return out;
  };

  // The speed gate: the camera repeats a frame; the repeat's zero motion is flagged and takes the prior.
  {
    egoga::Motion prior{};
    const std::vector<egoga::FrameResult> rs = gated_drive(true, std::nullopt, &prior);
    bool clean = true;
    for (std::size_t k = 0; k + 1 < rs.size(); ++k) clean = clean && (rs[k].flags & egoga::kFlagImplausible) == 0;
    expect(clean, "speed gate: the moving pairs are not flagged");
    const egoga::FrameResult& last = rs.back();
    expect((last.flags & egoga::kFlagImplausible) != 0 && (last.flags & egoga::kFlagFallback) != 0,
           "speed gate: a repeated frame at speed is flagged implausible + fallback");
    expect(last.motion.dx == prior.dx && last.motion.dtheta == prior.dtheta,
           "speed gate: the flagged pair takes the constant-velocity motion");
    bool refused = false;
    try {
      egoga::OdometryConfig bad = gcfg;
      bad.max_accel = -1.0;
      bad.check();
    } catch (const egoga::ConfigError&) {
      refused = true;
    }
    expect(refused, "speed gate: a negative max_accel throws ConfigError");
    egoga::OdometryConfig below = gcfg;
    below.cuda_device = -2;
    egoga::OdometryConfig on_cpu = gcfg;
    on_cpu.device = egoga::Device::kCpu;
    on_cpu.cuda_device = 0;
    expect(throws_config_error([&] { below.check(); }) && throws_config_error([&] { on_cpu.check(); }),
           "a cuda_device under -1, or one with device cpu, throws ConfigError");
  }

  // A stationary rotation prior: the pair is at rest whatever the frames show (what moved was the
  // scene), with the measured yaw; at speed the speed gate refuses it as a frozen camera.
  {
    egoga::Odometry st(cfg, lut);
    st.register_frame(v0, 0.0);
    egoga::RotationPrior still{0.001f, 0.0f, 0.0f, true};
    const egoga::FrameResult rs = st.register_frame(v1, 0.1, still);
    expect(rs.motion.dx == 0.0f && rs.motion.dy == 0.0f && rs.motion.dtheta == 0.001f,
           "stationary: no translation, the measured yaw");
    expect((rs.flags & egoga::kFlagStationary) != 0 && (rs.flags & egoga::kFlagFallback) == 0,
           "stationary: flagged stationary, not a fallback");
    expect(st.prior().dx == 0.0f, "stationary: the next prior is at rest");
    egoga::Motion prior{};
    const egoga::FrameResult last = gated_drive(false, still, &prior).back();
    expect((last.flags & egoga::kFlagImplausible) != 0 && (last.flags & egoga::kFlagStationary) != 0 &&
               last.motion.dx == prior.dx,
           "stationary at speed: refused by the speed gate, the constant-velocity motion kept");
  }

  // A measured distance (RotationPrior::distance): the camera repeats a frame while the distance says
  // 0.07 m; the zero-motion search leaves it and the recent speeds, so the pair falls back on it.
  {
    egoga::Motion prior{};
    const egoga::FrameResult last = gated_drive(true, egoga::RotationPrior{0.0f, 0.0f, 0.0f, false, 0.07f}, &prior).back();
    expect((last.flags & egoga::kFlagImplausible) != 0 && (last.flags & egoga::kFlagFallback) != 0 &&
               last.motion.dx == 0.07f,
           "distance: a search that leaves the measured distance and the recent speeds falls back on the distance");
  }

  // A frame of another size is a typed error.
  bool threw = false;
  try {
    egoga::ImageView small{f0.data(), 100, 100, 100};
    odo.register_frame(small, 0.2);
  } catch (const egoga::FrameError&) {
    threw = true;
  }
  expect(threw, "wrong-sized frame throws FrameError");

  // A timestamp not after the previous frame's is a typed error, and registers nothing.
  const int before = odo.frames();
  for (const double t : {0.1, 0.05, std::nan("")}) {
    threw = false;
    try {
      odo.register_frame(v1, t);  // odo's last frame was at 0.1 s
    } catch (const egoga::FrameError&) {
      threw = true;
    }
    expect(threw, "a timestamp not after the last (or NaN) throws FrameError");
  }
  expect(odo.frames() == before, "a refused timestamp registers nothing");

  // One estimator, one thread at a time: entered while held, it throws UsageError.
  threw = false;
  {
    const egoga::Odometry::Exclusive held(odo);
    try {
      odo.register_frame(v1, 0.3);
    } catch (const egoga::UsageError&) {
      threw = true;
    }
  }
  expect(threw, "an estimator in use throws UsageError");
  expect(odo.register_frame(v1, 0.3).index == before, "released, the estimator takes the next frame");

  // A bad option is a typed error.
  threw = false;
  try {
    egoga::OdometryConfig bad = cfg;
    bad.ga.population = 48;
    egoga::Odometry o(bad, lut);
  } catch (const egoga::ConfigError&) {
    threw = true;
  }
  expect(threw, "population 48 throws ConfigError");

  // A measured distance beyond 1000 m (or infinite) is refused by the core, as the angles beyond 0.5 rad:
  // a fallback takes the distance as its forward motion (3e38 m into the pose).
  double t = 10.0;
  for (const float d : {3.0e38f, -1000.0f, INFINITY}) {
    threw = false;
    const int n = odo.frames();
    try {
      egoga::RotationPrior rp{NAN, NAN, NAN};
      rp.distance = d;
      odo.register_frame(v1, t += 1.0, rp);
    } catch (const egoga::ConfigError&) {
      threw = true;
    }
    expect(threw && odo.frames() == n, "a rotation prior's distance of 1000 m or more throws ConfigError");
  }

  // camera.scene_mask: the vehicle's pixels anywhere in view are read by no valid cell, the bilinear sample's
  // neighbours included; vehicle_rows is the same rule (a mask 0 on the bottom rows gives the same map); a mask of
  // another size or with no scene left throws ConfigError.
  {
    egoga::CameraConfig cam = cfg.camera;
    egoga::BevConfig bev = cfg.bev;
    const int w = cam.width, h = cam.height_px;
    std::vector<std::uint8_t> mask(static_cast<std::size_t>(w) * h, 255);
    for (int r = 0; r < h; ++r)
      for (int c = 0; c < w; ++c)
        if ((r > 150 && std::abs(c - 120) < 60) || (r > 40 && r < 60 && c > 30 && c < 50))
          mask[static_cast<std::size_t>(r) * w + c] = 0;  // a bonnet's middle and a box
    cam.scene_mask = mask;
    const egoga::BevMap m = egoga::build_bev_map(cam, bev);
    bool clean = true;
    std::size_t kept = 0;
    for (const std::int32_t i : m.cells) {
      const int iu = std::min(static_cast<int>(m.map_u[i]), w - 2), iv = std::min(static_cast<int>(m.map_v[i]), h - 2);
      for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 2; ++b) clean = clean && mask[static_cast<std::size_t>(iv + a) * w + iu + b] != 0;
      ++kept;
    }
    expect(clean && kept > 0 && kept < static_cast<std::size_t>(w) * h, "no valid cell reads a scene_mask pixel");
    egoga::CameraConfig rows = cfg.camera, as_mask = cfg.camera;
    rows.vehicle_rows = 25;
    as_mask.scene_mask.assign(static_cast<std::size_t>(w) * h, 1);
    std::fill(as_mask.scene_mask.end() - 25 * w, as_mask.scene_mask.end(), std::uint8_t{0});
    const egoga::BevMap a = egoga::build_bev_map(rows, bev), b = egoga::build_bev_map(as_mask, bev);
    expect(a.valid == b.valid && a.map_u == b.map_u && a.map_v == b.map_v && a.cells.size() < m.valid.size(),
           "vehicle_rows and a scene_mask 0 on the same rows give the same BEV map");
    egoga::CameraConfig bad = cfg.camera;
    bad.scene_mask.assign(10, 1);
    expect(throws_config_error([&] { bad.check(); }), "a scene_mask of another size throws ConfigError");
    bad.scene_mask.assign(static_cast<std::size_t>(w) * h, 0);
    expect(throws_config_error([&] { bad.check(); }), "a scene_mask with no scene left throws ConfigError");
  }

  // A backend takes only parameters its operators can run, whoever configures it: population 0
  // dereferenced null, 1 read freed memory, -4 threw std::length_error.
  {
    const egoga::BevMap map = egoga::build_bev_map(cfg.camera, cfg.bev);
    egoga::GaParams ok;
    egoga::make_cpu_backend()->configure(map, ok, lut);
    std::vector<egoga::GaParams> bad;
    for (const int population : {0, 1, -4, 6, 2048}) {
      bad.emplace_back();
      bad.back().population = population;
      bad.back().prior_seeds = 1;
    }
    bad.emplace_back();
    bad.back().prior_seeds = 65;  // past the population
    bad.emplace_back();
    bad.back().clamp_sq = INFINITY;
    for (const egoga::GaParams& p : bad)
      expect(throws_config_error([&] { egoga::make_cpu_backend()->configure(map, p, lut); }),
             "Backend::configure: a population other than a power of two in [4, 1024], prior_seeds past the "
             "population or an infinite clamp throws ConfigError");
  }

  // A backend call that throws leaves the estimator as it was (Odometry::step): registering the frame
  // again gives what a run without the failure gives, bit for bit, whichever call failed (a step's
  // search, the first pair's speed scan, the speed gate's scan near the expected motion after three
  // refused pairs restarted its history), single frames and batched. normalize_intensity on, and every
  // other frame at half contrast: the running grey reference, moved on before the step, goes back too.
  {
    egoga::OdometryConfig fcfg = gcfg;  // a quarter of the pixels (2 cm each) and of the population: 31 runs
    fcfg.camera.width = 120;
    fcfg.camera.height_px = 90;
    fcfg.camera.fx = fcfg.camera.fy = 100.0;
    fcfg.camera.cx = 60.0;
    fcfg.camera.cy = 45.0;
    fcfg.ga.population = 16;
    fcfg.ga.prior_seeds = 4;
    fcfg.normalize_intensity = true;
    std::vector<std::vector<std::uint8_t>> frames;
    for (int k = 0; k < 5; ++k) frames.push_back(floor_image(0.07 * k, 0, 0, 120, 90, 0.02, 60, 45));
    for (int k = 0; k < 4; ++k) frames.push_back(frames[4]);  // the camera repeats a frame: refused
    frames.push_back(floor_image(0.07 * 5, 0, 0, 120, 90, 0.02, 60, 45));
    for (std::size_t k = 1; k < frames.size(); k += 2)
      for (std::uint8_t& px : frames[k]) px = static_cast<std::uint8_t>(px / 2 + 40);
    std::vector<egoga::ImageView> views;
    std::vector<double> ts;
    std::vector<std::optional<egoga::RotationPrior>> rots(frames.size());
    for (std::size_t k = 0; k < frames.size(); ++k) {
      views.push_back(egoga::ImageView{frames[k].data(), 120, 90, 120});
      ts.push_back(0.1 * static_cast<double>(k));
    }
    egoga::RotationPrior measured{NAN, NAN, NAN};
    measured.distance = 0.07f;  // the fourth repeat: the distance keeps the scan going after the restart
    rots[8] = measured;
    int calls = 0;
    std::vector<egoga::FrameResult> clean;
    {
      egoga::Odometry o(fcfg, lut, std::make_unique<FlakyBackend>(&calls, 0));
      for (std::size_t k = 0; k < views.size(); ++k) clean.push_back(o.register_frame(views[k], ts[k], rots[k]));
    }
    const int n_calls = calls;
    bool scanned = false;
    for (const egoga::FrameResult& r : clean) scanned = scanned || (r.flags & egoga::kFlagImplausible) != 0;
    expect(scanned && n_calls > static_cast<int>(views.size()), "backend failure: the drive reaches the gate's scans");
    bool single_ok = true, batch_ok = true, undone = true;
    for (int fail_at = 1; fail_at <= n_calls; ++fail_at) {
      calls = 0;
      egoga::Odometry o(fcfg, lut, std::make_unique<FlakyBackend>(&calls, fail_at));
      for (std::size_t k = 0; k < views.size(); ++k) {
        egoga::FrameResult r;
        try {
          r = o.register_frame(views[k], ts[k], rots[k]);
        } catch (const egoga::BackendError&) {
          const egoga::Pose2 now = o.pose(), was = k == 0 ? egoga::Pose2{} : clean[k - 1].pose;
          undone = undone && o.frames() == static_cast<int>(k) && now.x == was.x && now.y == was.y &&
                   now.yaw == was.yaw;
          r = o.register_frame(views[k], ts[k], rots[k]);
        }
        single_ok = single_ok && same_result(r, clean[k]);
      }
      // Batched: the batch stops at the failed frame, the frames before it registered; the rest follows.
      calls = 0;
      egoga::Odometry b(fcfg, lut, std::make_unique<FlakyBackend>(&calls, fail_at));
      std::vector<egoga::FrameResult> got;
      while (b.frames() < static_cast<int>(views.size())) {
        const std::ptrdiff_t from = b.frames();
        const auto tail = [from](const auto& v) { return std::decay_t<decltype(v)>(v.begin() + from, v.end()); };
        try {
          for (const egoga::FrameResult& r : b.register_frames(tail(views), tail(ts), tail(rots))) got.push_back(r);
        } catch (const egoga::BackendError&) {
        }
      }
      for (const egoga::FrameResult& r : got) batch_ok = batch_ok && same_result(r, clean[r.index]);
      const egoga::Pose2 end = b.pose(), want = clean.back().pose;
      batch_ok = batch_ok && end.x == want.x && end.y == want.y && end.yaw == want.yaw;
    }
    expect(undone, "backend failure: the estimator keeps its frames and pose");
    expect(single_ok, "backend failure: the frame registered again gives the run without the failure");
    expect(batch_ok, "backend failure: a batch goes on from the failed frame as without the failure");
    std::printf("backend failure: %d calls, each failed once\n", n_calls);
  }

#if defined(EGOGA_TEST_CUDA)
  // The CUDA backend, where a device is usable (built with it: tests/test_cpp_standalone.py builds this
  // with CUDA where it finds a GPU). Every run is the CPU's, bit for bit.
  if (egoga::has_cuda()) {
    egoga::OdometryConfig small = cfg;  // 120 x 90 px of 2 cm: a population of 1024 on the CPU too
    small.camera.width = 120;
    small.camera.height_px = 90;
    small.camera.fx = small.camera.fy = 100.0;
    small.camera.cx = 60.0;
    small.camera.cy = 45.0;
    const auto s0 = floor_image(0, 0, 0, 120, 90, 0.02, 60, 45);
    const auto s1 = floor_image(0.07, -0.02, 0.01, 120, 90, 0.02, 60, 45);
    const egoga::ImageView w0{s0.data(), 120, 90, 120}, w1{s1.data(), 120, 90, 120};
    const auto on = [&](int population, egoga::Device device) {
      egoga::OdometryConfig c = small;
      c.ga.population = population;
      c.device = device;
      return c;
    };
    const auto pair = [&](egoga::Odometry& o, double t0) {
      o.register_frame(w0, t0);
      return o.register_frame(w1, t0 + 0.1);
    };
    egoga::Odometry cpu_big(on(1024, egoga::Device::kCpu), lut), cpu_small(on(64, egoga::Device::kCpu), lut);
    const egoga::FrameResult want_big = pair(cpu_big, 0.0), want_small = pair(cpu_small, 0.0);
    // The GA kernel's shared-memory limit holds for the process: the estimator of 64 candidates, configured
    // after the one of 1024, lowered it under it, whose launches then failed for good.
    egoga::Odometry big(on(1024, egoga::Device::kCuda), lut), little(on(64, egoga::Device::kCuda), lut);
    // f() with a BackendError printed and read as false: a failed launch fails the check, not the program.
    const auto holds = [](const auto& f) {
      try {
        return static_cast<bool>(f());
      } catch (const egoga::BackendError& e) {
        std::printf("%s\n", e.what());
        return false;
      }
    };
    expect(holds([&] {
             return same_result(pair(big, 0.0), want_big) && same_result(pair(little, 0.0), want_small) &&
                    same_result(pair(big, 10.0), pair(cpu_big, 10.0));
           }),
           "cuda: populations of 1024 and 64 (configured in that order) both search, as on the CPU");
    // An error left by a failed call elsewhere (the same static runtime) is not this backend's.
    void* huge = nullptr;
    expect(cudaMalloc(&huge, std::size_t{1} << 50) != cudaSuccess, "cuda: a 1 PiB cudaMalloc fails");
    expect(holds([&] {
             egoga::Odometry after(on(64, egoga::Device::kCuda), lut);
             return same_result(pair(after, 0.0), want_small);
           }),
           "cuda: a failed cudaMalloc elsewhere does not fail the next launch");
    int devices = 0;
    cudaGetDeviceCount(&devices);
    if (devices >= 2) {
      // Another current device on the calling thread: the backend works on its own, and gives it back.
      egoga::Odometry first(on(64, egoga::Device::kCuda), lut);  // on device 0 (current)
      bool ok = cudaSetDevice(1) == cudaSuccess && holds([&] { return same_result(pair(first, 0.0), want_small); });
      int current = -1;
      cudaGetDevice(&current);
      expect(ok && current == 1, "cuda: called with device 1 current, a backend of device 0 runs there and keeps 1");
      cudaSetDevice(0);
      // A backend on a named card: device 1 while the thread's current device is 0.
      egoga::OdometryConfig c1 = on(64, egoga::Device::kCuda);
      c1.cuda_device = 1;
      ok = holds([&] {
        egoga::Odometry second(c1, lut);
        return second.cuda_device() == 1 && same_result(pair(second, 0.0), want_small);
      });
      cudaGetDevice(&current);
      expect(ok && current == 0, "cuda: cuda_device 1 runs on device 1, as device 0 does, and leaves 0 current");
    }
    // A card not visible is named, on device=auto too.
    egoga::OdometryConfig absent = on(64, egoga::Device::kAuto);
    absent.cuda_device = devices;
    bool named = false;
    try {
      egoga::Odometry none(absent, lut);
    } catch (const egoga::BackendError& e) {
      named = std::string(e.what()).find("CUDA device " + std::to_string(devices) + " is not visible") !=
              std::string::npos;
    }
    expect(named, "cuda: a cuda_device not visible throws BackendError naming it, on device=auto too");
    std::printf("cuda: checked on %s (%d devices)\n", big.device().c_str(), devices);
  }
#endif

  if (failures == 0) std::printf("1 passed, 0 failed\n");
  return failures == 0 ? EXIT_SUCCESS : EXIT_FAILURE;
}
