#pragma once
/// Plain data types of the egoga core (no CUDA types, no Python).

#include <cstdint>

#include "egoga/hd.hpp"

namespace egoga {

/// A planar motion: the pose of frame k+1 expressed in frame k (vehicle frame, REP-103:
/// x forward, y left, yaw counter-clockwise), metres and radians.
struct Motion {
  float dx = 0.0f;      ///< forward displacement [m]
  float dy = 0.0f;      ///< lateral displacement, left positive [m]
  float dtheta = 0.0f;  ///< yaw change, counter-clockwise positive [rad]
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
};

}  // namespace egoga
