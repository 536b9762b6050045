/* Replay board (board_replay.h): the HAL reads the current record. */
#include "board_replay.h"

#include <string.h>

typedef char replay_record_has_no_padding[sizeof(replay_record) == REPLAY_RECORD_BYTES ? 1 : -1];

static const replay_record *g_rec;
static gimbal_real g_tau[3]; /* stands in for the motor-driver registers */
static uint8_t g_rx[REPLAY_RX_QUEUE], g_tx[REPLAY_TX_QUEUE];
static uint32_t g_rx_head, g_rx_tail, g_tx_n; /* g_rx: a ring, head - tail bytes queued */

static size_t rd_link(void *c, uint8_t *buf, size_t cap) {
  size_t n = 0;
  (void)c;
  while (n < cap && g_rx_tail != g_rx_head) buf[n++] = g_rx[g_rx_tail++ % REPLAY_RX_QUEUE];
  return n;
}

static void wr_link(void *c, const uint8_t *buf, size_t n) {
  size_t i;
  (void)c;
  for (i = 0; i < n && g_tx_n < REPLAY_TX_QUEUE; ++i) g_tx[g_tx_n++] = buf[i];
}

void board_replay_set(gimbal_hal *hal, const replay_record *r) {
  const int up = (r->link & REPLAY_LINK_UP) != 0u;
  g_rec = r;
  hal->link_read = up ? rd_link : 0;
  hal->link_write = up ? wr_link : 0;
}

int board_replay_rx_put(uint8_t byte) {
  if (g_rx_head - g_rx_tail >= REPLAY_RX_QUEUE) return -1;
  g_rx[g_rx_head++ % REPLAY_RX_QUEUE] = byte;
  return 0;
}

uint32_t board_replay_tx_take(uint8_t *buf, uint32_t cap) {
  uint32_t i, n = g_tx_n < cap ? g_tx_n : cap;
  for (i = 0; i < n; ++i) buf[i] = g_tx[i];
  g_tx_n = 0;
  return n;
}

const gimbal_real *board_replay_torques(void) { return g_tau; }

static void copy3(gimbal_real *dst, const gimbal_real *src) {
  dst[0] = src[0];
  dst[1] = src[1];
  dst[2] = src[2];
}

static int failed(uint32_t bit) { return (g_rec->fail & bit) != 0u; }

static int rd_enc(void *c, gimbal_real q[3]) {
  (void)c;
  copy3(q, g_rec->q);
  return failed(REPLAY_FAIL_ENCODERS);
}

static int rd_imu0(void *c, gimbal_real w[3], gimbal_real a[3]) {
  (void)c;
  copy3(w, g_rec->omega0);
  copy3(a, g_rec->acc0);
  return failed(REPLAY_FAIL_IMU0);
}

static int rd_imu3(void *c, gimbal_real w[3], gimbal_real a[3]) {
  (void)c;
  copy3(w, g_rec->omega3);
  copy3(a, g_rec->acc3);
  return failed(REPLAY_FAIL_IMU3);
}

static int rd_sp(void *c, gimbal_real r3d[4], gimbal_real w3d[3]) {
  (void)c;
  r3d[0] = g_rec->r3d[0];
  r3d[1] = g_rec->r3d[1];
  r3d[2] = g_rec->r3d[2];
  r3d[3] = g_rec->r3d[3];
  copy3(w3d, g_rec->omega3d);
  return failed(REPLAY_FAIL_SETPOINT);
}

static int rd_op(void *c, gimbal_follow_input *in) {
  (void)c;
  copy3(in->joystick, g_rec->joystick);
  in->mode = g_rec->mode;
  in->command = g_rec->command;
  return failed(REPLAY_FAIL_OPERATOR);
}

static void wr_tau(void *c, const gimbal_real tau[3]) {
  (void)c;
  copy3(g_tau, tau);
}

void board_hal(gimbal_hal *hal) {
  hal->ctx = 0;
  hal->read_encoders = rd_enc;
  hal->read_imu0 = rd_imu0;
  hal->read_imu3 = rd_imu3;
  hal->read_operator = rd_op;
  hal->read_setpoint = rd_sp;
  hal->link_read = 0;
  hal->link_write = 0;
  hal->write_torques = wr_tau;
}

char *board_replay_hex(char *buf, uint32_t word) {
  static const char digits[] = "0123456789abcdef";
  int i;
  for (i = 7; i >= 0; --i) {
    buf[i] = digits[word & 0xFu];
    word >>= 4;
  }
  return buf + 8;
}

static uint32_t bits(gimbal_real x) {
  uint32_t u;
  memcpy(&u, &x, sizeof u);
  return u;
}

unsigned board_replay_line(char *buf, uint32_t tick, const gimbal_real tau[3], uint32_t status,
                           uint32_t counts, uint32_t tx) {
  char *p = buf;
  *p++ = 't';
  *p++ = ' ';
  p = board_replay_hex(p, tick);
  *p++ = ' ';
  p = board_replay_hex(p, bits(tau[0]));
  *p++ = ' ';
  p = board_replay_hex(p, bits(tau[1]));
  *p++ = ' ';
  p = board_replay_hex(p, bits(tau[2]));
  *p++ = ' ';
  p = board_replay_hex(p, status);
  *p++ = ' ';
  p = board_replay_hex(p, counts);
  *p++ = ' ';
  p = board_replay_hex(p, tx);
  *p++ = '\n';
  *p = '\0';
  return (unsigned)(p - buf);
}
