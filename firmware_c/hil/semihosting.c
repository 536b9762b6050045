/* ARM semihosting calls (semihosting.h): operation number in r0, argument (block) in r1. */
#include "semihosting.h"

#include <string.h>

#define SYS_OPEN 0x01u
#define SYS_WRITE0 0x04u
#define SYS_READ 0x06u
#define SYS_GET_CMDLINE 0x15u
#define SYS_EXIT 0x18u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u
#define ADP_STOPPED_RUN_TIME_ERROR 0x20023u

static uint32_t sh_call(uint32_t op, uint32_t arg) {
  register uint32_t r0 __asm__("r0") = op;
  register uint32_t r1 __asm__("r1") = arg;
  __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

static uint32_t addr(const volatile void *p) { return (uint32_t)(uintptr_t)p; }

int sh_cmdline(char *buf, uint32_t size) {
  volatile uint32_t blk[2];
  blk[0] = addr(buf);
  blk[1] = size;
  return sh_call(SYS_GET_CMDLINE, addr(blk)) == 0u ? 0 : -1;
}

int sh_open(const char *path, uint32_t mode) {
  volatile uint32_t blk[3];
  blk[0] = addr(path);
  blk[1] = mode;
  blk[2] = (uint32_t)strlen(path);
  return (int)sh_call(SYS_OPEN, addr(blk));
}

uint32_t sh_read(int fd, void *buf, uint32_t n) {
  volatile uint32_t blk[3];
  blk[0] = (uint32_t)fd;
  blk[1] = addr(buf);
  blk[2] = n;
  return n - sh_call(SYS_READ, addr(blk)); /* SYS_READ returns the bytes NOT read */
}

void sh_write0(const char *s) { (void)sh_call(SYS_WRITE0, addr(s)); }

void sh_exit(int status) {
  (void)sh_call(SYS_EXIT, status == 0 ? ADP_STOPPED_APPLICATION_EXIT : ADP_STOPPED_RUN_TIME_ERROR);
  for (;;) {
  }
}
