/* The isolated shear building: Bouc-Wen stories, equations of motion, checks, and RK4 that splits
 * its steps at the kinks of the Bouc-Wen law. */
#include "model.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#define HYSID_LOG_NAME(constant, name) name,
const char *const logCategoryNames[N_LOG_CATEGORIES] = {LOG_CATEGORIES(HYSID_LOG_NAME)};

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
    memset(comp->st.ag, 0, sizeof(comp->st.ag));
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

int model_null_pointer(ModelInstance *comp, const char *function, const char *arg, const void *p) {
    if (p) return 0;
    model_log(comp, StatusError, LOG_STATUS_ERROR, "%s: argument %s must not be NULL", function, arg);
    return 1;
}

static Status bad_parameter(ModelInstance *comp, const char *name, int i, double value, const char *rule) {
    model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter %s[%d] = %g: %s", name, i + 1, value, rule);
    return StatusError;
}

/* one check per row of PARAMETER_DOMAINS (config.h) */
#define CHECK_DOMAIN(name, quantity, lower, lowerOpen, upper, rule, boundLower, boundLowerOpen)          \
    for (i = 0; i < NLEVELS; i++) {                                                                 \
        const double v = p->name[i];                                                                \
        if (!(isfinite(v) && ((lowerOpen) ? v > (lower) : v >= (lower)) && v <= (upper)))           \
            return bad_parameter(comp, #name, i, v, quantity " " rule);                             \
    }

Status model_check_parameters(ModelInstance *comp) {
    const Parameters *p = &comp->st.p;
    int i;
    PARAMETER_DOMAINS(CHECK_DOMAIN)
    if (!(isfinite(p->hmax) && p->hmax > 0)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "parameter hmax = %g: internal step must be > 0", p->hmax);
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

/* ---- co-simulation: RK4 split at the kinks ---- */

/* ag at tau after the start of the communication step: the Taylor polynomial of its derivatives */
static double input_at(const double *a, double tau) {
    return a[0] + tau * (a[1] + tau * (0.5 * a[2] + tau * (a[3] / 6.0)));
}

/* What one integration of a communication step works with. */
typedef struct {
    const Parameters *p;
    Derived d;
    const double *a; /* ag and its derivatives at the start of the communication step */
    double f[NLEVELS], fs[NLEVELS]; /* scratch of the right-hand side */
} Stepper;

static void rhs_at(Stepper *w, const double *s, double tau, double *ds) {
    model_rhs(w->p, &w->d, s, input_at(w->a, tau), ds, w->f, w->fs);
}

/* one classical RK4 step from s at tau0 to tau1 (k1: the rates at the start); the state at tau1 to out */
static void rk4(Stepper *w, const double *s, const double *k1, double tau0, double tau1, double *out) {
    double k2[NX], k3[NX], k4[NX], tmp[NX];
    const double h = tau1 - tau0, tauMid = tau0 + 0.5 * h;
    int j;
    for (j = 0; j < NX; j++) tmp[j] = s[j] + 0.5 * h * k1[j];
    rhs_at(w, tmp, tauMid, k2);
    for (j = 0; j < NX; j++) tmp[j] = s[j] + 0.5 * h * k2[j];
    rhs_at(w, tmp, tauMid, k3);
    for (j = 0; j < NX; j++) tmp[j] = s[j] + h * k3[j];
    rhs_at(w, tmp, tau1, k4);
    for (j = 0; j < NX; j++) out[j] = s[j] + h / 6.0 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j]);
}

/* Kink indicator j (two per hysteretic story: its drift rate, then its z) and its time derivative,
 * for state s with rates k. The right-hand side is smooth where no indicator changes sign. */
static void indicator(const Derived *d, const double *s, const double *k, int j, double *g, double *dg) {
    const int i = d->kinked[j / 2];
    if (j % 2 == 0) {
        *g = s[NLEVELS + i] - (i > 0 ? s[NLEVELS + i - 1] : 0.0);
        *dg = k[NLEVELS + i] - (i > 0 ? k[NLEVELS + i - 1] : 0.0);
    } else {
        *g = s[2 * NLEVELS + i];
        *dg = k[2 * NLEVELS + i];
    }
}

