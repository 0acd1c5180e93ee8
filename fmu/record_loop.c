/* The importer's record loop, built as its own small library next to the FMU (hysid/fmubuild.py):
 * it is handed the FMI functions of an instance that another importer (fmpy) instantiated and set
 * up, and runs a whole record through them in one call: per sample, set ag and its derivatives,
 * doStep, get the requested outputs into the caller's array.  No globals: one call per instance
 * may run in each thread.  It also reconstructs ag between samples (the derivatives it gives). */
#include "record_loop.h"

#include <string.h>

LOOP_EXPORT int hysid_input_order(int kind) {
    return kind == INPUT_HOLD ? 0 : kind == INPUT_LINEAR ? 1 : kind > INPUT_LINEAR && kind < N_INPUT_KINDS ? 3 : -1;
}

/* second derivatives M of the cubic spline through y (uniform step h) into M, with scratch c */
static void spline_curvatures(int kind, const double *y, size_t n, double h, double *M, double *c) {
    size_t i, first, last;
    const double scale = 6.0 / (h * h);
    if (n < 3) {
        for (i = 0; i < n; i++) M[i] = 0.0;
        return;
    }
    if (n == 3) {
        /* natural: 4 M[1] = r[1]; not-a-knot through 3 points: their parabola */
        const double r = scale * (y[2] - 2.0 * y[1] + y[0]);
        M[0] = M[2] = kind == INPUT_NATURAL ? 0.0 : r / 6.0;
        M[1] = kind == INPUT_NATURAL ? r / 4.0 : r / 6.0;
        return;
    }
    /* rows i = 1..n-2: M[i-1] + 4 M[i] + M[i+1] = 6 (y[i+1] - 2 y[i] + y[i-1]) / h^2.
     * natural: M[0] = M[n-1] = 0.  not-a-knot (M linear over the first two and the last two
     * intervals) on a uniform grid: rows 1 and n-2 become 6 M[1] = r[1] and 6 M[n-2] = r[n-2]. */
    if (kind == INPUT_NATURAL) {
        M[0] = M[n - 1] = 0.0;
        first = 1;
        last = n - 2;
    } else {
        M[1] = scale * (y[2] - 2.0 * y[1] + y[0]) / 6.0;
        M[n - 2] = scale * (y[n - 1] - 2.0 * y[n - 2] + y[n - 3]) / 6.0;
        first = 2;
        last = n - 3;
    }
    /* Thomas algorithm on rows first..last, the neighbours outside them known */
    if (first <= last) {
        double prev = 0.0;
        for (i = first; i <= last; i++) {
            double r = scale * (y[i + 1] - 2.0 * y[i] + y[i - 1]), diag = 4.0;
            if (i == first) r -= M[first - 1];
            if (i == last) r -= M[last + 1];
            if (i > first) {
                diag -= c[i - 1];
                r -= prev;
            }
            c[i] = 1.0 / diag;
            M[i] = r / diag;
            prev = M[i];
        }
        for (i = last; i > first; i--) M[i - 1] -= c[i - 1] * M[i];
    }
    if (kind == INPUT_NOT_A_KNOT) {
        M[0] = 2.0 * M[1] - M[2];
        M[n - 1] = 2.0 * M[n - 2] - M[n - 3];
    }
}

LOOP_EXPORT int hysid_input_derivatives(int kind, const double *ag, size_t n, double dt, double *work, double *d) {
    size_t k;
    double *M = work, *c = work + n;
    if (n < 2 || hysid_input_order(kind) < 0) return -1;
    if (kind == INPUT_HOLD || kind == INPUT_LINEAR) {
        for (k = 0; k + 1 < n; k++) {
            d[3 * k] = kind == INPUT_LINEAR ? (ag[k + 1] - ag[k]) / dt : 0.0;
            d[3 * k + 1] = d[3 * k + 2] = 0.0;
        }
        return 0;
    }
    if (kind == INPUT_CATMULL_ROM) {
        /* slopes: central differences inside, second-order one-sided ones at the ends */
        for (k = 0; k < n; k++) {
            if (n == 2)
                M[k] = (ag[1] - ag[0]) / dt;
            else if (k == 0)
                M[k] = (-3.0 * ag[0] + 4.0 * ag[1] - ag[2]) / (2.0 * dt);
            else if (k == n - 1)
                M[k] = (3.0 * ag[n - 1] - 4.0 * ag[n - 2] + ag[n - 3]) / (2.0 * dt);
            else
                M[k] = (ag[k + 1] - ag[k - 1]) / (2.0 * dt);
        }
        for (k = 0; k + 1 < n; k++) {
            const double dy = ag[k + 1] - ag[k], m0 = M[k], m1 = M[k + 1];
            d[3 * k] = m0;
            d[3 * k + 1] = 2.0 * (3.0 * dy / (dt * dt) - (2.0 * m0 + m1) / dt);
            d[3 * k + 2] = 6.0 * (-2.0 * dy / (dt * dt * dt) + (m0 + m1) / (dt * dt));
        }
        return 0;
    }
    spline_curvatures(kind, ag, n, dt, M, c);
    for (k = 0; k + 1 < n; k++) {
        d[3 * k] = (ag[k + 1] - ag[k]) / dt - dt * (2.0 * M[k] + M[k + 1]) / 6.0;
        d[3 * k + 1] = M[k];
        d[3 * k + 2] = (M[k + 1] - M[k]) / dt;
    }
    return 0;
}

