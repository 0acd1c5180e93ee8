/* The same C model core looped natively over a record: the floor for the Python runner.
 * Built as a program, or with -DNATIVE_LOOP_LIBRARY as a library whose native_loop() the benchmark
 * calls in turn with the runner, in one process (bench/forward_run.py).
 * usage: native_loop RECORD_FILE DT REPEATS [HMAX [TOLERANCE [INPUT_KIND]]]
 *   record: one ground acceleration per line (m/s2); HMAX, TOLERANCE: the step control (0 or absent:
 *   the FMU's defaults);
 *   INPUT_KIND: the record loop's reconstruction of ag (0 hold, 1 linear, 2 not-a-knot cubic; default 1)
 * prints the mean seconds per forward run (reconstruction of ag, stepping, all 5N outputs at every
 * sample, as the runner collects them) and a checksum of the outputs */
#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "integrator.h"

#define MAX_SAMPLES 100000
#define N_OUTPUTS (5 * NLEVELS)

int hysid_input_derivatives(int kind, const double *ag, size_t n, double dt, double *work, double *d);

#define NATIVE_EXPORT __attribute__((visibility("default")))

static double work[2 * MAX_SAMPLES], d[3 * MAX_SAMPLES];
static double out[N_OUTPUTS];

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts); /* CPU time: other processes do not count */
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/* `repeats` forward runs of the record ag[0..n-1]; returns the mean seconds per run */
NATIVE_EXPORT double native_loop(const double *agIn, int n, double dt, int repeats, double hmax, double tolerance,
                                 int kind, double *checksum) {
    static const unsigned bases[5] = {VR_ACC, VR_X, VR_V, VR_Z, VR_FS};
    ModelInstance comp;
    int r, k, j;
    double t0 = now();
    *checksum = 0.0;
    for (r = 0; r < repeats; r++) {
        comp.log = NULL;
        comp.fmiVersion = 2;
        model_set_defaults(&comp);
        if (hmax > 0) comp.st.p.hmax = hmax;
        if (tolerance > 0) comp.st.p.tolerance = tolerance;
        integrator_start(&comp);
        comp.st.mode = StepMode;
        if (hysid_input_derivatives(kind, agIn, (size_t)n, dt, work, d) != 0) return -1.0;
        for (j = 0; j < N_OUTPUTS; j++) model_get_float64(&comp, bases[j / NLEVELS] + j % NLEVELS, &out[j]);
        for (k = 0; k + 1 < n; k++) {
            comp.st.ag[0] = agIn[k];
            for (j = 0; j < 3; j++) comp.st.ag[j + 1] = kind == 0 ? 0.0 : d[3 * k + j];
            if (integrator_do_step(&comp, k * dt, dt) != StatusOK) return -1.0;
            for (j = 0; j < N_OUTPUTS; j++) model_get_float64(&comp, bases[j / NLEVELS] + j % NLEVELS, &out[j]);
            *checksum += out[0];
        }
    }
    *checksum /= repeats;
    return (now() - t0) / repeats;
}

#ifndef NATIVE_LOOP_LIBRARY
static double ag[MAX_SAMPLES];

int main(int argc, char **argv) {
    FILE *f;
    int n = 0, repeats, kind = 1;
    double dt, hmax = 0.0, tolerance = 0.0, seconds, checksum;
    if (argc < 4) {
        fprintf(stderr, "usage: %s RECORD_FILE DT REPEATS [HMAX [TOLERANCE [INPUT_KIND]]]\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "r");
    if (!f) return 2;
    while (n < MAX_SAMPLES && fscanf(f, "%lf", &ag[n]) == 1) n++;
    fclose(f);
    dt = atof(argv[2]);
    repeats = atoi(argv[3]);
    if (argc > 4) hmax = atof(argv[4]);
    if (argc > 5) tolerance = atof(argv[5]);
    if (argc > 6) kind = atoi(argv[6]);
    seconds = native_loop(ag, n, dt, repeats, hmax, tolerance, kind, &checksum);
    if (seconds < 0) return 1;
    printf("%.9e %.17g\n", seconds, checksum);
    return 0;
}
#endif
