/* The isolated shear building: Bouc-Wen stories, equations of motion, checks and RK4. */
#include "model.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

const char *const logCategoryNames[N_LOG_CATEGORIES] = {"logEvents", "logStatusWarning", "logStatusError"};

static const double startM[NLEVELS] = START_M, startK[NLEVELS] = START_K, startC[NLEVELS] = START_C;
static const double startAlpha[NLEVELS] = START_ALPHA, startBeta[NLEVELS] = START_BETA;
static const double startGamma[NLEVELS] = START_GAMMA, startN[NLEVELS] = START_N, startA[NLEVELS] = START_A;

void model_set_defaults(ModelInstance *comp) {
    Parameters *p = &comp->st.p;
    memcpy(p->m, startM, sizeof(p->m));
    memcpy(p->k, startK, sizeof(p->k));
    memcpy(p->c, startC, sizeof(p->c));
    memcpy(p->alpha, startAlpha, sizeof(p->alpha));
    memcpy(p->beta, startBeta, sizeof(p->beta));
    memcpy(p->gamma, startGamma, sizeof(p->gamma));
    memcpy(p->n, startN, sizeof(p->n));
    memcpy(p->A, startA, sizeof(p->A));
    p->hmax = DEFAULT_HMAX;
    comp->st.time = 0.0;
    comp->st.ag = 0.0;
    comp->st.dag = 0.0;
    memset(comp->st.s, 0, sizeof(comp->st.s));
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

int model_invalid_state(ModelInstance *comp, const char *function, int allowed) {
    if (!comp) return 1;
    if (comp->st.mode & allowed) return 0;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: not allowed in the current state (mode %d)", function,
              comp->st.mode);
    return 1;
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

Status model_check_parameters(ModelInstance *comp) {
    const Parameters *p = &comp->st.p;
    int i;
    for (i = 0; i < NLEVELS; i++) {
        if (!(isfinite(p->m[i]) && p->m[i] > 0)) return bad_parameter(comp, "m", i, p->m[i], "mass must be > 0");
        if (!(isfinite(p->k[i]) && p->k[i] > 0)) return bad_parameter(comp, "k", i, p->k[i], "stiffness must be > 0");
        if (!(isfinite(p->c[i]) && p->c[i] >= 0)) return bad_parameter(comp, "c", i, p->c[i], "damping must be >= 0");
        if (!(isfinite(p->alpha[i]) && p->alpha[i] >= 0 && p->alpha[i] <= 1))
            return bad_parameter(comp, "alpha", i, p->alpha[i], "must lie in [0, 1]");
        if (!isfinite(p->beta[i])) return bad_parameter(comp, "beta", i, p->beta[i], "must be finite");
        if (!isfinite(p->gamma[i])) return bad_parameter(comp, "gamma", i, p->gamma[i], "must be finite");
        if (!(isfinite(p->n[i]) && p->n[i] >= 1)) return bad_parameter(comp, "n", i, p->n[i], "exponent must be >= 1");
        if (!isfinite(p->A[i])) return bad_parameter(comp, "A", i, p->A[i], "must be finite");
    }
    if (!(isfinite(p->hmax) && p->hmax > 0)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter hmax = %g: internal step must be > 0", p->hmax);
        return StatusError;
    }
    return StatusOK;
}

void model_derive(const Parameters *p, Derived *d) {
    int i;
    for (i = 0; i < NLEVELS; i++) {
        d->alphaK[i] = p->alpha[i] * p->k[i];
        d->hystK[i] = (1.0 - p->alpha[i]) * p->k[i];
        d->inverseM[i] = 1.0 / p->m[i];
        d->exponent[i] = p->n[i] == 1.0 ? 1 : p->n[i] == 2.0 ? 2 : 0;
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
    model_rhs(&comp->st.p, &dp, comp->st.s, comp->st.ag, comp->der, comp->f, comp->fs);
    comp->cacheValid = 1;
}

/* one classical RK4 step of size h from t0; the ground acceleration is ag0 + dag*(t - t0) */
static void rk4(const Parameters *p, const Derived *dp, double *s, double h, double ag0, double dag) {
    double k1[NX], k2[NX], k3[NX], k4[NX], tmp[NX], f[NLEVELS], fs[NLEVELS];
    const double agMid = ag0 + 0.5 * h * dag, agEnd = ag0 + h * dag;
    int j;
    model_rhs(p, dp, s, ag0, k1, f, fs);
    for (j = 0; j < NX; j++) tmp[j] = s[j] + 0.5 * h * k1[j];
    model_rhs(p, dp, tmp, agMid, k2, f, fs);
    for (j = 0; j < NX; j++) tmp[j] = s[j] + 0.5 * h * k2[j];
    model_rhs(p, dp, tmp, agMid, k3, f, fs);
    for (j = 0; j < NX; j++) tmp[j] = s[j] + h * k3[j];
    model_rhs(p, dp, tmp, agEnd, k4, f, fs);
    for (j = 0; j < NX; j++) s[j] += h / 6.0 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j]);
}

