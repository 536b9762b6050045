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

/* the operator's controls (buttons, a joystick): none on the stub, the mode LOCK */
static int rd_op(void *c, gimbal_follow_input *in) {
  (void)c;
  in->joystick[0] = in->joystick[1] = in->joystick[2] = 0.0f;
  in->mode = GIMBAL_FOLLOW_MODE_LOCK;
  in->command = 0u;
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
  hal->read_operator = rd_op;
  hal->read_setpoint = 0; /* the generator's set-point */
  hal->link_read = 0;     /* no MAVLink link on the stub */
  hal->link_write = 0;
  hal->write_torques = wr_tau;
}
