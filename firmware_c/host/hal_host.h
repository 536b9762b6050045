/* Host HAL: sensor values come from, and torques go to, plain memory (for tests and demos). */
#ifndef HAL_HOST_H
#define HAL_HOST_H

#include "gimbal_hal.h"

typedef struct {
  gimbal_real q[3], omega0[3], acc0[3], omega3[3], acc3[3], r3d[4], omega3d[3];
  gimbal_follow_input op;   /* the operator's input read_operator hands out (not r0, r3) */
  gimbal_real tau[3];       /* last torque written */
  int fail;                 /* nonzero: every sensor read fails (fault injection) */
  int no_setpoint;          /* nonzero: read_setpoint gives none (the generator's is used) */
  int fail_operator;        /* nonzero: read_operator fails */
  unsigned writes;          /* number of torque writes */
  /* the MAVLink link (link_on nonzero): bytes in, taken by the next tick, and bytes out */
  int link_on;
  const unsigned char *link_in;
  size_t link_in_n;
  unsigned char link_out[4096];
  size_t link_out_n;        /* bytes in link_out (the writes beyond it are dropped) */
} hal_host_state;

void hal_host_init(gimbal_hal *hal, hal_host_state *s);
/* Convenience for tests: init an app, then run one tick on the given state. */
unsigned hal_host_tick(void *app, hal_host_state *s);

#endif /* HAL_HOST_H */
