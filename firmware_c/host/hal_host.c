#include "hal_host.h"

#include "gimbal_app.h"

static void copy(gimbal_real *dst, const gimbal_real *src, int n) {
  int i;
  for (i = 0; i < n; ++i) dst[i] = src[i];
}

static int rd_enc(void *c, gimbal_real q[3]) {
  hal_host_state *s = (hal_host_state *)c;
  copy(q, s->q, 3);
  return s->fail;
}

static int rd_imu0(void *c, gimbal_real w[3], gimbal_real a[3]) {
  hal_host_state *s = (hal_host_state *)c;
  copy(w, s->omega0, 3);
  copy(a, s->acc0, 3);
  return s->fail;
}

static int rd_imu3(void *c, gimbal_real w[3], gimbal_real a[3]) {
  hal_host_state *s = (hal_host_state *)c;
  copy(w, s->omega3, 3);
  copy(a, s->acc3, 3);
  return s->fail;
}

static int rd_sp(void *c, gimbal_real r3d[4], gimbal_real w3d[3]) {
  hal_host_state *s = (hal_host_state *)c;
  copy(r3d, s->r3d, 4);
  copy(w3d, s->omega3d, 3);
  return s->no_setpoint;
}

static int rd_op(void *c, gimbal_follow_input *in) {
  hal_host_state *s = (hal_host_state *)c;
  copy(in->joystick, s->op.joystick, 3);
  copy(in->ext_q, s->op.ext_q, 4);
  copy(in->ext_rate, s->op.ext_rate, 3);
  in->mode = s->op.mode;
  in->command = s->op.command;
  return s->fail_operator;
}

static void wr_tau(void *c, const gimbal_real tau[3]) {
  hal_host_state *s = (hal_host_state *)c;
  copy(s->tau, tau, 3);
  s->writes++;
}

static size_t link_rd(void *c, uint8_t *buf, size_t cap) {
  hal_host_state *s = (hal_host_state *)c;
  const size_t n = s->link_in_n < cap ? s->link_in_n : cap;
  size_t i;
  for (i = 0; i < n; ++i) buf[i] = s->link_in[i];
  s->link_in += n;
  s->link_in_n -= n;
  return n;
}

static void link_wr(void *c, const uint8_t *buf, size_t n) {
  hal_host_state *s = (hal_host_state *)c;
  size_t i;
  for (i = 0; i < n && s->link_out_n < sizeof s->link_out; ++i)
    s->link_out[s->link_out_n++] = buf[i];
}

void hal_host_init(gimbal_hal *hal, hal_host_state *s) {
  hal->ctx = s;
  hal->read_encoders = rd_enc;
  hal->read_imu0 = rd_imu0;
  hal->read_imu3 = rd_imu3;
  hal->read_operator = rd_op;
  hal->read_setpoint = rd_sp;
  hal->write_torques = wr_tau;
  hal->link_read = s->link_on ? link_rd : 0;
  hal->link_write = s->link_on ? link_wr : 0;
}

unsigned hal_host_tick(void *app, hal_host_state *s) {
  gimbal_hal hal;
  hal_host_init(&hal, s);
  return gimbal_app_tick((gimbal_app *)app, &hal);
}
