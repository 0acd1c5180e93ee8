/* The isolated shear building: Bouc-Wen stories, equations of motion, parameter checks and the
 * variables (the integrator of co-simulation is integrator.c). */
#include "model.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#define HYSID_LOG_NAME(constant, name) name,
const char *const logCategoryNames[N_LOG_CATEGORIES] = {LOG_CATEGORIES(HYSID_LOG_NAME)};

/* the start values of the modelDescription (levels.h's START_*), the default step */
#define HYSID_START(array, ARRAY, ...) START_##ARRAY,
static const Parameters defaults = {PARAMETER_ARRAYS(HYSID_START) DEFAULT_TOLERANCE, DEFAULT_HMAX,
                                     DEFAULT_MAX_STEPS};

void model_set_defaults(ModelInstance *comp) {
    comp->st.p = defaults;
    comp->st.time = 0.0;
    memset(comp->st.ag, 0, sizeof(comp->st.ag));
    memset(comp->st.s, 0, sizeof(comp->st.s));
    comp->st.stepProposal = comp->st.steps = 0.0; /* the step control starts at initialization */
    memset(comp->st.scale, 0, sizeof(comp->st.scale));
    comp->cacheValid = 0;
}

void model_log(ModelInstance *comp, Status status, int category, const char *format, ...) {
    va_list args;
    if (!comp || !comp->log) return;
    /* errors and warnings are always reported: they carry the reason a call was refused */
    if (status < StatusWarning && !(comp->loggingOn && comp->logCategory[category])) return;
    va_start(args, format);
    vsnprintf(comp->message, sizeof(comp->message), format, args);
    va_end(args);
    comp->log(comp, status, logCategoryNames[category], comp->message);
}

int model_null_pointer(ModelInstance *comp, const char *function, const char *arg, const void *p) {
    if (p) return 0;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: argument %s must not be NULL", function, arg);
    return 1;
}

static Status bad_parameter(ModelInstance *comp, const char *name, int i, double value, const char *rule) {
    model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter %s[%d] = %g: %s", name, i + 1, value, rule);
    return StatusError;
}

