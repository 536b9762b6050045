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
 * two reads.
 *
 * The MAVLink link is USART1 (QEMU: the first -serial). After enabling it the image sends one
 * byte, LINK_READY, so that the test starts its stream only then (QEMU drops what a disabled
 * USART receives). Before each tick it takes the bytes the record says arrive before it from
 * USART1 into the board's receive queue, and after the tick it sends the tick's bytes: outside
 * the SysTick window, as a receive interrupt and a transmit DMA would, so the counts are the
 * tick's own. The last line ("e TICKS FRAMES BAD_CRC SKIPPED REJECTED") carries the device's
 * counters. */
#include <stdint.h>

#include "board_replay.h"
#include "gimbal_app.h"
#include "semihosting.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_CVR_ADDR 0xE000E018u
#define BLOCK 64u    /* records per SYS_READ */

/* USART1 (RM0090 section 30.6) and its clock enable */
#define RCC_APB2ENR (*(volatile uint32_t *)0x40023844u)
#define USART1_SR (*(volatile uint32_t *)0x40011000u)
#define USART1_DR (*(volatile uint32_t *)0x40011004u)
#define USART1_BRR (*(volatile uint32_t *)0x40011008u)
#define USART1_CR1 (*(volatile uint32_t *)0x4001100Cu)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define LINK_READY 0xA5u
#define LINK_WAIT 20000000u /* polls of SR for one byte before giving up */

static gimbal_app g_app;
static replay_record g_block[BLOCK];
static char g_text[BLOCK * REPLAY_LINE_MAX];
static uint8_t g_tx[REPLAY_TX_QUEUE];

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

static void uart_init(void) {
  RCC_APB2ENR |= 1u << 4;       /* USART1EN */
  USART1_BRR = 0x05Bu;          /* 921600 baud at an 84 MHz APB2: USARTDIV 5.6875 (QEMU ignores it) */
  USART1_CR1 = (1u << 13) | (1u << 3) | (1u << 2); /* UE, TE, RE */
}

static void uart_putc(uint8_t b) {
  while ((USART1_SR & USART_SR_TXE) == 0u) {
  }
  USART1_DR = b;
}

/* the record's bytes from USART1 into the board's receive queue */
static void uart_receive(uint32_t n) {
  uint32_t wait;
  for (; n != 0u; --n) {
    for (wait = 0; (USART1_SR & USART_SR_RXNE) == 0u; ++wait)
      if (wait == LINK_WAIT) fail("USART1: a byte of the link's stream did not arrive");
    if (board_replay_rx_put((uint8_t)(USART1_DR & 0xFFu)) != 0) fail("link: receive queue full");
  }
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
  uart_init();
  uart_putc(LINK_READY);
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
      uint32_t t0, t1, status, tx, i;
      board_replay_set(&hal, &g_block[k]);
      uart_receive(g_block[k].link & REPLAY_LINK_BYTES);
      t0 = SYST_CVR;
      status = gimbal_app_tick(&g_app, &hal);
      t1 = SYST_CVR;
      tx = board_replay_tx_take(g_tx, sizeof g_tx);
      for (i = 0; i < tx; ++i) uart_putc(g_tx[i]);
      p += board_replay_line(p, tick++, board_replay_torques(), status, elapsed(t0, t1), tx);
    }
    sh_write0(g_text);
  }
  p = g_text;
  *p++ = 'e';
  *p++ = ' ';
  p = board_replay_hex(p, tick);
  for (k = 0; k < 4; ++k) {
    const uint32_t c[4] = {g_app.mav.rx_frames, g_app.mav.rx_bad_crc, g_app.mav.rx_skipped,
                           g_app.mav.rx_rejected};
    *p++ = ' ';
    p = board_replay_hex(p, c[k]);
  }
  *p++ = '\n';
  *p = '\0';
  sh_write0(g_text);
  sh_exit(0);
}
