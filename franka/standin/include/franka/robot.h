// libfranka stand-in: the subset of franka::Robot the shim calls, with libfranka 0.9's
// signatures. Motion is delegated to a plant installed through dbt_standin.h.
#pragma once

#include <cstddef>
#include <functional>
#include <string>

#include <franka/control_types.h>
#include <franka/duration.h>
#include <franka/robot_state.h>

namespace franka {

constexpr double kDefaultCutoffFrequency = 100.0;

class Robot {
 public:
  explicit Robot(const std::string& franka_address,
                 RealtimeConfig realtime_config = RealtimeConfig::kEnforce,
                 size_t log_size = 50);
  ~Robot() noexcept;

  Robot(const Robot&) = delete;
  Robot& operator=(const Robot&) = delete;

  void control(
      std::function<CartesianPose(const RobotState&, franka::Duration)> motion_generator_callback,
      ControllerMode controller_mode = ControllerMode::kJointImpedance,
      bool limit_rate = true,
      double cutoff_frequency = kDefaultCutoffFrequency);

  RobotState readOnce();

  void automaticErrorRecovery();
};

}  // namespace franka
