#include "gimbal_app.h"

void gimbal_app_init(gimbal_app *app, gimbal_real Ts) {
  int i;
  gimbal_params_default(&app->params);
  for (i = 0; i < 3; ++i) app->q_prev[i] = 0;
  app->Ts = Ts;
  app->ticks = 0;
  app->have_prev = 0;
}

static void zero_torque(gimbal_app *app, const gimbal_hal *hal) {
  int i;
  for (i = 0; i < 3; ++i) app->out.tau[i] = app->out.tau_ff[i] = app->out.tau_fb[i] = 0;
  hal->write_torques(hal->ctx, app->out.tau);
}

uint32_t gimbal_app_tick(gimbal_app *app, const gimbal_hal *hal) {
  gimbal_ctrl_input *in = &app->in;
  gimbal_real omega0[3], acc3[3];   /* read for the estimator of issue 4; unused here */
  uint32_t status = 0;
  int i;
  app->ticks++;
  if (hal->read_encoders(hal->ctx, in->q) != 0
      || hal->read_imu0(hal->ctx, omega0, in->acc0) != 0
      || hal->read_imu3(hal->ctx, in->omega3, acc3) != 0
      || hal->read_attitude(hal->ctx, in->r0) != 0
      || hal->read_setpoint(hal->ctx, in->r3d, in->omega3d) != 0) {
    app->have_prev = 0;
    zero_torque(app, hal);
    app->out.status = GIMBAL_APP_SENSOR_FAULT;
    return app->out.status;
  }
  /* Joint rates: backward difference of the 18-bit encoders (issue 4 brings a filtered one). */
  for (i = 0; i < 3; ++i) {
    in->dq[i] = app->have_prev ? (in->q[i] - app->q_prev[i]) / app->Ts : 0;
    app->q_prev[i] = in->q[i];
  }
  if (!app->have_prev) status |= GIMBAL_APP_FIRST_TICK;
  app->have_prev = 1;
  status |= (uint32_t)gimbal_ctrl_step(&app->params, in, &app->out);
  hal->write_torques(hal->ctx, app->out.tau);
  app->out.status = status;
  return status;
}
