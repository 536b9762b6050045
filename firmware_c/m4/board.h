#ifndef BOARD_H
#define BOARD_H
#include "gimbal_hal.h"
#ifndef BOARD_CPU_HZ            /* a board's -DBOARD_CPU_HZ=... takes precedence */
#define BOARD_CPU_HZ 168000000u /* core clock the SysTick divides to GIMBAL_TICK_HZ */
#endif
void board_hal(gimbal_hal *hal);
#endif
