#pragma once
/// The per-frame odometry step: one estimator object, one call per frame.

#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "egoga/backend.hpp"
#include "egoga/camera.hpp"
#include "egoga/types.hpp"

namespace egoga {

/// The largest GaConfig::residual_clamp [grey levels]. 8-bit residuals stay under 256, so any clamp
/// from 255 up is the plain MSE; past 1e154 its square overflowed, the float clamp_sq cast was
/// undefined and every pair's confidence NaN (a low-confidence fallback).
inline constexpr double kMaxResidualClamp = 1.0e6;

/// Options of the genetic search (paper §3.4-3.7): the operator parameters (GaParams, every
/// field documented there with its default) plus the overlap rule.
struct GaConfig : GaParams {
  double min_overlap = 0.3;  ///< minimum overlap, fraction of the reference's valid cells
  /// Robust cost: squared residuals are clamped at residual_clamp^2 (grey levels; 0 gives the paper's
  /// plain MSE). Parked cars, kerbs and walls stand above the road and move faster than it on the
  /// BEV; unclamped, their high contrast pulls KITTI forward estimates up by 30-50 %.
  double residual_clamp = 25.0;
  /// The plane genes of the next search are seeded around a running mean of the attitudes found:
  /// mean <- (1 - plane_smoothing) mean + plane_smoothing * (frame k+1's pitch and roll). One
  /// pair pins the attitude poorly (forward motion and pitch trade off along a shallow valley of
  /// the cost), so the mean is slow; 1 carries the last attitude over unchanged.
  double plane_smoothing = 0.1;
  /// A pair whose searched translation d is shorter than this [m] weighs plane_smoothing *
  /// (d / plane_motion_ref)^2 in that running mean (attitude_weight). A pair pins the absolute pitch
  /// by the stretch its motion makes between near and far cells, in proportion to d, so its pitch's
  /// variance grows as 1 / d^2: a car pulling away at 0.1-0.3 m a pair would otherwise walk the mean
  /// along the (forward, pitch) valley. 0: every pair weighs plane_smoothing. 0.5 m, 5 m/s at 10 Hz:
  /// KITTI 07's pooled t_err over 8 GA seeds 1.89 % (1.68-2.20) against 2.06 % (1.48-2.66); the
  /// other subsets drive faster and do not change (docs/PERFORMANCE.md).
  double plane_motion_ref = 0.5;
  /// After each searched pair the attitude's running mean moves this fraction of the way back to the
  /// nominal mounting (pitch and roll 0), which is what the camera sits at on the road in the long run (the
  /// mounting is the drive's mean direction of travel). Where the road pins the absolute pitch (real
  /// texture) each search puts it back where the road says, and this changes little: the shared KITTI
  /// subsets' scales move by 0.0005-0.005. Where it does not (a smooth road whose searched pitch change
  /// wanders), the mean otherwise random-walks away: the synthetic road along KITTI 09's drive reached
  /// 0.028 rad (1.6 deg) after 1 500 pairs and read 0.92 of the path. 0.03 (a time constant of 33 pairs,
  /// 3 s at 10 Hz) held its first 600 pairs to 0.989, against 0.960; 0 leaves the mean free.
  double plane_leak = 0.03;
  /// Half width [m] of the corridor the cost runs over: the BEV cells along the path the vehicle is
  /// about to drive (the arc of its prior's curvature, dtheta / dx, about a centre beside the rear axle
  /// lever_arm behind the origin when nonholonomic is on), see cost.hpp Corridor. 0: the
  /// whole BEV (the paper's setting). Ignored in image mode (a floor seen from above is all floor).
  /// 1.5 m, half a lane: pooled KITTI t_err 2.65 % against 4.67 % over the whole +-4 m BEV, and
  /// flat within 1.0-2.5 m (docs/PERFORMANCE.md).
  double corridor_half_width = 1.5;
  /// A turn tighter than this radius [m] keeps its corridor where the arc leaves the BEV (down to
  /// kTightCorridorMinShare of the cells); a wider bend whose corridor leaves it takes the whole BEV.
  /// In a turn at a junction the BEV ahead lies across it, over kerbs, parked cars and house fronts
  /// that read the forward motion long: KITTI 07's 47 pairs turning tighter than 12 m, +4.1 to +6.1 %
  /// over the whole BEV and -3.1 to 0.0 % on their corridor (GA seeds 0-3; tests/test_kitti_e2e.py). 12 m: a
  /// junction's turn, not a bend of the road (01's ramp, 23 m). 0: every corridor that leaves the
  /// BEV gives way to the whole of it (the previous rule).
  double corridor_tight_radius = 12.0;
  /// Throws ConfigError if a value is out of range.
  void check() const;
  /// The POD parameters the operators use, for a reference of `n_cells` valid cells.
  GaParams params(std::size_t n_cells) const;
};

/// Grey-level mean and standard deviation of a frame (exact: from its histogram).
struct GreyMoments {
  double mean = 0.0;
  double stddev = 0.0;
};

/// A pixel rectangle [u0, u1) x [v0, v1); the default (all zero) is the whole image.
struct PixelBox {
  int u0 = 0, v0 = 0, u1 = 0, v1 = 0;
};

/// The moments over `box` of `image`; with `scene` (width * height bytes, as scene_pixels gives), over
/// its pixels where `scene` is non-zero only.
GreyMoments grey_moments(const ImageView& image, const PixelBox& box = {}, const std::uint8_t* scene = nullptr);

/// The affine grey-level map that takes moments `from` to `to`, applied to the pixels of `box` of
/// `in` (rounded, clipped to 8 bits) into `buf` (width x height, contiguous; the pixels outside
/// `box` keep what `buf` held, zero when it is new); returns the view of `buf`. `from.stddev` must
/// be positive.
ImageView map_grey_levels(const ImageView& in, const GreyMoments& from, const GreyMoments& to,
                          std::vector<std::uint8_t>* buf, const PixelBox& box = {});

/// The pixels the BEV resampling of `map` reads (every valid cell's taps with their bilinear
/// neighbourhood, clamped as sample_u8 clamps); the whole image if such a tap lies outside it.
PixelBox bev_footprint(const BevMap& map);

/// The lateral motion [m] of the vehicle origin of a car that does not slide sideways
/// (OdometryConfig::nonholonomic). The point `lever_arm` metres behind the origin on the vehicle's
/// x axis (a car's rear axle) moves along its heading, turned `crab_angle` from the x axis, on a
/// circular arc whose chord points half-way through the turn. For a turn `dtheta` and a forward
/// motion `dx` of the origin:
///     dy = (dx + lever_arm (1 - cos dtheta)) tan(dtheta / 2) + lever_arm sin dtheta + crab_angle dx,
/// the crab angle to first order (it is a few mrad).
double kinematic_dy(double dx, double dtheta, double lever_arm, double crab_angle);

/// Weight of a pair in the attitude's running mean (GaConfig::plane_smoothing, plane_motion_ref) for
/// a searched translation of `distance` metres.
double attitude_weight(double plane_smoothing, double plane_motion_ref, double distance);

/// Largest change of a pair's translation by OdometryConfig::accel_scale (a fraction).
constexpr double kAccelScaleMax = 0.1;
/// Most speeds in OdometryConfig::accel_scale's fit (the newest; a fast camera's 0.65 s holds more).
constexpr std::size_t kAccelMaxPoints = 32;

/// OdometryConfig::max_accel compares a pair's searched speed with the median of this many of the
/// latest accepted searched speeds, and gates only once it has them.
constexpr std::size_t kSpeedGateHistory = 3;
/// At most this many consecutive pairs fall back on OdometryConfig::max_accel; the next one is
/// accepted and the speed history starts again (the reference itself was wrong, or the frames'
/// timestamps do not hold the motion, e.g. frames dropped without a gap in the times). The search's
/// collapses measured on KITTI lasted 1-3 pairs; every pair more is a pair of constant velocity
/// where a change the gate cannot tell from a collapse (a stop or start far too abrupt for a car,
/// as a frozen and resumed camera gives) is real.
constexpr int kSpeedGateMaxRun = 3;
/// With a measured distance d (RotationPrior::distance), the speed gate refuses a searched forward motion
/// more than kDistanceTolerance |d| + speed_slack off d, unless it agrees with the recent speeds; one off
/// the recent speeds but within that of d is kept only where d is off them too (Odometry::implausible).
/// The image's road points give d within 0.80-1.16 of the ground truth's translation (5-95 %) on the
/// shared KITTI subsets.
constexpr double kDistanceTolerance = 0.2;
/// OdometryConfig::distance_weight: the measured distances' scale is the median ratio of the searched
/// forward motion to the distance over the last kDistanceScalePairs pairs that had both, each over
/// kDistanceFuseMin m (the road points' own scatter grows as the baseline shrinks: on KITTI 07's
/// pull-away they read 35-42 % short), once it holds kDistanceScaleMinPairs of them (a median of 10 let
/// such pairs set the scale); a distance on that scale more than kDistanceFuseGate of the searched motion
/// off it is not weighed in (a lost track, a lure).
constexpr std::size_t kDistanceScalePairs = 100;
constexpr std::size_t kDistanceScaleMinPairs = 20;
constexpr double kDistanceFuseMin = 0.5;
constexpr double kDistanceFuseGate = 0.15;
/// The estimator refuses a BEV whose cells outnumber the image pixels they read by more than this
/// (bev_cells_per_pixel): nearly every cell is then interpolated between the same few pixels (an
/// 18 x 5 px image of the built-in road: 635 cells a pixel, and pairs read 4.35 m for 0.56 m at
/// confidence 0.9). Between kWarnBevCellsPerPixel and this the search degrades (124 x 37 px, 15
/// cells a pixel: pairs 9-33 % long with the attitude genes on); the Python pipeline warns there.
constexpr double kMaxBevCellsPerPixel = 64.0;
constexpr double kWarnBevCellsPerPixel = 4.0;
/// The cell size [m] at which a grid of cell size `res` with `cells_per_pixel` would read about
/// kWarnBevCellsPerPixel cells a pixel (cells go with 1/res^2; the pixels they read barely change).
inline double bev_res_for_image(double res, double cells_per_pixel) {
  return cells_per_pixel > kWarnBevCellsPerPixel ? res * std::sqrt(cells_per_pixel / kWarnBevCellsPerPixel) : res;
}
/// A pair the speed gate refuses is scanned along dx at this many motions within the gate's bound
/// (Odometry::near_expected): 0.0175 m apart for KITTI's 0.35 m at 10 Hz.
constexpr int kNearExpectedSamples = 41;

/// A pair with no speed to start from (Odometry::acquire_speed) is scanned along dx at this many motions
/// from 0 to the least of kAcquireMaxSpeed dt and the grid's reach: 0.07 m apart at 10 Hz.
constexpr int kAcquireSamples = 64;
/// The fastest road vehicle speed the scan looks for [m/s] (162 km/h).
constexpr double kAcquireMaxSpeed = 45.0;
/// Without a measured yaw the scan also spans the prior's yaw +- kAcquireYawSteps steps of
/// kAcquireYawStep [rad] (+-2.3 deg: 9 x 64 evaluations, once).
constexpr int kAcquireYawSteps = 4;
constexpr double kAcquireYawStep = 0.01;
/// A scan's minimum this far or farther from the search's forward motion [m] is a basin the seeds did not
/// reach, not the same one sampled again: a second search starts from it.
constexpr double kAcquireMinShift = 0.5;
/// The second search is kept only at this confidence or more (FrameResult::confidence: against the cost
/// of unrelated frames). Found pairs measured 0.75-0.99 (KITTI 06 at 2x and 3x, the synthetic road);
/// frames 30 m apart, which share nothing, gave 0.27.
constexpr double kAcquireMinConfidence = 0.5;
/// A pair searched with the caller's measured pitch and roll changes whose confidence stays under this
/// is searched again with them free (Odometry::recheck_attitude). The clean shared KITTI subsets' pairs
/// measure 0.62-0.99, so none is searched twice; a car pulling away at 1-2 cm a pair after a stop gave
/// the image's essential matrix 0.6 and 1.1 deg of pitch and roll that were not there, and 0.20-0.28.
constexpr double kAttitudeRecheckConfidence = 0.5;

/// Weight of each frame in the running grey-level reference of OdometryConfig::normalize_intensity.
inline constexpr double kGreyReferenceRate = 0.1;

/// Relative frame-interval difference from OdometryConfig::lut_dt under which a pair's LUT seeds are
/// left unscaled (timestamp jitter).
inline constexpr double kLutRescaleTolerance = 0.05;
/// The LUT's scale per pair (OdometryConfig::lut_dt) is clamped to [1 / kLutScaleMax, kLutScaleMax]:
/// a 10 Hz LUT on a 200 Hz camera, or a gap of 20 frames, and no further (broken timestamps).
inline constexpr double kLutScaleMax = 20.0;
/// The constant-velocity prior (the last accepted motion at each pair's own interval) is scaled at most
/// this many times the interval it was measured over: a pause of 10 s at 10 Hz, and a fallback across it,
/// still extrapolate; a clock glitch (two frames 1 us apart, then one 0.1 s later) no longer makes the
/// next fallback 1e5 times the pair's motion, nor a gap of 1e300 s an infinite one.
inline constexpr double kPriorScaleMax = 100.0;

/// All options of the estimator.
struct OdometryConfig {
  CameraConfig camera;
  BevConfig bev;
  GaConfig ga;
  /// BEV std (grey levels, as the camera gave them: normalize_intensity's gain taken out) below which a
  /// frame is textureless.
  double min_texture_std = 2.0;
  /// A pair whose confidence (FrameResult::confidence) is below this is flagged low_confidence and
  /// falls back on the constant-velocity motion; 0 never falls back. Measured: KITTI pairs 0.51-0.99
  /// (shared subsets), the synthetic road 0.67-0.81 at 155 x 47 px, frames that do not overlap 0-0.13.
  double min_confidence = 0.25;
  /// Photometric normalisation (off, the default: the paper's cost on raw grey levels; the Python
  /// pipeline turns it on for a projecting camera, see egoga.config.normalize_intensity). Before its BEV is
  /// resampled, each frame's grey levels are mapped affinely onto a running reference mean and
  /// standard deviation (the first textured frame's, then a running mean of every frame's with
  /// weight kGreyReferenceRate), so a per-frame gain and offset (auto-exposure) leave the cost
  /// nearly unchanged while the contrast stays the camera's (the residual clamp and the confidence
  /// keep their meaning). A frame whose standard deviation is below min_texture_std is passed as it
  /// is and leaves the reference alone, so a uniform frame is still found textureless. Measured on
  /// KITTI in docs/PERFORMANCE.md.
  bool normalize_intensity = false;
  /// Frame interval [s] the LUT's motions were recorded at; 0 (the default): none, the LUT seeds
  /// every pair as it is. When set, a pair whose own interval differs by more than
  /// kLutRescaleTolerance (a camera at another rate than the LUT's, a dropped frame) is seeded with
  /// the LUT's motions scaled by its interval over this one (clamped by kLutScaleMax). The Python
  /// pipeline sets it to the median interval of the LUT's entries.
  double lut_dt = 0.0;
  /// Forward scale per unit of the vehicle's longitudinal acceleration [s^2/m]; 0 (the default):
  /// none. A car's body pitches nose-up as it accelerates and nose-down as it brakes, faster than
  /// the attitude genes' running mean follows, and a BEV seen nose-up reads the motion short. When
  /// set, each searched pair's translation (dx, dy) is multiplied by 1 + accel_scale * a, where a is
  /// the Theil-Sen slope (the median of the slopes between every two points, robust to a duplicated
  /// frame or a stop) of the searched speeds of the pairs that end within accel_window seconds (this
  /// one included, at most kAccelMaxPoints; a = 0 with fewer than 5), the factor clamped to
  /// 1 -+ kAccelScaleMax. The correction is of the output only: the next pair's constant-velocity
  /// prior stays the search's own motion (fed back, the corrected motion leant the next search its
  /// way: KITTI's pooled t_err 2.31 % against 2.11 % at GA seed 0, with a least-squares slope).
  /// FrameResult::accel reports a. The Python pipeline sets 0.01 for a projecting camera
  /// (egoga.config.accel_scale; measured in docs/PERFORMANCE.md).
  double accel_scale = 0.0;
  double accel_window = 0.65;  ///< span of accel_scale's acceleration fit [s] (0.05-10): 7 pairs at 10 Hz
  /// Weight in [0, 1] of a pair's measured distance (RotationPrior::distance, the image's road points)
  /// in its output forward motion; 0 (the default): none, the distance only gates (max_accel). When set,
  /// an accepted searched pair's output (dx, dy), after accel_scale, becomes dx + distance_weight
  /// (c d - dx) over dx times itself, d the distance and c its scale on the search's (the median of the
  /// searched motion over the distance of recent pairs over kDistanceFuseMin, kDistanceScalePairs, at least
  /// kDistanceScaleMinPairs before any is weighed): the two measure the same
  /// translation with errors nearly independent of each other, and the scale takes out the distance's
  /// own bias (the road points' height). A distance more than kDistanceFuseGate off is left out (flag
  /// kFlagDistanceFused marks the pairs weighed). Of the output only: the next pair's prior stays the
  /// search's. The Python pipeline sets 0.3 (egoga.config; measured in docs/PERFORMANCE.md).
  double distance_weight = 0.0;
  /// The car does not slide sideways (off, the default: the output's lateral motion is the
  /// search's). When set, each pair's output lateral motion is kinematic_dy of its forward motion and
  /// turn: the point lever_arm metres behind the vehicle origin (the rear axle) moves along the car's
  /// axis, turned crab_angle from the vehicle frame's x axis. The search itself still moves dy (it
  /// takes up what the BEV model misses, such as the mounting's roll; locking it in the search cost
  /// KITTI's pooled t_err 3.25 % against 2.22 %), and the next pair's prior stays the search's own
  /// motion. With the turn measured by a RotationPrior this pins the lateral motion to a fraction of
  /// a millimetre where the search's scatters by a centimetre. The Python pipeline sets it for KITTI
  /// from the other sequences' poses (egoga.config.lateral_model; measured in docs/PERFORMANCE.md).
  bool nonholonomic = false;
  /// The speed gate (max_accel 0, the default: off). A pair whose searched forward motion dx differs
  /// from v dt, v the median of the last kSpeedGateHistory accepted searched speeds (dx / dt), by more
  /// than max_accel dt^2 + speed_slack is flagged kFlagImplausible and falls back on the
  /// constant-velocity motion, at most kSpeedGateMaxRun pairs in a row. After pairs that measured
  /// nothing (textureless, no overlap, low confidence) the bound grows with the time since the last that
  /// did (recent_motion). max_accel is what the vehicle
  /// can do (a car brakes and accelerates at under 10 m/s^2); speed_slack [m] holds the estimate's own
  /// noise, which does not shrink with dt (KITTI's shared subsets: |dx - v dt| up to 0.16 m at 10 Hz,
  /// 0.1 m cells). A search that collapses onto what moves with the camera (an occluder, a shadow, the
  /// bonnet, a repeated frame) or onto a false minimum jumps by a metre. The Python pipeline sets
  /// 10 m/s^2 and 2.5 BEV cells for a projecting camera (egoga.config.max_accel, speed_slack;
  /// measured in docs/PERFORMANCE.md).
  double max_accel = 0.0;
  double speed_slack = 0.0;
  double lever_arm = 0.0;   ///< [m] (-10..10): the rear axle's distance behind the vehicle origin
  double crab_angle = 0.0;  ///< [rad] (-0.1..0.1): the car's axis, turned from the vehicle frame's x axis
  Device device = Device::kAuto;
  /// The CUDA device the backend runs on (an ordinal among the visible ones, 0..count-1); -1: the
  /// calling thread's current device (device 0 unless the caller set another). Two estimators on two
  /// cards of one process each name theirs; CUDA_VISIBLE_DEVICES picks which cards are visible. Not
  /// read on the CPU backend.
  int cuda_device = -1;
  /// Throws ConfigError if any option is out of range.
  void check() const;
};

/// Result of one `register_frame` call.
struct FrameResult {
  int index = 0;             ///< frame index in the sequence (0-based)
  double timestamp = 0.0;    ///< the frame's timestamp [s]
  Motion motion;             ///< motion from the previous frame to this one (vehicle frame)
  Pose2 pose;                ///< pose of this frame in the first frame's vehicle frame
  double cost = 0.0;         ///< best MSE of the search (grey levels^2); 0 for the first frame
  double overlap = 0.0;      ///< valid overlap of the best candidate, fraction of reference cells
  int generations = 0;       ///< generations run after the seed, summed over every search of the pair
  std::uint64_t evaluations = 0;  ///< candidate evaluations performed
  /// BEV standard deviation of this frame (grey levels) as the camera gave it: normalize_intensity's gain
  /// taken out. Under OdometryConfig::min_texture_std the frame is textureless (kFlagTextureless).
  double texture_std = 0.0;
  /// 1 - cost / (the clamped MSE of two unrelated frames of these textures, taken as independent
  /// Gaussian grey levels): 1 for a perfect registration, about 0 for frames that do not overlap.
  double confidence = 0.0;
  double pitch = 0.0;        ///< this frame's pitch relative to the nominal mounting, down positive [rad]
  double roll = 0.0;         ///< this frame's roll relative to the nominal mounting, left side up [rad]
  double dpitch = 0.0;       ///< camera pitch change from the previous frame (Motion::dpitch) [rad]
  double droll = 0.0;        ///< camera roll change from the previous frame (Motion::droll) [rad]
  /// Longitudinal acceleration OdometryConfig::accel_scale corrected this pair for [m/s^2]; 0 when
  /// off, on a fallback and with fewer than 5 searched pairs in the window.
  double accel = 0.0;
  /// Curvature [1/m, left positive] of the corridor the search's cost was asked to follow (OdometryConfig
  /// corridor_half_width): the prior's turn over its forward motion, dtheta / dx; 0 straight ahead (dx
  /// under 0.2 m included), without a corridor and on the first frame. Where that arc leaves the BEV the
  /// cost takes the whole BEV, unless the turn is as tight as corridor_tight_radius (then `overlap`
  /// reads a few per cent).
  double corridor_kappa = 0.0;
  std::uint32_t flags = 0;   ///< FrameFlags bit mask
};

/// Planar visual odometry by GA search on the BEV. Owns the backend, the previous frame and the
/// trajectory state; `register_frame` is the one per-frame call.
/// One estimator follows one camera stream, and is used from one thread at a time: a call that
/// enters while another thread is inside one of its calls throws UsageError (two streams interleaved
/// into one trajectory would be wrong without an error). Separate Odometry objects are independent and
/// may run on separate threads.
class Odometry {
 public:
  /// `lut`: the representative motions (eq. 6); may be empty (then all seeds sit on the prior).
  Odometry(const OdometryConfig& config, const std::vector<Motion>& lut);
  /// As above on a backend of the caller's (a test's fake, a wrapper): configured here and owned from
  /// here on; config.device is not consulted. Null: the backend config.device selects.
  Odometry(const OdometryConfig& config, const std::vector<Motion>& lut, std::unique_ptr<Backend> custom);
  ~Odometry();
  Odometry(const Odometry&) = delete;
  Odometry& operator=(const Odometry&) = delete;

