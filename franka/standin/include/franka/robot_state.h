// libfranka stand-in: the subset of franka/robot_state.h the shim reads.
#pragma once

#include <array>

#include <franka/duration.h>

namespace franka {

enum class RobotMode {
  kOther,
  kIdle,
  kMove,
  kGuiding,
  kReflex,
  kUserStopped,
  kAutomaticErrorRecovery
};

struct RobotState {
  // Measured, desired and last commanded end-effector pose in the base frame, column-major.
  std::array<double, 16> O_T_EE{};
  std::array<double, 16> O_T_EE_d{};
  std::array<double, 16> O_T_EE_c{};
  RobotMode robot_mode = RobotMode::kUserStopped;
  double control_command_success_rate{};
  Duration time{};
};

}  // namespace franka
