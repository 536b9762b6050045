/* Stub board HAL for the Cortex-M4F build: where a real board reads its SPI IMUs and encoders
 * and writes its motor drivers. Values here are a level, still gimbal. */
#include "board.h"

static int rd_enc(void *c, gimbal_real q[3]) {
  (void)c;
  q[0] = q[1] = q[2] = 0.0f;
  return 0;
}

static int rd_imu0(void *c, gimbal_real w[3], gimbal_real a[3]) {
  (void)c;
  w[0] = w[1] = w[2] = 0.0f;
  a[0] = -9.81f; /* at the nominal attitude (theta = pi/2) x0 points down: +g reads along -x0 */
  a[1] = a[2] = 0.0f;
  return 0;
}

static int rd_imu3(void *c, gimbal_real w[3], gimbal_real a[3]) {
  (void)c;
  w[0] = w[1] = w[2] = 0.0f;
  a[0] = -9.81f;
  a[1] = a[2] = 0.0f;
  return 0;
}

static int rd_sp(void *c, gimbal_real r3d[4], gimbal_real w3d[3]) {
  (void)c;
  r3d[0] = 0.70710678f;
  r3d[1] = 0.0f;
  r3d[2] = 0.70710678f;
  r3d[3] = 0.0f;
  w3d[0] = w3d[1] = w3d[2] = 0.0f;
  return 0;
}

static volatile gimbal_real g_tau_out[3]; /* stands in for the motor-driver registers */

static void wr_tau(void *c, const gimbal_real tau[3]) {
  (void)c;
  g_tau_out[0] = tau[0];
  g_tau_out[1] = tau[1];
  g_tau_out[2] = tau[2];
}

void board_hal(gimbal_hal *hal) {
  hal->ctx = 0;
  hal->read_encoders = rd_enc;
  hal->read_imu0 = rd_imu0;
  hal->read_imu3 = rd_imu3;
  hal->read_setpoint = rd_sp;
  hal->write_torques = wr_tau;
}