  /// Estimate the motion from the previous frame to `image`, compose it into the trajectory and
  /// return it. The first frame gets the identity pose. Throws FrameError on a wrong-sized frame, and
  /// on a timestamp that is not finite or not later than the previous frame's [s].
  /// `rotation` (optional): the rotation from the previous frame measured outside the search
  /// (image features, a gyro); the search then keeps it and finds the translation and the attitude
  /// (flag kFlagRotationPrior), and a fallback motion keeps it too. Ignored on the first frame.
  /// A backend error (BackendError: the CUDA backend out of memory, ...) leaves the estimator as it was
  /// before the call: the same frame can be registered again.
  FrameResult register_frame(const ImageView& image, double timestamp,
                             const std::optional<RotationPrior>& rotation = std::nullopt);

  /// register_frame for a batch of consecutive frames, with the same results; a backend may
  /// overlap work on frame k+1 with the search of frame k (the CUDA backend uploads and resamples
  /// the next frame while the current search runs). Throws FrameError (naming the frame's index in
  /// the batch) before any frame is registered if one has the wrong size or timestamp. A backend error
  /// leaves the frames before the failed one registered (frames() says how many), and the estimator as
  /// it was after the last of them.
  /// `rotations`: empty, or one optional RotationPrior per frame (as register_frame's).
  std::vector<FrameResult> register_frames(const std::vector<ImageView>& images,
                                           const std::vector<double>& timestamps,
                                           const std::vector<std::optional<RotationPrior>>& rotations = {});

