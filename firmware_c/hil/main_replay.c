/* Cortex-M4F test image: the normal image's application tick (app/gimbal_app.c, the generated
 * gimbal.c, m4/startup.c: the same objects) on the replay board (hil/board_replay.c). The canned
 * samples stream in from a host file by semihosting (the file named last on the semihosting
 * command line); one line per tick goes out on the semihosting console (board_replay_line); then
 * the emulator exits. Ticks run back to back, not paced by SysTick: the normal image's pacing is
 * checked on the normal image itself.
 *
 * SysTick free-runs at the core clock without an interrupt. Its current value is read before and
 * after each gimbal_app_tick: the difference (mod 2^24) is the tick's cost in core clocks of
 * virtual time. Under QEMU's -icount shift=N every instruction lasts 2^N ns of virtual time, so
 * counts * 1e9 / (BOARD_CPU_HZ * 2^N) is the tick's instruction count (tests/hil.py). The first
 * line ("c EMPTY NOPS") calibrates: the counts of two back-to-back reads and of 1000 NOPs between
 * two reads. */
#include <stdint.h>

#include "board_replay.h"
#include "gimbal_app.h"
#include "semihosting.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_CVR_ADDR 0xE000E018u
#define BLOCK 64u    /* records per SYS_READ */
#define LINE_MAX 64u /* a board_replay_line, with its NUL */

static gimbal_app g_app;
static replay_record g_block[BLOCK];
static char g_text[BLOCK * LINE_MAX];

void SysTick_Handler(void) {} /* SysTick runs without its interrupt here */

static uint32_t elapsed(uint32_t t0, uint32_t t1) { return (t0 - t1) & 0xFFFFFFu; }

static uint32_t cal_empty(void) {
  uint32_t t0, t1;
  __asm volatile("ldr %0, [%2]\n\tldr %1, [%2]" : "=&r"(t0), "=&r"(t1) : "r"(SYST_CVR_ADDR)
                 : "memory");
  return elapsed(t0, t1);
}

static uint32_t cal_nops(void) {
  uint32_t t0, t1;
  __asm volatile("ldr %0, [%2]\n\t.rept 1000\n\tnop\n\t.endr\n\tldr %1, [%2]"
                 : "=&r"(t0), "=&r"(t1) : "r"(SYST_CVR_ADDR) : "memory");
  return elapsed(t0, t1);
}

static void fail(const char *why) {
  sh_write0("error: ");
  sh_write0(why);
  sh_write0("\n");
  sh_exit(1);
}

/* the last space-separated word of the semihosting command line */
static const char *data_path(char *cmd, uint32_t size) {
  const char *word = cmd;
  char *p;
  if (sh_cmdline(cmd, size) != 0) fail("no semihosting command line");
  for (p = cmd; *p != '\0'; ++p)
    if (*p == ' ' && p[1] != '\0' && p[1] != ' ') word = p + 1;
  return word;
}

int main(void) {
  gimbal_hal hal;
  char cmd[256], *p;
  uint32_t tick = 0, n, k;
  int fd;
  board_hal(&hal);
  gimbal_app_init(&g_app);
  SYST_RVR = 0xFFFFFFu;
  SYST_CVR = 0;
  SYST_CSR = 5u; /* processor clock, enable, no interrupt */
  fd = sh_open(data_path(cmd, sizeof cmd), SH_MODE_RB);
  if (fd < 0) fail("cannot open the replay file");
  p = g_text;
  *p++ = 'c';
  *p++ = ' ';
  p = board_replay_hex(p, cal_empty());
  *p++ = ' ';
  p = board_replay_hex(p, cal_nops());
  *p++ = '\n';
  *p = '\0';
  sh_write0(g_text);
  while ((n = sh_read(fd, g_block, sizeof g_block)) != 0u) {
    if (n % REPLAY_RECORD_BYTES != 0u) fail("replay file: a partial record");
    p = g_text;
    for (k = 0; k < n / REPLAY_RECORD_BYTES; ++k) {
      uint32_t t0, t1, status;
      board_replay_set(&g_block[k]);
      t0 = SYST_CVR;
      status = gimbal_app_tick(&g_app, &hal);
      t1 = SYST_CVR;
      p += board_replay_line(p, tick++, board_replay_torques(), status, elapsed(t0, t1));
    }
    sh_write0(g_text);
  }
  p = g_text;
  *p++ = 'e';
  *p++ = ' ';
  p = board_replay_hex(p, tick);
  *p++ = '\n';
  *p = '\0';
  sh_write0(g_text);
  sh_exit(0);
}
