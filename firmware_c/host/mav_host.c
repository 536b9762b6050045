/* The firmware's host build with its MAVLink link on a serial device (a pty in the tests:
 * tests/test_mavlink_pty.py), ticking at 1 kHz of wall time:
 *
 *   mav_host DEVICE TICKS Q0 Q1 Q2 OMEGA0(3) ACC0(3) OMEGA3(3) ACC3(3)
 *
 * The sensors read the one still sample given, with a small uniform noise (a frozen sensor is a
 * fault to the estimator): a gimbal that does not move. The set-point is the generator's, the
 * torques are computed and dropped. Every 10 ticks a line goes to stdout:
 *   ms status follow_status r3d(4) omega3d(3) tau(3) rx_frames rx_bad_crc rx_skipped rx_rejected
 * POSIX (termios, clock_nanosleep): a host tool, not firmware. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "gimbal_app.h"

typedef struct {
  gimbal_real q[3], omega0[3], acc0[3], omega3[3], acc3[3];
  int fd;
  unsigned long dropped;   /* bytes the device could not take */
  uint32_t noise;          /* xorshift32 state */
} board;

#define GYRO_NOISE 2e-4f   /* rad/s, uniform +- */
#define ACC_NOISE 2e-3f    /* m/s^2 */
#define ENC_NOISE 2e-5f    /* rad */

static gimbal_real noisy(board *b, gimbal_real v, float amp) {
  b->noise ^= b->noise << 13;
  b->noise ^= b->noise >> 17;
  b->noise ^= b->noise << 5;
  return v + (gimbal_real)(amp * ((float)(b->noise >> 8) / 8388608.0f - 1.0f));
}

static void copy3(board *b, gimbal_real *d, const gimbal_real *s, float amp) {
  int i;
  for (i = 0; i < 3; ++i) d[i] = noisy(b, s[i], amp);
}

static int rd_enc(void *c, gimbal_real q[3]) {
  board *b = (board *)c;
  copy3(b, q, b->q, ENC_NOISE);
  return 0;
}

static int rd_imu0(void *c, gimbal_real w[3], gimbal_real a[3]) {
  board *b = (board *)c;
  copy3(b, w, b->omega0, GYRO_NOISE);
  copy3(b, a, b->acc0, ACC_NOISE);
  return 0;
}

static int rd_imu3(void *c, gimbal_real w[3], gimbal_real a[3]) {
  board *b = (board *)c;
  copy3(b, w, b->omega3, GYRO_NOISE);
  copy3(b, a, b->acc3, ACC_NOISE);
  return 0;
}

static int rd_op(void *c, gimbal_follow_input *in) {
  (void)c;
  in->joystick[0] = in->joystick[1] = in->joystick[2] = 0;
  in->mode = GIMBAL_FOLLOW_MODE_LOCK;
  in->command = 0u;
  return 0;
}

static void wr_tau(void *c, const gimbal_real tau[3]) {
  (void)c;
  (void)tau;
}

static size_t link_rd(void *c, uint8_t *buf, size_t cap) {
  const ssize_t n = read(((board *)c)->fd, buf, cap);
  return n > 0 ? (size_t)n : 0u;
}

static void link_wr(void *c, const uint8_t *buf, size_t n) {
  board *b = (board *)c;
  size_t done = 0;
  while (done < n) {
    const ssize_t k = write(b->fd, buf + done, n - done);
    if (k <= 0) {
      if (k < 0 && errno == EINTR) continue;
      b->dropped += (unsigned long)(n - done);
      return;
    }
    done += (size_t)k;
  }
}

static int open_raw(const char *path) {
  struct termios t;
  const int fd = open(path, O_RDWR | O_NOCTTY | O_NONBLOCK);
  if (fd < 0 || tcgetattr(fd, &t) != 0) return -1;
  t.c_iflag &= ~(tcflag_t)(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON);
  t.c_oflag &= ~(tcflag_t)OPOST;
  t.c_lflag &= ~(tcflag_t)(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
  t.c_cflag &= ~(tcflag_t)(CSIZE | PARENB);
  t.c_cflag |= CS8;
  t.c_cc[VMIN] = 0;
  t.c_cc[VTIME] = 0;
  if (tcsetattr(fd, TCSANOW, &t) != 0) return -1;
  return fd;
}

static gimbal_app g_app;

int main(int argc, char **argv) {
  board b;
  gimbal_hal hal;
  gimbal_real *fields[5];
  struct timespec next;
  long ticks, k;
  int i, j;
  if (argc != 18) {
    fprintf(stderr, "usage: %s DEVICE TICKS q(3) omega0(3) acc0(3) omega3(3) acc3(3)\n", argv[0]);
    return 2;
  }
  fields[0] = b.q;
  fields[1] = b.omega0;
  fields[2] = b.acc0;
  fields[3] = b.omega3;
  fields[4] = b.acc3;
  for (i = 0; i < 5; ++i)
    for (j = 0; j < 3; ++j) fields[i][j] = (gimbal_real)strtod(argv[3 + 3 * i + j], 0);
  ticks = strtol(argv[2], 0, 10);
  b.dropped = 0;
  b.noise = 2463534242u;
  b.fd = open_raw(argv[1]);
  if (b.fd < 0) {
    perror(argv[1]);
    return 1;
  }
  hal.ctx = &b;
  hal.read_encoders = rd_enc;
  hal.read_imu0 = rd_imu0;
  hal.read_imu3 = rd_imu3;
  hal.read_operator = rd_op;
  hal.read_setpoint = 0;
  hal.link_read = link_rd;
  hal.link_write = link_wr;
  hal.write_torques = wr_tau;
  gimbal_app_init(&g_app);
  clock_gettime(CLOCK_MONOTONIC, &next);
  for (k = 0; k < ticks; ++k) {
    const uint32_t status = gimbal_app_tick(&g_app, &hal);
    if (k % 10 == 0) {
      const gimbal_setpoint *sp = &g_app.setpoint;
      const gimbal_mav *m = &g_app.mav;
      printf("%lu %lu %lu %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.6g %.6g %.6g %lu %lu %lu %lu\n",
             (unsigned long)g_app.ms, (unsigned long)status, (unsigned long)g_app.follow_status,
             (double)sp->r3d[0], (double)sp->r3d[1], (double)sp->r3d[2], (double)sp->r3d[3],
             (double)sp->omega3d[0], (double)sp->omega3d[1], (double)sp->omega3d[2],
             (double)g_app.out.tau[0], (double)g_app.out.tau[1], (double)g_app.out.tau[2],
             (unsigned long)m->rx_frames, (unsigned long)m->rx_bad_crc,
             (unsigned long)m->rx_skipped, (unsigned long)m->rx_rejected);
      fflush(stdout);
    }
    next.tv_nsec += 1000000L;
    if (next.tv_nsec >= 1000000000L) {
      next.tv_nsec -= 1000000000L;
      next.tv_sec += 1;
    }
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, 0) == EINTR) {
    }
  }
  close(b.fd);
  if (b.dropped != 0u) fprintf(stderr, "mav_host: %lu bytes not written\n", b.dropped);
  return 0;
}
