// libfranka stand-in: the subset of franka/duration.h the bridge's shim uses, with the
// public signatures of libfranka 0.9. Written for dallebot's tests; not libfranka's code.
#pragma once

#include <chrono>
#include <cstdint>

namespace franka {

class Duration {
 public:
  Duration() noexcept = default;
  explicit Duration(uint64_t milliseconds) noexcept;
  explicit Duration(std::chrono::duration<uint64_t, std::milli> duration) noexcept;

  double toSec() const noexcept;
  uint64_t toMSec() const noexcept;

  Duration& operator+=(const Duration& rhs) noexcept;

 private:
  std::chrono::duration<uint64_t, std::milli> duration_{};
};

}  // namespace franka
