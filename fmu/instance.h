/* What the FMI 2 and FMI 3 entry points share: the state masks, the guard every entry point
 * passes, the error state every failure leads to, and the bodies of the calls both versions have
 * (initialization, variables, FMU state, Model Exchange, co-simulation). The wrappers
 * fmi2Functions.c and fmi3Functions.c only translate arguments and types. */
#ifndef HYSID_INSTANCE_H
#define HYSID_INSTANCE_H

#include "model.h"

#define ALL_MODES                                                                                               \
    (StartAndEnd | Instantiated | InitializationMode | EventMode | ContinuousTimeMode | StepMode | Terminated | \
     Failed)
#define CONFIGURING (Instantiated | InitializationMode)
#define RUNNING (EventMode | ContinuousTimeMode | StepMode)

/* the states each kind of call is legal in; an error leaves the instance Failed, where only
 * reading, FMU state, reset, logging and freeing remain */
#define MASK_ANY ALL_MODES
#define MASK_SETUP Instantiated
#define MASK_ENTER_INITIALIZATION Instantiated
#define MASK_EXIT_INITIALIZATION InitializationMode
#define MASK_TERMINATE RUNNING
#define MASK_GET (CONFIGURING | RUNNING | Terminated | Failed)
#define MASK_SET (CONFIGURING | RUNNING)
#define MASK_SET_INPUT_DERIVATIVES (CONFIGURING | StepMode)
#define MASK_FMU_STATE (CONFIGURING | RUNNING | Terminated | Failed)
#define MASK_ENTER_EVENT_MODE (EventMode | ContinuousTimeMode)
#define MASK_EVENT_MODE EventMode
#define MASK_CONTINUOUS_TIME_MODE ContinuousTimeMode
#define MASK_SET_TIME (EventMode | ContinuousTimeMode)
#define MASK_DO_STEP StepMode

/* Fill a freshly zeroed instance: name (copied by the wrapper into `name`), type, version, logging. */
void instance_init(ModelInstance *comp, InterfaceType type, int fmiVersion, const char *name, int loggingOn);

/* The guard at the top of every entry point: nonzero (the call is refused) when the instance is
 * NULL or in a state outside `allowed`; a refusal is logged and, like every error, leaves the
 * instance Failed. */
int instance_refuse(ModelInstance *comp, const char *function, int allowed);
/* What every entry point returns through: an error (or worse) leaves the instance Failed. */
Status instance_done(ModelInstance *comp, Status status);

Status instance_set_debug_logging(ModelInstance *comp, int loggingOn, size_t nCategories,
                                  const char *const categories[], const char *function);
/* fmi2SetupExperiment's and fmi3EnterInitializationMode's settings: the start time and, when the importer
 * defines one, the tolerance of co-simulation's step control (a parameter set later overrides it) */
Status instance_setup_experiment(ModelInstance *comp, int toleranceDefined, double tolerance, double startTime,
                                 const char *function);
/* the simulation time (the start time at setup), refused unless finite */
Status instance_set_time(ModelInstance *comp, double time, const char *function);
Status instance_exit_initialization(ModelInstance *comp);
Status instance_reset(ModelInstance *comp);
Status instance_get_float64(ModelInstance *comp, const unsigned vr[], size_t nvr, double values[], size_t nValues,
                            const char *function);
Status instance_set_float64(ModelInstance *comp, const unsigned vr[], size_t nvr, const double values[],
                            size_t nValues, const char *function);
/* an error for any nonzero number of variables of a type the model has none of */
Status instance_no_variables(ModelInstance *comp, size_t nvr, const char *function);
/* the derivatives of ag of orders 1..INPUT_ORDER (FMI 2 input derivatives) */
Status instance_set_input_derivatives(ModelInstance *comp, const unsigned vr[], size_t nvr, const int order[],
                                      const double values[], const char *function);
Status instance_unsupported(ModelInstance *comp, const char *function);

/* FMU state: a plain copy of ModelState in memory from comp->allocate */
Status instance_get_fmu_state(ModelInstance *comp, void **state, const char *function);
Status instance_set_fmu_state(ModelInstance *comp, const void *state, const char *function);
Status instance_free_fmu_state(ModelInstance *comp, void **state, const char *function);
Status instance_serialized_size(ModelInstance *comp, size_t *size, const char *function);
Status instance_serialize(ModelInstance *comp, const void *state, unsigned char *buffer, size_t size,
                          const char *function);
Status instance_deserialize(ModelInstance *comp, const unsigned char *buffer, size_t size, void **state,
                            const char *function);

/* Model Exchange */
Status instance_set_states(ModelInstance *comp, const double *x, size_t nx, const char *function);
Status instance_get_states(ModelInstance *comp, double *x, size_t nx, const char *function);
Status instance_get_derivatives(ModelInstance *comp, double *dx, size_t nx, const char *function);
Status instance_get_nominals(ModelInstance *comp, double *nominals, size_t nx, const char *function);
Status instance_get_event_indicators(ModelInstance *comp, size_t ni, const char *function);

/* plain-data FMU state: what (de)serialize copies */
#define SERIALIZED_MAGIC 0x48595334u /* "HYS4": the state with ag's derivatives up to order 3 and the step control */
typedef struct {
    unsigned magic;
    unsigned nlevels;
    ModelState st;
} SerializedState;

#endif
