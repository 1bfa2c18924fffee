#include "dallebot-bridge/cxx/otg.h"
#include "dallebot-bridge/src/otg.rs.h"

#include <ruckig/ruckig.hpp>

namespace dallebot {

constexpr size_t kDofs = 4;

class OtgImpl {
 public:
  explicit OtgImpl(double cycle_s) : ruckig(cycle_s) {}
  ruckig::Ruckig<kDofs> ruckig;
  ruckig::InputParameter<kDofs> input;
  ruckig::OutputParameter<kDofs> output;
};

Otg::Otg(double cycle_s) : impl(new OtgImpl(cycle_s)) {}
Otg::~Otg() = default;

void Otg::set_limits(const Limits& limits) {
  for (size_t i = 0; i < kDofs; ++i) {
    impl->input.max_velocity[i] = limits.max_velocity[i];
    impl->input.max_acceleration[i] = limits.max_acceleration[i];
    impl->input.max_jerk[i] = limits.max_jerk[i];
  }
}

void Otg::set_current(const Kinematic& state) {
  for (size_t i = 0; i < kDofs; ++i) {
    impl->input.current_position[i] = state.position[i];
    impl->input.current_velocity[i] = state.velocity[i];
    impl->input.current_acceleration[i] = state.acceleration[i];
  }
}

void Otg::set_target(const Kinematic& state) {
  for (size_t i = 0; i < kDofs; ++i) {
    impl->input.target_position[i] = state.position[i];
    impl->input.target_velocity[i] = state.velocity[i];
    impl->input.target_acceleration[i] = state.acceleration[i];
  }
}

void Otg::set_velocity_control(bool on) {
  impl->input.control_interface =
      on ? ruckig::ControlInterface::Velocity : ruckig::ControlInterface::Position;
}

int32_t Otg::update(Kinematic& next) {
  const ruckig::Result result = impl->ruckig.update(impl->input, impl->output);
  if (result == ruckig::Result::Working || result == ruckig::Result::Finished) {
    impl->output.pass_to_input(impl->input);
    for (size_t i = 0; i < kDofs; ++i) {
      next.position[i] = impl->output.new_position[i];
      next.velocity[i] = impl->output.new_velocity[i];
      next.acceleration[i] = impl->output.new_acceleration[i];
      next.jerk[i] = impl->output.new_jerk[i];
    }
  }
  return static_cast<int32_t>(result);
}

double Otg::duration() const { return impl->output.trajectory.get_duration(); }

std::unique_ptr<Otg> new_otg(double cycle_s) { return std::make_unique<Otg>(cycle_s); }

}  // namespace dallebot
