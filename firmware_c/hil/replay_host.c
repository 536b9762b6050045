/* Host reference of the test image (hil/main_replay.c): the same board layer and application
 * tick, compiled for the host (the host float build of firmware_c), on the same replay file
 * (argv[1]), printing the same lines (with 0 for the SysTick counts). */
#include <stdio.h>

#include "board_replay.h"
#include "gimbal_app.h"

static gimbal_app g_app;

int main(int argc, char **argv) {
  gimbal_hal hal;
  replay_record rec;
  char line[64];
  uint32_t tick = 0;
  FILE *f;
  if (argc != 2 || (f = fopen(argv[1], "rb")) == NULL) {
    fprintf(stderr, "usage: replay_host FILE (a readable replay file)\n");
    return 2;
  }
  board_hal(&hal);
  gimbal_app_init(&g_app);
  printf("c 00000000 00000000\n");
  while (fread(&rec, sizeof rec, 1, f) == 1) {
    uint32_t status;
    board_replay_set(&rec);
    status = gimbal_app_tick(&g_app, &hal);
    board_replay_line(line, tick++, board_replay_torques(), status, 0);
    fputs(line, stdout);
  }
  fclose(f);
  printf("e %08lx\n", (unsigned long)tick);
  return 0;
}
