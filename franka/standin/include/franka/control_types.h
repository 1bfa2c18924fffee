// libfranka stand-in: the Cartesian pose command of franka/control_types.h.
#pragma once

#include <array>
#include <initializer_list>

namespace franka {

enum class ControllerMode { kJointImpedance, kCartesianImpedance };

enum class RealtimeConfig { kEnforce, kIgnore };

struct Finished {
  bool motion_finished = false;
};

class CartesianPose : public Finished {
 public:
  CartesianPose(const std::array<double, 16>& cartesian_pose) noexcept;  // NOLINT: as libfranka
  CartesianPose(std::initializer_list<double> cartesian_pose);

  std::array<double, 16> O_T_EE{};
};

template <typename T>
inline T MotionFinished(T command) noexcept {
  command.motion_finished = true;
  return command;
}

}  // namespace franka
