// The shim's implementation: thin calls into libfranka (or the stand-in, which has the same
// headers), exceptions mapped to dbt_franka_code at the boundary.

#include "dbt_franka.h"

#include <franka/control_types.h>
#include <franka/duration.h>
#include <franka/exception.h>
#include <franka/robot.h>
#include <franka/robot_state.h>
#include <franka/vacuum_gripper.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstring>
#include <exception>

struct dbt_franka_robot {
  explicit dbt_franka_robot(const char* address, bool enforce)
      : robot(address, enforce ? franka::RealtimeConfig::kEnforce : franka::RealtimeConfig::kIgnore) {}
  franka::Robot robot;
};

struct dbt_franka_vacuum {
  explicit dbt_franka_vacuum(const char* address) : gripper(address) {}
  franka::VacuumGripper gripper;
};

namespace {

void set_error(dbt_franka_error* error, int code, const char* message) {
  if (!error) {
    return;
  }
  error->code = code;
  std::strncpy(error->message, message, sizeof error->message - 1);
  error->message[sizeof error->message - 1] = '\0';
}

// Runs `body`, mapping libfranka's exceptions to codes (most specific first).
template <typename F>
int guarded(dbt_franka_error* error, F&& body) {
  try {
    body();
    set_error(error, DBT_FRANKA_OK, "");
    return DBT_FRANKA_OK;
  } catch (const franka::ControlException& e) {
    set_error(error, DBT_FRANKA_CONTROL, e.what());
    return DBT_FRANKA_CONTROL;
  } catch (const franka::NetworkException& e) {
    set_error(error, DBT_FRANKA_NETWORK, e.what());
    return DBT_FRANKA_NETWORK;
  } catch (const franka::CommandException& e) {
    set_error(error, DBT_FRANKA_COMMAND, e.what());
    return DBT_FRANKA_COMMAND;
  } catch (const franka::RealtimeException& e) {
    set_error(error, DBT_FRANKA_REALTIME, e.what());
    return DBT_FRANKA_REALTIME;
  } catch (const franka::InvalidOperationException& e) {
    set_error(error, DBT_FRANKA_INVALID_OPERATION, e.what());
    return DBT_FRANKA_INVALID_OPERATION;
  } catch (const std::exception& e) {
    set_error(error, DBT_FRANKA_OTHER, e.what());
    return DBT_FRANKA_OTHER;
  } catch (...) {
    set_error(error, DBT_FRANKA_OTHER, "unknown exception");
    return DBT_FRANKA_OTHER;
  }
}

void copy_state(const franka::RobotState& in, dbt_franka_state* out) {
  std::copy(in.O_T_EE.begin(), in.O_T_EE.end(), out->O_T_EE);
  std::copy(in.O_T_EE_c.begin(), in.O_T_EE_c.end(), out->O_T_EE_c);
  out->time_s = in.time.toSec();
}

// Thrown inside the callback when it asks to abort; caught by guarded() as "other" and
// re-labelled.
struct CallbackAbort : std::exception {
  const char* what() const noexcept override { return "the motion callback aborted"; }
};

}  // namespace

extern "C" {

dbt_franka_robot* dbt_franka_robot_connect(const char* address, int enforce_realtime,
                                           dbt_franka_error* error) {
  dbt_franka_robot* robot = nullptr;
  guarded(error, [&] { robot = new dbt_franka_robot(address, enforce_realtime != 0); });
  return robot;
}

void dbt_franka_robot_free(dbt_franka_robot* robot) { delete robot; }

int dbt_franka_robot_read_once(dbt_franka_robot* robot, dbt_franka_state* state,
                               dbt_franka_error* error) {
  return guarded(error, [&] { copy_state(robot->robot.readOnce(), state); });
}

int dbt_franka_robot_control_cartesian(dbt_franka_robot* robot, dbt_franka_pose_callback callback,
                                       void* context, dbt_franka_error* error) {
  bool aborted = false;
  const int code = guarded(error, [&] {
    robot->robot.control(
        [&](const franka::RobotState& state, franka::Duration period) -> franka::CartesianPose {
          // Fixed-size copies only: this runs in libfranka's realtime loop.
          dbt_franka_state s;
          copy_state(state, &s);
          std::array<double, 16> pose = state.O_T_EE_c;
          const int r = callback(context, &s, period.toSec(), pose.data());
          if (r < 0) {
            aborted = true;
            throw CallbackAbort();
          }
          franka::CartesianPose command(pose);
          return r == 1 ? franka::MotionFinished(command) : command;
        });
  });
  if (aborted) {
    set_error(error, DBT_FRANKA_CALLBACK, "the motion callback aborted");
    return DBT_FRANKA_CALLBACK;
  }
  return code;
}

int dbt_franka_robot_automatic_error_recovery(dbt_franka_robot* robot, dbt_franka_error* error) {
  return guarded(error, [&] { robot->robot.automaticErrorRecovery(); });
}

dbt_franka_vacuum* dbt_franka_vacuum_connect(const char* address, dbt_franka_error* error) {
  dbt_franka_vacuum* gripper = nullptr;
  guarded(error, [&] { gripper = new dbt_franka_vacuum(address); });
  return gripper;
}

void dbt_franka_vacuum_free(dbt_franka_vacuum* gripper) { delete gripper; }

int dbt_franka_vacuum_grip(dbt_franka_vacuum* gripper, uint8_t level, uint32_t timeout_ms,
                           int* held, dbt_franka_error* error) {
  return guarded(error, [&] {
    *held = gripper->gripper.vacuum(level, std::chrono::milliseconds(timeout_ms)) ? 1 : 0;
  });
}

int dbt_franka_vacuum_drop_off(dbt_franka_vacuum* gripper, uint32_t timeout_ms,
                               dbt_franka_error* error) {
  return guarded(error, [&] {
    if (!gripper->gripper.dropOff(std::chrono::milliseconds(timeout_ms))) {
      throw franka::CommandException("drop off did not succeed");
    }
  });
}

int dbt_franka_vacuum_stop(dbt_franka_vacuum* gripper, dbt_franka_error* error) {
  return guarded(error, [&] { gripper->gripper.stop(); });
}

int dbt_franka_vacuum_read_once(dbt_franka_vacuum* gripper, dbt_franka_vacuum_state* state,
                                dbt_franka_error* error) {
  return guarded(error, [&] {
    const franka::VacuumGripperState s = gripper->gripper.readOnce();
    state->in_control_range = s.in_control_range;
    state->part_present = s.part_present;
    state->part_detached = s.part_detached;
    state->vacuum_mbar = s.vacuum;
  });
}

}  // extern "C"
