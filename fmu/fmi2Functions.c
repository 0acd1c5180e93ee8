/* FMI 2.0 wrapper (Model Exchange and Co-Simulation) around the model core. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

#define ALL_MODES (StartAndEnd | Instantiated | InitializationMode | EventMode | ContinuousTimeMode | StepMode | Terminated | Failed)
#define CONFIGURING (Instantiated | InitializationMode)
#define RUNNING (EventMode | ContinuousTimeMode | StepMode)

typedef struct {
    ModelInstance comp; /* first member: an fmi2Component is a ModelInstance* */
    fmi2CallbackFunctions callbacks;
    char name[128];
} Instance2;

/* The message goes as the format with '%' doubled, so that importers which cannot format variadic
 * arguments (ctypes callbacks, for one) still receive the whole text. */
static void forward_log(ModelInstance *comp, Status status, const char *category, const char *message) {
    Instance2 *inst = (Instance2 *)comp;
    char escaped[2 * sizeof(comp->message)];
    size_t i, j = 0;
    if (!inst->callbacks.logger) return;
    for (i = 0; message[i] && j + 2 < sizeof(escaped); i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    inst->callbacks.logger(inst->callbacks.componentEnvironment, comp->instanceName, (fmi2Status)status, category,
                           escaped);
}

/* record a failure: an error leaves the instance in the Failed state, as FMI 2 prescribes */
static fmi2Status done(ModelInstance *comp, Status status) {
    if (status >= StatusError) comp->st.mode = Failed;
    return (fmi2Status)status;
}

#define GUARD(function, allowed)                                                                    \
    ModelInstance *comp = (ModelInstance *)c;                                                       \
    if (!comp) return fmi2Error;                                                                    \
    if (model_invalid_state(comp, function, allowed)) return fmi2Error;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    GUARD("fmi2SetDebugLogging", ALL_MODES)
    return (fmi2Status)model_set_debug_logging(comp, loggingOn, nCategories, categories, "fmi2SetDebugLogging");
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance2 *inst;
    int j;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    if (!instanceName || !fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "?", fmi2Error,
                              "logStatusError", "fmi2Instantiate: GUID \"%s\" does not match \"%s\"",
                              fmuGUID ? fmuGUID : "(null)", INSTANTIATION_TOKEN);
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) return NULL;
    inst = (Instance2 *)functions->allocateMemory(1, sizeof(Instance2));
    if (!inst) return NULL;
    memset(inst, 0, sizeof(*inst));
    inst->callbacks = *functions;
    strncpy(inst->name, instanceName, sizeof(inst->name) - 1);
    inst->comp.instanceName = inst->name;
    inst->comp.log = forward_log;
    inst->comp.type = fmuType == fmi2CoSimulation ? CoSimulation : ModelExchange;
    inst->comp.loggingOn = loggingOn;
    for (j = 0; j < N_LOG_CATEGORIES; j++) inst->comp.logCategory[j] = loggingOn;
    model_set_defaults(&inst->comp);
    inst->comp.st.mode = Instantiated;
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance2 *inst = (Instance2 *)c;
    if (inst) inst->callbacks.freeMemory(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    GUARD("fmi2SetupExperiment", Instantiated)
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!isfinite(startTime)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2SetupExperiment: start time must be finite");
        return fmi2Error;
    }
    comp->st.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD("fmi2EnterInitializationMode", Instantiated)
    comp->st.mode = InitializationMode;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD("fmi2ExitInitializationMode", InitializationMode)
    if (model_check_parameters(comp) != StatusOK) return done(comp, StatusError);
    comp->cacheValid = 0;
    comp->st.mode = comp->type == CoSimulation ? StepMode : EventMode;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD("fmi2Terminate", RUNNING)
    comp->st.mode = Terminated;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    GUARD("fmi2Reset", ALL_MODES)
    model_set_defaults(comp);
    comp->st.mode = Instantiated;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    GUARD("fmi2GetReal", CONFIGURING | RUNNING | Terminated)
    if (nvr > 0 && (model_null_pointer(comp, "fmi2GetReal", "vr", vr) ||
                    model_null_pointer(comp, "fmi2GetReal", "value", value)))
        return fmi2Error;
    for (i = 0; i < nvr; i++)
        if (model_get_float64(comp, vr[i], &value[i]) != StatusOK) return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    GUARD("fmi2GetInteger", ALL_MODES)
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetInteger: the model has no Integer variables");
    return fmi2Error;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    GUARD("fmi2GetBoolean", ALL_MODES)
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetBoolean: the model has no Boolean variables");
    return fmi2Error;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    GUARD("fmi2GetString", ALL_MODES)
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetString: the model has no String variables");
    return fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    GUARD("fmi2SetReal", CONFIGURING | RUNNING)
    if (nvr > 0 && (model_null_pointer(comp, "fmi2SetReal", "vr", vr) ||
                    model_null_pointer(comp, "fmi2SetReal", "value", value)))
        return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_DAG) { /* FMI 2 gives the rate through fmi2SetRealInputDerivatives */
            model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2SetReal: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
        if (model_set_float64(comp, vr[i], value[i]) != StatusOK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    GUARD("fmi2SetInteger", ALL_MODES)
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2SetInteger: the model has no Integer variables");
    return fmi2Error;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    GUARD("fmi2SetBoolean", ALL_MODES)
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2SetBoolean: the model has no Boolean variables");
    return fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    GUARD("fmi2SetString", ALL_MODES)
    (void)vr;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2SetString: the model has no String variables");
    return fmi2Error;
}

/* ---- FMU state: a plain copy of ModelState ---- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance2 *inst = (Instance2 *)c;
    GUARD("fmi2GetFMUstate", CONFIGURING | RUNNING | Terminated)
    if (model_null_pointer(comp, "fmi2GetFMUstate", "FMUstate", FMUstate)) return fmi2Error;
    if (!*FMUstate) {
        *FMUstate = inst->callbacks.allocateMemory(1, sizeof(ModelState));
        if (!*FMUstate) {
            model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    }
    memcpy(*FMUstate, &comp->st, sizeof(ModelState));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    GUARD("fmi2SetFMUstate", CONFIGURING | RUNNING | Terminated)
    if (model_null_pointer(comp, "fmi2SetFMUstate", "FMUstate", FMUstate)) return fmi2Error;
    memcpy(&comp->st, FMUstate, sizeof(ModelState));
    comp->cacheValid = 0;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance2 *inst = (Instance2 *)c;
    GUARD("fmi2FreeFMUstate", ALL_MODES)
    if (model_null_pointer(comp, "fmi2FreeFMUstate", "FMUstate", FMUstate)) return fmi2Error;
    if (*FMUstate) inst->callbacks.freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    GUARD("fmi2SerializedFMUstateSize", ALL_MODES)
    (void)FMUstate;
    if (model_null_pointer(comp, "fmi2SerializedFMUstateSize", "size", size)) return fmi2Error;
    *size = sizeof(SerializedState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    GUARD("fmi2SerializeFMUstate", ALL_MODES)
    return (fmi2Status)model_serialize(comp, FMUstate, (unsigned char *)serializedState, size, "fmi2SerializeFMUstate");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance2 *inst = (Instance2 *)c;
    ModelState st;
    GUARD("fmi2DeSerializeFMUstate", ALL_MODES)
    if (model_null_pointer(comp, "fmi2DeSerializeFMUstate", "FMUstate", FMUstate) ||
        model_deserialize(comp, (const unsigned char *)serializedState, size, &st, "fmi2DeSerializeFMUstate"))
        return fmi2Error;
    if (!*FMUstate) *FMUstate = inst->callbacks.allocateMemory(1, sizeof(ModelState));
    if (!*FMUstate) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(*FMUstate, &st, sizeof(ModelState));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    GUARD("fmi2GetDirectionalDerivative", ALL_MODES)
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetDirectionalDerivative: not provided by this FMU");
    return fmi2Error;
}

/* ---- Model Exchange ---- */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    GUARD("fmi2EnterEventMode", EventMode | ContinuousTimeMode)
    comp->st.mode = EventMode;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    GUARD("fmi2NewDiscreteStates", EventMode)
    if (model_null_pointer(comp, "fmi2NewDiscreteStates", "eventInfo", eventInfo)) return fmi2Error;
    /* no discrete states and no time events: the model is smooth apart from the Bouc-Wen kinks */
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    GUARD("fmi2EnterContinuousTimeMode", EventMode)
    comp->st.mode = ContinuousTimeMode;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    GUARD("fmi2CompletedIntegratorStep", ContinuousTimeMode)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (model_null_pointer(comp, "fmi2CompletedIntegratorStep", "enterEventMode", enterEventMode) ||
        model_null_pointer(comp, "fmi2CompletedIntegratorStep", "terminateSimulation", terminateSimulation))
        return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    GUARD("fmi2SetTime", EventMode | ContinuousTimeMode)
    if (!isfinite(time)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2SetTime: time must be finite");
        return fmi2Error;
    }
    comp->st.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    GUARD("fmi2SetContinuousStates", ContinuousTimeMode)
    return (fmi2Status)model_set_states(comp, x, nx, "fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    GUARD("fmi2GetDerivatives", CONFIGURING | RUNNING | Terminated)
    return (fmi2Status)model_get_derivatives(comp, derivatives, nx, "fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    GUARD("fmi2GetEventIndicators", CONFIGURING | RUNNING | Terminated)
    (void)eventIndicators;
    if (ni != 0) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetEventIndicators: the model has no event indicators");
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    GUARD("fmi2GetContinuousStates", CONFIGURING | RUNNING | Terminated)
    return (fmi2Status)model_get_states(comp, x, nx, "fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    GUARD("fmi2GetNominalsOfContinuousStates", CONFIGURING | RUNNING | Terminated)
    return (fmi2Status)model_get_nominals(comp, x_nominal, nx, "fmi2GetNominalsOfContinuousStates");
}

/* ---- Co-Simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    size_t i;
    GUARD("fmi2SetRealInputDerivatives", CONFIGURING | StepMode)
    if (nvr > 0 && (model_null_pointer(comp, "fmi2SetRealInputDerivatives", "vr", vr) ||
                    model_null_pointer(comp, "fmi2SetRealInputDerivatives", "order", order) ||
                    model_null_pointer(comp, "fmi2SetRealInputDerivatives", "value", value)))
        return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_AG || order[i] != 1) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "fmi2SetRealInputDerivatives: only the first derivative of ag (vr %d) is accepted, got vr %u order %d",
                      VR_AG, vr[i], order[i]);
            return fmi2Error;
        }
        if (model_set_float64(comp, VR_DAG, value[i]) != StatusOK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    GUARD("fmi2GetRealOutputDerivatives", ALL_MODES)
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2GetRealOutputDerivatives: not provided by this FMU");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    GUARD("fmi2DoStep", StepMode)
    (void)noSetFMUStatePriorToCurrentPoint;
    return done(comp, model_do_step(comp, currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    GUARD("fmi2CancelStep", ALL_MODES)
    model_log(comp, StatusError, LOG_STATUS_ERROR, "fmi2CancelStep: doStep never runs asynchronously here");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    GUARD("fmi2GetStatus", ALL_MODES)
    (void)s;
    if (model_null_pointer(comp, "fmi2GetStatus", "value", value)) return fmi2Error;
    *value = comp->st.mode == Failed ? fmi2Error : fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    GUARD("fmi2GetRealStatus", ALL_MODES)
    if (model_null_pointer(comp, "fmi2GetRealStatus", "value", value)) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = comp->st.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    GUARD("fmi2GetIntegerStatus", ALL_MODES)
    (void)s;
    (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    GUARD("fmi2GetBooleanStatus", ALL_MODES)
    if (model_null_pointer(comp, "fmi2GetBooleanStatus", "value", value)) return fmi2Error;
    if (s != fmi2Terminated) return fmi2Discard;
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    GUARD("fmi2GetStringStatus", ALL_MODES)
    (void)s;
    (void)value;
    return fmi2Discard;
}
