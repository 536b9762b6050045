/* Replay board: a gimbal_hal whose sensors and set-point come from recorded samples instead of
 * SPI IMUs and encoders (for the emulated-board test, tests/hil.py). Portable C99: the same file
 * is the board layer of the Cortex-M4F test image (hil/main_replay.c) and of the host reference
 * (hil/replay_host.c), so both run gimbal_app_tick on the same HAL code.
 *
 * The MAVLink link is a pair of byte queues, as a UART driver's receive interrupt (or DMA) and
 * transmit DMA would keep them: the caller puts the bytes received before a tick into the
 * receive queue (board_replay_rx_put: the M4 image from USART1, the host reference from a file)
 * and takes the tick's transmitted bytes after it (board_replay_tx_take). */
#ifndef BOARD_REPLAY_H
#define BOARD_REPLAY_H

#include <stdint.h>

#include "board.h"

/* One tick of canned data: 28 little-endian 32-bit words, no padding (tests/hil.py RECORD). */
typedef struct {
  gimbal_real omega0[3], acc0[3]; /* IMU0: gyro [rad/s], specific force [m/s^2], frame 0 */
  gimbal_real omega3[3], acc3[3]; /* IMU3: the same, frame 3 */
  gimbal_real q[3];               /* encoders [rad] */
  gimbal_real r3d[4], omega3d[3]; /* a direct set-point */
  uint32_t fail;                  /* REPLAY_FAIL_*: these HAL reads report failure this tick */
  gimbal_real joystick[3];        /* the operator: joystick, mode, command bits */
  uint32_t mode, command;
  uint32_t link;                  /* REPLAY_LINK_UP, and the bytes of the link's stream that
                                     arrive before this tick (REPLAY_LINK_BYTES) */
} replay_record;

#define REPLAY_RECORD_BYTES 116u
#define REPLAY_FAIL_ENCODERS (1u << 0)
#define REPLAY_FAIL_IMU0     (1u << 1)
#define REPLAY_FAIL_IMU3     (1u << 2)
#define REPLAY_FAIL_SETPOINT (1u << 3) /* no direct set-point: the generator's */
#define REPLAY_FAIL_OPERATOR (1u << 4)
#define REPLAY_LINK_UP (1u << 31)   /* the MAVLink link is connected this tick */
#define REPLAY_LINK_BYTES 0xFFFFu
#define REPLAY_RX_QUEUE 1024u       /* bytes */
#define REPLAY_TX_QUEUE 512u        /* bytes per tick (the device sends at most one frame) */

/* the record the next gimbal_app_tick reads (board_hal's callbacks read it); it connects the
 * link's callbacks in hal, or leaves them NULL (no link) */
void board_replay_set(gimbal_hal *hal, const replay_record *r);
/* a byte received on the link: 0, or -1 when the receive queue is full (the byte is lost) */
int board_replay_rx_put(uint8_t byte);
/* the bytes written on the link since the last call (at most cap): their number */
uint32_t board_replay_tx_take(uint8_t *buf, uint32_t cap);
/* the torques of the last write_torques call */
const gimbal_real *board_replay_torques(void);
/* One output line, "t TICK TAU0 TAU1 TAU2 STATUS COUNTS TX\n", every field lower-case hex (the
 * torques as their IEEE-754 bit patterns, so nothing is lost in printing; TX the bytes the tick
 * wrote on the link); buf holds >= REPLAY_LINE_MAX chars. Returns the length. */
#define REPLAY_LINE_MAX 72u
unsigned board_replay_line(char *buf, uint32_t tick, const gimbal_real tau[3], uint32_t status,
                           uint32_t counts, uint32_t tx);
/* "WORD" as 8 hex digits at buf, returns buf + 8 */
char *board_replay_hex(char *buf, uint32_t word);

#endif /* BOARD_REPLAY_H */
