/* The part of the FMI entry points that FMI 2 and FMI 3 share (as Reference-FMUs' cosimulation.c):
 * the guard, the error state, and every call body that does not depend on the version's types. */
#include "instance.h"

#include "integrator.h"

#include <math.h>
#include <string.h>

void instance_init(ModelInstance *comp, InterfaceType type, int fmiVersion, const char *name, int loggingOn) {
    int j;
    comp->instanceName = name;
    comp->type = type;
    comp->fmiVersion = fmiVersion;
    comp->loggingOn = loggingOn;
    for (j = 0; j < N_LOG_CATEGORIES; j++) comp->logCategory[j] = loggingOn;
    model_set_defaults(comp);
    comp->st.mode = Instantiated;
}

int instance_refuse(ModelInstance *comp, const char *function, int allowed) {
    if (!comp) return 1;
    if (comp->st.mode & allowed) return 0;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: not allowed in the current state (mode %d)", function,
              comp->st.mode);
    comp->st.mode = Failed;
    return 1;
}

Status instance_done(ModelInstance *comp, Status status) {
    if (comp && status >= StatusError) comp->st.mode = Failed;
    return status;
}

Status instance_set_debug_logging(ModelInstance *comp, int loggingOn, size_t nCategories,
                                  const char *const categories[], const char *function) {
    size_t i;
    int j;
    if (nCategories > 0 && model_null_pointer(comp, function, "categories", categories)) return StatusError;
    comp->loggingOn = loggingOn;
    for (j = 0; j < N_LOG_CATEGORIES; j++) comp->logCategory[j] = nCategories == 0 ? loggingOn : 0;
    for (i = 0; i < nCategories; i++) {
        int found = 0;
        for (j = 0; j < N_LOG_CATEGORIES; j++) {
            if (categories[i] && strcmp(categories[i], logCategoryNames[j]) == 0) {
                comp->logCategory[j] = loggingOn;
                found = 1;
            }
        }
        if (!found) {
            model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: unknown log category \"%s\"", function,
                      categories[i] ? categories[i] : "(null)");
            return StatusError;
        }
    }
    return StatusOK;
}

Status instance_setup_experiment(ModelInstance *comp, int toleranceDefined, double tolerance, double startTime,
                                 const char *function) {
    /* the importer's tolerance is co-simulation's (parameter tolerance; checked with the parameters) */
    if (toleranceDefined) {
        if (!isfinite(tolerance)) {
            model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: tolerance must be finite", function);
            return StatusError;
        }
        comp->st.p.tolerance = tolerance;
    }
    return instance_set_time(comp, startTime, function);
}

Status instance_set_time(ModelInstance *comp, double time, const char *function) {
    if (!isfinite(time)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: time must be finite", function);
        return StatusError;
    }
    comp->st.time = time;
    return StatusOK;
}

Status instance_exit_initialization(ModelInstance *comp) {
    if (model_check_parameters(comp) != StatusOK) return StatusError;
    integrator_start(comp);
    comp->cacheValid = 0;
    comp->st.mode = comp->type == CoSimulation ? StepMode : EventMode;
    return StatusOK;
}

Status instance_reset(ModelInstance *comp) {
    model_set_defaults(comp);
    comp->st.mode = Instantiated;
    return StatusOK;
}

static int arrays_given(ModelInstance *comp, const char *function, size_t nvr, const void *vr, const void *values) {
    return nvr == 0 ||
           !(model_null_pointer(comp, function, "valueReferences", vr) ||
             model_null_pointer(comp, function, "values", values));
}

static int counts_match(ModelInstance *comp, const char *function, size_t nvr, size_t nValues) {
    if (nValues == nvr) return 1;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: %lu values for %lu scalar references", function,
              (unsigned long)nValues, (unsigned long)nvr);
    return 0;
}

Status instance_get_float64(ModelInstance *comp, const unsigned vr[], size_t nvr, double values[], size_t nValues,
                            const char *function) {
    size_t i;
    if (!arrays_given(comp, function, nvr, vr, values) || !counts_match(comp, function, nvr, nValues))
        return StatusError;
    for (i = 0; i < nvr; i++)
        if (model_get_float64(comp, vr[i], &values[i]) != StatusOK) return StatusError;
    return StatusOK;
}

Status instance_set_float64(ModelInstance *comp, const unsigned vr[], size_t nvr, const double values[],
                            size_t nValues, const char *function) {
    size_t i;
    if (!arrays_given(comp, function, nvr, vr, values) || !counts_match(comp, function, nvr, nValues))
        return StatusError;
    for (i = 0; i < nvr; i++)
        if (model_set_float64(comp, vr[i], values[i]) != StatusOK) return StatusError;
    return StatusOK;
}

Status instance_no_variables(ModelInstance *comp, size_t nvr, const char *function) {
    if (nvr == 0) return StatusOK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: the model has no variables of this type", function);
    return StatusError;
}

Status instance_set_input_derivatives(ModelInstance *comp, const unsigned vr[], size_t nvr, const int order[],
                                      const double values[], const char *function) {
    size_t i;
    if (nvr > 0 && (model_null_pointer(comp, function, "vr", vr) || model_null_pointer(comp, function, "order", order) ||
                    model_null_pointer(comp, function, "value", values)))
        return StatusError;
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_AG || order[i] < 1 || order[i] > INPUT_ORDER) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "%s: only derivatives of orders 1 to %d of ag (vr %d) are accepted, got vr %u order %d",
                      function, INPUT_ORDER, VR_AG, vr[i], order[i]);
            return StatusError;
        }
        if (!isfinite(values[i])) {
            model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: derivative of order %d of ag is not finite", function,
                      order[i]);
            return StatusError;
        }
        comp->st.ag[order[i]] = values[i];
    }
    return StatusOK;
}