  /// Forget every frame: the next call starts a new trajectory.
  void reset();

  const OdometryConfig& config() const { return config_; }
  const BevMap& bev_map() const { return map_; }
  /// bev_cells_per_pixel of this estimator's map (the constructor refuses above kMaxBevCellsPerPixel).
  double cells_per_pixel() const { return cells_per_pixel_; }
  Backend& backend() { return *backend_; }
  /// The backend's name ("cpu", "cuda:<name>").
  std::string device() const { return backend_->name(); }
  /// The CUDA device ordinal the backend runs on (OdometryConfig::cuda_device, resolved); -1 on the CPU.
  int cuda_device() const { return backend_->cuda_device(); }
  /// Why `device=auto` chose the CPU (empty otherwise).
  const std::string& device_note() const { return device_note_; }
  /// Current pose (that of the last registered frame).
  Pose2 pose() const { return pose_; }
  /// Number of frames registered since construction or reset.
  int frames() const { return frames_; }
  /// The result of the last registered frame (what register_frame returned, or register_frames' last
  /// entry), empty before the first frame and after reset(). A caller interrupted after the call returned
  /// (a Ctrl-C in a binding) finds the frame's result here: frames() says whether the frame was taken.
  const std::optional<FrameResult>& last_result() const { return last_result_; }
  /// The constant-velocity prior of the next search: the last searched motion, with the running
  /// mean of the attitude as its pitch and roll (GaConfig::plane_smoothing).
  Motion prior() const { return prior_; }
  /// The grey-level standard deviation of `image`'s BEV, resampled as the frame is, without
  /// normalize_intensity's map: what the step's textureless test reads (FrameResult::texture_std,
  /// kFlagTextureless: the mapped frame's over the map's gain), to the map's rounding to 8 bits. 0 for a
  /// frame uniform wherever the BEV reads it (washed out on the road, whatever the rest of the image
  /// holds). It reads the BEV map only and changes nothing, so it may run on another thread while a
  /// frame registers. Throws FrameError on a frame of another size.
  double texture_std(const ImageView& image) const;

