/* The libfranka stand-in's plant: what the robot and the vacuum gripper do is decided by a
 * simulator installed here (the tests install dallebot's simulated Panda). Without a plant,
 * connecting fails with a NetworkException that says this build has no real libfranka. */
#ifndef DBT_STANDIN_H
#define DBT_STANDIN_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct dbt_standin_plant {
  void* context;
  /* The end-effector pose now (column-major 4x4). */
  void (*read_pose)(void* context, double O_T_EE[16]);
  /* One control cycle with this command. Returns 0, or non-zero with a message when the
   * robot refuses it (the stand-in then throws a ControlException). Sets the number of
   * milliseconds until the next cycle (1, or more for a lost packet). */
  int (*command)(void* context, const double O_T_EE[16], int motion_finished,
                 uint64_t* next_period_ms, char* message, size_t message_len);
  /* automaticErrorRecovery: 0 when recovered. */
  int (*recover)(void* context);
  /* Suction on (1) or off (0). */
  void (*suction)(void* context, int on);
  /* Whether the cup holds vacuum on a part. */
  int (*vacuum)(void* context);
} dbt_standin_plant;

/* Installs the plant (copied); NULL removes it. */
void dbt_standin_install(const dbt_standin_plant* plant);

#ifdef __cplusplus
}
#endif

#endif
