/* ARM semihosting (BKPT 0xAB on M-profile): the test image's file and console I/O and its exit,
 * served by the debugger or by QEMU (-semihosting-config enable=on,target=native). Without a
 * host to serve them the BKPT faults: only the test image uses these, never the normal image. */
#ifndef SEMIHOSTING_H
#define SEMIHOSTING_H

#include <stdint.h>

#define SH_MODE_RB 1u /* SYS_OPEN mode "rb" */

/* the command line (QEMU: the arg= values of -semihosting-config, space-separated) into buf;
 * 0 on success */
int sh_cmdline(char *buf, uint32_t size);
/* a host file: the handle, or -1 */
int sh_open(const char *path, uint32_t mode);
/* up to n bytes into buf: the number of bytes read (0 at the end of the file) */
uint32_t sh_read(int fd, void *buf, uint32_t n);
/* a NUL-terminated string to the host's console */
void sh_write0(const char *s);
/* stop the emulator: status 0 is a normal exit, anything else an error (QEMU exits with 1) */
void sh_exit(int status) __attribute__((noreturn));

#endif /* SEMIHOSTING_H */
