/* FMI 3.0 wrapper (Model Exchange and Co-Simulation) around the model core. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model.h"

#define ALL_MODES (StartAndEnd | Instantiated | InitializationMode | EventMode | ContinuousTimeMode | StepMode | Terminated | Failed)
#define CONFIGURING (Instantiated | InitializationMode)
#define RUNNING (EventMode | ContinuousTimeMode | StepMode)

typedef struct {
    ModelInstance comp; /* first member: an fmi3Instance is a ModelInstance* */
    fmi3LogMessageCallback logMessage;
    char name[128];
} Instance3;

static void forward_log(ModelInstance *comp, Status status, const char *category, const char *message) {
    Instance3 *inst = (Instance3 *)comp;
    if (inst->logMessage) inst->logMessage(comp->environment, (fmi3Status)status, category, message);
}

static fmi3Status done(ModelInstance *comp, Status status) {
    if (status >= StatusError) comp->st.mode = Failed;
    return (fmi3Status)status;
}

#define GUARD(function, allowed)                                                                    \
    ModelInstance *comp = (ModelInstance *)instance;                                                \
    if (!comp) return fmi3Error;                                                                    \
    if (model_invalid_state(comp, function, allowed)) return fmi3Error;

/* an entry point this FMU does not support: refuse it with a reason */
#define UNSUPPORTED(function, signature)                                                            \
    fmi3Status function signature {                                                                 \
        ModelInstance *comp = (ModelInstance *)instance;                                            \
        if (!comp) return fmi3Error;                                                                \
        model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: not supported by this FMU", #function); \
        return fmi3Error;                                                                           \
    }

/* a get/set of a type the model has no variables of: fine for zero references, else an error */
#define NO_VARIABLES(function, ctype, constness)                                                                  \
    fmi3Status function(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, constness ctype values[], \
                        size_t nValues) {                                                                         \
        ModelInstance *comp = (ModelInstance *)instance;                                                          \
        (void)vr;                                                                                                 \
        (void)values;                                                                                             \
        (void)nValues;                                                                                            \
        if (!comp) return fmi3Error;                                                                              \
        if (nvr == 0) return fmi3OK;                                                                              \
        model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: the model has no variables of this type", #function); \
        return fmi3Error;                                                                                         \
    }

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    GUARD("fmi3SetDebugLogging", ALL_MODES)
    return (fmi3Status)model_set_debug_logging(comp, loggingOn, nCategories, categories, "fmi3SetDebugLogging");
}

static fmi3Instance instantiate(InterfaceType type, fmi3String instanceName, fmi3String instantiationToken,
                                fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    Instance3 *inst;
    int j;
    if (!instanceName || !instantiationToken || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0) {
        if (logMessage) logMessage(env, fmi3Error, "logStatusError", "instantiate: instantiation token does not match");
        return NULL;
    }
    inst = (Instance3 *)calloc(1, sizeof(Instance3));
    if (!inst) return NULL;
    inst->logMessage = logMessage;
    strncpy(inst->name, instanceName, sizeof(inst->name) - 1);
    inst->comp.instanceName = inst->name;
    inst->comp.environment = env;
    inst->comp.log = forward_log;
    inst->comp.type = type;
    inst->comp.loggingOn = loggingOn;
    for (j = 0; j < N_LOG_CATEGORIES; j++) inst->comp.logCategory[j] = loggingOn;
    model_set_defaults(&inst->comp);
    inst->comp.st.mode = Instantiated;
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate(ModelExchange, instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath;
    (void)visible;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    (void)earlyReturnAllowed;
    if (eventModeUsed) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: the FMU has no event mode (hasEventMode=false)");
        return NULL;
    }
    return instantiate(CoSimulation, instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    GUARD("fmi3EnterInitializationMode", Instantiated)
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!isfinite(startTime)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3EnterInitializationMode: start time must be finite");
        return fmi3Error;
    }
    comp->st.time = startTime;
    comp->st.mode = InitializationMode;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    GUARD("fmi3ExitInitializationMode", InitializationMode)
    if (model_check_parameters(comp) != StatusOK) return done(comp, StatusError);
    comp->cacheValid = 0;
    comp->st.mode = comp->type == CoSimulation ? StepMode : EventMode;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    GUARD("fmi3EnterEventMode", EventMode | ContinuousTimeMode)
    comp->st.mode = EventMode;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    GUARD("fmi3Terminate", RUNNING)
    comp->st.mode = Terminated;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    GUARD("fmi3Reset", ALL_MODES)
    model_set_defaults(comp);
    comp->st.mode = Instantiated;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    size_t i;
    GUARD("fmi3GetFloat64", CONFIGURING | RUNNING | Terminated)
    if (nvr > 0 && (model_null_pointer(comp, "fmi3GetFloat64", "valueReferences", vr) ||
                    model_null_pointer(comp, "fmi3GetFloat64", "values", values)))
        return fmi3Error;
    if (nValues != nvr) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3GetFloat64: %lu values for %lu scalar references",
                  (unsigned long)nValues, (unsigned long)nvr);
        return fmi3Error;
    }
    for (i = 0; i < nvr; i++)
        if (model_get_float64(comp, vr[i], &values[i]) != StatusOK) return fmi3Error;
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    size_t i;
    GUARD("fmi3SetFloat64", CONFIGURING | RUNNING)
    if (nvr > 0 && (model_null_pointer(comp, "fmi3SetFloat64", "valueReferences", vr) ||
                    model_null_pointer(comp, "fmi3SetFloat64", "values", values)))
        return fmi3Error;
    if (nValues != nvr) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3SetFloat64: %lu values for %lu scalar references",
                  (unsigned long)nValues, (unsigned long)nvr);
        return fmi3Error;
    }
    for (i = 0; i < nvr; i++)
        if (model_set_float64(comp, vr[i], values[i]) != StatusOK) return fmi3Error;
    return fmi3OK;
}

