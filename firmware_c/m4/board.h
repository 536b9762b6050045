#ifndef BOARD_H
#define BOARD_H
#include "gimbal_hal.h"
#define BOARD_CPU_HZ 168000000u /* core clock the SysTick divides to 1 kHz */
void board_hal(gimbal_hal *hal);
#endif
