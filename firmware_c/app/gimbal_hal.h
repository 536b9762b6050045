/* gimbalgen firmware: the hardware abstraction the 1 kHz application tick talks to.
 * A board provides one of these; firmware_c/host/ has a host implementation used by the tests,
 * firmware_c/m4/ a stub board for the Cortex-M4F target. */
#ifndef GIMBAL_HAL_H
#define GIMBAL_HAL_H

#include "gimbal.h"

typedef struct {
  void *ctx;
  /* Raw readings, as gimbal_sensors takes them: the estimator applies the calibration of
   * gimbal_params itself (encoder_zero and encoder_direction, imu0_mounting and imu3_mounting),
   * so a board must not. Each returns 0 on success. */
  /* the encoders' angles [rad] as they count (a single-turn wrap through +-pi is fine) */
  int (*read_encoders)(void *ctx, gimbal_real q[3]);
  /* IMU0 on the handle: gyro [rad/s] and specific force [m/s^2], in the IMU's own axes */
  int (*read_imu0)(void *ctx, gimbal_real omega0[3], gimbal_real acc0[3]);
  /* IMU3 on the camera mount: gyro [rad/s] and specific force [m/s^2], in the IMU's own axes */
  int (*read_imu3)(void *ctx, gimbal_real omega3[3], gimbal_real acc3[3]);
  /* the operator's side of the set-point generator (docs/follow.md): fills joystick, mode,
   * command and, with GIMBAL_FOLLOW_EXT_NEW, ext_q and ext_rate of *in (the tick fills r0 and r3
   * from the estimate). *in keeps the last tick's values, except command, which the tick clears
   * before the call: its bits are this tick's events. Returns 0 on success; on a failure the
   * tick keeps the last mode and takes no joystick and no command (the set-point holds or
   * follows on, never jumps). */
  int (*read_operator)(void *ctx, gimbal_follow_input *in);
  /* optional (NULL: none): a set-point given directly, the desired camera attitude r_{I,d}^3
   * and rate (frame 3), for a motion-control rig or a replay. Returns 0 when it gives one this
   * tick; otherwise the generator's set-point is used, started from the estimate. */
  int (*read_setpoint)(void *ctx, gimbal_real r3d[4], gimbal_real omega3d[3]);
  /* optional (NULL: no MAVLink): the MAVLink link's bytes received since the last call, at
   * most cap of them (returns how many), and bytes to send (the driver queues them); with
   * link_read NULL the device does not run */
  size_t (*link_read)(void *ctx, uint8_t *buf, size_t cap);
  void (*link_write)(void *ctx, const uint8_t *buf, size_t n);
  /* motor torque commands [N m] */
  void (*write_torques)(void *ctx, const gimbal_real tau[3]);
} gimbal_hal;

#endif /* GIMBAL_HAL_H */