Status instance_unsupported(ModelInstance *comp, const char *function) {
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: not supported by this FMU", function);
    return StatusError;
}

/* ---- FMU state ---- */

/* *state, allocated when the importer passes NULL (FMI: the FMU then owns it); 0 when out of memory */
static int state_storage(ModelInstance *comp, void **state, const char *function) {
    if (!*state) *state = comp->allocate(comp, sizeof(ModelState));
    if (!*state) model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: out of memory", function);
    return *state != NULL;
}

Status instance_get_fmu_state(ModelInstance *comp, void **state, const char *function) {
    if (model_null_pointer(comp, function, "FMUstate", state)) return StatusError;
    if (!state_storage(comp, state, function)) return StatusError;
    memcpy(*state, &comp->st, sizeof(ModelState));
    return StatusOK;
}

Status instance_set_fmu_state(ModelInstance *comp, const void *state, const char *function) {
    if (model_null_pointer(comp, function, "FMUstate", state)) return StatusError;
    memcpy(&comp->st, state, sizeof(ModelState));
    model_fix_columns(comp); /* the state's parameters may ask for other sensitivities */
    comp->cacheValid = 0;
    return StatusOK;
}

Status instance_free_fmu_state(ModelInstance *comp, void **state, const char *function) {
    if (model_null_pointer(comp, function, "FMUstate", state)) return StatusError;
    if (*state) comp->release(comp, *state);
    *state = NULL;
    return StatusOK;
}

Status instance_serialized_size(ModelInstance *comp, size_t *size, const char *function) {
    if (model_null_pointer(comp, function, "size", size)) return StatusError;
    *size = sizeof(SerializedState);
    return StatusOK;
}

Status instance_serialize(ModelInstance *comp, const void *state, unsigned char *buffer, size_t size,
                          const char *function) {
    SerializedState s;
    if (model_null_pointer(comp, function, "FMU state", state) ||
        model_null_pointer(comp, function, "serializedState", buffer))
        return StatusError;
    if (size < sizeof(SerializedState)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: buffer of %lu bytes, %lu needed", function,
                  (unsigned long)size, (unsigned long)sizeof(SerializedState));
        return StatusError;
    }
    memset(&s, 0, sizeof(s));
    s.magic = SERIALIZED_MAGIC;
    s.nlevels = NLEVELS;
    memcpy(&s.st, state, sizeof(ModelState));
    memcpy(buffer, &s, sizeof(s));
    return StatusOK;
}

Status instance_deserialize(ModelInstance *comp, const unsigned char *buffer, size_t size, void **state,
                            const char *function) {
    SerializedState s;
    if (model_null_pointer(comp, function, "serializedState", buffer) ||
        model_null_pointer(comp, function, "FMUstate", state))
        return StatusError;
    if (size != sizeof(SerializedState)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: %lu bytes given, %lu expected", function,
                  (unsigned long)size, (unsigned long)sizeof(SerializedState));
        return StatusError;
    }
    memcpy(&s, buffer, sizeof(s));
    if (s.magic != SERIALIZED_MAGIC || s.nlevels != NLEVELS) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: not a state of this FMU (%u levels expected)", function,
                  NLEVELS);
        return StatusError;
    }
    if (!state_storage(comp, state, function)) return StatusError;
    memcpy(*state, &s.st, sizeof(ModelState));
    return StatusOK;
}

/* ---- Model Exchange ---- */

static int wrong_count(ModelInstance *comp, const char *function, size_t n) {
    if (n == NX) return 0;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: %lu states given, the model has %d", function,
              (unsigned long)n, NX);
    return 1;
}

Status instance_set_states(ModelInstance *comp, const double *x, size_t nx, const char *function) {
    size_t i;
    if (model_null_pointer(comp, function, "continuous states", x) || wrong_count(comp, function, nx))
        return StatusError;
    for (i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: state %lu is not finite", function, (unsigned long)i);
            return StatusError;
        }
    }
    memcpy(comp->st.s, x, sizeof(comp->st.s));
    comp->cacheValid = 0;
    return StatusOK;
}

Status instance_get_states(ModelInstance *comp, double *x, size_t nx, const char *function) {
    if (model_null_pointer(comp, function, "continuous states", x) || wrong_count(comp, function, nx))
        return StatusError;
    memcpy(x, comp->st.s, sizeof(comp->st.s));
    return StatusOK;
}

Status instance_get_derivatives(ModelInstance *comp, double *dx, size_t nx, const char *function) {
    if (model_null_pointer(comp, function, "derivatives", dx) || wrong_count(comp, function, nx))
        return StatusError;
    model_update(comp);
    memcpy(dx, comp->der, sizeof(comp->der));
    return StatusOK;
}

Status instance_get_nominals(ModelInstance *comp, double *nominals, size_t nx, const char *function) {
    size_t i;
    if (model_null_pointer(comp, function, "nominals", nominals) || wrong_count(comp, function, nx))
        return StatusError;
    for (i = 0; i < nx; i++) nominals[i] = model_nominal((int)i);
    return StatusOK;
}

Status instance_get_event_indicators(ModelInstance *comp, size_t ni, const char *function) {
    if (ni == 0) return StatusOK;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: the model has no event indicators", function);
    return StatusError;
}
