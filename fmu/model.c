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
                                     DEFAULT_MAX_STEPS, {0.0}};

void model_set_defaults(ModelInstance *comp) {
    comp->st.p = defaults;
    comp->st.time = 0.0;
    memset(comp->st.ag, 0, sizeof(comp->st.ag));
    memset(comp->st.s, 0, sizeof(comp->st.s));
    comp->st.stepProposal = comp->st.steps = 0.0; /* the step control starts at initialization */
    memset(comp->st.scale, 0, sizeof(comp->st.scale));
    memset(comp->st.sens, 0, sizeof(comp->st.sens));
    comp->cacheValid = 0;
    model_fix_columns(comp); /* none until initialization ends: a column read before then is 0 */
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
    for (i = 0; i < NSENS; i++) {
        const double v = p->sensitivity[i];
        int level;
        if (v != 0.0 && model_selected(v, &level) < 0) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "parameter sensitivityParameter[%d] = %g: must be 0 (off) or the value reference of a parameter "
                      "m[i] .. A[i] (%d + i - 1 .. %d + i - 1, i = 1..%d)", i + 1, v, VR_M, VR_A, NLEVELS);
            return StatusError;
        }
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

void model_rhs(const Parameters *p, const Derived *dp, const double *s, double ag, double *ds, double *f, double *fs,
               double *pzOut) {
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
        if (pzOut) pzOut[i] = pz;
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
    model_rhs(&comp->st.p, &dp, comp->st.s, comp->st.ag[0], comp->der, comp->f, comp->fs, NULL);
    comp->sensCached = 0;
    comp->cacheValid = 1;
}

/* ---- sensitivities ---- */

int model_parameter_of(unsigned vr, int *level) {
    const unsigned array = vr / 1000, i = vr % 1000;
    if (array < 1 || array > N_PARAMETER_ARRAYS || i >= NLEVELS) return -1;
    *level = (int)i;
    return (int)array - 1;
}

void model_linearize(const Parameters *p, const Derived *dp, const double *s, const double *ds, double ag,
                     const double *pz, const double *side, Linearization *lin) {
    const double *x = s, *v = s + NLEVELS, *z = s + 2 * NLEVELS;
    double xPrev = 0.0, vPrev = 0.0;
    int i;
    for (i = 0; i < NLEVELS; i++) {
        const double d = x[i] - xPrev, dd = v[i] - vPrev, zi = z[i], az = fabs(zi), add = fabs(dd);
        const double q = pz ? pz[i] : dp->exponent[i] == 2 ? az : dp->exponent[i] == 1 ? 1.0 : pow(az, p->n[i] - 1.0);
        const double sd = side[i], sz = side[NLEVELS + i], zn = az * q;
        lin->d[i] = d;
        lin->dd[i] = dd;
        lin->z[i] = zi;
        lin->zn[i] = zn;
        lin->zpz[i] = zi * q;
        lin->gzn[i] = p->beta[i] * add * zi * q + p->gamma[i] * dd * zn;
        /* z' = A d' - (beta |d'| sign(z) + gamma d') |z|^n, sign(d') and sign(z) held on their sides */
        lin->dzdd[i] = p->A[i] - (p->beta[i] * sd * sz + p->gamma[i]) * zn;
        lin->dzdz[i] = -p->n[i] * (p->beta[i] * add + p->gamma[i] * dd * sz) * q;
        lin->acc[i] = ds[NLEVELS + i] + ag; /* v' = (f_i+1 - f_i) / m_i - ag */
        xPrev = x[i];
        vPrev = v[i];
    }
}

int model_selected(double v, int *level) {
    /* a guard before the cast, which is undefined for NaN, negative or huge values (a crafted FMU state) */
    return v > 0.0 && v < 1e6 && v == floor(v) ? model_parameter_of((unsigned)v, level) : -1;
}

void model_columns(const Parameters *p, Columns *cols) {
    int j;
    cols->n = 0;
    for (j = 0; j < NSENS; j++) {
        /* what model_check_parameters accepts; anything else leaves the column off */
        cols->array[cols->n] = model_selected(p->sensitivity[j], &cols->level[cols->n]);
        if (cols->array[cols->n] < 0) continue;
        cols->column[cols->n] = j;
        cols->n++;
    }
}

void model_fix_columns(ModelInstance *comp) {
    int j;
    model_columns(&comp->st.p, &comp->cols);
    for (j = 0; j < NSENS; j++) comp->columnIndex[j] = -1;
    for (j = 0; j < comp->cols.n; j++) comp->columnIndex[comp->cols.column[j]] = j;
    comp->sensCached = 0;
}

void model_gather(const ModelState *st, const Columns *cols, double *t) {
    int j, c;
    for (j = 0; j < NX; j++)
        for (c = 0; c < cols->n; c++) t[j * cols->n + c] = st->sens[cols->column[c]][j];
}

void model_scatter(ModelState *st, const Columns *cols, const double *t) {
    int j, c;
    for (j = 0; j < NX; j++)
        for (c = 0; c < cols->n; c++) st->sens[cols->column[c]][j] = t[j * cols->n + c];
}

