/* dallebot's C shim over libfranka's C++ API: the calls the arm bridge needs, with every
 * C++ exception caught at this boundary and returned as a code and a message. */
#ifndef DBT_FRANKA_H
#define DBT_FRANKA_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Error codes: which libfranka exception ended the call. */
enum dbt_franka_code {
  DBT_FRANKA_OK = 0,
  DBT_FRANKA_CONTROL = 1,           /* ControlException: a reflex or a refused command */
  DBT_FRANKA_NETWORK = 2,           /* NetworkException */
  DBT_FRANKA_COMMAND = 3,           /* CommandException */
  DBT_FRANKA_REALTIME = 4,          /* RealtimeException: no realtime scheduling */
  DBT_FRANKA_INVALID_OPERATION = 5, /* InvalidOperationException */
  DBT_FRANKA_OTHER = 6,             /* any other exception */
  DBT_FRANKA_CALLBACK = 7           /* the callback asked to abort */
};

typedef struct dbt_franka_error {
  int code;
  char message[512];
} dbt_franka_error;

/* The RobotState fields the bridge reads. */
typedef struct dbt_franka_state {
  double O_T_EE[16];   /* measured end-effector pose, column-major */
  double O_T_EE_c[16]; /* last commanded pose */
  double time_s;
} dbt_franka_state;

/* The Cartesian pose callback: writes the next command into O_T_EE. Returns 0 to go on,
 * 1 when the motion is finished (MotionFinished), -1 to abort. Called at 1 kHz from
 * libfranka's control loop: it must not block. */
typedef int (*dbt_franka_pose_callback)(void* context, const dbt_franka_state* state,
                                        double period_s, double O_T_EE[16]);

typedef struct dbt_franka_robot dbt_franka_robot;
typedef struct dbt_franka_vacuum dbt_franka_vacuum;

typedef struct dbt_franka_vacuum_state {
  int in_control_range;
  int part_present;
  int part_detached;
  uint16_t vacuum_mbar;
} dbt_franka_vacuum_state;

dbt_franka_robot* dbt_franka_robot_connect(const char* address, int enforce_realtime,
                                           dbt_franka_error* error);
void dbt_franka_robot_free(dbt_franka_robot* robot);
int dbt_franka_robot_read_once(dbt_franka_robot* robot, dbt_franka_state* state,
                               dbt_franka_error* error);
/* Robot::control with a CartesianPose callback; returns when the motion finished or an
 * exception ended it. */
int dbt_franka_robot_control_cartesian(dbt_franka_robot* robot, dbt_franka_pose_callback callback,
                                       void* context, dbt_franka_error* error);
int dbt_franka_robot_automatic_error_recovery(dbt_franka_robot* robot, dbt_franka_error* error);

dbt_franka_vacuum* dbt_franka_vacuum_connect(const char* address, dbt_franka_error* error);
void dbt_franka_vacuum_free(dbt_franka_vacuum* gripper);
/* VacuumGripper::vacuum: *held is 1 when vacuum was established within the timeout. */
int dbt_franka_vacuum_grip(dbt_franka_vacuum* gripper, uint8_t level, uint32_t timeout_ms,
                           int* held, dbt_franka_error* error);
int dbt_franka_vacuum_drop_off(dbt_franka_vacuum* gripper, uint32_t timeout_ms,
                               dbt_franka_error* error);
int dbt_franka_vacuum_stop(dbt_franka_vacuum* gripper, dbt_franka_error* error);
int dbt_franka_vacuum_read_once(dbt_franka_vacuum* gripper, dbt_franka_vacuum_state* state,
                                dbt_franka_error* error);

#ifdef __cplusplus
}
#endif

#endif
