/* Bad calls into the FMU's C entry points, built with AddressSanitizer and UBSan by
 * tests/test_hardening.py: every call must return its error status (or NULL), never crash,
 * and the sanitizers must stay silent. Prints "passed N checks" and exits 0 when all hold. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"
#include "model.h"

/* the FMI 2 and FMI 3 entry points share fmu/instance.c and fmu/integrator.c; tests/test_hardening.py's
 * build line names model.c and the two wrappers, so the shared parts are compiled into this
 * translation unit */
#include "instance.c"
#include "integrator.c"

static int checks = 0, failures = 0;

#define EXPECT(cond)                                                         \
    do {                                                                     \
        checks++;                                                            \
        if (!(cond)) {                                                       \
            failures++;                                                      \
            fprintf(stderr, "FAILED line %d: %s\n", __LINE__, #cond);        \
        }                                                                    \
    } while (0)

/* an importer's logger that really formats: a '%' left in a message would be a format bug */
static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    char buf[2048];
    va_list args;
    (void)env;
    (void)name;
    (void)status;
    (void)category;
    va_start(args, message);
    vsnprintf(buf, sizeof(buf), message, args);
    va_end(args);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    (void)status;
    (void)category;
    (void)strlen(message);
}

static void *alloc2(size_t n, size_t size) { return calloc(n, size); }

static const fmi2CallbackFunctions callbacks = {logger2, alloc2, free, NULL, NULL};

static fmi2Component cs2(void) {
    return fmi2Instantiate("abuse", fmi2CoSimulation, INSTANTIATION_TOKEN, "", &callbacks, fmi2False, fmi2True);
}

/* whether an instance is in the error state (fmi2GetStatus answers fmi2Error) */
static int failed2(fmi2Component c) {
    fmi2Status s = fmi2OK;
    return fmi2GetStatus(c, fmi2DoStepStatus, &s) == fmi2OK && s == fmi2Error;
}

/* reset and initialize, so that the next bad call starts from step mode */
static int ready2(fmi2Component c) {
    return fmi2Reset(c) == fmi2OK && !failed2(c) && fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK &&
           fmi2EnterInitializationMode(c) == fmi2OK && fmi2ExitInitializationMode(c) == fmi2OK;
}

/* a Model Exchange instance from reset to continuous-time mode */
static int ready_me2(fmi2Component c) {
    return fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK && fmi2EnterInitializationMode(c) == fmi2OK &&
           fmi2ExitInitializationMode(c) == fmi2OK && fmi2EnterContinuousTimeMode(c) == fmi2OK;
}