/* the record through an FMI 2 instance (see hysid_run_record) */
static int run_fmi2(RecordRun *r, int order, const double *d) {
    const fmi2ValueReference vr[3] = {r->inputVr[0], r->inputVr[0], r->inputVr[0]};
    const fmi2Integer orders[3] = {1, 2, 3};
    int worst, status;
    size_t k;
    status = r->fmi2GetReal(r->instance, r->outputVr, r->nOutputs, r->out);
    if (status > fmi2Warning) {
        r->failedCall = CALL_GET_INITIAL;
        return status;
    }
    worst = status;
    for (k = 0; k + 1 < r->n; k++) {
        int call = CALL_SET;
        status = r->fmi2SetReal(r->instance, r->inputVr, 1, &r->ag[k]);
        if (status <= fmi2Warning && order > 0) {
            worst = status > worst ? status : worst;
            call = CALL_SET_DERIVATIVES;
            status = r->fmi2SetRealInputDerivatives(r->instance, vr, (size_t)order, orders, d + 3 * k);
        }
        if (status <= fmi2Warning) {
            worst = status > worst ? status : worst;
            call = CALL_DO_STEP;
            status = r->fmi2DoStep(r->instance, r->t0 + (double)k * r->dt, r->dt, fmi2True);
        }
        if (status <= fmi2Warning) {
            worst = status > worst ? status : worst;
            call = CALL_GET;
            status = r->fmi2GetReal(r->instance, r->outputVr, r->nOutputs, r->out + (k + 1) * r->nOutputs);
        }
        if (status > fmi2Warning) {
            r->failedStep = (long)k;
            r->failedCall = call;
            return status;
        }
        worst = status > worst ? status : worst;
    }
    return worst;
}

/* the same through an FMI 3 instance: ag, dag, d2ag, d3ag set in one call (ag first, since setting
 * ag resets the others) */
static int run_fmi3(RecordRun *r, int order, const double *d) {
    double values[4];
    fmi3Boolean eventHandlingNeeded, terminateSimulation, earlyReturn;
    fmi3Float64 lastSuccessfulTime;
    int worst, status;
    size_t k;
    status = r->fmi3GetFloat64(r->instance, r->outputVr, r->nOutputs, r->out, r->nOutputs);
    if (status > fmi3Warning) {
        r->failedCall = CALL_GET_INITIAL;
        return status;
    }
    worst = status;
    for (k = 0; k + 1 < r->n; k++) {
        int call = CALL_SET;
        values[0] = r->ag[k];
        if (order > 0) memcpy(values + 1, d + 3 * k, 3 * sizeof(double));
        status = r->fmi3SetFloat64(r->instance, r->inputVr, (size_t)(1 + order), values, (size_t)(1 + order));
        if (status <= fmi3Warning) {
            worst = status > worst ? status : worst;
            call = CALL_DO_STEP;
            status = r->fmi3DoStep(r->instance, r->t0 + (double)k * r->dt, r->dt, fmi3True, &eventHandlingNeeded,
                                   &terminateSimulation, &earlyReturn, &lastSuccessfulTime);
        }
        if (status <= fmi3Warning) {
            worst = status > worst ? status : worst;
            call = CALL_GET;
            status = r->fmi3GetFloat64(r->instance, r->outputVr, r->nOutputs, r->out + (k + 1) * r->nOutputs,
                                       r->nOutputs);
        }
        if (status > fmi3Warning) {
            r->failedStep = (long)k;
            r->failedCall = call;
            return status;
        }
        worst = status > worst ? status : worst;
    }
    return worst;
}

LOOP_EXPORT int hysid_run_record(RecordRun *run) {
    const int order = hysid_input_order(run->kind);
    double *d = run->work + 2 * run->n;
    run->failedStep = -1;
    run->failedCall = CALL_NONE;
    if ((run->fmiVersion != 2 && run->fmiVersion != 3) || order < 0 ||
        hysid_input_derivatives(run->kind, run->ag, run->n, run->dt, run->work, d) != 0)
        return fmi2Error;
    return run->fmiVersion == 2 ? run_fmi2(run, order, d) : run_fmi3(run, order, d);
}

#define RECORD_RUN_LAYOUT(type, name, dimension) {#name, offsetof(RecordRun, name), sizeof(((RecordRun *)0)->name)},
static const struct {
    const char *name;
    size_t offset, size;
} layout[] = {RECORD_RUN_FIELDS(RECORD_RUN_LAYOUT)};

LOOP_EXPORT int hysid_record_run_field(int index, const char **name, size_t *offset, size_t *size) {
    if (index < 0 || (size_t)index >= sizeof(layout) / sizeof(layout[0])) return -1;
    *name = layout[index].name;
    *offset = layout[index].offset;
    *size = layout[index].size;
    return 0;
}

LOOP_EXPORT size_t hysid_record_run_size(void) { return sizeof(RecordRun); }