  /// Holds the estimator for one call (register_frame, register_frames, reset; the bindings' diagnostics
  /// take it too): constructed while another holds it, it throws UsageError.
  class Exclusive {
   public:
    explicit Exclusive(const Odometry& o);
    ~Exclusive();
    Exclusive(const Exclusive&) = delete;
    Exclusive& operator=(const Exclusive&) = delete;

   private:
    const Odometry& o_;
  };

 private:
  /// What a step changes of the estimator (the running grey reference aside: register_frame and
  /// register_frames keep that), saved before it and put back when it throws.
  struct StepState {
    int frames;
    int cur_slot;
    bool next_uploaded;
    Pose2 pose;
    Motion prior;
    double prior_dt;
    double last_timestamp;
    double last_std;
    double last_texture_std;
    std::deque<std::pair<double, double>> speeds;
    std::deque<double> gate_speeds;
    double gate_time;
    int gated_run;
    bool speed_known;
    std::deque<double> distance_ratios;
  };
  StepState step_state() const;
  void restore(StepState&& s);

  /// One frame's step (advance), undone if it throws.
  /// `gain`: normalize_intensity's gain on `image` (normalized), which the textureless test takes out.
  FrameResult step(const ImageView& image, double timestamp, const ImageView* next,
                   const std::optional<RotationPrior>& rotation, double gain);
  FrameResult advance(const ImageView& image, double timestamp, const ImageView* next,
                      const std::optional<RotationPrior>& rotation, double gain);