/* the cubic Hermite interpolant of g over a piece of length h, at theta in [0, 1] */
static double hermite(double g0, double dg0, double g1, double dg1, double h, double theta) {
    const double t2 = theta * theta, t3 = t2 * theta;
    return (2 * t3 - 3 * t2 + 1) * g0 + (t3 - 2 * t2 + theta) * h * dg0 + (3 * t2 - 2 * t3) * g1 + (t3 - t2) * h * dg1;
}

/* The first theta in (0, 1] where the interpolant leaves side `side` (+1 or -1): a scan of the
 * cubic, then regula falsi (Illinois) on the bracket. */
static double first_crossing(double g0, double dg0, double g1, double dg1, double h, double side) {
    enum { SCAN = 8, ITERATIONS = 40 };
    double lo = 0.0, hi = 1.0, flo = side * g0, fhi, mid, fmid;
    int m, it, kept = 0;
    for (m = 1; m <= SCAN; m++) {
        hi = (double)m / SCAN;
        fhi = side * hermite(g0, dg0, g1, dg1, h, hi);
        if (fhi <= 0.0) break;
        lo = hi;
        flo = fhi;
    }
    if (m > SCAN) return 1.0; /* not reached: the end value says it crosses, so the crossing is at the end */
    if (lo == 0.0) flo = fabs(flo) > 0.0 ? flo : 1e-300; /* leaving a zero: the side is the slope's */
    for (it = 0; it < ITERATIONS && fhi < 0.0; it++) {
        mid = (lo * fhi - hi * flo) / (fhi - flo);
        if (!(mid > lo && mid < hi)) mid = 0.5 * (lo + hi);
        fmid = side * hermite(g0, dg0, g1, dg1, h, mid);
        if (fmid > 0.0) {
            lo = mid;
            flo = fmid;
            if (kept == -1) fhi *= 0.5;
            kept = -1;
        } else {
            hi = mid;
            fhi = fmid;
            if (kept == 1) flo *= 0.5;
            kept = 1;
        }
        if (hi - lo < 1e-13) break;
    }
    return hi;
}

/* whether the cubic Hermite interpolant of g might reach zero inside the piece: its distance from
 * the chord is at most theta (1 - theta) times the larger mismatch of the end slopes with it */
static int near_zero(double g0, double dg0, double g1, double dg1, double h, int justCrossed) {
    const double chord = g1 - g0;
    const double bulge = 0.25 * (fabs(h * dg0 - chord) > fabs(h * dg1 - chord) ? fabs(h * dg0 - chord)
                                                                                : fabs(h * dg1 - chord));
    return justCrossed || fmin(fabs(g0), fabs(g1)) <= bulge;
}

/* which side of its kink indicator j is on at the start of a piece: the sign of g, or of its rate
 * when g is zero or was just crossed; 0 when neither says */
static double side_of(double g, double dg, int justCrossed) {
    if (!justCrossed && g != 0.0) return g > 0.0 ? 1.0 : -1.0;
    return dg > 0.0 ? 1.0 : dg < 0.0 ? -1.0 : 0.0;
}

enum { MAX_PIECES = 16, NEWTON_ITERATIONS = 4 };

/* Integrate s from tau0 to tau1 (k: the rates at tau0, updated to those at tau1). Where a kink
 * indicator changes sign inside, the interval is cut at the crossing, located on the dense output
 * and then by Newton iterations on the RK4 step to it, so that each piece is smooth. */
