#include "gimbal_app.h"

#include <string.h>

void gimbal_app_init(gimbal_app *app) {
  gimbal_params_default(&app->params);
  app->started = 0;
  app->ticks = 0;
  app->not_ready = 0;
  app->ident_request = 0;
  app->identifying = 0;
  app->ident_status = 0;
  gimbal_follow_params_default(&app->follow_params);
  memset(&app->operator_in, 0, sizeof app->operator_in);
  app->operator_in.mode = GIMBAL_FOLLOW_MODE_LOCK;
  app->est_ok = 0;
  app->follow_on = 0;
  app->follow_status = 0;
  gimbal_mav_init(&app->mav, 1u);
  app->ms = 0;
  app->ms_frac = 0;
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
  if ((status & GIMBAL_MEKF_NOT_READY) == 0u) {
    app->not_ready = 0;
    return status;
  }
  app->not_ready++;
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
      app->ident_result.status = app->ident_status;   /* no earlier run's WRITTEN left */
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
    app->started = 0;                 /* the estimator starts again from the next sample, */
    app->est_ok = 0;                  /* and the generator from its first estimate */
    status |= GIMBAL_APP_IDENT_END;
  }
  return status;
}

/* The tick's set-point into app->setpoint: the HAL's if it gives one, else the generator's on
 * the operator's input and the last tick's estimate (started from that estimate, at rest: the
 * first set-point is where the camera is). Returns 0 when there is none yet. */
static int setpoint_tick(gimbal_app *app, const gimbal_hal *hal) {
  gimbal_follow_input *in = &app->operator_in;
  const uint32_t mode = in->mode;
  uint32_t fs = 0u;
  int i;
  if (hal->read_setpoint != 0 &&
      hal->read_setpoint(hal->ctx, app->setpoint.r3d, app->setpoint.omega3d) == 0) {
    app->follow_on = 0;
    app->follow_status = GIMBAL_APP_FOLLOW_DIRECT;
    return 1;
  }
  in->command = 0u;                   /* edges: only this tick's (a link's EXT_NEW included) */
  if (hal->read_operator(hal->ctx, in) != 0) {
    in->mode = mode;
    in->command = 0u;
    for (i = 0; i < 3; ++i) in->joystick[i] = 0;
    fs |= GIMBAL_APP_FOLLOW_READ_FAULT;
  }
  if (hal->link_read != 0) gimbal_mav_operator(&app->mav, in);   /* the MAVLink target */
  if (!app->est_ok) {
    app->follow_on = 0;
    app->follow_status = fs | GIMBAL_APP_FOLLOW_WAIT;
    return 0;
  }
  for (i = 0; i < 4; ++i) {
    in->r0[i] = app->est.r0[i];
    in->r3[i] = app->est.r3[i];
  }
  if (!app->follow_on) {
    gimbal_follow_init(&app->follow, in);
    app->follow_on = 1;
  }
  app->follow_status = fs | gimbal_follow_step(&app->follow, &app->follow_params, in,
                                               &app->setpoint);
  return 1;
}

/* The device's clock, and the link's bytes of this tick into it (at most LINK_READS
 * reads). */
#define LINK_READS 4
static void link_rx(gimbal_app *app, const gimbal_hal *hal) {
  uint8_t buf[64];
  int k;
  app->ms_frac += 1000u;            /* the device's clock */
  while (app->ms_frac >= GIMBAL_TICK_HZ) {
    app->ms_frac -= GIMBAL_TICK_HZ;
    app->ms++;
  }
  for (k = 0; k < LINK_READS; ++k) {
    const size_t n = hal->link_read(hal->ctx, buf, sizeof buf);
    if (n == 0u) break;
    gimbal_mav_rx(&app->mav, buf, n < sizeof buf ? n : sizeof buf);
  }
}

/* The device's frame due this tick, if any. */
static void link_tx(gimbal_app *app, const gimbal_hal *hal, uint32_t status) {
  gimbal_mav_report r;
  uint8_t buf[GIMBAL_MAV_TX_MAX];
  size_t n;
  if (!gimbal_mav_tx_due(&app->mav, app->ms)) return;
  if (gimbal_follow_report(&app->est, r.q, r.rate, &r.delta_yaw) != 0u || !app->est_ok) {
    r.q[0] = 1;
    r.q[1] = r.q[2] = r.q[3] = r.rate[0] = r.rate[1] = r.rate[2] = r.delta_yaw = 0;
  }
  r.status = status;
  r.follow_status = app->follow_status;
  r.mode = app->operator_in.mode;
  r.ready = (uint8_t)(app->est_ok != 0u);
  r.calibrating = (uint8_t)(app->identifying != 0u || app->ident_request != 0u);
  r.pitch_min = app->follow_params.pitch_limits[0];
  r.pitch_max = app->follow_params.pitch_limits[1];
  n = gimbal_mav_tx(&app->mav, app->ms, &r, buf, sizeof buf);
  if (n != 0u) hal->link_write(hal->ctx, buf, n);
}

static uint32_t tick_body(gimbal_app *app, const gimbal_hal *hal) {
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
    app->est_ok = 0;
    app->out.status = ident_tick(app, hal, status);
    return app->out.status;
  }
  if (!app->started && gimbal_state_init(&app->state, &app->params, s) == 0u) {
    app->started = 1;                 /* bad parameters: retried on the next tick */
    app->est_ok = 0;
    status |= GIMBAL_APP_STARTED;
  }
  if (setpoint_tick(app, hal)) {
    status |= (uint32_t)gimbal_step_est(&app->state, &app->params, s, &app->setpoint, &app->out,
                                        &app->est);
    hal->write_torques(hal->ctx, app->out.tau);
  } else {                            /* the estimator alone; no torque without a set-point */
    status |= (uint32_t)gimbal_mekf_step(&app->state, &app->params, s, &app->est);
    zero_torque(app, hal);
  }
  /* an estimate to start the generator from: the running estimator's, once READY (a
   * re-initialisation's warm-up stops the generator; it starts again from the new estimate) */
  app->est_ok = app->started && (app->est.status & GIMBAL_MEKF_NOT_READY) == 0u;
  if ((app->follow_status & GIMBAL_APP_FOLLOW_FAULTS) != 0u) status |= GIMBAL_APP_SETPOINT_FAULT;
  status = ready_watch(app, status);
  app->out.status = status;
  return status;
}

uint32_t gimbal_app_tick(gimbal_app *app, const gimbal_hal *hal) {
  uint32_t status;
  if (hal->link_read != 0) link_rx(app, hal);
  status = tick_body(app, hal);
  if (hal->link_read != 0 && hal->link_write != 0) link_tx(app, hal, status);
  return status;
}
