/* Co-simulation's integrator: classical RK4 in equal substeps no larger than hmax, each split where a
 * kink indicator of the Bouc-Wen law changes sign, with ag the Taylor polynomial of the derivatives
 * the importer gave. */
#include "integrator.h"

#include <math.h>
#include <string.h>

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

Status integrator_do_step(ModelInstance *comp, double currentTime, double h) {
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
