#include "gimbal_app.h"

void gimbal_app_init(gimbal_app *app) {
  gimbal_params_default(&app->params);
  app->started = 0;
  app->ticks = 0;
  app->not_ready = 0;
  app->ident_request = 0;
  app->identifying = 0;
  app->ident_status = 0;
}

void gimbal_app_request_ident(gimbal_app *app) { app->ident_request = 1u; }

static void zero_torque(gimbal_app *app, const gimbal_hal *hal) {
  int i;
  for (i = 0; i < 3; ++i) app->out.tau[i] = app->out.tau_ff[i] = app->out.tau_fb[i] = 0;
  hal->write_torques(hal->ctx, app->out.tau);
}

/* No torque until READY; NOT_READY longer than warmup_time and the grace (a power-up, or one
 * after a re-initialisation from a sample without a tilt): say why. */
static uint32_t ready_watch(gimbal_app *app, uint32_t status) {
  app->not_ready = (status & GIMBAL_MEKF_NOT_READY) ? app->not_ready + 1u : 0u;
  if ((gimbal_real)app->not_ready >
      app->params.warmup_time * (gimbal_real)GIMBAL_TICK_HZ + (gimbal_real)GIMBAL_APP_READY_GRACE)
    status |= GIMBAL_APP_READY_TIMEOUT;
  return status;
}

#define IDENT_OVER (GIMBAL_IDENT_DONE | GIMBAL_IDENT_MOVED | GIMBAL_IDENT_SENSOR | \
                    GIMBAL_IDENT_TRACKING | GIMBAL_IDENT_CORRUPT)

/* The identification's tick in place of gimbal_step: started on the tick after the request,
 * finished (and the estimator re-initialised) when it is over. */
static uint32_t ident_tick(gimbal_app *app, const gimbal_hal *hal, uint32_t status) {
  if (!app->identifying) {
    app->ident_request = 0;
    app->ident_status = gimbal_ident_start(&app->ident, &app->params, &app->sensors);
    if (app->ident_status != 0u) {    /* bad parameters or no encoders: not started */
      zero_torque(app, hal);
      return status | GIMBAL_APP_IDENTIFYING | GIMBAL_APP_IDENT_END;
    }
    app->identifying = 1;
  }
  app->ident_status = gimbal_ident_step(&app->ident, &app->params, &app->sensors, &app->out);
  hal->write_torques(hal->ctx, app->out.tau);
  status |= GIMBAL_APP_IDENTIFYING;
  if ((app->ident_status & IDENT_OVER) != 0u) {
    app->ident_status |= gimbal_ident_finish(&app->ident, &app->params, &app->ident_result);
    app->identifying = 0;
    app->started = 0;                 /* the estimator starts again from the next sample */
    status |= GIMBAL_APP_IDENT_END;
  }
  return status;
}

uint32_t gimbal_app_tick(gimbal_app *app, const gimbal_hal *hal) {
  gimbal_sensors *s = &app->sensors;
  uint32_t status = 0;
  app->ticks++;
  s->valid = GIMBAL_VALID_ALL;
  if (hal->read_encoders(hal->ctx, s->q) != 0) s->valid &= ~GIMBAL_VALID_Q;
  if (hal->read_imu0(hal->ctx, s->omega0, s->acc0) != 0)
    s->valid &= ~(GIMBAL_VALID_OMEGA0 | GIMBAL_VALID_ACC0);
  if (hal->read_imu3(hal->ctx, s->omega3, s->acc3) != 0)
    s->valid &= ~(GIMBAL_VALID_OMEGA3 | GIMBAL_VALID_ACC3);
  if (s->valid != GIMBAL_VALID_ALL) status |= GIMBAL_APP_SENSOR_FAULT;
  if (app->ident_request || app->identifying) {
    app->out.status = ident_tick(app, hal, status);
    return app->out.status;
  }
  if (!app->started && gimbal_state_init(&app->state, &app->params, s) == 0u) {
    app->started = 1;                 /* bad parameters: retried on the next tick */
    status |= GIMBAL_APP_STARTED;
  }
  if (hal->read_setpoint(hal->ctx, app->setpoint.r3d, app->setpoint.omega3d) != 0) {
    gimbal_mekf_output est;
    status |= (uint32_t)gimbal_mekf_step(&app->state, &app->params, s, &est);
    zero_torque(app, hal);
    app->out.status = ready_watch(app, status) | GIMBAL_APP_SETPOINT_FAULT;
    return app->out.status;
  }
  status |= (uint32_t)gimbal_step(&app->state, &app->params, s, &app->setpoint, &app->out);
  status = ready_watch(app, status);
  hal->write_torques(hal->ctx, app->out.tau);
  app->out.status = status;
  return status;
}