/* one check per row of PARAMETER_ARRAYS (config.h) */
#define HYSID_CHECK_DOMAIN(array, ARRAY, vr, quantity, lower, lowerOpen, upper, rule, ...) \
    for (i = 0; i < NLEVELS; i++) {                                                        \
        const double v = p->array[i];                                                      \
        if (!(isfinite(v) && ((lowerOpen) ? v > (lower) : v >= (lower)) && v <= (upper)))  \
            return bad_parameter(comp, #array, i, v, quantity " " rule);                   \
    }

Status model_check_parameters(ModelInstance *comp) {
    const Parameters *p = &comp->st.p;
    int i;
    PARAMETER_ARRAYS(HYSID_CHECK_DOMAIN)
    if (!(isfinite(p->tolerance) && p->tolerance > 0 && p->tolerance < 1)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter tolerance = %g: must lie in (0, 1)", p->tolerance);
        return StatusError;
    }
    if (!(isfinite(p->hmax) && p->hmax > 0)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter hmax = %g: internal step must be > 0", p->hmax);
        return StatusError;
    }
    if (!(isfinite(p->maxSteps) && p->maxSteps >= 1)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter maxSteps = %g: must be >= 1", p->maxSteps);
        return StatusError;
    }
    return StatusOK;
}

void model_derive(const Parameters *p, Derived *d) {
    int i;
    d->nKinked = 0;
    for (i = 0; i < NLEVELS; i++) {
        d->alphaK[i] = p->alpha[i] * p->k[i];
        d->hystK[i] = (1.0 - p->alpha[i]) * p->k[i];
        d->inverseM[i] = 1.0 / p->m[i];
        d->exponent[i] = p->n[i] == 1.0 ? 1 : p->n[i] == 2.0 ? 2 : 0;
        if (d->hystK[i] != 0.0 && (p->beta[i] != 0.0 || p->gamma[i] != 0.0)) d->kinked[d->nKinked++] = i;
    }
}

void model_rhs(const Parameters *p, const Derived *dp, const double *s, double ag, double *ds, double *f, double *fs) {
    const double *x = s, *v = s + NLEVELS, *z = s + 2 * NLEVELS;
    double *dx = ds, *dv = ds + NLEVELS, *dz = ds + 2 * NLEVELS;
    double xPrev = 0.0, vPrev = 0.0;
    int i;
    for (i = 0; i < NLEVELS; i++) {
        const double d = x[i] - xPrev, dd = v[i] - vPrev;
        const double zi = z[i], az = fabs(zi);
        /* |z|^(n-1): the common exponents without pow, which dominates the cost otherwise */
        const double pz = dp->exponent[i] == 2 ? az : dp->exponent[i] == 1 ? 1.0 : pow(az, p->n[i] - 1.0);
        dz[i] = p->A[i] * dd - (p->beta[i] * fabs(dd) * zi + p->gamma[i] * dd * az) * pz;
        fs[i] = dp->alphaK[i] * d + dp->hystK[i] * zi;
        f[i] = p->c[i] * dd + fs[i];
        xPrev = x[i];
        vPrev = v[i];
    }
    for (i = 0; i < NLEVELS; i++) {
        const double fAbove = i + 1 < NLEVELS ? f[i + 1] : 0.0;
        dx[i] = v[i];
        dv[i] = (fAbove - f[i]) * dp->inverseM[i] - ag;
    }
}

double model_nominal(int j) {
    /* a building sways by centimetres at decimetres per second */
    return j >= NLEVELS && j < 2 * NLEVELS ? NOMINAL_V : NOMINAL_X;
}

void model_update(ModelInstance *comp) {
    Derived dp;
    if (comp->cacheValid) return;
    model_derive(&comp->st.p, &dp);
    model_rhs(&comp->st.p, &dp, comp->st.s, comp->st.ag[0], comp->der, comp->f, comp->fs);
    comp->cacheValid = 1;
}

/* ---- variables ---- */

/* the parameter behind a value reference (an element of an array, or a scalar of the step control), or NULL */
#define HYSID_ARRAY_CASE(array, ARRAY, ...) \
    case VR_##ARRAY: return p->array + i;
static double *parameter(Parameters *p, unsigned vr) {
    const unsigned base = vr / 1000 * 1000, i = vr % 1000;
    switch (vr) {
        case VR_TOLERANCE: return &p->tolerance;
        case VR_HMAX: return &p->hmax;
        case VR_MAX_STEPS: return &p->maxSteps;
        default: break;
    }
    if (vr < 1000 || i >= NLEVELS) return NULL;
    switch (base) {
        PARAMETER_ARRAYS(HYSID_ARRAY_CASE)
        default: return NULL;
    }
}

/* the order of the ag derivative behind a value reference (FMI 3 inputs dag, d2ag, d3ag), else 0 */
static int input_derivative(const ModelInstance *comp, unsigned vr) {
    if (comp->fmiVersion == 2) return 0; /* FMI 2 gives them as input derivatives, not variables */
    return vr == VR_DAG ? 1 : vr == VR_D2AG ? 2 : vr == VR_D3AG ? 3 : 0;
}

static Status unknown_vr(ModelInstance *comp, const char *what, unsigned vr) {
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: unknown value reference %u", what, vr);
    return StatusError;
}

Status model_get_float64(ModelInstance *comp, unsigned vr, double *value) {
    const unsigned base = vr / 1000 * 1000, i = vr % 1000;
    const double *p = parameter(&comp->st.p, vr);
    const int order = input_derivative(comp, vr);
    if (p) {
        *value = *p;
        return StatusOK;
    }
    if (order) {
        *value = comp->st.ag[order];
        return StatusOK;
    }
    if (vr == VR_TIME || vr == VR_AG || vr == VR_STEPS) {
        *value = vr == VR_TIME ? comp->st.time : vr == VR_AG ? comp->st.ag[0] : comp->st.steps;
        return StatusOK;
    }
    if (vr < 1000 || i >= NLEVELS) return unknown_vr(comp, "get", vr);
    model_update(comp);
    switch (base) {
        case VR_ACC: *value = ((i + 1 < NLEVELS ? comp->f[i + 1] : 0.0) - comp->f[i]) / comp->st.p.m[i]; break;
        case VR_X: *value = comp->st.s[i]; break;
        case VR_V: *value = comp->st.s[NLEVELS + i]; break;
        case VR_Z: *value = comp->st.s[2 * NLEVELS + i]; break;
        case VR_FS: *value = comp->fs[i]; break;
        case VR_DER_X: *value = comp->der[i]; break;
        case VR_DER_V: *value = comp->der[NLEVELS + i]; break;
        case VR_DER_Z: *value = comp->der[2 * NLEVELS + i]; break;
        default: return unknown_vr(comp, "get", vr);
    }
    return StatusOK;
}

Status model_set_float64(ModelInstance *comp, unsigned vr, double value) {
    const unsigned base = vr / 1000 * 1000, i = vr % 1000;
    const int configuring = comp->st.mode & (Instantiated | InitializationMode);
    const int order = input_derivative(comp, vr);
    double *p = parameter(&comp->st.p, vr);
    if (!isfinite(value)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "set: value reference %u given a non-finite value", vr);
        return StatusError;
    }
    comp->cacheValid = 0;
    if (vr == VR_AG) {
        comp->st.ag[0] = value;
        /* a new value without new derivatives means: hold it (FMI 2 resets input derivatives) */
        memset(comp->st.ag + 1, 0, INPUT_ORDER * sizeof(double));
        return StatusOK;
    }
    if (order) {
        comp->st.ag[order] = value;
        return StatusOK;
    }
    if (p) {
        if (!configuring) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "set: value reference %u is a fixed parameter, settable only before initialization ends", vr);
            return StatusError;
        }
        *p = value;
        return StatusOK;
    }
    if ((base == VR_X || base == VR_V || base == VR_Z) && i < NLEVELS) {
        if (!configuring) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "set: value reference %u is a state, settable only before initialization ends", vr);
            return StatusError;
        }
        comp->st.s[(base - VR_X) / 1000 * NLEVELS + i] = value;
        return StatusOK;
    }
    return unknown_vr(comp, "set", vr);
}
