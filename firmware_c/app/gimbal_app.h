/* gimbalgen firmware: the 1 kHz application tick around the generated estimator and controller. */
#ifndef GIMBAL_APP_H
#define GIMBAL_APP_H

#include <stdint.h>

#include "gimbal.h"
#include "gimbal_hal.h"
#include "gimbal_mav.h"

/* This firmware was written against this API of the generated code. */
#define GIMBAL_APP_EXPECTS_ABI 17
#if GIMBALGEN_ABI_VERSION != GIMBAL_APP_EXPECTS_ABI
#error "generated/ comes from another gimbalgen ABI version: regenerate or update firmware_c"
#endif

/* The tick's own flags, above the generated GIMBAL_* bits (6 and 7 are free in the status word). */
#define GIMBAL_APP_IDENTIFYING  (1u << 6)  /* the camera identification ran this tick instead of
                                            * gimbal_step: app->ident_status says how it goes */
#define GIMBAL_APP_IDENT_END    (1u << 7)  /* it ended this tick: app->ident_result holds the
                                            * fit; the estimator starts again on the next tick */
#define GIMBAL_APP_READY_TIMEOUT (1u << 28) /* NOT_READY for warmup_time and GIMBAL_APP_READY_GRACE
                                            * ticks more: the sensors do not deliver a tilt */
#define GIMBAL_APP_SENSOR_FAULT (1u << 29) /* a HAL read failed: that sensor marked invalid */
#define GIMBAL_APP_SETPOINT_FAULT (1u << 30) /* the set-point side needs a look: app->follow_status
                                            * says what (the operator read failed, or the
                                            * generator flagged its input, state or parameters) */
#define GIMBAL_APP_STARTED      (1u << 31) /* this tick initialised the estimator
                                            * (gimbal_state_init accepted the parameters) */

/* Ticks beyond warmup_time that the power-up may take: invalid samples are not averaged, and a
 * shaken handle or a lying accelerometer (a mean specific force off g) starts it again. */
#define GIMBAL_APP_READY_GRACE 2000u

/* app->follow_status: the generator's GIMBAL_FOLLOW_* flags (bits 0-9) of the tick, and these */
#define GIMBAL_APP_FOLLOW_READ_FAULT (1u << 16) /* read_operator failed: the last mode kept, no
                                                 * joystick, no command */
#define GIMBAL_APP_FOLLOW_WAIT       (1u << 17) /* no set-point yet: the generator starts from the
                                                 * estimate of the first tick READY; torques
                                                 * zeroed */
#define GIMBAL_APP_FOLLOW_DIRECT     (1u << 18) /* read_setpoint gave the set-point: the generator
                                                 * stopped (it starts again from the estimate) */
/* the follow_status bits that raise GIMBAL_APP_SETPOINT_FAULT */
#define GIMBAL_APP_FOLLOW_FAULTS (GIMBAL_APP_FOLLOW_READ_FAULT | GIMBAL_FOLLOW_BAD_INPUT | \
                                  GIMBAL_FOLLOW_MODE_INVALID | GIMBAL_FOLLOW_CORRUPT | \
                                  GIMBAL_FOLLOW_BAD_PARAMS)

typedef struct {
  gimbal_params params;      /* runtime parameters (gimbal_params_default at init) */
  gimbal_state state;        /* estimator state (MEKF, joint-rate differentiator) */
  uint32_t started;
  uint32_t ticks;            /* ticks run */
  uint32_t not_ready;        /* consecutive ticks NOT_READY (GIMBAL_APP_READY_TIMEOUT) */
  gimbal_sensors sensors;    /* last samples (for telemetry) */
  gimbal_setpoint setpoint;   /* the tick's set-point (the generator's or the HAL's) */
  gimbal_follow_params follow_params; /* the generator's runtime parameters ([follow] at init) */
  gimbal_follow_state follow; /* its state */
  gimbal_follow_input operator_in;   /* the operator's last input (read_operator) */
  gimbal_mekf_output est;    /* the last tick's estimate: the generator's r0 and r3 */
  uint32_t est_ok;           /* 1 when est is an estimate (READY, of the running estimator) */
  uint32_t follow_on;        /* 1 while the generator runs */
  uint32_t follow_status;    /* GIMBAL_FOLLOW_* and GIMBAL_APP_FOLLOW_* flags of the tick */
  gimbal_mav mav;            /* the MAVLink gimbal device (with the HAL's link_read/write) */
  uint32_t ms;               /* the device's clock: milliseconds of ticks with a link [ms] */
  uint32_t ms_frac;          /* the tick's remainder of a millisecond [1/GIMBAL_TICK_HZ ms] */
  gimbal_ctrl_output out;    /* last controller output */
  uint32_t ident_request;    /* set by gimbal_app_request_ident, taken by the next tick */
  uint32_t identifying;      /* 1 while the identification runs */
  uint32_t ident_status;     /* its GIMBAL_IDENT_* flags (of the last run, after it ended) */
  gimbal_ident_state ident;  /* its state */
  gimbal_ident_result ident_result;   /* the last run's fit */
} gimbal_app;

void gimbal_app_init(gimbal_app *app);
/* The operator's command (a button, a serial command): identify the camera on the gimbal
 * (docs/identification.md). Put the handle down or hold it still first. From the next tick on,
 * the identification drives the joints instead of gimbal_step; when it ends (GIMBAL_APP_IDENT_END:
 * done, aborted or refused), the camera it found is in app->params if ident_result.status has
 * GIMBAL_IDENT_WRITTEN, and the estimator starts again. */
void gimbal_app_request_ident(gimbal_app *app);
/* One tick: read the sensors (a failed read clears that sensor's valid bit); the set-point from
 * the HAL's read_setpoint if it gives one, else from the generator (gimbal_follow_step on the
 * operator's input and the last tick's estimate); gimbal_step (estimator, then controller); write
 * torques. Returns the status word; app->follow_status says how the set-point came about. */
uint32_t gimbal_app_tick(gimbal_app *app, const gimbal_hal *hal);

#endif /* GIMBAL_APP_H */
