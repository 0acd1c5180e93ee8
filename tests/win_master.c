/* A minimal FMI co-simulation master for Windows, cross-compiled with mingw-w64 by tests/test_windows.py
 * and run under wine: it loads the FMU's win64 DLL, instantiates and initializes it, and runs one
 * record through fmu/record_loop.c (compiled in), as hysid's runner does on Linux.
 *
 * usage: win_master FMI DLL TOKEN INPUT OUTPUT
 *   INPUT:  "kind dt samples parameters outputs", then `parameters` lines "vr value", a line of the
 *           `outputs` value references, a line of the input value references ag dag d2ag d3ag,
 *           then one ag sample per line
 *   OUTPUT: one line per sample, the outputs with 17 significant digits
 * exit status 0 when every call succeeded, else 1 with the reason on stderr */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <windows.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"
#include "record_loop.h"

static HMODULE dll;

/* a function of the DLL, or exit naming it */
static void (*symbol(const char *name))(void) {
    FARPROC p = GetProcAddress(dll, name);
    if (!p) {
        fprintf(stderr, "the DLL does not export %s\n", name);
        exit(1);
    }
    return (void (*)(void))p;
}

#define FUNCTION(type, name) ((type *)symbol(name))

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    va_list args;
    (void)env;
    (void)name;
    fprintf(stderr, "[%d] %s: ", status, category);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "[%d] %s: %s\n", status, category, message);
}

static void *allocate(size_t n, size_t size) { return calloc(n, size); }

static int check(int status, const char *what) {
    if (status > 1) {
        fprintf(stderr, "%s returned %d\n", what, status);
        exit(1);
    }
    return status;
}

int main(int argc, char **argv) {
    FILE *in, *out;
    int fmi, kind, i, nParameters, nOutputs, status;
    size_t n, k;
    double dt, *ag, *values, *work, *results;
    unsigned *parameterVr, *outputVr;
    RecordRun run;
    if (argc != 6) {
        fprintf(stderr, "usage: %s FMI DLL TOKEN INPUT OUTPUT\n", argv[0]);
        return 2;
    }
    fmi = atoi(argv[1]);
    in = fopen(argv[4], "r");
    if (!in || fscanf(in, "%d %lf %zu %d %d", &kind, &dt, &n, &nParameters, &nOutputs) != 5) {
        fprintf(stderr, "cannot read %s\n", argv[4]);
        return 2;
    }
    memset(&run, 0, sizeof(run));
    parameterVr = malloc(nParameters * sizeof(unsigned));
    values = malloc(nParameters * sizeof(double));
    outputVr = malloc(nOutputs * sizeof(unsigned));
    ag = malloc(n * sizeof(double));
    work = malloc(5 * n * sizeof(double));
    results = malloc(n * nOutputs * sizeof(double));
    for (i = 0; i < nParameters; i++)
        if (fscanf(in, "%u %lf", &parameterVr[i], &values[i]) != 2) return 2;
    for (i = 0; i < nOutputs; i++)
        if (fscanf(in, "%u", &outputVr[i]) != 1) return 2;
    for (i = 0; i < 4; i++) /* ag, then FMI 3's dag, d2ag, d3ag (0 for FMI 2) */
        if (fscanf(in, "%u", &run.inputVr[i]) != 1) return 2;
    for (k = 0; k < n; k++)
        if (fscanf(in, "%lf", &ag[k]) != 1) return 2;
    fclose(in);
    run.fmiVersion = fmi;
    run.outputVr = outputVr;
    run.nOutputs = (size_t)nOutputs;
    run.ag = ag;
    run.n = n;
    run.t0 = 0.0;
    run.dt = dt;
    run.kind = kind;
    run.work = work;
    run.out = results;

    dll = LoadLibraryA(argv[2]);
    if (!dll) {
        fprintf(stderr, "cannot load %s (error %lu)\n", argv[2], (unsigned long)GetLastError());
        return 1;
    }
    if (fmi == 2) {
        const fmi2CallbackFunctions callbacks = {logger2, allocate, free, NULL, NULL};
        fmi2Component c = FUNCTION(fmi2InstantiateTYPE, "fmi2Instantiate")("win", fmi2CoSimulation, argv[3], "",
                                                                          &callbacks, fmi2False, fmi2False);
        if (!c) {
            fprintf(stderr, "fmi2Instantiate failed\n");
            return 1;
        }
        check(FUNCTION(fmi2SetupExperimentTYPE, "fmi2SetupExperiment")(c, fmi2False, 0.0, 0.0, fmi2False, 0.0),
              "fmi2SetupExperiment");
        check(FUNCTION(fmi2EnterInitializationModeTYPE, "fmi2EnterInitializationMode")(c),
              "fmi2EnterInitializationMode");
        check(FUNCTION(fmi2SetRealTYPE, "fmi2SetReal")(c, parameterVr, nParameters, values), "fmi2SetReal");
        check(FUNCTION(fmi2ExitInitializationModeTYPE, "fmi2ExitInitializationMode")(c), "fmi2ExitInitializationMode");
        run.instance = c;
        run.fmi2SetReal = FUNCTION(fmi2SetRealTYPE, "fmi2SetReal");
        run.fmi2SetRealInputDerivatives = FUNCTION(fmi2SetRealInputDerivativesTYPE, "fmi2SetRealInputDerivatives");
        run.fmi2DoStep = FUNCTION(fmi2DoStepTYPE, "fmi2DoStep");
        run.fmi2GetReal = FUNCTION(fmi2GetRealTYPE, "fmi2GetReal");
        status = hysid_run_record(&run);
        FUNCTION(fmi2FreeInstanceTYPE, "fmi2FreeInstance")(c);
    } else {
        fmi3Instance c = FUNCTION(fmi3InstantiateCoSimulationTYPE, "fmi3InstantiateCoSimulation")(
            "win", argv[3], "", fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL, logger3, NULL);
        if (!c) {
            fprintf(stderr, "fmi3InstantiateCoSimulation failed\n");
            return 1;
        }
        check(FUNCTION(fmi3EnterInitializationModeTYPE, "fmi3EnterInitializationMode")(c, fmi3False, 0.0, 0.0,
                                                                                       fmi3False, 0.0),
              "fmi3EnterInitializationMode");
        check(FUNCTION(fmi3SetFloat64TYPE, "fmi3SetFloat64")(c, parameterVr, nParameters, values, nParameters),
              "fmi3SetFloat64");
        check(FUNCTION(fmi3ExitInitializationModeTYPE, "fmi3ExitInitializationMode")(c), "fmi3ExitInitializationMode");
        run.instance = c;
        run.fmi3SetFloat64 = FUNCTION(fmi3SetFloat64TYPE, "fmi3SetFloat64");
        run.fmi3DoStep = FUNCTION(fmi3DoStepTYPE, "fmi3DoStep");
        run.fmi3GetFloat64 = FUNCTION(fmi3GetFloat64TYPE, "fmi3GetFloat64");
        status = hysid_run_record(&run);
        FUNCTION(fmi3FreeInstanceTYPE, "fmi3FreeInstance")(c);
    }
    if (status > 1) {
        fprintf(stderr, "the record failed at step %ld (call %d) with status %d\n", run.failedStep, run.failedCall,
                status);
        return 1;
    }
    out = fopen(argv[5], "w");
    if (!out) return 1;
    for (k = 0; k < n; k++) {
        for (i = 0; i < nOutputs; i++) fprintf(out, i ? " %.17g" : "%.17g", results[k * nOutputs + i]);
        fputc('\n', out);
    }
    fclose(out);
    FreeLibrary(dll);
    return 0;
}