void model_tangents(const Parameters *p, const Derived *dp, const Linearization *lin, const Columns *cols,
                    const double *t, double *dt, double *tfs, double *scratch) {
    const int n = cols->n;
    double *tf = scratch;
    int i, c;
    for (i = 0; i < NLEVELS; i++) {
        const double *tx = t + i * n, *tv = t + (NLEVELS + i) * n, *tz = t + (2 * NLEVELS + i) * n;
        const double dzdd = lin->dzdd[i], dzdz = lin->dzdz[i], ci = p->c[i], aK = dp->alphaK[i], hK = dp->hystK[i];
        double *dz = dt + (2 * NLEVELS + i) * n, *f = tf + i * n, *fs = tfs ? tfs + i * n : NULL;
        if (i == 0) {
            for (c = 0; c < n; c++) {
                dz[c] = dzdd * tv[c] + dzdz * tz[c];
                f[c] = ci * tv[c] + aK * tx[c] + hK * tz[c];
            }
        } else {
            const double *txBelow = tx - n, *tvBelow = tv - n;
            for (c = 0; c < n; c++) {
                const double tdd = tv[c] - tvBelow[c];
                dz[c] = dzdd * tdd + dzdz * tz[c];
                f[c] = ci * tdd + aK * (tx[c] - txBelow[c]) + hK * tz[c];
            }
        }
        if (fs)
            for (c = 0; c < n; c++) fs[c] = f[c] - ci * (tv[c] - (i ? tv[c - n] : 0.0));
    }
    /* each parameter's own partial derivative: it acts on its story alone */
    for (c = 0; c < n; c++) {
        const int l = cols->level[c];
        double e = 0.0;
        switch (cols->array[c]) {
            case P_K: e = p->alpha[l] * lin->d[l] + (1.0 - p->alpha[l]) * lin->z[l]; break;
            case P_ALPHA: e = p->k[l] * (lin->d[l] - lin->z[l]); break;
            case P_C: tf[l * n + c] += lin->dd[l]; break;
            case P_BETA: dt[(2 * NLEVELS + l) * n + c] -= fabs(lin->dd[l]) * lin->zpz[l]; break;
            case P_GAMMA: dt[(2 * NLEVELS + l) * n + c] -= lin->dd[l] * lin->zn[l]; break;
            /* d |z|^n / d n = |z|^n ln|z|, which goes to 0 with z for n >= 1 */
            case P_N:
                if (lin->z[l] != 0.0) dt[(2 * NLEVELS + l) * n + c] -= lin->gzn[l] * log(fabs(lin->z[l]));
                break;
            case P_A: dt[(2 * NLEVELS + l) * n + c] += lin->dd[l]; break;
            default: break;
        }
        if (e != 0.0) {
            tf[l * n + c] += e;
            if (tfs) tfs[l * n + c] += e;
        }
    }
    for (i = 0; i < NLEVELS; i++) {
        const double *tv = t + (NLEVELS + i) * n, *f = tf + i * n, *fAbove = tf + (i + 1) * n, inverseM = dp->inverseM[i];
        double *dx = dt + i * n, *dv = dt + (NLEVELS + i) * n;
        memcpy(dx, tv, n * sizeof(double));
        if (i + 1 < NLEVELS)
            for (c = 0; c < n; c++) dv[c] = (fAbove[c] - f[c]) * inverseM;
        else
            for (c = 0; c < n; c++) dv[c] = -f[c] * inverseM;
    }
    for (c = 0; c < n; c++)
        if (cols->array[c] == P_M) dt[(NLEVELS + cols->level[c]) * n + c] -= lin->acc[cols->level[c]] / p->m[cols->level[c]];
}

/* the sensitivities of a and fs of every column at the cached state (co-simulation's), as sensOut holds them */
static const double *output_sensitivities(ModelInstance *comp, const Columns *cols) {
    model_update(comp);
    if (!comp->sensCached) {
        const Parameters *p = &comp->st.p;
        const double *s = comp->st.s, *ds = comp->der;
        double side[2 * NLEVELS];
        Derived dp;
        Linearization lin;
        const int n = cols->n;
        int i;
        model_derive(p, &dp);
        for (i = 0; i < NLEVELS; i++) {
            side[i] = model_side(s[NLEVELS + i] - (i ? s[NLEVELS + i - 1] : 0.0),
                                 ds[NLEVELS + i] - (i ? ds[NLEVELS + i - 1] : 0.0), 0);
            side[NLEVELS + i] = model_side(s[2 * NLEVELS + i], ds[2 * NLEVELS + i], 0);
        }
        model_linearize(p, &dp, s, ds, comp->st.ag[0], NULL, side, &lin);
        model_gather(&comp->st, cols, comp->sensStep);
        model_tangents(p, &dp, &lin, cols, comp->sensStep, comp->tangentStage[0], comp->sensOut + NLEVELS * n,
                       comp->tangentScratch);
        memcpy(comp->sensOut, comp->tangentStage[0] + NLEVELS * n, NLEVELS * n * sizeof(double)); /* d v' = d a */
        comp->sensCached = 1;
    }
    return comp->sensOut;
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
    if (base == VR_SENSITIVITY) return i < NSENS ? p->sensitivity + i : NULL;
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
    if (vr >= VR_DA && vr < VR_DFS + 1000000) {
        /* d output[level] / d sensitivityParameter[column] */
        const unsigned block = vr / 1000000 * 1000000, level = (vr - block) / 1000, column = vr % 1000;
        if (level >= NLEVELS || column >= NSENS) return unknown_vr(comp, "get", vr);
        if (comp->type != CoSimulation) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "get: value reference %u is a sensitivity, integrated by co-simulation only", vr);
            return StatusError;
        }
        if (block == VR_DX || block == VR_DV || block == VR_DZ) {
            *value = comp->st.sens[column][(block - VR_DX) / 1000000 * NLEVELS + level];
            return StatusOK;
        }
        if (comp->columnIndex[column] < 0) {
            *value = 0.0; /* a column off */
            return StatusOK;
        }
        *value = output_sensitivities(comp, &comp->cols)[((block == VR_DA ? 0 : NLEVELS) + level) * comp->cols.n +
                                                         comp->columnIndex[column]];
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
