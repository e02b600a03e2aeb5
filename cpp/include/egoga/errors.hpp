#pragma once
/// Exceptions thrown by the egoga core. The bindings map each to a typed Python exception.

#include <stdexcept>
#include <string>

namespace egoga {

/// Base class of every error the core reports.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// An option is out of range or inconsistent (thrown by the `check()` of an options struct).
class ConfigError : public Error {
 public:
  using Error::Error;
};

/// A frame passed to the estimator does not match the configured camera (size, null data).
class FrameError : public Error {
 public:
  using Error::Error;
};

/// A compute backend failed or is unavailable (for CUDA: carries the CUDA error message).
class BackendError : public Error {
 public:
  using Error::Error;
};

/// An object used against its contract: one Odometry entered from two threads at once.
class UsageError : public Error {
 public:
  using Error::Error;
};

}  // namespace egoga
