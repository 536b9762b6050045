/* gimbalgen firmware: the 1 kHz application tick around the generated estimator and controller. */
#ifndef GIMBAL_APP_H
#define GIMBAL_APP_H

#include <stdint.h>

#include "gimbal.h"
#include "gimbal_hal.h"

/* This firmware was written against this API of the generated code. */
#define GIMBAL_APP_EXPECTS_ABI 11
#if GIMBALGEN_ABI_VERSION != GIMBAL_APP_EXPECTS_ABI
#error "generated/ comes from another gimbalgen ABI version: regenerate or update firmware_c"
#endif

/* The tick's own flags, above the generated GIMBAL_* bits. */
#define GIMBAL_APP_READY_TIMEOUT (1u << 28) /* NOT_READY for warmup_time and GIMBAL_APP_READY_GRACE
                                            * ticks more: the sensors do not deliver a tilt */
#define GIMBAL_APP_SENSOR_FAULT (1u << 29) /* a HAL read failed: that sensor marked invalid */
#define GIMBAL_APP_SETPOINT_FAULT (1u << 30) /* no set-point: torques zeroed */
#define GIMBAL_APP_STARTED      (1u << 31) /* this tick initialised the estimator */

/* Ticks beyond warmup_time that the power-up may take: invalid samples are not averaged, and a
 * shaken handle or a lying accelerometer (a mean specific force off g) starts it again. */
#define GIMBAL_APP_READY_GRACE 2000u

typedef struct {
  gimbal_params params;      /* runtime parameters (gimbal_params_default at init) */
  gimbal_state state;        /* estimator state (MEKF, joint-rate differentiator) */
  uint32_t started;
  uint32_t ticks;            /* ticks run */
  uint32_t not_ready;        /* consecutive ticks NOT_READY (GIMBAL_APP_READY_TIMEOUT) */
  gimbal_sensors sensors;    /* last samples (for telemetry) */
  gimbal_setpoint setpoint;
  gimbal_ctrl_output out;    /* last controller output */
} gimbal_app;

void gimbal_app_init(gimbal_app *app);
/* One tick: read the sensors (a failed read clears that sensor's valid bit), run gimbal_step
 * (estimator, then controller), write torques. Returns the status word. */
uint32_t gimbal_app_tick(gimbal_app *app, const gimbal_hal *hal);

#endif /* GIMBAL_APP_H */
