/* The importer's record loop, built as its own small library next to the FMU (hysid/fmubuild.py):
 * it is handed the FMI functions of an instance that another importer (fmpy) instantiated and set
 * up, and runs a whole record through them in one call: per sample, set ag and its derivatives,
 * doStep, get the requested outputs into the caller's array.  No globals: one call per instance
 * may run in each thread.  It also reconstructs ag between samples (the derivatives it gives). */
#include <stddef.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#if defined(_WIN32)
#define LOOP_EXPORT __declspec(dllexport)
#else
#define LOOP_EXPORT __attribute__((visibility("default")))
#endif

/* how ag is reconstructed between samples */
enum {
    INPUT_HOLD = 0,        /* constant over each interval (what an importer without derivatives does) */
    INPUT_LINEAR = 1,      /* straight lines between samples */
    INPUT_NOT_A_KNOT = 2,  /* cubic spline, not-a-knot ends */
    INPUT_NATURAL = 3,     /* cubic spline, zero curvature at the ends */
    INPUT_CATMULL_ROM = 4, /* local cubic Hermite with central-difference slopes */
    N_INPUT_KINDS = 5
};

/* which call failed, for the caller's message */
enum { CALL_NONE = -1, CALL_GET_INITIAL = 0, CALL_SET = 1, CALL_SET_DERIVATIVES = 2, CALL_DO_STEP = 3, CALL_GET = 4 };

/* the number of derivatives of ag that an input kind gives to the FMU */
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

/* Derivatives of orders 1..3 of the reconstruction of ag at the start of every interval:
 * d[3k + j - 1] is the j-th derivative at sample k (k < n - 1).  work holds 2n doubles.
 * Returns 0, or -1 for an unknown kind or fewer than 2 samples. */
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

/* One record through an FMI 2 co-simulation instance that is initialized (in step mode).
 * ag: n samples every dt from t0; kind: an INPUT_*; work: 5n doubles; out: n rows of nOut values
 * (row 0 before the first step).  Returns the worst status up to the first error (which stops the
 * loop), with the failing step and call in *failedStep and *failedCall (-1 when none). */
LOOP_EXPORT int hysid_run_fmi2(fmi2Component c, fmi2SetRealTYPE *setReal,
                               fmi2SetRealInputDerivativesTYPE *setRealInputDerivatives, fmi2DoStepTYPE *doStep,
                               fmi2GetRealTYPE *getReal, fmi2ValueReference agVr, const double *ag, size_t n,
                               double t0, double dt, int kind, double *work, const fmi2ValueReference *outVr,
                               size_t nOut, double *out, long *failedStep, int *failedCall) {
    const int order = hysid_input_order(kind);
    const fmi2ValueReference vr[3] = {agVr, agVr, agVr};
    const fmi2Integer orders[3] = {1, 2, 3};
    double *d = work + 2 * n;
    int worst = fmi2OK, status;
    size_t k;
    *failedStep = -1;
    *failedCall = CALL_NONE;
    if (order < 0 || hysid_input_derivatives(kind, ag, n, dt, work, d) != 0) return fmi2Error;
    status = getReal(c, outVr, nOut, out);
    if (status > fmi2Warning) {
        *failedCall = CALL_GET_INITIAL;
        return status;
    }
    worst = status;
    for (k = 0; k + 1 < n; k++) {
        int call = CALL_SET;
        status = setReal(c, &agVr, 1, &ag[k]);
        if (status <= fmi2Warning && order > 0) {
            worst = status > worst ? status : worst;
            call = CALL_SET_DERIVATIVES;
            status = setRealInputDerivatives(c, vr, (size_t)order, orders, d + 3 * k);
        }
        if (status <= fmi2Warning) {
            worst = status > worst ? status : worst;
            call = CALL_DO_STEP;
            status = doStep(c, t0 + (double)k * dt, dt, fmi2True);
        }
        if (status <= fmi2Warning) {
            worst = status > worst ? status : worst;
            call = CALL_GET;
            status = getReal(c, outVr, nOut, out + (k + 1) * nOut);
        }
        if (status > fmi2Warning) {
            *failedStep = (long)k;
            *failedCall = call;
            return status;
        }
        worst = status > worst ? status : worst;
    }
    return worst;
}

/* The same through an FMI 3 co-simulation instance: inputVr holds the value references of ag, dag,
 * d2ag, d3ag, set in one call (ag first, since setting ag resets the others). */
LOOP_EXPORT int hysid_run_fmi3(fmi3Instance c, fmi3SetFloat64TYPE *setFloat64, fmi3DoStepTYPE *doStep,
                               fmi3GetFloat64TYPE *getFloat64, const fmi3ValueReference *inputVr,
                               const double *ag, size_t n, double t0, double dt, int kind, double *work,
                               const fmi3ValueReference *outVr, size_t nOut, double *out, long *failedStep,
                               int *failedCall) {
    const int order = hysid_input_order(kind);
    double *d = work + 2 * n, values[4];
    fmi3Boolean eventHandlingNeeded, terminateSimulation, earlyReturn;
    fmi3Float64 lastSuccessfulTime;
    int worst, status;
    size_t k;
    *failedStep = -1;
    *failedCall = CALL_NONE;
    if (order < 0 || hysid_input_derivatives(kind, ag, n, dt, work, d) != 0) return fmi3Error;
    status = getFloat64(c, outVr, nOut, out, nOut);
    if (status > fmi3Warning) {
        *failedCall = CALL_GET_INITIAL;
        return status;
    }
    worst = status;
    for (k = 0; k + 1 < n; k++) {
        int call = CALL_SET;
        values[0] = ag[k];
        if (order > 0) memcpy(values + 1, d + 3 * k, 3 * sizeof(double));
        status = setFloat64(c, inputVr, (size_t)(1 + order), values, (size_t)(1 + order));
        if (status <= fmi3Warning) {
            worst = status > worst ? status : worst;
            call = CALL_DO_STEP;
            status = doStep(c, t0 + (double)k * dt, dt, fmi3True, &eventHandlingNeeded, &terminateSimulation,
                            &earlyReturn, &lastSuccessfulTime);
        }
        if (status <= fmi3Warning) {
            worst = status > worst ? status : worst;
            call = CALL_GET;
            status = getFloat64(c, outVr, nOut, out + (k + 1) * nOut, nOut);
        }
        if (status > fmi3Warning) {
            *failedStep = (long)k;
            *failedCall = call;
            return status;
        }
        worst = status > worst ? status : worst;
    }
    return worst;
}