static void fmi2_abuse(void) {
    fmi2Component c;
    fmi2ValueReference vr = VR_K, bad = 999999, ag = VR_AG, hmax = VR_HMAX;
    fmi2Real v = 1.0, nan = NAN, x[NX];
    fmi2FMUstate state = NULL;
    fmi2Byte blob[16];
    size_t size = 0;
    const fmi2String weird[] = {"%n%s%x%s%s"};
    fmi2Integer order = 1;

    EXPECT(fmi2Instantiate("x", fmi2CoSimulation, INSTANTIATION_TOKEN, "", NULL, 0, 0) == NULL);
    EXPECT(fmi2Instantiate("x", fmi2CoSimulation, "{wrong}", "", &callbacks, 0, 0) == NULL);
    EXPECT(fmi2Instantiate(NULL, fmi2CoSimulation, INSTANTIATION_TOKEN, "", &callbacks, 0, 0) == NULL);
    EXPECT(fmi2Instantiate("x", (fmi2Type)7, INSTANTIATION_TOKEN, "", &callbacks, 0, 0) == NULL);

    /* a NULL instance everywhere */
    EXPECT(fmi2DoStep(NULL, 0.0, 0.02, 1) == fmi2Error);
    EXPECT(fmi2GetReal(NULL, &vr, 1, &v) == fmi2Error);
    EXPECT(fmi2SetReal(NULL, &vr, 1, &v) == fmi2Error);
    EXPECT(fmi2Reset(NULL) == fmi2Error);
    EXPECT(fmi2GetFMUstate(NULL, &state) == fmi2Error);
    fmi2FreeInstance(NULL);

    c = cs2();
    EXPECT(c != NULL);
    EXPECT(fmi2SetDebugLogging(c, fmi2True, 1, weird) == fmi2Error); /* the '%'s reach the logger escaped */
    EXPECT(failed2(c));                                               /* every error: the error state */
    EXPECT(fmi2SetDebugLogging(c, fmi2True, 1, NULL) == fmi2Error);
    EXPECT(fmi2Reset(c) == fmi2OK && !failed2(c));
    EXPECT(fmi2DoStep(c, 0.0, 0.02, 1) == fmi2Error); /* before initialization */
    EXPECT(failed2(c));
    EXPECT(fmi2NewDiscreteStates(c, NULL) == fmi2Error);
    EXPECT(fmi2SetReal(c, NULL, 1, NULL) == fmi2Error);
    EXPECT(fmi2GetReal(c, &vr, 1, NULL) == fmi2Error);
    EXPECT(fmi2GetReal(c, &bad, 1, &v) == fmi2Error);
    EXPECT(fmi2SetReal(c, &bad, 1, &v) == fmi2Error);
    EXPECT(fmi2SetReal(c, &vr, 1, &nan) == fmi2Error);
    EXPECT(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2Error); /* refused in the error state */
    EXPECT(fmi2GetReal(c, &vr, 1, &v) == fmi2OK);                     /* reading is not */
    EXPECT(fmi2Reset(c) == fmi2OK);
    EXPECT(fmi2SetReal(c, &vr, 1, &nan) == fmi2Error && failed2(c)); /* a bad value: the error state too */
    EXPECT(fmi2Reset(c) == fmi2OK);
    EXPECT(fmi2GetInteger(c, &vr, 1, NULL) == fmi2Error && failed2(c));
    EXPECT(fmi2Reset(c) == fmi2OK);
    EXPECT(fmi2SetupExperiment(c, 0, 0.0, NAN, 0, 0.0) == fmi2Error);
    EXPECT(fmi2Reset(c) == fmi2OK);
    EXPECT(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK);
    EXPECT(fmi2EnterInitializationMode(c) == fmi2OK);
    v = 0.0;
    vr = VR_M + 2;
    EXPECT(fmi2SetReal(c, &vr, 1, &v) == fmi2OK);
    EXPECT(fmi2ExitInitializationMode(c) == fmi2Error); /* m[3] = 0 */
    EXPECT(fmi2DoStep(c, 0.0, 0.02, 1) == fmi2Error);   /* the instance failed */
    EXPECT(fmi2Reset(c) == fmi2OK);

    EXPECT(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK);
    EXPECT(fmi2EnterInitializationMode(c) == fmi2OK);
    v = 1e-300;
    EXPECT(fmi2SetReal(c, &hmax, 1, &v) == fmi2OK);
    EXPECT(fmi2ExitInitializationMode(c) == fmi2OK);
    EXPECT(fmi2DoStep(c, 0.0, 1.0, 1) == fmi2Error); /* 1e300 internal steps refused */

    /* the step control's parameters: out of their domains, refused where initialization ends */
    {
        const fmi2ValueReference tolerance = VR_TOLERANCE, maxSteps = VR_MAX_STEPS;
        const double badTolerances[] = {0.0, -1e-6, 1.0, 1e300}, badMaxSteps[] = {0.0, 0.5, -3.0};
        size_t j;
        for (j = 0; j < sizeof(badTolerances) / sizeof(badTolerances[0]); j++) {
            EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK);
            EXPECT(fmi2EnterInitializationMode(c) == fmi2OK);
            EXPECT(fmi2SetReal(c, &tolerance, 1, &badTolerances[j]) == fmi2OK);
            EXPECT(fmi2ExitInitializationMode(c) == fmi2Error);
        }
        for (j = 0; j < sizeof(badMaxSteps) / sizeof(badMaxSteps[0]); j++) {
            EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK);
            EXPECT(fmi2EnterInitializationMode(c) == fmi2OK);
            EXPECT(fmi2SetReal(c, &maxSteps, 1, &badMaxSteps[j]) == fmi2OK);
            EXPECT(fmi2ExitInitializationMode(c) == fmi2Error);
        }
        /* the importer's tolerance: not finite refused, out of range refused where initialization ends */
        EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 1, NAN, 0.0, 0, 0.0) == fmi2Error);
        EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 1, 2.0, 0.0, 0, 0.0) == fmi2OK);
        EXPECT(fmi2EnterInitializationMode(c) == fmi2OK && fmi2ExitInitializationMode(c) == fmi2Error);
        /* a work limit reached mid-simulation: refused, and the instance failed */
        EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK);
        EXPECT(fmi2EnterInitializationMode(c) == fmi2OK);
        v = 3.0;
        EXPECT(fmi2SetReal(c, &maxSteps, 1, &v) == fmi2OK);
        EXPECT(fmi2ExitInitializationMode(c) == fmi2OK);
        v = 5.0;
        EXPECT(fmi2SetReal(c, &ag, 1, &v) == fmi2OK);
        EXPECT(fmi2DoStep(c, 0.0, 0.02, 1) == fmi2Error && failed2(c)); /* from rest: more than 3 steps */
    }

    EXPECT(ready2(c));
    vr = VR_K;
    v = 1.0;
    EXPECT(fmi2SetReal(c, &vr, 1, &v) == fmi2Error); /* fixed parameter after initialization */
    EXPECT(ready2(c));
    EXPECT(fmi2SetRealInputDerivatives(c, &vr, 1, &order, &v) == fmi2Error);
    EXPECT(ready2(c));
    EXPECT(fmi2SetRealInputDerivatives(c, &ag, 1, NULL, &v) == fmi2Error);
    EXPECT(ready2(c));
    order = 4;
    EXPECT(fmi2SetRealInputDerivatives(c, &ag, 1, &order, &v) == fmi2Error); /* orders 1..3 only */
    EXPECT(ready2(c));
    order = 3;
    EXPECT(fmi2SetRealInputDerivatives(c, &ag, 1, &order, &nan) == fmi2Error);
    EXPECT(ready2(c));
    EXPECT(fmi2SetRealInputDerivatives(c, &ag, 1, &order, &v) == fmi2OK);
    vr = VR_DAG;
    EXPECT(fmi2SetReal(c, &vr, 1, &v) == fmi2Error); /* dag is FMI 3's: FMI 2 gives input derivatives */
    EXPECT(ready2(c));
    v = 5.0;
    EXPECT(fmi2SetReal(c, &ag, 1, &v) == fmi2OK);
    EXPECT(fmi2DoStep(c, 0.0, -0.02, 1) == fmi2Error);
    EXPECT(ready2(c));
    EXPECT(fmi2DoStep(c, 0.0, NAN, 1) == fmi2Error);
    EXPECT(ready2(c));
    EXPECT(fmi2DoStep(c, 3.0, 0.02, 1) == fmi2Error); /* not the FMU's time */
    EXPECT(ready2(c));
    EXPECT(fmi2DoStep(c, 0.0, 1e300, 1) == fmi2Error); /* huge step */
    EXPECT(ready2(c));
    EXPECT(fmi2Terminate(c) == fmi2OK);
    EXPECT(fmi2SetReal(c, &ag, 1, &v) == fmi2Error); /* terminated: no more input */
    EXPECT(fmi2Reset(c) == fmi2OK);

    /* FMU state: NULLs, short buffers, garbage */
    EXPECT(fmi2GetFMUstate(c, NULL) == fmi2Error);
    EXPECT(fmi2SetFMUstate(c, NULL) == fmi2Error);
    EXPECT(fmi2Reset(c) == fmi2OK);
    EXPECT(fmi2GetFMUstate(c, &state) == fmi2OK);
    EXPECT(fmi2SerializedFMUstateSize(c, state, &size) == fmi2OK && size > sizeof(blob));
    EXPECT(fmi2SerializeFMUstate(c, state, blob, sizeof(blob)) == fmi2Error);
    memset(blob, 0x5a, sizeof(blob));
    EXPECT(fmi2DeSerializeFMUstate(c, blob, sizeof(blob), &state) == fmi2Error);
    {
        fmi2Byte *big = calloc(1, size);
        EXPECT(fmi2DeSerializeFMUstate(c, big, size, &state) == fmi2Error); /* wrong magic */
        free(big);
    }
    EXPECT(failed2(c));
    EXPECT(fmi2SetFMUstate(c, state) == fmi2OK && !failed2(c)); /* a state saved before the error restores */
    EXPECT(fmi2FreeFMUstate(c, &state) == fmi2OK && state == NULL);
    EXPECT(fmi2FreeFMUstate(c, NULL) == fmi2Error);
    EXPECT(fmi2Reset(c) == fmi2OK);
    EXPECT(fmi2GetDirectionalDerivative(c, &vr, 1, &vr, 1, &v, &v) == fmi2Error && failed2(c));
    EXPECT(fmi2CancelStep(c) == fmi2Error);

    /* the sensitivities: a column or level past the last, a selection that is no parameter's value reference */
    EXPECT(fmi2Reset(c) == fmi2OK && ready2(c));
    vr = VR_DA + NSENS;
    EXPECT(fmi2GetReal(c, &vr, 1, &v) == fmi2Error && failed2(c));
    EXPECT(fmi2Reset(c) == fmi2OK && ready2(c));
    vr = VR_DFS + 1000 * NLEVELS;
    EXPECT(fmi2GetReal(c, &vr, 1, &v) == fmi2Error && failed2(c));
    EXPECT(fmi2Reset(c) == fmi2OK && ready2(c));
    vr = VR_DZ + NSENS - 1; /* the last column, off: 0 */
    EXPECT(fmi2GetReal(c, &vr, 1, &v) == fmi2OK && v == 0.0);
    {
        const fmi2Real selections[] = {VR_K + NLEVELS, VR_A + 1000, 1.5, -VR_K, 1e300, NAN};
        fmi2ValueReference column = VR_SENSITIVITY + NSENS - 1;
        size_t j;
        for (j = 0; j < sizeof(selections) / sizeof(selections[0]); j++) {
            EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK &&
                   fmi2EnterInitializationMode(c) == fmi2OK);
            EXPECT(fmi2SetReal(c, &column, 1, &selections[j]) == (isfinite(selections[j]) ? fmi2OK : fmi2Error));
            if (isfinite(selections[j])) EXPECT(fmi2ExitInitializationMode(c) == fmi2Error && failed2(c));
        }
        column = VR_SENSITIVITY + NSENS; /* no such column */
        EXPECT(fmi2Reset(c) == fmi2OK && fmi2EnterInitializationMode(c) == fmi2OK);
        v = VR_K;
        EXPECT(fmi2SetReal(c, &column, 1, &v) == fmi2Error);
    }
    /* every column asked for, stepped and read: the sanitizers watch the sensitivities' arrays */
    {
        fmi2ValueReference columns[NSENS], read[NSENS];
        fmi2Real values[NSENS], out[NSENS];
        int j;
        for (j = 0; j < NSENS; j++) {
            columns[j] = VR_SENSITIVITY + j;
            values[j] = VR_M + 1000 * (j / NLEVELS % 8) + j % NLEVELS;
            read[j] = VR_DA + 1000 * (NLEVELS - 1) + j;
        }
        EXPECT(fmi2Reset(c) == fmi2OK && fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == fmi2OK &&
               fmi2EnterInitializationMode(c) == fmi2OK);
        EXPECT(fmi2SetReal(c, columns, NSENS, values) == fmi2OK && fmi2ExitInitializationMode(c) == fmi2OK);
        v = 3.0;
        EXPECT(fmi2SetReal(c, &ag, 1, &v) == fmi2OK && fmi2DoStep(c, 0.0, 0.05, 1) == fmi2OK);
        EXPECT(fmi2GetReal(c, read, NSENS, out) == fmi2OK);
        for (j = 0; j < NSENS; j++) EXPECT(isfinite(out[j]));
    }
    fmi2FreeInstance(c);

    /* Model Exchange */
    c = fmi2Instantiate("me", fmi2ModelExchange, INSTANTIATION_TOKEN, "", &callbacks, 0, 0);
    EXPECT(c != NULL);
    EXPECT(fmi2SetContinuousStates(c, x, NX) == fmi2Error); /* wrong state */
    EXPECT(fmi2Reset(c) == fmi2OK && ready_me2(c));
    memset(x, 0, sizeof(x));
    EXPECT(fmi2SetContinuousStates(c, x, NX + 1) == fmi2Error);
    EXPECT(fmi2SetContinuousStates(c, NULL, NX) == fmi2Error);
    EXPECT(fmi2Reset(c) == fmi2OK && ready_me2(c));
    x[3] = INFINITY;
    EXPECT(fmi2SetContinuousStates(c, x, NX) == fmi2Error);
    EXPECT(fmi2GetDerivatives(c, NULL, NX) == fmi2Error);
    EXPECT(fmi2GetDerivatives(c, x, 2) == fmi2Error);
    EXPECT(fmi2GetEventIndicators(c, x, 3) == fmi2Error);
    EXPECT(fmi2Reset(c) == fmi2OK && ready_me2(c));
    EXPECT(fmi2SetTime(c, NAN) == fmi2Error && failed2(c));
    EXPECT(fmi2Reset(c) == fmi2OK && ready_me2(c));
    EXPECT(fmi2CompletedIntegratorStep(c, 1, NULL, NULL) == fmi2Error && failed2(c));
    EXPECT(fmi2Reset(c) == fmi2OK && ready_me2(c));
    vr = VR_DA; /* Model Exchange does not integrate the sensitivities */
    EXPECT(fmi2GetReal(c, &vr, 1, &v) == fmi2Error && failed2(c));
    fmi2FreeInstance(c);
}

