// The libfranka stand-in: the API subset of include/franka/*.h, implemented over the plant
// of dbt_standin.h. Exceptions and call sequence follow libfranka's documentation: the
// callback's first call has a zero duration, a refused command ends control() with a
// ControlException, MotionFinished ends it normally.

#include <franka/control_types.h>
#include <franka/duration.h>
#include <franka/exception.h>
#include <franka/robot.h>
#include <franka/vacuum_gripper.h>

#include <algorithm>
#include <cmath>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <thread>

#include "dbt_standin.h"

namespace {

// Every call into the plant holds this shared for its whole duration (a control() call for
// the whole motion); uninstalling takes it exclusively, so it waits until no call uses the
// plant any more.
std::shared_mutex plant_mutex;
std::optional<dbt_standin_plant> installed;

struct PlantCall {
  std::shared_lock<std::shared_mutex> lock{plant_mutex};
  dbt_standin_plant plant{};

  PlantCall() {
    if (!installed) {
      throw franka::NetworkException(
          "libfranka stand-in: this build has no real libfranka (rebuild with --features "
          "libfranka and LIBFRANKA_DIR set to connect to a Panda)");
    }
    plant = *installed;
  }
};

}  // namespace

extern "C" void dbt_standin_install(const dbt_standin_plant* plant) {
  std::unique_lock<std::shared_mutex> lock(plant_mutex);
  if (plant) {
    installed = *plant;
  } else {
    installed.reset();
  }
}

namespace franka {

Duration::Duration(uint64_t milliseconds) noexcept : duration_(milliseconds) {}
Duration::Duration(std::chrono::duration<uint64_t, std::milli> duration) noexcept
    : duration_(duration) {}
double Duration::toSec() const noexcept {
  return std::chrono::duration_cast<std::chrono::duration<double>>(duration_).count();
}
uint64_t Duration::toMSec() const noexcept { return duration_.count(); }
Duration& Duration::operator+=(const Duration& rhs) noexcept {
  duration_ += rhs.duration_;
  return *this;
}

CartesianPose::CartesianPose(const std::array<double, 16>& cartesian_pose) noexcept
    : O_T_EE(cartesian_pose) {}
CartesianPose::CartesianPose(std::initializer_list<double> cartesian_pose) {
  if (cartesian_pose.size() != O_T_EE.size()) {
    throw std::invalid_argument("CartesianPose: invalid initializer list size");
  }
  std::copy(cartesian_pose.begin(), cartesian_pose.end(), O_T_EE.begin());
}

ControlException::ControlException(const std::string& what) : Exception(what) {}

Robot::Robot(const std::string& /*franka_address*/, RealtimeConfig /*realtime_config*/,
             size_t /*log_size*/) {
  const PlantCall call;
}

Robot::~Robot() noexcept = default;

namespace {

// The robot at rest where the plant says it is.
RobotState state_at_rest(const dbt_standin_plant& plant, RobotMode mode) {
  RobotState state;
  plant.read_pose(plant.context, state.O_T_EE.data());
  state.O_T_EE_c = state.O_T_EE;
  state.O_T_EE_d = state.O_T_EE;
  state.robot_mode = mode;
  return state;
}

}  // namespace

RobotState Robot::readOnce() {
  const PlantCall call;
  return state_at_rest(call.plant, RobotMode::kIdle);
}

void Robot::control(
    std::function<CartesianPose(const RobotState&, franka::Duration)> motion_generator_callback,
    ControllerMode /*controller_mode*/, bool /*limit_rate*/, double /*cutoff_frequency*/) {
  const PlantCall call;
  const dbt_standin_plant& plant = call.plant;
  // Not readOnce(): this call already holds the plant.
  RobotState state = state_at_rest(plant, RobotMode::kMove);
  Duration period(0);
  while (true) {
    const CartesianPose command = motion_generator_callback(state, period);
    for (double v : command.O_T_EE) {
      if (!std::isfinite(v)) {
        throw ControlException("libfranka stand-in: the motion generator commanded a non-finite pose");
      }
    }
    char message[256] = {0};
    uint64_t next = 1;
    if (plant.command(plant.context, command.O_T_EE.data(), command.motion_finished, &next,
                      message, sizeof message) != 0) {
      throw ControlException(std::string("libfranka stand-in: ") + message);
    }
    state.O_T_EE_c = command.O_T_EE;
    state.O_T_EE_d = command.O_T_EE;
    plant.read_pose(plant.context, state.O_T_EE.data());
    if (command.motion_finished) {
      return;
    }
    period = Duration(next);
    state.time += period;
  }
}

void Robot::automaticErrorRecovery() {
  const PlantCall call;
  const dbt_standin_plant& plant = call.plant;
  if (plant.recover(plant.context) != 0) {
    throw CommandException("libfranka stand-in: automatic error recovery failed");
  }
}

VacuumGripper::VacuumGripper(const std::string& /*franka_address*/) { const PlantCall call; }
VacuumGripper::~VacuumGripper() noexcept = default;

bool VacuumGripper::vacuum(uint8_t /*vacuum*/, std::chrono::milliseconds timeout,
                           ProductionSetupProfile /*profile*/) const {
  const PlantCall call;
  const dbt_standin_plant& plant = call.plant;
  plant.suction(plant.context, 1);
  // Blocks until vacuum or the timeout, as the real gripper's command does.
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (plant.vacuum(plant.context)) {
      return true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return false;
}

bool VacuumGripper::dropOff(std::chrono::milliseconds /*timeout*/) const {
  const PlantCall call;
  const dbt_standin_plant& plant = call.plant;
  plant.suction(plant.context, 0);
  return true;
}

bool VacuumGripper::stop() const {
  const PlantCall call;
  const dbt_standin_plant& plant = call.plant;
  plant.suction(plant.context, 0);
  return true;
}

VacuumGripperState VacuumGripper::readOnce() const {
  const PlantCall call;
  const dbt_standin_plant& plant = call.plant;
  VacuumGripperState state;
  const bool held = plant.vacuum(plant.context) != 0;
  state.in_control_range = held;
  state.part_present = held;
  state.vacuum = held ? 750 : 0;
  return state;
}

}  // namespace franka