  mutable std::atomic<bool> busy_{false};  // Exclusive
  OdometryConfig config_;
  BevMap map_;
  double cells_per_pixel_ = 0.0;
  std::unique_ptr<Backend> backend_;
  std::string device_note_;
  int frames_ = 0;
  std::optional<FrameResult> last_result_;  // set as a step completes (after it nothing throws)
  int cur_slot_ = 0;
  bool next_uploaded_ = false;  // the previous step resampled this frame already (inside a batch)
  Pose2 pose_;
  Motion prior_;
  /// The interval prior_ was measured over (the last accepted or at-rest pair's; 0: none yet): the next
  /// pair's constant-velocity prior is prior_ scaled by its own interval over this one.
  double prior_dt_ = 0.0;
  double last_timestamp_ = 0.0;
  double last_std_ = 0.0;          // the last frame's BEV std as registered (the pair confidence's)
  double last_texture_std_ = 0.0;  // the same without normalize_intensity's gain (the textureless test's)
  GreyMoments grey_ref_;  // normalize_intensity's running reference (stddev 0: none yet)
  PixelBox footprint_;    // the pixels the BEV reads: where normalize_intensity maps a frame
  std::vector<std::uint8_t> scene_;  // scene_pixels(camera): its moments are the frame's exposure (empty: all)
  std::vector<std::uint8_t> norm_buf_;  // register_frame's normalised copy, reused frame after frame
  /// accel_scale: (end time, searched speed) of the pairs within accel_window seconds, oldest first.
  std::deque<std::pair<double, double>> speeds_;
  /// max_accel: the latest accepted searched speeds (oldest first), the end time of the last pair that
  /// measured anything (not textureless, no-overlap or low-confidence), and the current run of gated pairs.
  std::deque<double> gate_speeds_;
  double gate_time_ = 0.0;
  int gated_run_ = 0;
  /// distance_weight: the searched forward motion over the measured distance, per recent pair.
  std::deque<double> distance_ratios_;
  /// A searched (or at-rest) speed has been accepted since the start: the prior carries a speed.
  bool speed_known_ = false;