static void advance(Stepper *w, double *s, double *k, double tau0, double tau1) {
    double trial[NX], kTrial[NX], piece[NX], kPiece[NX];
    double tau = tau0;
    int pieces, j, justCrossed = -1;
    const int nInd = 2 * w->d.nKinked;
    for (pieces = 0;; pieces++) {
        double theta = 2.0, h = tau1 - tau;
        int first = -1;
        rk4(w, s, k, tau, tau1, trial);
        rhs_at(w, trial, tau1, kTrial);
        if (pieces < MAX_PIECES) {
            for (j = 0; j < nInd; j++) {
                double g0, dg0, g1, dg1, side, t;
                indicator(&w->d, s, k, j, &g0, &dg0);
                indicator(&w->d, trial, kTrial, j, &g1, &dg1);
                side = side_of(g0, dg0, j == justCrossed);
                /* a crossing: the end is on the other side, or the indicator comes near enough zero
                 * that the interpolant may dip across and back (two crossings inside one piece: the
                 * response would jump where the dip starts to cross as parameters change) */
                if (!(side * g1 < 0.0) && !(side != 0.0 && near_zero(g0, dg0, g1, dg1, h, j == justCrossed)))
                    continue;
                t = first_crossing(j == justCrossed ? 0.0 : g0, dg0, g1, dg1, h, side);
                if (t < theta) {
                    theta = t;
                    first = j;
                }
            }
        }
        if (first < 0 || !(theta > 0.0 && theta < 1.0)) {
            memcpy(s, trial, sizeof(trial));
            memcpy(k, kTrial, sizeof(kTrial));
            return;
        }
        /* Newton on the indicator at the end of the RK4 step to the crossing */
        for (j = 0;; j++) {
            double g, dg, delta, next;
            rk4(w, s, k, tau, tau + theta * h, piece);
            rhs_at(w, piece, tau + theta * h, kPiece);
            if (j == NEWTON_ITERATIONS) break;
            indicator(&w->d, piece, kPiece, first, &g, &dg);
            delta = -g / (dg * h);
            if (!(fabs(delta) > 1e-12)) break;
            next = theta + delta;
            if (!(next > 0.0 && next < 1.0)) break;
            theta = next;
        }
        memcpy(s, piece, sizeof(piece));
        memcpy(k, kPiece, sizeof(kPiece));
        tau += theta * h;
        justCrossed = first;
    }
}

Status model_do_step(ModelInstance *comp, double currentTime, double h) {
    ModelState *st = &comp->st;
    Stepper w;
    double s[NX], k[NX];
    const double *a = st->ag;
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
    /* equal substeps no larger than hmax; times are j*hSub from the communication point, never accumulated */
    nSub = (long)ceil(h / st->p.hmax * (1.0 - 1e-12));
    if (nSub < 1) nSub = 1;
    hSub = h / (double)nSub;
    w.p = &st->p;
    w.a = a;
    model_derive(&st->p, &w.d);
    memcpy(s, st->s, sizeof(s));
    rhs_at(&w, s, 0.0, k);
    for (j = 0; j < nSub; j++) advance(&w, s, k, (double)j * hSub, j + 1 == nSub ? h : (double)(j + 1) * hSub);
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
    /* the input at the new time, by the same polynomial, until the importer sets another */
    st->ag[0] = input_at(a, h);
    st->ag[1] += h * (st->ag[2] + 0.5 * h * st->ag[3]);
    st->ag[2] += h * st->ag[3];
    /* the step's last right-hand side was at this state and input (tau = h, input_at(a, h) = ag[0]):
     * it is what model_update would compute again for the outputs read next */
    memcpy(comp->der, k, sizeof(comp->der));
    memcpy(comp->f, w.f, sizeof(comp->f));
    memcpy(comp->fs, w.fs, sizeof(comp->fs));
    comp->cacheValid = 1;
    return StatusOK;
}

/* ---- variables ---- */

/* the parameter array behind an array value reference, or NULL */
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
    const double *arr;
    int order;
    if (vr < 1000) {
        order = input_derivative(comp, vr);
        if (order) {
            *value = comp->st.ag[order];
            return StatusOK;
        }
        switch (vr) {
            case VR_TIME: *value = comp->st.time; return StatusOK;
            case VR_AG: *value = comp->st.ag[0]; return StatusOK;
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
    const int order = input_derivative(comp, vr);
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
