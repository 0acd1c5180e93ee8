/* FMI 2.0 entry points (Model Exchange and Co-Simulation): FMI 2 types in, instance.c's bodies called. */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"
#include "integrator.h"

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

static void *allocate(ModelInstance *comp, size_t size) {
    return ((Instance2 *)comp)->callbacks.allocateMemory(1, size);
}

static void release(ModelInstance *comp, void *p) { ((Instance2 *)comp)->callbacks.freeMemory(p); }

/* Every entry point opens with BEGIN(mask): the shared guard, naming the function by C99's __func__
 * (its name is written once, in its signature); and returns through END, the shared error state. */
#define BEGIN(mask)                           \
    ModelInstance *comp = (ModelInstance *)c; \
    if (instance_refuse(comp, __func__, mask)) return fmi2Error;
#define END(status) return (fmi2Status)instance_done(comp, (status))

/* a get or set of a type the model has no variables of */
#define NO_VARIABLES(function, mask, ctype, constness)                                                         \
    fmi2Status function(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, constness ctype value[]) { \
        BEGIN(mask)                                                                                            \
        (void)vr;                                                                                              \
        (void)value;                                                                                           \
        END(instance_no_variables(comp, nvr, __func__));                                                       \
    }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    BEGIN(MASK_ANY)
    END(instance_set_debug_logging(comp, loggingOn, nCategories, categories, __func__));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance2 *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    if (!instanceName || !fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "?", fmi2Error,
                              "logStatusError", "%s: GUID \"%s\" does not match \"%s\"", __func__,
                              fmuGUID ? fmuGUID : "(null)", INSTANTIATION_TOKEN);
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) return NULL;
    inst = (Instance2 *)functions->allocateMemory(1, sizeof(Instance2));
    if (!inst) return NULL;
    memset(inst, 0, sizeof(*inst));
    inst->callbacks = *functions;
    strncpy(inst->name, instanceName, sizeof(inst->name) - 1);
    inst->comp.log = forward_log;
    inst->comp.allocate = allocate;
    inst->comp.release = release;
    instance_init(&inst->comp, fmuType == fmi2CoSimulation ? CoSimulation : ModelExchange, 2, inst->name, loggingOn);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance2 *inst = (Instance2 *)c;
    if (inst) inst->callbacks.freeMemory(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN(MASK_SETUP)
    (void)stopTimeDefined;
    (void)stopTime;
    END(instance_setup_experiment(comp, toleranceDefined, tolerance, startTime, __func__));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN(MASK_ENTER_INITIALIZATION)
    comp->st.mode = InitializationMode;
    END(StatusOK);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN(MASK_EXIT_INITIALIZATION)
    END(instance_exit_initialization(comp));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN(MASK_TERMINATE)
    comp->st.mode = Terminated;
    END(StatusOK);
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN(MASK_ANY)
    END(instance_reset(comp));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    BEGIN(MASK_GET)
    END(instance_get_float64(comp, vr, nvr, value, nvr, __func__));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    BEGIN(MASK_SET)
    END(instance_set_float64(comp, vr, nvr, value, nvr, __func__));
}

NO_VARIABLES(fmi2GetInteger, MASK_GET, fmi2Integer, )
NO_VARIABLES(fmi2GetBoolean, MASK_GET, fmi2Boolean, )
NO_VARIABLES(fmi2GetString, MASK_GET, fmi2String, )
NO_VARIABLES(fmi2SetInteger, MASK_SET, fmi2Integer, const)
NO_VARIABLES(fmi2SetBoolean, MASK_SET, fmi2Boolean, const)
NO_VARIABLES(fmi2SetString, MASK_SET, fmi2String, const)

/* ---- FMU state ---- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN(MASK_FMU_STATE)
    END(instance_get_fmu_state(comp, FMUstate, __func__));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN(MASK_FMU_STATE)
    END(instance_set_fmu_state(comp, FMUstate, __func__));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN(MASK_ANY)
    END(instance_free_fmu_state(comp, FMUstate, __func__));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN(MASK_ANY)
    (void)FMUstate;
    END(instance_serialized_size(comp, size, __func__));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    BEGIN(MASK_ANY)
    END(instance_serialize(comp, FMUstate, (unsigned char *)serializedState, size, __func__));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    BEGIN(MASK_ANY)
    END(instance_deserialize(comp, (const unsigned char *)serializedState, size, FMUstate,
                             __func__));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    BEGIN(MASK_ANY)
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    END(instance_unsupported(comp, __func__));
}

/* ---- Model Exchange ---- */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    BEGIN(MASK_ENTER_EVENT_MODE)
    comp->st.mode = EventMode;
    END(StatusOK);
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    BEGIN(MASK_EVENT_MODE)
    if (model_null_pointer(comp, __func__, "eventInfo", eventInfo)) END(StatusError);
    /* no discrete states and no time events: the model is smooth apart from the Bouc-Wen kinks */
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    END(StatusOK);
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    BEGIN(MASK_EVENT_MODE)
    comp->st.mode = ContinuousTimeMode;
    END(StatusOK);
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    BEGIN(MASK_CONTINUOUS_TIME_MODE)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (model_null_pointer(comp, __func__, "enterEventMode", enterEventMode) ||
        model_null_pointer(comp, __func__, "terminateSimulation", terminateSimulation))
        END(StatusError);
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    END(StatusOK);
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    BEGIN(MASK_SET_TIME)
    END(instance_set_time(comp, time, __func__));
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    BEGIN(MASK_CONTINUOUS_TIME_MODE)
    END(instance_set_states(comp, x, nx, __func__));
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    BEGIN(MASK_GET)
    END(instance_get_derivatives(comp, derivatives, nx, __func__));
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    BEGIN(MASK_GET)
    (void)eventIndicators;
    END(instance_get_event_indicators(comp, ni, __func__));
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    BEGIN(MASK_GET)
    END(instance_get_states(comp, x, nx, __func__));
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    BEGIN(MASK_GET)
    END(instance_get_nominals(comp, x_nominal, nx, __func__));
}

/* ---- Co-Simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    BEGIN(MASK_SET_INPUT_DERIVATIVES)
    END(instance_set_input_derivatives(comp, vr, nvr, order, value, __func__));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    BEGIN(MASK_GET)
    (void)vr;
    (void)order;
    (void)value;
    END(nvr == 0 ? StatusOK : instance_unsupported(comp, __func__));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    BEGIN(MASK_DO_STEP)
    (void)noSetFMUStatePriorToCurrentPoint;
    END(integrator_do_step(comp, currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN(MASK_ANY)
    END(instance_unsupported(comp, __func__)); /* doStep never runs asynchronously here */
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    BEGIN(MASK_ANY)
    (void)s;
    if (model_null_pointer(comp, __func__, "value", value)) END(StatusError);
    *value = comp->st.mode == Failed ? fmi2Error : fmi2OK;
    END(StatusOK);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    BEGIN(MASK_ANY)
    if (model_null_pointer(comp, __func__, "value", value)) END(StatusError);
    if (s != fmi2LastSuccessfulTime) END(StatusDiscard);
    *value = comp->st.time;
    END(StatusOK);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    BEGIN(MASK_ANY)
    (void)s;
    (void)value;
    END(StatusDiscard);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    BEGIN(MASK_ANY)
    if (model_null_pointer(comp, __func__, "value", value)) END(StatusError);
    if (s != fmi2Terminated) END(StatusDiscard);
    *value = fmi2False;
    END(StatusOK);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    BEGIN(MASK_ANY)
    (void)s;
    (void)value;
    END(StatusDiscard);
}