  /// max_accel's test of a searched forward motion `dx` over `dt` seconds (see OdometryConfig::max_accel):
  /// off the recent speeds; with a measured `distance` (finite: RotationPrior::distance) and no recent
  /// speeds yet, off it (distance_bound); with both, off the recent speeds unless the distance vouches
  /// for it (dx within its bound, and the distance itself off the recent speeds).
  bool implausible(double dx, double dt, double distance);
  /// How far a forward motion may lie from a measured `distance` and still agree with it:
  /// kDistanceTolerance |distance| + speed_slack.
  double distance_bound(double distance) const;
  /// OdometryConfig::distance_weight on an accepted searched pair's output motion `r`, and the scale's
  /// history.
  void fuse_distance(double distance, FrameResult* r);
  /// The recent speeds' expected forward motion and the gate's bound for a pair of `dt` seconds:
  /// max_accel dt s + speed_slack, s the time from the end of the last pair that measured anything to the
  /// end of this one (dt where the pairs follow each other: max_accel dt^2 + speed_slack); false before
  /// there are kSpeedGateHistory speeds.
  bool recent_motion(double dt, double* centre, double* bound) const;
  /// The speed gate's bound on a pair of `dt` seconds whose speed may have changed for `since` seconds:
  /// max_accel dt since + speed_slack (since = dt for consecutive pairs).
  double speed_bound(double dt, double since) const;
  /// The speed gate's expected forward motion and its bound for a pair of `dt` seconds: the measured
  /// `distance` when finite and it and the recent speeds (if any) hold each other, each within the other's
  /// bound (`measured` true; with recent speeds, where the two bounds overlap), else the recent speeds'.
  /// False when there is neither. A fallback takes the distance where `measured`.
  bool expected_motion(double dt, double distance, double* centre, double* bound, bool* measured) const;
  /// Takes a pair's forward motion `dx` as accel_scale's and (with `history`) the speed gate's newest
  /// speed; returns the factor accel_scale gives its translation (1 when off) and writes the
  /// acceleration to `r`.
  double accept_speed(double dx, double dt, double timestamp, FrameResult* r, bool history = true);
  /// For a pair the speed gate refuses: the cost's minimum along dx within the gate's bound of the
  /// expected motion (kNearExpectedSamples evaluations, the other genes the prior's, refined by a
  /// parabola). The search's global minimum can be something that moves with the camera (a car ahead at
  /// the vehicle's speed, an occluder) while the road still holds its own, lower, minimum near the
  /// expected motion. True, with `s` and `r` set to it (flag kFlagImplausible, no fallback), when that
  /// minimum lies inside the bound and its confidence passes min_confidence; never when the bound
  /// reaches zero motion (the expected motion is within the bound of a stop), where the lure itself sits.
  bool near_expected(int ref_slot, int cur_slot, const Corridor& corridor, const Motion& prior, double dt,
                     double distance, double cur_std, SearchResult* s, FrameResult* r);