Status model_do_step(ModelInstance *comp, double currentTime, double h) {
    ModelState *st = &comp->st;
    double s[NX];
    Derived dp;
    long nSub, j;
    double hSub;
    if (!(isfinite(h) && h > 0)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "doStep: communication step size %g must be > 0", h);
        return StatusError;
    }
    if (!isfinite(currentTime) || fabs(currentTime - st->time) > 1e-9 * (1.0 + fabs(st->time))) {
        model_log(comp, StatusError, LOG_STATUS_ERROR,
                  "doStep: currentCommunicationPoint %.17g differs from the FMU's time %.17g", currentTime, st->time);
        return StatusError;
    }
    if (h / st->p.hmax > 1e9) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "doStep: step %g needs more than 1e9 internal steps of hmax %g",
                  h, st->p.hmax);
        return StatusError;
    }
    /* equal substeps no larger than hmax; times are t + j*hSub, never accumulated */
    nSub = (long)ceil(h / st->p.hmax * (1.0 - 1e-12));
    if (nSub < 1) nSub = 1;
    hSub = h / (double)nSub;
    model_derive(&st->p, &dp);
    memcpy(s, st->s, sizeof(s));
    for (j = 0; j < nSub; j++) rk4(&st->p, &dp, s, hSub, st->ag + st->dag * (double)j * hSub, st->dag);
    for (j = 0; j < NX; j++) {
        if (!isfinite(s[j])) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "doStep: the response became non-finite in [%g, %g] s; state left at t = %g", currentTime,
                      currentTime + h, currentTime);
            return StatusError;
        }
    }
    memcpy(st->s, s, sizeof(s));
    st->time = currentTime + h;
    /* the input at the new time, by the same linear law, until the importer sets another */
    st->ag += st->dag * h;
    comp->cacheValid = 0;
    return StatusOK;
}

/* the parameter array and its name behind an array value reference, or NULL */
static double *parameter_array(Parameters *p, unsigned base) {
    switch (base) {
        case VR_M: return p->m;
        case VR_K: return p->k;
        case VR_C: return p->c;
        case VR_ALPHA: return p->alpha;
        case VR_BETA: return p->beta;
        case VR_GAMMA: return p->gamma;
        case VR_N: return p->n;
        case VR_A: return p->A;
        default: return NULL;
    }
}

static Status unknown_vr(ModelInstance *comp, const char *what, unsigned vr) {
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: unknown value reference %u", what, vr);
    return StatusError;
}

Status model_get_float64(ModelInstance *comp, unsigned vr, double *value) {
    const unsigned base = vr / 1000 * 1000, i = vr % 1000;
    const double *arr;
    if (vr < 1000) {
        switch (vr) {
            case VR_TIME: *value = comp->st.time; return StatusOK;
            case VR_AG: *value = comp->st.ag; return StatusOK;
            case VR_DAG: *value = comp->st.dag; return StatusOK;
            case VR_HMAX: *value = comp->st.p.hmax; return StatusOK;
            default: return unknown_vr(comp, "get", vr);
        }
    }
    if (i >= NLEVELS) return unknown_vr(comp, "get", vr);
    arr = parameter_array(&comp->st.p, base);
    if (arr) {
        *value = arr[i];
        return StatusOK;
    }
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
    if (!isfinite(value)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "set: value reference %u given a non-finite value", vr);
        return StatusError;
    }
    comp->cacheValid = 0;
    if (vr == VR_AG) {
        comp->st.ag = value;
        /* a new value without a new rate means: hold it (FMI 2 resets input derivatives) */
        comp->st.dag = 0.0;
        return StatusOK;
    }
    if (vr == VR_DAG) {
        comp->st.dag = value;
        return StatusOK;
    }
    if (vr == VR_HMAX || (vr >= 1000 && i < NLEVELS && parameter_array(&comp->st.p, base))) {
        if (!configuring) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "set: value reference %u is a fixed parameter, settable only before initialization ends", vr);
            return StatusError;
        }
        if (vr == VR_HMAX)
            comp->st.p.hmax = value;
        else
            parameter_array(&comp->st.p, base)[i] = value;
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

Status model_set_debug_logging(ModelInstance *comp, int loggingOn, size_t nCategories, const char *const categories[],
                               const char *function) {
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

int model_wrong_count(ModelInstance *comp, const char *function, size_t n) {
    if (n == NX) return 0;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: %lu states given, the model has %d", function,
              (unsigned long)n, NX);
    return 1;
}

Status model_set_states(ModelInstance *comp, const double *x, size_t nx, const char *function) {
    size_t i;
    if (model_null_pointer(comp, function, "continuous states", x) || model_wrong_count(comp, function, nx))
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

Status model_get_states(ModelInstance *comp, double *x, size_t nx, const char *function) {
    if (model_null_pointer(comp, function, "continuous states", x) || model_wrong_count(comp, function, nx))
        return StatusError;
    memcpy(x, comp->st.s, sizeof(comp->st.s));
    return StatusOK;
}

Status model_get_derivatives(ModelInstance *comp, double *dx, size_t nx, const char *function) {
    if (model_null_pointer(comp, function, "derivatives", dx) || model_wrong_count(comp, function, nx))
        return StatusError;
    model_update(comp);
    memcpy(dx, comp->der, sizeof(comp->der));
    return StatusOK;
}

Status model_get_nominals(ModelInstance *comp, double *nominals, size_t nx, const char *function) {
    size_t i;
    if (model_null_pointer(comp, function, "nominals", nominals) || model_wrong_count(comp, function, nx))
        return StatusError;
    for (i = 0; i < nx; i++) nominals[i] = model_nominal((int)i);
    return StatusOK;
}

Status model_serialize(ModelInstance *comp, const void *state, unsigned char *buffer, size_t size,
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

Status model_deserialize(ModelInstance *comp, const unsigned char *buffer, size_t size, ModelState *state,
                         const char *function) {
    SerializedState s;
    if (model_null_pointer(comp, function, "serializedState", buffer)) return StatusError;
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
    *state = s.st;
    return StatusOK;
}
