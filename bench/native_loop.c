/* The same C model core looped natively over a record: the floor for the Python runner.
 * usage: native_loop RECORD_FILE DT REPEATS   (record: one ground acceleration per line, m/s2)
 * prints the mean seconds per forward run and a checksum of the outputs */
#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "model.h"

#define MAX_SAMPLES 100000
#define N_OUTPUTS (5 * NLEVELS)

static double ag[MAX_SAMPLES];
static double out[N_OUTPUTS];

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(int argc, char **argv) {
    static const unsigned bases[5] = {VR_ACC, VR_X, VR_V, VR_Z, VR_FS};
    ModelInstance comp;
    FILE *f;
    int n = 0, r, k, j, repeats;
    double dt, t0, checksum = 0.0;
    if (argc != 4) {
        fprintf(stderr, "usage: %s RECORD_FILE DT REPEATS\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "r");
    if (!f) return 2;
    while (n < MAX_SAMPLES && fscanf(f, "%lf", &ag[n]) == 1) n++;
    fclose(f);
    dt = atof(argv[2]);
    repeats = atoi(argv[3]);
    t0 = now();
    for (r = 0; r < repeats; r++) {
        comp.log = NULL;
        model_set_defaults(&comp);
        comp.st.mode = StepMode;
        for (k = 0; k + 1 < n; k++) {
            comp.st.ag = ag[k];
            comp.st.dag = (ag[k + 1] - ag[k]) / dt;
            if (model_do_step(&comp, k * dt, dt) != StatusOK) return 1;
            for (j = 0; j < N_OUTPUTS; j++) model_get_float64(&comp, bases[j / NLEVELS] + j % NLEVELS, &out[j]);
            checksum += out[0];
        }
    }
    printf("%.9e %.17g\n", (now() - t0) / repeats, checksum / repeats);
    return 0;
}