  /// FrameResult::confidence of a pair's `cost`: 1 - cost over what two unrelated frames of the previous
  /// frame's and this one's (`cur_std`) textures would cost, floored at 0 (0 without texture).
  double pair_confidence(double cost, double cur_std) const;

  /// For a pair with no speed to start from (the first one, or every one until a speed is accepted):
  /// the search's seeds are the prior (a stop) and the LUT, whose speeds are those of its source
  /// drives, so a log that starts faster than they went leaves the truth out of their reach. One scan of
  /// the cost along dx (kAcquireSamples motions up to kAcquireMaxSpeed dt or the grid's reach, the
  /// other genes the `prior`'s: the measured rotation, the attitude; without a measured yaw, the yaw
  /// over kAcquireYawSteps steps either side as well); when its minimum lies inside the
  /// scan, kAcquireMinShift or more from a stop and from the search's, a second search starts from it
  /// and is taken if it costs less and its confidence reaches kAcquireMinConfidence (flag kFlagSpeedScan;
  /// `cur_std` is this frame's texture std). True when `s` was replaced.
  bool acquire_speed(int ref_slot, int cur_slot, const SearchControl& control, const Motion& prior, double dt,
                     double cur_std, std::uint32_t frame, SearchResult* s, FrameResult* r);

  /// For a pair searched with the caller's measured pitch and/or roll change locked whose confidence is
  /// under kAttitudeRecheckConfidence: a measured attitude change is only as good as the translation the
  /// image's epipolar geometry had to go on, and a near-zero baseline (a car pulling away) leaves it to
  /// the tracks' noise. One more search, from the `prior` with dpitch and droll at zero and free (a
  /// measured yaw stays locked); taken when it costs less than `s` (flag kFlagAttitudeFree). True when
  /// `s` was replaced.
  bool recheck_attitude(int ref_slot, int cur_slot, const SearchControl& control, const Motion& prior,
                        std::uint32_t frame, SearchResult* s, FrameResult* r);

  /// normalize_intensity: `image` mapped onto the running reference (into `buf`), which then moves
  /// towards the frame's own moments; `image` itself when there is nothing to map. `*gain`: the map's
  /// gain on the grey levels (1 where nothing was mapped).
  ImageView normalized(const ImageView& image, std::vector<std::uint8_t>* buf, double* gain);
};

}  // namespace egoga