NO_VARIABLES(fmi3GetFloat32, fmi3Float32, )
NO_VARIABLES(fmi3GetInt8, fmi3Int8, )
NO_VARIABLES(fmi3GetUInt8, fmi3UInt8, )
NO_VARIABLES(fmi3GetInt16, fmi3Int16, )
NO_VARIABLES(fmi3GetUInt16, fmi3UInt16, )
NO_VARIABLES(fmi3GetInt32, fmi3Int32, )
NO_VARIABLES(fmi3GetUInt32, fmi3UInt32, )
NO_VARIABLES(fmi3GetInt64, fmi3Int64, )
NO_VARIABLES(fmi3GetUInt64, fmi3UInt64, )
NO_VARIABLES(fmi3GetBoolean, fmi3Boolean, )
NO_VARIABLES(fmi3GetString, fmi3String, )
NO_VARIABLES(fmi3SetFloat32, fmi3Float32, const)
NO_VARIABLES(fmi3SetInt8, fmi3Int8, const)
NO_VARIABLES(fmi3SetUInt8, fmi3UInt8, const)
NO_VARIABLES(fmi3SetInt16, fmi3Int16, const)
NO_VARIABLES(fmi3SetUInt16, fmi3UInt16, const)
NO_VARIABLES(fmi3SetInt32, fmi3Int32, const)
NO_VARIABLES(fmi3SetUInt32, fmi3UInt32, const)
NO_VARIABLES(fmi3SetInt64, fmi3Int64, const)
NO_VARIABLES(fmi3SetUInt64, fmi3UInt64, const)
NO_VARIABLES(fmi3SetBoolean, fmi3Boolean, const)
NO_VARIABLES(fmi3SetString, fmi3String, const)

/* the stubs below name their parameters only to match the standard's prototypes */
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
UNSUPPORTED(fmi3GetBinary, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                            fmi3Binary values[], size_t nValues))
UNSUPPORTED(fmi3SetBinary, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                            const size_t valueSizes[], const fmi3Binary values[], size_t nValues))
UNSUPPORTED(fmi3GetClock, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]))
UNSUPPORTED(fmi3SetClock, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]))
UNSUPPORTED(fmi3GetNumberOfVariableDependencies,
            (fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies))
UNSUPPORTED(fmi3GetVariableDependencies,
            (fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
             fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
             fmi3DependencyKind dependencyKinds[], size_t nDependencies))
UNSUPPORTED(fmi3GetDirectionalDerivative,
            (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
             const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
             fmi3Float64 sensitivity[], size_t nSensitivity))
UNSUPPORTED(fmi3GetAdjointDerivative,
            (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
             const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
             fmi3Float64 sensitivity[], size_t nSensitivity))
UNSUPPORTED(fmi3EnterConfigurationMode, (fmi3Instance instance))
UNSUPPORTED(fmi3ExitConfigurationMode, (fmi3Instance instance))
UNSUPPORTED(fmi3GetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                     fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]))
UNSUPPORTED(fmi3GetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                      fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                      fmi3IntervalQualifier qualifiers[]))
UNSUPPORTED(fmi3GetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 shifts[]))
UNSUPPORTED(fmi3GetShiftFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[]))
UNSUPPORTED(fmi3SetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                     const fmi3Float64 intervals[]))
UNSUPPORTED(fmi3SetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                      const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))
UNSUPPORTED(fmi3SetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 shifts[]))
UNSUPPORTED(fmi3SetShiftFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))
UNSUPPORTED(fmi3EvaluateDiscreteStates, (fmi3Instance instance))
UNSUPPORTED(fmi3GetOutputDerivatives, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                       const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues))
UNSUPPORTED(fmi3ActivateModelPartition,
            (fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime))
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

