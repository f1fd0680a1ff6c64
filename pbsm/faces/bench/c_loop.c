/* The generated closed-loop step (closed_loop_step_method2) iterated by a pure C loop, no Python.
 *
 *   c_loop INPUT OUTPUT [store|record] [REPEAT]
 *     INPUT: doubles N, xc[NX], gains[NG], mu[NMU], then per step ref[8], hand[4], fault[13]
 *     OUTPUT: doubles xc after N steps, REPEAT, the wall time in seconds of each of the REPEAT runs,
 *     and with "record" the closed-loop state after every step (N x NX) and every step's outputs y
 *     (N x NY)
 *
 * With "store" or "record" every step writes its state and outputs into arrays of the whole run
 * (allocated and touched before the clock starts), as pbsm's Result holds them; "record" also
 * writes them out, "store" (for timing) does not, so that its reader allocates nothing large;
 * without either the state is copied back and the outputs are overwritten each step (the kernel
 * alone).  The run is repeated REPEAT times (default 1) back to back in this process, each from the
 * same initial state, so that the later runs find their code and data in cache as a loop of runs
 * does.  NX and NY (the sizes of the
 * closed-loop state and of the outputs) come from the build (-D).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "bench_loop.h"

#if !defined(NX) || !defined(NY) || !defined(NG) || !defined(NMU)
#error "build with -DNX=.. -DNY=.. -DNG=.. -DNMU=.. (the sizes of the state, outputs, gains and model error)"
#endif
#define NSTEP 25 /* ref 8, hand 4, fault 13 */

int main(int argc, char **argv) {
  static const casadi_real *arg[closed_loop_step_method2_SZ_ARG];
  static casadi_real *res[closed_loop_step_method2_SZ_RES];
  static casadi_int iw[closed_loop_step_method2_SZ_IW + 1];
  static casadi_real w[closed_loop_step_method2_SZ_W + 1];
  double head[1 + NX + NG + NMU], x[NX], x_next[NX], y[NY];
  double *steps, *states = NULL, *ys = NULL, *walls;
  long n, k, repeat = 1, r;
  int record, store, a = 3;
  char *end;
  struct timespec t0, t1;
  FILE *in, *out;
  record = argc > a && strcmp(argv[a], "record") == 0;
  store = record || (argc > a && strcmp(argv[a], "store") == 0);
  a += store;
  if (argc > a) {
    repeat = strtol(argv[a], &end, 10);
    a += *end == '\0' && repeat >= 1;
  }
  if (argc < 3 || argc != a) {
    fprintf(stderr, "usage: c_loop INPUT OUTPUT [store|record] [REPEAT], REPEAT a whole number >= 1\n");
    return 2;
  }
  in = fopen(argv[1], "rb");
  if (!in || fread(head, sizeof head, 1, in) != 1) {
    fprintf(stderr, "c_loop: %s: cannot read the header\n", argv[1]);
    return 1;
  }
  n = (long)head[0];
  if (n < 1) {
    fprintf(stderr, "c_loop: %ld steps: at least one is needed\n", n);
    return 2;
  }
  steps = malloc(sizeof(double) * NSTEP * (size_t)n);
  if (!steps || fread(steps, sizeof(double) * NSTEP, (size_t)n, in) != (size_t)n || fgetc(in) != EOF) {
    fprintf(stderr, "c_loop: %s does not hold %ld steps of %d inputs\n", argv[1], n, NSTEP);
    return 1;
  }
  fclose(in);
  if (store) {
    states = malloc(sizeof(double) * NX * (size_t)n);
    ys = malloc(sizeof(double) * NY * (size_t)n);
    if (!states || !ys) return 1;
    memset(states, 0, sizeof(double) * NX * (size_t)n);
    memset(ys, 0, sizeof(double) * NY * (size_t)n);
  }
  walls = malloc(sizeof(double) * (size_t)repeat);
  if (!walls) return 1;
  arg[4] = head + 1 + NX;
  arg[5] = head + 1 + NX + NG;
  for (r = 0; r < repeat; r++) {
    memcpy(x, head + 1, sizeof x);
    res[0] = x_next;
    res[1] = y;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    if (store) {
      for (k = 0; k < n; k++) {
        arg[0] = k == 0 ? x : states + NX * (k - 1);
        arg[1] = steps + NSTEP * k;
        arg[2] = steps + NSTEP * k + 8;
        arg[3] = steps + NSTEP * k + 12;
        res[0] = states + NX * k;
        res[1] = ys + NY * k;
        if (closed_loop_step_method2(arg, res, iw, w, 0)) return 1;
      }
      memcpy(x, states + NX * (n - 1), sizeof x);
    } else {
      for (k = 0; k < n; k++) {
        arg[0] = x;
        arg[1] = steps + NSTEP * k;
        arg[2] = steps + NSTEP * k + 8;
        arg[3] = steps + NSTEP * k + 12;
        if (closed_loop_step_method2(arg, res, iw, w, 0)) return 1;
        memcpy(x, x_next, sizeof x);
      }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    walls[r] = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
  }
  out = fopen(argv[2], "wb");
  if (!out) return 1;
  double repeats = (double)repeat;
  fwrite(x, sizeof x, 1, out);
  fwrite(&repeats, sizeof repeats, 1, out);
  fwrite(walls, sizeof(double), (size_t)repeat, out);
  if (record) {
    fwrite(states, sizeof(double) * NX, (size_t)n, out);
    fwrite(ys, sizeof(double) * NY, (size_t)n, out);
  }
  fclose(out);
  free(steps);
  free(states);
  free(ys);
  free(walls);
  return 0;
}
