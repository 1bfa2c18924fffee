// libfranka stand-in: franka::VacuumGripper with libfranka 0.9's signatures.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

#include <franka/vacuum_gripper_state.h>

namespace franka {

class VacuumGripper {
 public:
  enum class ProductionSetupProfile { kP0, kP1, kP2, kP3 };

  explicit VacuumGripper(const std::string& franka_address);
  ~VacuumGripper() noexcept;

  VacuumGripper(const VacuumGripper&) = delete;
  VacuumGripper& operator=(const VacuumGripper&) = delete;

  bool vacuum(uint8_t vacuum,
              std::chrono::milliseconds timeout,
              ProductionSetupProfile profile = ProductionSetupProfile::kP0) const;
  bool dropOff(std::chrono::milliseconds timeout) const;
  bool stop() const;
  VacuumGripperState readOnce() const;
};

}  // namespace franka
