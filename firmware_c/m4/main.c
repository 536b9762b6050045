/* Cortex-M4F main: SysTick at 1 kHz raises a flag; the main loop runs one application tick per
 * flag and sleeps (WFI) in between. Overruns are counted. */
#include <stdint.h>

#include "board.h"
#include "gimbal_app.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

static volatile uint32_t g_tick_pending;
static volatile uint32_t g_overruns;
static gimbal_app g_app;

void SysTick_Handler(void) {
  if (g_tick_pending) g_overruns++;
  g_tick_pending = 1;
}

int main(void) {
  gimbal_hal hal;
  board_hal(&hal);
  gimbal_app_init(&g_app);
  SYST_RVR = BOARD_CPU_HZ / GIMBAL_TICK_HZ - 1u;   /* the parameter file's 1 / Ts */
  SYST_CVR = 0;
  SYST_CSR = 7u;                        /* processor clock, interrupt, enable */
  for (;;) {
    while (!g_tick_pending) __asm volatile("wfi");
    g_tick_pending = 0;
    (void)gimbal_app_tick(&g_app, &hal);
  }
}
