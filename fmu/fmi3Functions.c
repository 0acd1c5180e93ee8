/* FMI 3.0 entry points (Model Exchange and Co-Simulation): FMI 3 types in, instance.c's bodies called. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"
#include "integrator.h"

typedef struct {
    ModelInstance comp; /* first member: an fmi3Instance is a ModelInstance* */
    fmi3LogMessageCallback logMessage;
    char name[128];
} Instance3;

static void forward_log(ModelInstance *comp, Status status, const char *category, const char *message) {
    Instance3 *inst = (Instance3 *)comp;
    if (inst->logMessage) inst->logMessage(comp->environment, (fmi3Status)status, category, message);
}

static void *allocate(ModelInstance *comp, size_t size) {
    (void)comp;
    return malloc(size);
}

static void release(ModelInstance *comp, void *p) {
    (void)comp;
    free(p);
}

/* Every entry point opens with BEGIN(mask): the shared guard, naming the function by C99's __func__
 * (its name is written once, in its signature); and returns through END, the shared error state. */
#define BEGIN(mask)                                  \
    ModelInstance *comp = (ModelInstance *)instance; \
    if (instance_refuse(comp, __func__, mask)) return fmi3Error;
#define END(status) return (fmi3Status)instance_done(comp, (status))

/* an entry point this FMU does not support: refused with a reason, through the same guard */
#define UNSUPPORTED(function, signature)           \
    fmi3Status function signature {                \
        BEGIN(MASK_ANY)                            \
        END(instance_unsupported(comp, __func__)); \
    }

/* a get/set of a type the model has no variables of: fine for zero references, else an error */
#define NO_VARIABLES(function, mask, ctype, constness)                                                              \
    fmi3Status function(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, constness ctype values[], \
                        size_t nValues) {                                                                           \
        BEGIN(mask)                                                                                                 \
        (void)vr;                                                                                                   \
        (void)values;                                                                                               \
        (void)nValues;                                                                                              \
        END(instance_no_variables(comp, nvr, __func__));                                                            \
    }

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    BEGIN(MASK_ANY)
    END(instance_set_debug_logging(comp, loggingOn, nCategories, categories, __func__));
}

/* no instance: the reason goes to the importer's logger, prefixed with the function's name */
static fmi3Instance refuse_instantiation(fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
                                         const char *function, const char *reason) {
    char message[256];
    if (logMessage) {
        snprintf(message, sizeof(message), "%s: %s", function, reason);
        logMessage(env, fmi3Error, "logStatusError", message);
    }
    return NULL;
}