/* ---- FMU state: a plain copy of ModelState ---- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    GUARD("fmi3GetFMUState", CONFIGURING | RUNNING | Terminated)
    if (model_null_pointer(comp, "fmi3GetFMUState", "FMUState", FMUState)) return fmi3Error;
    if (!*FMUState) *FMUState = malloc(sizeof(ModelState));
    if (!*FMUState) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3GetFMUState: out of memory");
        return fmi3Error;
    }
    memcpy(*FMUState, &comp->st, sizeof(ModelState));
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    GUARD("fmi3SetFMUState", CONFIGURING | RUNNING | Terminated)
    if (model_null_pointer(comp, "fmi3SetFMUState", "FMUState", FMUState)) return fmi3Error;
    memcpy(&comp->st, FMUState, sizeof(ModelState));
    comp->cacheValid = 0;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    GUARD("fmi3FreeFMUState", ALL_MODES)
    if (model_null_pointer(comp, "fmi3FreeFMUState", "FMUState", FMUState)) return fmi3Error;
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    GUARD("fmi3SerializedFMUStateSize", ALL_MODES)
    (void)FMUState;
    if (model_null_pointer(comp, "fmi3SerializedFMUStateSize", "size", size)) return fmi3Error;
    *size = sizeof(SerializedState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    GUARD("fmi3SerializeFMUState", ALL_MODES)
    return (fmi3Status)model_serialize(comp, FMUState, serializedState, size, "fmi3SerializeFMUState");
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    ModelState st;
    GUARD("fmi3DeserializeFMUState", ALL_MODES)
    if (model_null_pointer(comp, "fmi3DeserializeFMUState", "FMUState", FMUState) ||
        model_deserialize(comp, serializedState, size, &st, "fmi3DeserializeFMUState"))
        return fmi3Error;
    if (!*FMUState) *FMUState = malloc(sizeof(ModelState));
    if (!*FMUState) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3DeserializeFMUState: out of memory");
        return fmi3Error;
    }
    memcpy(*FMUState, &st, sizeof(ModelState));
    return fmi3OK;
}

/* ---- Model Exchange ---- */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    GUARD("fmi3UpdateDiscreteStates", EventMode)
    /* no discrete states and no time events; NULL outputs are allowed by the standard */
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    GUARD("fmi3EnterContinuousTimeMode", EventMode)
    comp->st.mode = ContinuousTimeMode;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    GUARD("fmi3CompletedIntegratorStep", ContinuousTimeMode)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (model_null_pointer(comp, "fmi3CompletedIntegratorStep", "enterEventMode", enterEventMode) ||
        model_null_pointer(comp, "fmi3CompletedIntegratorStep", "terminateSimulation", terminateSimulation))
        return fmi3Error;
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    GUARD("fmi3SetTime", EventMode | ContinuousTimeMode)
    if (!isfinite(time)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3SetTime: time must be finite");
        return fmi3Error;
    }
    comp->st.time = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    GUARD("fmi3SetContinuousStates", ContinuousTimeMode)
    return (fmi3Status)model_set_states(comp, x, nx, "fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nx) {
    GUARD("fmi3GetContinuousStateDerivatives", CONFIGURING | RUNNING | Terminated)
    return (fmi3Status)model_get_derivatives(comp, derivatives, nx, "fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t ni) {
    GUARD("fmi3GetEventIndicators", CONFIGURING | RUNNING | Terminated)
    (void)eventIndicators;
    if (ni == 0) return fmi3OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi3GetEventIndicators: the model has no event indicators");
    return fmi3Error;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    GUARD("fmi3GetContinuousStates", CONFIGURING | RUNNING | Terminated)
    return (fmi3Status)model_get_states(comp, x, nx, "fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nx) {
    GUARD("fmi3GetNominalsOfContinuousStates", CONFIGURING | RUNNING | Terminated)
    return (fmi3Status)model_get_nominals(comp, nominals, nx, "fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    GUARD("fmi3GetNumberOfEventIndicators", ALL_MODES)
    if (model_null_pointer(comp, "fmi3GetNumberOfEventIndicators", "nEventIndicators", nEventIndicators))
        return fmi3Error;
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    GUARD("fmi3GetNumberOfContinuousStates", ALL_MODES)
    if (model_null_pointer(comp, "fmi3GetNumberOfContinuousStates", "nContinuousStates", nContinuousStates))
        return fmi3Error;
    *nContinuousStates = NX;
    return fmi3OK;
}

/* ---- Co-Simulation ---- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    GUARD("fmi3EnterStepMode", StepMode)
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Status status;
    GUARD("fmi3DoStep", StepMode)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (model_null_pointer(comp, "fmi3DoStep", "eventHandlingNeeded", eventHandlingNeeded) ||
        model_null_pointer(comp, "fmi3DoStep", "terminateSimulation", terminateSimulation) ||
        model_null_pointer(comp, "fmi3DoStep", "earlyReturn", earlyReturn) ||
        model_null_pointer(comp, "fmi3DoStep", "lastSuccessfulTime", lastSuccessfulTime))
        return fmi3Error;
    status = model_do_step(comp, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = comp->st.time;
    return done(comp, status);
}
