// A fixed-size (four degrees of freedom: x, y, z, yaw) online trajectory generator over
// Ruckig, for the realtime loop: every buffer is a std::array sized at compile time, so an
// update allocates nothing.
#pragma once
#include <memory>
#include "rust/cxx.h"

namespace dallebot {

struct Kinematic;
struct Limits;
class OtgImpl;

class Otg {
 public:
  explicit Otg(double cycle_s);
  ~Otg();
  void set_limits(const Limits& limits);
  void set_current(const Kinematic& state);
  void set_target(const Kinematic& state);
  void set_velocity_control(bool on);
  int32_t update(Kinematic& next);
  double duration() const;

 private:
  std::unique_ptr<OtgImpl> impl;
};

std::unique_ptr<Otg> new_otg(double cycle_s);

}  // namespace dallebot