static fmi3Instance instantiate(InterfaceType type, fmi3String instanceName, fmi3String instantiationToken,
                                fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
                                const char *function) {
    Instance3 *inst;
    if (!instanceName || !instantiationToken || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0)
        return refuse_instantiation(env, logMessage, function, "instantiation token does not match");
    inst = (Instance3 *)calloc(1, sizeof(Instance3));
    if (!inst) return NULL;
    inst->logMessage = logMessage;
    strncpy(inst->name, instanceName, sizeof(inst->name) - 1);
    inst->comp.environment = env;
    inst->comp.log = forward_log;
    inst->comp.allocate = allocate;
    inst->comp.release = release;
    instance_init(&inst->comp, type, 3, inst->name, loggingOn);
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate(ModelExchange, instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage,
                       __func__);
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
    if (eventModeUsed)
        return refuse_instantiation(instanceEnvironment, logMessage, __func__,
                                    "the FMU has no event mode (hasEventMode=false)");
    return instantiate(CoSimulation, instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage,
                       __func__);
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
    return refuse_instantiation(instanceEnvironment, logMessage, __func__, "Scheduled Execution is not supported");
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Status status;
    BEGIN(MASK_ENTER_INITIALIZATION)
    (void)stopTimeDefined;
    (void)stopTime;
    status = instance_setup_experiment(comp, toleranceDefined, tolerance, startTime, __func__);
    if (status == StatusOK) comp->st.mode = InitializationMode;
    END(status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    BEGIN(MASK_EXIT_INITIALIZATION)
    END(instance_exit_initialization(comp));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    BEGIN(MASK_ENTER_EVENT_MODE)
    comp->st.mode = EventMode;
    END(StatusOK);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    BEGIN(MASK_TERMINATE)
    comp->st.mode = Terminated;
    END(StatusOK);
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    BEGIN(MASK_ANY)
    END(instance_reset(comp));
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    BEGIN(MASK_GET)
    END(instance_get_float64(comp, vr, nvr, values, nValues, __func__));
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    BEGIN(MASK_SET)
    END(instance_set_float64(comp, vr, nvr, values, nValues, __func__));
}

NO_VARIABLES(fmi3GetFloat32, MASK_GET, fmi3Float32, )
NO_VARIABLES(fmi3GetInt8, MASK_GET, fmi3Int8, )
NO_VARIABLES(fmi3GetUInt8, MASK_GET, fmi3UInt8, )
NO_VARIABLES(fmi3GetInt16, MASK_GET, fmi3Int16, )
NO_VARIABLES(fmi3GetUInt16, MASK_GET, fmi3UInt16, )
NO_VARIABLES(fmi3GetInt32, MASK_GET, fmi3Int32, )
NO_VARIABLES(fmi3GetUInt32, MASK_GET, fmi3UInt32, )
NO_VARIABLES(fmi3GetInt64, MASK_GET, fmi3Int64, )
NO_VARIABLES(fmi3GetUInt64, MASK_GET, fmi3UInt64, )
NO_VARIABLES(fmi3GetBoolean, MASK_GET, fmi3Boolean, )
NO_VARIABLES(fmi3GetString, MASK_GET, fmi3String, )
NO_VARIABLES(fmi3SetFloat32, MASK_SET, fmi3Float32, const)
NO_VARIABLES(fmi3SetInt8, MASK_SET, fmi3Int8, const)
NO_VARIABLES(fmi3SetUInt8, MASK_SET, fmi3UInt8, const)
NO_VARIABLES(fmi3SetInt16, MASK_SET, fmi3Int16, const)
NO_VARIABLES(fmi3SetUInt16, MASK_SET, fmi3UInt16, const)
NO_VARIABLES(fmi3SetInt32, MASK_SET, fmi3Int32, const)
NO_VARIABLES(fmi3SetUInt32, MASK_SET, fmi3UInt32, const)
NO_VARIABLES(fmi3SetInt64, MASK_SET, fmi3Int64, const)
NO_VARIABLES(fmi3SetUInt64, MASK_SET, fmi3UInt64, const)
NO_VARIABLES(fmi3SetBoolean, MASK_SET, fmi3Boolean, const)
NO_VARIABLES(fmi3SetString, MASK_SET, fmi3String, const)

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

/* ---- FMU state ---- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN(MASK_FMU_STATE)
    END(instance_get_fmu_state(comp, FMUState, __func__));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    BEGIN(MASK_FMU_STATE)
    END(instance_set_fmu_state(comp, FMUState, __func__));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    BEGIN(MASK_ANY)
    END(instance_free_fmu_state(comp, FMUState, __func__));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    BEGIN(MASK_ANY)
    (void)FMUState;
    END(instance_serialized_size(comp, size, __func__));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    BEGIN(MASK_ANY)
    END(instance_serialize(comp, FMUState, serializedState, size, __func__));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    BEGIN(MASK_ANY)
    END(instance_deserialize(comp, serializedState, size, FMUState, __func__));
}

/* ---- Model Exchange ---- */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    BEGIN(MASK_EVENT_MODE)
    /* no discrete states and no time events; NULL outputs are allowed by the standard */
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    END(StatusOK);
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    BEGIN(MASK_EVENT_MODE)
    comp->st.mode = ContinuousTimeMode;
    END(StatusOK);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    BEGIN(MASK_CONTINUOUS_TIME_MODE)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (model_null_pointer(comp, __func__, "enterEventMode", enterEventMode) ||
        model_null_pointer(comp, __func__, "terminateSimulation", terminateSimulation))
        END(StatusError);
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    END(StatusOK);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    BEGIN(MASK_SET_TIME)
    END(instance_set_time(comp, time, __func__));
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    BEGIN(MASK_CONTINUOUS_TIME_MODE)
    END(instance_set_states(comp, x, nx, __func__));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nx) {
    BEGIN(MASK_GET)
    END(instance_get_derivatives(comp, derivatives, nx, __func__));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t ni) {
    BEGIN(MASK_GET)
    (void)eventIndicators;
    END(instance_get_event_indicators(comp, ni, __func__));
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    BEGIN(MASK_GET)
    END(instance_get_states(comp, x, nx, __func__));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nx) {
    BEGIN(MASK_GET)
    END(instance_get_nominals(comp, nominals, nx, __func__));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    BEGIN(MASK_ANY)
    if (model_null_pointer(comp, __func__, "nEventIndicators", nEventIndicators))
        END(StatusError);
    *nEventIndicators = 0;
    END(StatusOK);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    BEGIN(MASK_ANY)
    if (model_null_pointer(comp, __func__, "nContinuousStates", nContinuousStates))
        END(StatusError);
    *nContinuousStates = NX;
    END(StatusOK);
}

/* ---- Co-Simulation ---- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    BEGIN(MASK_DO_STEP)
    END(StatusOK);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Status status;
    BEGIN(MASK_DO_STEP)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (model_null_pointer(comp, __func__, "eventHandlingNeeded", eventHandlingNeeded) ||
        model_null_pointer(comp, __func__, "terminateSimulation", terminateSimulation) ||
        model_null_pointer(comp, __func__, "earlyReturn", earlyReturn) ||
        model_null_pointer(comp, __func__, "lastSuccessfulTime", lastSuccessfulTime))
        END(StatusError);
    status = integrator_do_step(comp, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = comp->st.time;
    END(status);
}
