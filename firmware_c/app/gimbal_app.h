/* gimbalgen firmware: the 1 kHz application tick around the generated controller. */
#ifndef GIMBAL_APP_H
#define GIMBAL_APP_H

#include <stdint.h>

#include "gimbal.h"
#include "gimbal_hal.h"

/* This firmware was written against this API of the generated code. */
#define GIMBAL_APP_EXPECTS_ABI 1
#if GIMBALGEN_ABI_VERSION != GIMBAL_APP_EXPECTS_ABI
#error "generated/ comes from another gimbalgen ABI version: regenerate or update firmware_c"
#endif

/* The tick's own flags, above the controller's GIMBAL_STATUS_* bits. */
#define GIMBAL_APP_SENSOR_FAULT (1u << 16) /* a HAL read failed: torques zeroed */
#define GIMBAL_APP_FIRST_TICK   (1u << 17) /* no previous encoder sample: rates taken as zero */

typedef struct {
  gimbal_params params;      /* runtime parameters (gimbal_params_default at init) */
  gimbal_real q_prev[3];     /* last encoder sample, for the joint rates [rad] */
  gimbal_real Ts;            /* tick period [s] */
  uint32_t ticks;            /* ticks run */
  uint32_t have_prev;
  gimbal_ctrl_input in;      /* last controller input (for telemetry) */
  gimbal_ctrl_output out;    /* last controller output */
} gimbal_app;

void gimbal_app_init(gimbal_app *app, gimbal_real Ts);
/* One tick: read sensors, joint rates by a backward difference of the encoders,
 * run gimbal_ctrl_step, write torques. Returns the status word. */
uint32_t gimbal_app_tick(gimbal_app *app, const gimbal_hal *hal);

#endif /* GIMBAL_APP_H */
