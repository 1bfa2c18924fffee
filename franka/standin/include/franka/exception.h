// libfranka stand-in: the exception types of franka/exception.h the shim maps to codes.
#pragma once

#include <stdexcept>
#include <string>

namespace franka {

struct Exception : public std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct ControlException : public Exception {
  explicit ControlException(const std::string& what);
};

struct NetworkException : public Exception {
  using Exception::Exception;
};

struct CommandException : public Exception {
  using Exception::Exception;
};

struct RealtimeException : public Exception {
  using Exception::Exception;
};

struct InvalidOperationException : public Exception {
  using Exception::Exception;
};

}  // namespace franka
