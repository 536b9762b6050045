/* The host reference's glue to newlib's libm built for the host (Makefile: NEWLIB_TAR).
 * Compiled with -fno-builtin: the compiler would fuse the two calls below into sincosf. */
#include <errno.h>

float sinf(float x);
float cosf(float x);
void sincosf(float x, float *s, float *c);
int *__errno(void);

/* gcc fuses sinf(x) and cosf(x) into one sincosf(x) on the host (glibc has it); the Arm image
 * calls the two, and so does this. */
void sincosf(float x, float *s, float *c) {
  *s = sinf(x);
  *c = cosf(x);
}

/* newlib's errno (the error paths of expm1f) */
int *__errno(void) { return &errno; }