/* whether an FMI 3 instance is in the error state (FMI 3 has no GetStatus: the harness looks inside) */
static int failed3(fmi3Instance c) { return ((ModelInstance *)c)->st.mode == Failed; }

static void fmi3_abuse(void) {
    fmi3Instance c;
    fmi3ValueReference vr = VR_K, bad = 123456;
    fmi3Float64 v = 1.0, nan = NAN;
    fmi3Boolean b1, b2, b3;
    fmi3Float64 last;
    fmi3FMUState state = NULL;
    fmi3Byte blob[8];

    EXPECT(fmi3InstantiateCoSimulation("x", "{wrong}", "", 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL) == NULL);
    EXPECT(fmi3InstantiateCoSimulation(NULL, INSTANTIATION_TOKEN, "", 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL) ==
           NULL);
    EXPECT(fmi3InstantiateCoSimulation("x", INSTANTIATION_TOKEN, "", 0, 0, 1, 0, NULL, 0, NULL, logger3, NULL) ==
           NULL); /* event mode asked, not offered */
    EXPECT(fmi3InstantiateScheduledExecution("x", INSTANTIATION_TOKEN, "", 0, 0, NULL, logger3, NULL, NULL, NULL) ==
           NULL);
    EXPECT(fmi3DoStep(NULL, 0.0, 0.02, 1, &b1, &b2, &b3, &last) == fmi3Error);
    EXPECT(fmi3GetFloat64(NULL, &vr, 1, &v, 1) == fmi3Error);
    c = fmi3InstantiateCoSimulation("cs", INSTANTIATION_TOKEN, "", 0, 1, 0, 0, NULL, 0, NULL, logger3, NULL);
    EXPECT(c != NULL);
    EXPECT(fmi3GetFloat64(c, &vr, 1, &v, 2) == fmi3Error); /* values for scalars mismatch */
    EXPECT(failed3(c));
    EXPECT(fmi3GetFloat64(c, &bad, 1, &v, 1) == fmi3Error);
    EXPECT(fmi3Reset(c) == fmi3OK && !failed3(c));
    EXPECT(fmi3SetFloat64(c, &vr, 1, &nan, 1) == fmi3Error && failed3(c));
    EXPECT(fmi3SetFloat64(c, NULL, 1, NULL, 1) == fmi3Error);
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3GetInt32(c, &vr, 1, NULL, 1) == fmi3Error && failed3(c));
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3GetBinary(c, &vr, 1, NULL, NULL, 1) == fmi3Error && failed3(c));
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3GetClock(c, &vr, 1, NULL) == fmi3Error);
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3EnterInitializationMode(c, 0, 0.0, NAN, 0, 0.0) == fmi3Error && failed3(c));
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    v = 0.5;
    vr = VR_N;
    EXPECT(fmi3SetFloat64(c, &vr, 1, &v, 1) == fmi3OK);
    EXPECT(fmi3ExitInitializationMode(c) == fmi3Error); /* n < 1 */
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    EXPECT(fmi3ExitInitializationMode(c) == fmi3OK);
    vr = VR_D3AG;
    EXPECT(fmi3SetFloat64(c, &vr, 1, &v, 1) == fmi3OK); /* the derivatives of ag are inputs in FMI 3 */
    EXPECT(fmi3SetFloat64(c, &vr, 1, &nan, 1) == fmi3Error && failed3(c));
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    EXPECT(fmi3ExitInitializationMode(c) == fmi3OK);
    EXPECT(fmi3DoStep(c, 0.0, 0.02, 1, NULL, &b2, &b3, &last) == fmi3Error);
    EXPECT(fmi3DoStep(c, 0.0, 0.02, 1, &b1, &b2, &b3, &last) == fmi3Error); /* failed: no more steps */
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    EXPECT(fmi3ExitInitializationMode(c) == fmi3OK);
    EXPECT(fmi3DoStep(c, 0.0, -1.0, 1, &b1, &b2, &b3, &last) == fmi3Error && failed3(c));
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    EXPECT(fmi3ExitInitializationMode(c) == fmi3OK);
    EXPECT(fmi3Terminate(c) == fmi3OK);
    EXPECT(fmi3SetInt32(c, &vr, 0, NULL, 0) == fmi3Error && failed3(c)); /* the stubs keep the state guard */
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3GetFMUState(c, &state) == fmi3OK);
    EXPECT(fmi3DeserializeFMUState(c, blob, sizeof(blob), &state) == fmi3Error);
    EXPECT(fmi3SerializeFMUState(c, state, blob, sizeof(blob)) == fmi3Error);
    EXPECT(fmi3SetFMUState(c, state) == fmi3OK && !failed3(c));
    EXPECT(fmi3FreeFMUState(c, &state) == fmi3OK);
    EXPECT(fmi3GetDirectionalDerivative(c, &vr, 1, &vr, 1, &v, 1, &v, 1) == fmi3Error && failed3(c));
    EXPECT(fmi3Reset(c) == fmi3OK);
    EXPECT(fmi3UpdateDiscreteStates(c, NULL, NULL, NULL, NULL, NULL, NULL) == fmi3Error); /* not in event mode */
    fmi3FreeInstance(c);
    fmi3FreeInstance(NULL);
}

int main(void) {
    fmi2_abuse();
    fmi3_abuse();
    if (failures) {
        fprintf(stderr, "%d of %d checks failed\n", failures, checks);
        return 1;
    }
    printf("passed %d checks\n", checks);
    return 0;
}
