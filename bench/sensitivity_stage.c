/* One DOP853 stage of the sensitivities against one state right-hand side, in the C core alone
 * (bench/sensitivities.py "stage" compiles and runs it, as the FMU is compiled): model_rhs of the paper's
 * building with a non-integer n, the stage's linearization (shared by the columns), the columns' tangents
 * and their stage combination (6.5 earlier stages on average: DOP853's 78 nonzero weights over 12 stages).
 * Prints, for 1, 4 and 14 columns, the CPU nanoseconds of each and one column's cost in state right-hand
 * sides. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "model.h"

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(void) {
    static ModelInstance comp;
    static double t[NX * NSENS], dt[NX * NSENS], scratch[NLEVELS * NSENS], tk[7][NX * NSENS], sum[NX * NSENS];
    const int repeats = 2000000, counts[3] = {1, 4, 14};
    double s[NX], ds[NX], f[NLEVELS], fs[NLEVELS], pz[NLEVELS], side[2 * NLEVELS], t0, sink = 0.0, rhs, lin;
    Parameters *p;
    Derived d;
    Linearization L;
    int r, j, q, m, k;
    model_set_defaults(&comp);
    p = &comp.st.p;
    p->n[0] = 1.7; /* pow at every stage, as in general */
    model_derive(p, &d);
    for (j = 0; j < NX; j++) s[j] = 0.003 * sin(j + 1.0);
    for (j = 0; j < 2 * NLEVELS; j++) side[j] = 1.0;
    t0 = now();
    for (r = 0; r < repeats; r++) {
        s[0] += 1e-12;
        model_rhs(p, &d, s, 0.1, ds, f, fs, pz);
        sink += ds[NLEVELS];
    }
    rhs = (now() - t0) / repeats;
    t0 = now();
    for (r = 0; r < repeats; r++) {
        s[0] += 1e-12;
        model_linearize(p, &d, s, ds, 0.1, pz, side, &L);
        sink += L.dzdd[0];
    }
    lin = (now() - t0) / repeats;
    for (k = 0; k < 3; k++) {
        const int n = counts[k], size = NX * n, quarter = repeats / 4;
        Columns cols;
        double tangents, combination;
        cols.n = n;
        for (j = 0; j < n; j++) {
            cols.column[j] = j;
            cols.array[j] = 1 + j % 7; /* k, c, alpha, beta, gamma, n, A in turn */
            cols.level[j] = j % NLEVELS;
        }
        for (q = 0; q < size; q++) t[q] = 1e-3 * q;
        t0 = now();
        for (r = 0; r < quarter; r++) {
            t[0] += 1e-15;
            model_tangents(p, &d, &L, &cols, t, dt, NULL, scratch);
            sink += dt[size / 2];
        }
        tangents = (now() - t0) / quarter;
        t0 = now();
        for (r = 0; r < quarter; r++) {
            tk[0][0] += 1e-15;
            for (q = 0; q < size; q++) sum[q] = 0.1 * tk[0][q];
            for (m = 1; m < 7; m++)
                for (q = 0; q < size; q++) sum[q] += 0.1 * m * tk[m][q];
            for (q = 0; q < size; q++) sum[q] += t[q];
            sink += sum[3];
        }
        combination = (now() - t0) / quarter;
        printf("%2d columns: state rhs %.1f ns, linearization %.1f ns; tangents %.1f ns, combination %.1f ns: one "
               "column %.2f of a state rhs (tangent %.2f, combination %.2f)\n", n, rhs * 1e9, lin * 1e9,
               tangents * 1e9, combination * 1e9, (tangents + combination) / n / rhs, tangents / n / rhs,
               combination / n / rhs);
    }
    return sink == 1.2345;
}
