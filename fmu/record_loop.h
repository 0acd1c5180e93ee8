/* The importer's record loop (record_loop.c): one record through one co-simulation instance, described
 * by a RecordRun.  hysid/simulator.py mirrors RecordRun in ctypes; hysid_record_run_field reports
 * each field's name, offset and size, so that the mirror is checked against this definition. */
#ifndef HYSID_RECORD_LOOP_H
#define HYSID_RECORD_LOOP_H

#include <stddef.h>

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

/* The fields of a RecordRun, in order: X(type, name, array dimension or nothing).
 * The instance and its functions are set once per instance, the record before each run; the
 * loop writes the outputs and, on failure, the step and call that failed. */
#define RECORD_RUN_FIELDS(X)                                                                               \
    X(int, fmiVersion, ) /* 2 or 3: which of the function sets below is used */                            \
    X(void *, instance, ) /* the fmi2Component or fmi3Instance, initialized (in step mode) */              \
    X(fmi2SetRealTYPE *, fmi2SetReal, )                                                                    \
    X(fmi2SetRealInputDerivativesTYPE *, fmi2SetRealInputDerivatives, )                                    \
    X(fmi2DoStepTYPE *, fmi2DoStep, )                                                                      \
    X(fmi2GetRealTYPE *, fmi2GetReal, )                                                                    \
    X(fmi3SetFloat64TYPE *, fmi3SetFloat64, )                                                              \
    X(fmi3DoStepTYPE *, fmi3DoStep, )                                                                      \
    X(fmi3GetFloat64TYPE *, fmi3GetFloat64, )                                                              \
    X(fmi3ValueReference, inputVr, [4]) /* ag, then FMI 3's dag, d2ag, d3ag (set in one call, ag first) */ \
    X(const fmi3ValueReference *, outputVr, ) /* the outputs read after every step */                      \
    X(size_t, nOutputs, )                                                                                  \
    X(const double *, ag, ) /* n samples of the ground acceleration, every dt from t0 */                   \
    X(size_t, n, )                                                                                         \
    X(double, t0, )                                                                                        \
    X(double, dt, )                                                                                        \
    X(int, kind, ) /* an INPUT_*: how ag is reconstructed between samples */                               \
    X(double *, work, ) /* scratch of 5n doubles */                                                        \
    X(double *, out, ) /* n rows of nOutputs values (row 0 before the first step) */                       \
    X(long, failedStep, ) /* written: the step that failed, -1 when none */                                \
    X(int, failedCall, ) /* written: the CALL_* that failed, CALL_NONE when none */

#define RECORD_RUN_FIELD(type, name, dimension) type name dimension;
typedef struct {
    RECORD_RUN_FIELDS(RECORD_RUN_FIELD)
} RecordRun;

/* Run the record of `run` through its instance: per sample set ag and its derivatives, doStep, get
 * the outputs.  Returns the worst status up to the first error (which stops the loop, its step and
 * call written to the run), or an error for a bad kind or version. */
LOOP_EXPORT int hysid_run_record(RecordRun *run);

/* Field `index` of RecordRun: its name, offset and size; 0, or -1 past the last field. */
LOOP_EXPORT int hysid_record_run_field(int index, const char **name, size_t *offset, size_t *size);
/* sizeof(RecordRun) */
LOOP_EXPORT size_t hysid_record_run_size(void);

/* the number of derivatives of ag that an input kind gives to the FMU, -1 for an unknown kind */
LOOP_EXPORT int hysid_input_order(int kind);
/* Derivatives of orders 1..3 of the reconstruction of ag at the start of every interval:
 * d[3k + j - 1] is the j-th derivative at sample k (k < n - 1).  work holds 2n doubles.
 * Returns 0, or -1 for an unknown kind or fewer than 2 samples. */
LOOP_EXPORT int hysid_input_derivatives(int kind, const double *ag, size_t n, double dt, double *work, double *d);

#endif
