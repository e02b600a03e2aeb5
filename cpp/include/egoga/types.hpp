#pragma once
/// Plain data types of the egoga core (no CUDA types, no Python).

#include <cstdint>
#include <limits>

#include "egoga/hd.hpp"

namespace egoga {

/// A planar motion: the pose of frame k+1 expressed in frame k (vehicle frame, REP-103:
/// x forward, y left, yaw counter-clockwise), metres and radians; plus the ground-plane genes of
/// the search, the camera's attitude relative to the road that both BEVs were made with.
///
/// The BEVs are resampled with the nominal mounting (CameraConfig pitch and roll). A real camera
/// pitches with the suspension and the road's slope: an attitude error of 0.1 deg moves a road
/// point 15 m ahead by 0.24 m on the BEV, and consecutive KITTI frames differ by 0.15 deg (std) in
/// pitch. The plane genes undo that in the warp (cost.hpp: warp_coeffs), so the planar motion is
/// measured on the road as it really lies.
struct Motion {
  float dx = 0.0f;      ///< forward displacement [m]
  float dy = 0.0f;      ///< lateral displacement, left positive [m]
  float dtheta = 0.0f;  ///< yaw change, counter-clockwise positive [rad]
  float pitch = 0.0f;   ///< frame k's pitch relative to the nominal mounting, down positive [rad]
  float dpitch = 0.0f;  ///< frame k+1's pitch minus frame k's [rad]
  float roll = 0.0f;    ///< frame k's roll relative to the nominal mounting, about x, left side up [rad]
  float droll = 0.0f;   ///< frame k+1's roll minus frame k's [rad]
};

/// The rotation from frame k to frame k+1 measured outside the search (image features, a gyro):
/// the yaw change and the camera's pitch and roll changes, in the conventions of Motion. Given to
/// Odometry::register_frame, it fixes those genes for the pair's search, which then finds the
/// translation and the camera's absolute attitude only. A NaN component is not measured: the
/// search finds it as without a prior.
///
/// `stationary`: the measurement also showed that the camera did not translate (one homography
/// that is a pure rotation maps the frame onto the next: no parallax anywhere). The pair's motion is
/// then no translation and the measured rotation, whatever the BEV search finds: at rest, the only
/// thing that moves on the BEV is what is not the road (a car ahead pulling away, crossing traffic),
/// and it would be read as the vehicle's own motion. The speed gate still applies (a camera that
/// freezes at speed shows the same).
struct RotationPrior {
  float dtheta = 0.0f;  ///< yaw change, counter-clockwise positive [rad] (Motion::dtheta)
  float dpitch = 0.0f;  ///< camera pitch change, down positive [rad] (Motion::dpitch)
  float droll = 0.0f;   ///< camera roll change, left side up [rad] (Motion::droll)
  bool stationary = false;  ///< the camera did not translate between the two frames
  /// The translation measured outside the search [m] (the image's road points, wheel odometry): its
  /// length, negative when the vehicle moved backwards (reversing); NaN: not measured. The speed gate
  /// then measures the searched forward motion against it instead of against the recent speeds
  /// (OdometryConfig::max_accel, kDistanceTolerance), and a fallback takes it. Under 1000 m either way
  /// (register_frame throws ConfigError otherwise), as the angles under 0.5 rad.
  float distance = std::numeric_limits<float>::quiet_NaN();
};

/// A planar pose (x, y, yaw) of the vehicle in the frame of the first vehicle pose; double
/// precision so that long trajectories do not accumulate float rounding.
struct Pose2 {
  double x = 0.0;
  double y = 0.0;
  double yaw = 0.0;
};

/// Compose two planar poses: returns a * b in SE(2).
Pose2 compose(const Pose2& a, const Pose2& b);

/// A read-only view of an 8-bit grayscale image, rows of `stride` bytes.
struct ImageView {
  const std::uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  int stride = 0;  ///< bytes between the starts of consecutive rows (>= width)
};

/// Per-frame flags reported by the odometry step (bit mask).
enum FrameFlags : std::uint32_t {
  kFlagNone = 0u,
  kFlagFirstFrame = 1u << 0,   ///< first frame of the sequence: identity pose, no search
  kFlagTextureless = 1u << 1,  ///< frame (or the previous one) has too little texture
  kFlagNoOverlap = 1u << 2,    ///< no candidate reached the minimum overlap
  kFlagFallback = 1u << 3,     ///< the motion is the constant-velocity prediction, not a search
  kFlagLowConfidence = 1u << 4,  ///< the best cost is close to that of unrelated frames (see FrameResult::confidence)
  kFlagRotationPrior = 1u << 5,  ///< the caller's RotationPrior fixed some of dtheta, dpitch, droll (not searched)
  /// The searched speed left the recent speeds faster than a car can (OdometryConfig::max_accel): with
  /// kFlagFallback the pair took the constant-velocity motion, without it the cost's minimum near the
  /// expected motion (Odometry::near_expected).
  kFlagImplausible = 1u << 6,
  kFlagStationary = 1u << 7,     ///< the caller's RotationPrior showed the camera at rest: no translation (not searched)
  /// The pair had no speed to start from (the first pair, or none measured since) and a scan along dx
  /// found a minimum the search's seeds did not reach: the motion is a second search from it
  /// (Odometry::acquire_speed).
  kFlagSpeedScan = 1u << 8,
  /// The caller's measured pitch and roll changes (RotationPrior::dpitch, droll) left the pair without a
  /// good match, and a search with them free matched better: the motion is that search's, the measured
  /// yaw kept (Odometry::recheck_attitude).
  kFlagAttitudeFree = 1u << 9,
  /// The output's forward motion is the search's weighed with the caller's measured distance
  /// (RotationPrior::distance) on the search's own scale (OdometryConfig::distance_weight).
  kFlagDistanceFused = 1u << 10,
};

}  // namespace egoga
