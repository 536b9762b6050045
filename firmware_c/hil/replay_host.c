/* Host reference of the test image (hil/main_replay.c): the same board layer and application
 * tick, compiled for the host (the host float build of firmware_c), on the same replay file,
 * printing the same lines (with 0 for the SysTick counts):
 *
 *   replay_host REPLAY [LINK_IN LINK_OUT]
 *
 * LINK_IN: the link's received bytes, taken as the records say (as the image takes them from
 * USART1); LINK_OUT: the bytes the ticks wrote on the link. */
#include <stdio.h>

#include "board_replay.h"
#include "gimbal_app.h"

static gimbal_app g_app;

static int take(FILE *in, uint32_t n) {
  for (; n != 0u; --n) {
    const int c = in != NULL ? fgetc(in) : EOF;
    if (c == EOF || board_replay_rx_put((uint8_t)c) != 0) return -1;
  }
  return 0;
}

int main(int argc, char **argv) {
  gimbal_hal hal;
  replay_record rec;
  char line[REPLAY_LINE_MAX];
  uint8_t tx[REPLAY_TX_QUEUE];
  uint32_t tick = 0;
  FILE *f, *in = NULL, *out = NULL;
  if ((argc != 2 && argc != 4) || (f = fopen(argv[1], "rb")) == NULL ||
      (argc == 4 && ((in = fopen(argv[2], "rb")) == NULL || (out = fopen(argv[3], "wb")) == NULL))) {
    fprintf(stderr, "usage: replay_host REPLAY [LINK_IN LINK_OUT] (readable; LINK_OUT writable)\n");
    return 2;
  }
  board_hal(&hal);
  gimbal_app_init(&g_app);
  printf("c 00000000 00000000\n");
  while (fread(&rec, sizeof rec, 1, f) == 1) {
    uint32_t status, n;
    board_replay_set(&hal, &rec);
    if (take(in, rec.link & REPLAY_LINK_BYTES) != 0) {
      fprintf(stderr, "replay_host: the link's input ends early (tick %lu)\n", (unsigned long)tick);
      return 1;
    }
    status = gimbal_app_tick(&g_app, &hal);
    n = board_replay_tx_take(tx, sizeof tx);
    if (out != NULL && fwrite(tx, 1, n, out) != n) return 1;
    board_replay_line(line, tick++, board_replay_torques(), status, 0, n);
    fputs(line, stdout);
  }
  fclose(f);
  if (in != NULL) fclose(in);
  if (out != NULL && fclose(out) != 0) return 1;
  printf("e %08lx %08lx %08lx %08lx %08lx\n", (unsigned long)tick,
         (unsigned long)g_app.mav.rx_frames, (unsigned long)g_app.mav.rx_bad_crc,
         (unsigned long)g_app.mav.rx_skipped, (unsigned long)g_app.mav.rx_rejected);
  return 0;
}
