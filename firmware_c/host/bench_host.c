/* Host benchmark: ns per gimbal_ctrl_step in a C loop (prints one number). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "gimbal.h"

int main(int argc, char **argv) {
  gimbal_params p;
  gimbal_ctrl_input in = {.q = {0.1f, -0.2f, 0.3f}, .dq = {0.5f, -0.4f, 0.2f},
                          .r0 = {0.7071068f, 0.0f, 0.7071068f, 0.0f}, .acc0 = {9.81f, 0.1f, 0.2f},
                          .omega3 = {0.1f, 0.2f, -0.3f},
                          .r3d = {0.7071068f, 0.001f, 0.7071068f, 0.002f},
                          .omega3d = {0.0f, 0.1f, 0.0f}, .omega0 = {0.5f, -1.0f, 0.3f},
                          .domega0 = {5.0f, -8.0f, 3.0f}};
  gimbal_ctrl_output out;
  struct timespec t0, t1;
  long i, n = argc > 1 ? atol(argv[1]) : 200000;
  volatile gimbal_real sink = 0;
  gimbal_params_default(&p);
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (i = 0; i < n; ++i) {
    in.q[0] = (gimbal_real)(0.1 + 1e-7 * (double)(i & 1023));
    gimbal_ctrl_step(&p, &in, &out);
    sink += out.tau[0];
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%.1f\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n);
  return 0;
}
