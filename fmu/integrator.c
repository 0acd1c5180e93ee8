/* Co-simulation's integrator: the 8th-order Runge-Kutta pair DOP853 with error control, each step cut
 * where a kink indicator of the Bouc-Wen law changes sign, ag the Taylor polynomial of the
 * derivatives the importer gave.
 *
 * The step length is a continuous function of the state, so that the computed response is
 * continuous in the parameters (finite-difference sensitivities turn every jump into noise): a
 * step's error sets the next proposal; a step cut short (at the end of the communication step or
 * at a kink) moves the proposal only in proportion to the share of it taken, so that a step that
 * shrinks to nothing changes nothing; a step whose error passes the tolerance is taken again
 * shorter by a factor that is exactly 1 at the tolerance (no accept/reject jump); and no step is
 * longer than explicit stepping keeps stable under the stiffness of the hysteretic law that is left
 * once a yielding z near its saturation is taken in the coordinates of its linear part (rk_step:
 * its rate lam, up to (beta + gamma) |d'|, taken exactly, in a share that moves smoothly with the
 * state). Every choice is the same for every parameter set (no method for n = 1 alone, say), so
 * that the step sequence, too, moves continuously with the parameters. */
#include "integrator.h"

#include <float.h>
#include <math.h>
#include <string.h>

/* ---- the Runge-Kutta pair ---- */

/* DOP853: Prince & Dormand's 8th-order pair as Hairer gives it (E. Hairer, S. P. Norsett, G. Wanner,
 * Solving Ordinary Differential Equations I, 2nd ed., Springer 1993, section II.10, and their code
 * DOP853). 12 stages, the rate at the new state being the next step's first; the 8th-order
 * solution advances, its error is estimated from the 5th- and 3rd-order ones (E, E3: differences
 * of weights, the last of the rate at the new state). Why this pair: steps are at most a
 * communication step long and the right-hand side of a few stories is cheap, so per unit of
 * accuracy the 8th order wins (measured in docs/performance.md against Dormand & Prince 5(4)). */
enum { STAGES = 12, ESTIMATE_ORDER = 7, ESTIMATES = 2 };
static const double C[STAGES] = {
    0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726, 0.3333333333333333,
    0.25, 0.3076923076923077, 0.6512820512820513, 0.6, 0.8571428571428571, 1.0};
static const double A[STAGES][STAGES] = {
    {0.0},
    {0.05260015195876773},
    {0.0197250569845379, 0.0591751709536137},
    {0.02958758547680685, 0.0, 0.08876275643042054},
    {0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792},
    {0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242},
    {0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125},
    {0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328, -0.015319437748624402,
     0.008273789163814023},
    {0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726, 27.59209969944671,
     20.154067550477894, -43.48988418106996},
    {0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843, 21.230051448181193,
     15.279233632882423, -33.28821096898486, -0.020331201708508627},
    {-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295, -8.149787010746927,
     -18.52006565999696, 22.739487099350505, 2.4936055526796523, -3.0467644718982196},
    {2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625, -17.9589318631188, 27.94888452941996,
     -2.8589982771350235, -8.87285693353063, 12.360567175794303, 0.6433927460157636},
};
static const double B[STAGES] = {
    0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585,
    0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259};
static const double E[STAGES + 1] = {
    0.01312004499419488, 0.0, 0.0, 0.0, 0.0, -1.2251564463762044, -0.4957589496572502, 1.6643771824549864,
    -0.35032884874997366, 0.3341791187130175, 0.08192320648511571, -0.022355307863886294, 0.0};
static const double E3[STAGES + 1] = {
    -0.18980075407240762, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585,
    -0.4226823213237919, -0.1521609496625161, 0.20136540080403034, 0.02265179219836082, 0.0};
/* the interval of absolute stability on the negative real axis is [-6.39, 0]; at |h lambda| = 5.5 the
 * stiff mode is damped by |R| = 0.18 */
#define STABLE_H_LAMBDA 5.5

/* the error control: the next step is this many times the last, clamped */
#define SAFETY 0.9
#define GROWTH_MAX 4.0
#define GROWTH_MIN 0.25
/* a step whose error passes the tolerance is taken again, error^-REDO_EXPONENT times as long (at least
 * REDO_FACTOR_MIN times), up to MAX_REDOS times */
#define REDO_EXPONENT 0.25
#define REDO_FACTOR_MIN 0.05
#define MAX_REDOS 10
/* the least scale of a state's error, relative to the largest of its kind (error_norm) */
#define FLOOR 1e-2
/* the first step's proposal [s], before any error is known */
#define FIRST_STEP 1e-4

/* min and max inline (the libm calls cost more than the comparisons here) */
static double smaller(double a, double b) { return a < b ? a : b; }
static double larger(double a, double b) { return a > b ? a : b; }

/* ag at tau after the start of the communication step: the Taylor polynomial of its derivatives */
static double input_at(const double *a, double tau) {
    return a[0] + tau * (a[1] + tau * (0.5 * a[2] + tau * (a[3] / 6.0)));
}

/* What the integration of a communication step works with. */
typedef struct {
    const Parameters *p;
    Derived d;
    const double *a;                /* ag and its derivatives at the start of the communication step */
    double f[NLEVELS], fs[NLEVELS]; /* scratch of the right-hand side */
    double damping;                 /* a bound on the rate of the viscous modes [1/s] */
    /* set at the start of each step (step_start): */
    double controlled[NX]; /* 1 for the states the error control watches, else 0 */
    int nControlled;
    double rough; /* how far from smooth the step's start is: z of a story with n not an integer at 0 */
    StageRecord *record; /* where each step keeps its stages for the sensitivities; NULL when none are asked */
    double *pz;          /* where the right-hand side writes |z|^(n-1) (NULL: nowhere) */
    /* set at the start of each step: the stories whose z the step takes in exponential coordinates (story[e],
     * the rate lam[e] < 0 of its linear part taken exactly; step_start chooses them) */
    int nExp;
    int story[NLEVELS];
    double lam[NLEVELS];
    double (*ku)[NLEVELS]; /* rk_step's scratch for u's rates (the instance's: NLEVELS may be 999) */
} Stepper;

/* the drift of story i in state s */
static double drift(const double *s, int i) { return s[i] - (i > 0 ? s[i - 1] : 0.0); }

static void rhs_at(Stepper *w, const double *s, double tau, double *ds) {
    model_rhs(w->p, &w->d, s, input_at(w->a, tau), ds, w->f, w->fs, w->pz);
}

/* One step of the pair from s at tau to tauEnd (k: the rates at the start): the new state to out, the
 * rates there to kOut, the estimate of its error to err.
 *
 * The z of a story in w->story is taken in the coordinates of its linear part z' = f0 + lam (z - z0) +
 * N: z(t) = z0 + t phi1(lam t) f0 + exp(lam t) u(t), u' = exp(-lam t) N, u(0) = 0 (Hochbruck & Ostermann,
 * Acta Numerica 19, 2010: a Lawson transformation about the step's start, the constant rate f0 taken
 * exactly by phi1 as in exponential Rosenbrock methods). The pair integrates u: the change of coordinates
 * is exact for every lam, and at lam = 0 the step is DOP853's on z itself (its rows of A sum to C), so the
 * choice of lam moves the solution only within the tolerance. On a yielding branch z relaxes to its
 * saturation at the rate lam, up to (beta + gamma) |d'| for n = 1; in u that rate is gone, and what is left
 * is how the Jacobian moves over the step. */
static void rk_step(Stepper *w, const double *s, const double *k, double tau, double tauEnd, double *out,
                    double *kOut, double *err) {
    double stage[STAGES][NX], sum[NX];
    double (*ku)[NLEVELS] = w->ku, grow[NLEVELS]; /* u's rates at the stages; exp(lam c h) - 1 at the last */
    const double h = tauEnd - tau;
    StageRecord *r = w->record;
    int i, j, m, e;
    memcpy(stage[0], k, sizeof(stage[0]));
    for (e = 0; e < w->nExp; e++) {
        ku[0][e] = 0.0; /* N = 0 at the start */
        grow[e] = 0.0;
    }
    if (r) {
        /* the stages of this step, for the sensitivities if it is the one taken; stage 0's |z|^(n-1) is
         * not known here (model_linearize forms it) */
        r->tau = tau;
        r->h = h;
        memcpy(r->arg[0], s, sizeof(r->arg[0]));
        memcpy(r->rate[0], k, sizeof(r->rate[0]));
    }
    for (i = 1; i <= STAGES; i++) {
        const double *a = i < STAGES ? A[i] : B; /* the last combination is the new state */
        const double c = i < STAGES ? C[i] : 1.0;
        for (j = 0; j < NX; j++) sum[j] = a[0] * stage[0][j];
        for (m = 1; m < i; m++)
            if (a[m] != 0.0) /* DOP853's are often zero */
                for (j = 0; j < NX; j++) sum[j] += a[m] * stage[m][j];
        for (j = 0; j < NX; j++) out[j] = s[j] + h * sum[j];
        for (e = 0; e < w->nExp; e++) {
            const int z = 2 * NLEVELS + w->story[e];
            const double lam = w->lam[e];
            double u = 0.0;
            for (m = 1; m < i; m++)
                if (a[m] != 0.0) u += a[m] * ku[m][e];
            grow[e] = expm1(lam * c * h);
            out[z] = s[z] + grow[e] / lam * k[z] + (1.0 + grow[e]) * h * u;
            if (r) r->grow[i][e] = grow[e]; /* the sensitivities take the same coordinates */
        }
        w->pz = r && i < STAGES ? r->pz[i] : NULL;
        /* the stages at the end are at tauEnd itself: the input there is the one the next step starts with */
        if (i < STAGES)
            rhs_at(w, out, C[i] == 1.0 ? tauEnd : tau + C[i] * h, stage[i]);
        else
            rhs_at(w, out, tauEnd, kOut);
        /* (not at the new state: both error estimates weigh its rate by 0, E[STAGES] = E3[STAGES] = 0) */
        for (e = 0; i < STAGES && e < w->nExp; e++) {
            const int z = 2 * NLEVELS + w->story[e];
            ku[i][e] = (stage[i][z] - k[z] - w->lam[e] * (out[z] - s[z])) / (1.0 + grow[e]);
        }
        if (r && i < STAGES) {
            memcpy(r->arg[i], out, sizeof(r->arg[i]));
            memcpy(r->rate[i], stage[i], sizeof(r->rate[i]));
        }
    }
    w->pz = NULL;
    for (e = 0; e < ESTIMATES; e++) {
        const double *E_ = e == 0 ? E : E3;
        int x;
        for (j = 0; j < NX; j++) sum[j] = E_[0] * stage[0][j];
        for (m = 1; m < STAGES; m++)
            if (E_[m] != 0.0)
                for (j = 0; j < NX; j++) sum[j] += E_[m] * stage[m][j];
        for (j = 0; j < NX; j++) err[e * NX + j] = h * (sum[j] + E_[STAGES] * kOut[j]);
        /* an exponential z's error is u's, carried to the step's end */
        for (x = 0; x < w->nExp; x++) {
            double u = 0.0;
            for (m = 1; m < STAGES; m++) u += E_[m] * ku[m][x];
            err[e * NX + 2 * NLEVELS + w->story[x]] = (1.0 + grow[x]) * h * u;
        }
    }
}

/* ---- the kinks of the Bouc-Wen law ---- */

/* Kink indicator j (two per hysteretic story: its drift rate, then its z) and its time derivative,
 * for state s with rates k. The right-hand side is smooth where no indicator changes sign. */
static void indicator(const Stepper *w, const double *s, const double *k, int j, double *g, double *dg) {
    const int i = w->d.kinked[j / 2];
    if (j % 2 == 0) {
        *g = drift(s + NLEVELS, i);
        *dg = drift(k + NLEVELS, i);
        return;
    }
    *g = s[2 * NLEVELS + i];
    *dg = k[2 * NLEVELS + i];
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
    return justCrossed || smaller(fabs(g0), fabs(g1)) <= bulge;
}

/* The first kink indicator that changes sign over the step from (s, k) to (s1, k1) of length h, where
 * (theta in (0, 1)) and the side it leaves; -1 when none does inside. */
static int first_kink(const Stepper *w, const double *s, const double *k, const double *s1, const double *k1,
                      double h, int justCrossed, double *theta, double *leaves) {
    int j, first = -1;
    *theta = 2.0;
    for (j = 0; j < 2 * w->d.nKinked; j++) {
        double g0, dg0, g1, dg1, side, t;
        indicator(w, s, k, j, &g0, &dg0);
        indicator(w, s1, k1, j, &g1, &dg1);
        side = model_side(g0, dg0, j == justCrossed);
        /* a crossing: the end is on the other side, or the indicator comes near enough zero that the
         * interpolant may dip across and back (two crossings inside one piece: the response would
         * jump where the dip starts to cross as parameters change) */
        if (!(side * g1 < 0.0) && !(side != 0.0 && near_zero(g0, dg0, g1, dg1, h, j == justCrossed))) continue;
        t = first_crossing(j == justCrossed ? 0.0 : g0, dg0, g1, dg1, h, side);
        if (t < *theta) {
            *theta = t;
            *leaves = side;
            first = j;
        }
    }
    return first >= 0 && *theta > 0.0 && *theta < 1.0 ? first : -1;
}

enum { ROOT_ITERATIONS = 30, MAX_CUTS = 16 };

/* The step from (s, k) at tau to the zero of kink indicator `kink`, which leaves side `side` by the
 * trial of length h, first guessed at theta h: the root of the indicator at the end of the step,
 * by Newton kept inside the bracket once one is known (regula falsi where Newton leaves it), to
 * round-off in the indicator or in theta. The state there to out (rates kOut, error err); returns its
 * length, or 0 when no step of length within h ends past the zero (the trial's crossing was its
 * interpolant's alone): then out is unspecified. */
static double step_to_kink(Stepper *w, const double *s, const double *k, double tau, double h, int kink,
                           double side, double theta, double *out, double *kOut, double *err) {
    double lo = 0.0, hi = 1.0, gLo, gHi = 0.0, g, dg;
    int j, bracketed = 0;
    indicator(w, s, k, kink, &g, &dg);
    gLo = side * g;
    for (j = 0; j < ROOT_ITERATIONS; j++) {
        double next;
        rk_step(w, s, k, tau, tau + theta * h, out, kOut, err);
        indicator(w, out, kOut, kink, &g, &dg);
        if (side * g > 0.0) {
            lo = theta;
            gLo = side * g;
        } else {
            hi = theta;
            gHi = side * g;
            bracketed = 1;
        }
        /* at the zero to round-off: the indicator is no larger than its change over 1e-13 of the step */
        if (fabs(g) <= 1e-13 * fabs(dg * h) || (bracketed && hi - lo <= 1e-13)) return theta * h;
        next = theta - g / (dg * h);
        if (!(next > lo && next < hi)) {
            if (!bracketed) return 0.0; /* the indicator turns away before zero: no crossing */
            next = (lo * gHi - hi * gLo) / (gHi - gLo);
            if (!(next > lo && next < hi)) next = 0.5 * (lo + hi);
        }
        theta = next;
    }
    /* not converged within the iterations (a zero it only grazes): the step to the bracket's far end */
    if (bracketed && theta != hi) {
        theta = hi;
        rk_step(w, s, k, tau, tau + theta * h, out, kOut, err);
    }
    return theta * h;
}

/* ---- the sensitivities ---- */

/* The sensitivities through the internal step just taken (its stages in comp->record), S in place (laid
 * out as model_tangents takes it): the derivative of the step's Runge-Kutta formula in the parameter, the stages' tangents
 * J(Y_i) dY_i + df/dp(Y_i) on the same stages, the step's length held. This is direct differentiation
 * on the stages; it differs from the derivative of the discrete solution (Bock's internal numerical
 * differentiation, which also differentiates the step lengths that the error control and the kinks
 * choose) by the dependence of the truncation error on the steps, of the order of the tolerance, and it
 * needs no derivative of the step control. At a kink the right-hand side is continuous (n >= 1), so the
 * sensitivities are too; only the Jacobian changes, and each stage takes it on the side the step goes
 * to (justCrossed: the indicator the step starts on, whose side is its rate's). */
static void sensitivity_step(ModelInstance *comp, Stepper *w, const Columns *cols, int justCrossed, int located,
                             double *S) {
    const StageRecord *r = &comp->record;
    const double h = r->h;
    const int crossedStory = justCrossed >= 0 ? w->d.kinked[justCrossed / 2] : -1, size = NX * cols->n;
    double side[2 * NLEVELS], *sum = comp->tangentSum;
    const int n = cols->n;
    int i, j, m, q, e, c;
    for (i = 0; i < STAGES; i++) {
        const double *s = r->arg[i], *k = r->rate[i];
        for (j = 0, m = 0; j < NLEVELS; j++) {
            /* a located kink is never inside a step: a hysteretic story's indicators keep the side of the
             * step's start at every stage (the stages at its end, C = 1, lie on a kink the step was cut at
             * to within their own truncation error, on either side); the side at the start is its rate's
             * where the step starts on that kink. Other stories' indicators, and every indicator of a step
             * taken as smooth after MAX_CUTS cuts in a row (located = 0), are not located: each stage takes
             * its own side. */
            const int kinked = located && m < w->d.nKinked && w->d.kinked[m] == j, on = j == crossedStory;
            if (i == 0 || !kinked) {
                side[j] = model_side(drift(s + NLEVELS, j), drift(k + NLEVELS, j), i == 0 && on && justCrossed % 2 == 0);
                side[NLEVELS + j] = model_side(s[2 * NLEVELS + j], k[2 * NLEVELS + j], i == 0 && on && justCrossed % 2 == 1);
            }
            m += m < w->d.nKinked && w->d.kinked[m] == j;
        }
        model_linearize(w->p, &w->d, s, k, input_at(w->a, C[i] == 1.0 ? r->tau + h : r->tau + C[i] * h),
                        i ? r->pz[i] : NULL, side, &comp->lin[i]);
    }
    model_tangents(w->p, &w->d, &comp->lin[0], cols, S, comp->tangentStage[0], NULL, comp->tangentScratch);
    for (i = 1; i <= STAGES; i++) {
        const double *a = i < STAGES ? A[i] : B;
        const double *t[STAGES];
        double weight[STAGES];
        int terms = 0;
        for (m = 0; m < i; m++)
            if (a[m] != 0.0) {
                weight[terms] = h * a[m];
                t[terms++] = comp->tangentStage[m];
            }
        for (q = 0; q < size; q++) sum[q] = weight[0] * t[0][q];
        for (m = 1; m < terms; m++)
            for (q = 0; q < size; q++) sum[q] += weight[m] * t[m][q];
        if (i < STAGES)
            for (q = 0; q < size; q++) sum[q] += S[q]; /* the stage's argument */
        else
            for (q = 0; q < size; q++) sum[q] = S[q] + sum[q];
        /* an exponential z (rk_step): its argument from u's tangents, lam and the step held as the step's length is */
        for (e = 0; e < w->nExp; e++) {
            const int row = (2 * NLEVELS + w->story[e]) * n;
            const double lam = w->lam[e], grow = r->grow[i][e];
            const double *t0 = comp->tangentStage[0] + row, *S0 = S + row;
            for (c = 0; c < n; c++) {
                double u = 0.0;
                for (m = 1; m < i; m++)
                    if (a[m] != 0.0) u += a[m] * comp->tangentExp[m][e * n + c];
                sum[row + c] = S0[c] + grow / lam * t0[c] + (1.0 + grow) * h * u;
            }
        }
        if (i < STAGES) {
            model_tangents(w->p, &w->d, &comp->lin[i], cols, sum, comp->tangentStage[i], NULL, comp->tangentScratch);
            for (e = 0; e < w->nExp; e++) {
                const int row = (2 * NLEVELS + w->story[e]) * n;
                const double *ti = comp->tangentStage[i] + row, *t0 = comp->tangentStage[0] + row;
                for (c = 0; c < n; c++)
                    comp->tangentExp[i][e * n + c] =
                        (ti[c] - t0[c] - w->lam[e] * (sum[row + c] - S[row + c])) / (1.0 + r->grow[i][e]);
            }
        } else {
            memcpy(S, sum, sizeof(double) * (size_t)size);
        }
    }
}

/* ---- the step control ---- */

/* 0 at x = none, 1 at x = all, a smooth step between (either way round): the shares below move continuously with
 * the state, so that the step does */
static double ramp(double x, double none, double all) {
    const double t = (x - none) / (all - none);
    return t <= 0.0 ? 0.0 : t >= 1.0 ? 1.0 : t * t * (3.0 - 2.0 * t);
}

/* The share of a yielding story's rate lam that a step takes exactly (rk_step), the product of two:
 * - by |lam| h: none while explicit stepping is stable with room (the step is then DOP853's on z itself), all of it
 *   from EXPONENTIAL_FULL on, below its bound 5.5; |lam| h itself is held to EXPONENTIAL_MOST;
 * - by how far z is from its saturation (relative to z): all of it near, none while z moves across its range. Away
 *   from the saturation z's own transient (for n = 1, exp(lam t) over the step) is the forcing of the sensitivities'
 *   equations, which the error control does not watch: in exponential coordinates it grows as exp(|lam| t); explicit
 *   stepping, held to the law's stiffness, resolves it.
 * Where it acts with |lam| h beyond ROUGH_NONE the error is DOP853's 5th-order estimate (all of it from ROUGH_ALL):
 * the 8th-order correction assumes a smoothness that u, whose rate carries exp(-lam t), lacks at |lam| h >> 1 (6 times
 * the tolerance on the hard-yielding n = 1.5 isolator with it). */
#define EXPONENTIAL_NONE 3.0
#define EXPONENTIAL_FULL 5.0
#define EXPONENTIAL_MOST 30.0
#define SATURATED_NONE 1e-2
#define SATURATED_ALL 1e-3
#define ROUGH_NONE 5.0
#define ROUGH_ALL 10.0

/* Sets up the step from s (rates k; justCrossed: the kink indicator the step starts on, or -1; longest: the
 * step the control would take) and returns the longest step that explicit stepping keeps stable:
 * STABLE_H_LAMBDA over the stiffness of the hysteretic law, |d z_i' / d z_i| = n |beta s sigma + gamma|
 * |z|^(n-1) |d'| (s, sigma: the sides of the drift rate and of z), or over the viscous modes' rate. */
static double step_start(Stepper *w, const double *s, const double *k, int justCrossed, double longest) {
    const Parameters *p = w->p;
    double lambda = w->damping;
    int i, j, m = 0;
    for (j = 0; j < 2 * NLEVELS; j++) w->controlled[j] = 1.0;
    w->nControlled = 2 * NLEVELS;
    w->rough = 0.0;
    w->nExp = 0;
    if (justCrossed >= 0 && justCrossed % 2 == 1) {
        /* |z|^n is not analytic at z = 0 unless n is an integer: the further n is from one, the more
         * the step from z = 0 is held to the 5th-order estimate (error_norm); 0 at integers, smoothly */
        const double n = p->n[w->d.kinked[justCrossed / 2]], part = n - floor(n), bump = 4.0 * part * (1.0 - part);
        w->rough = bump * bump;
    }
    for (i = 0; i < NLEVELS; i++) {
        const int kinked = m < w->d.nKinked && w->d.kinked[m] == i;
        const double dd = drift(s + NLEVELS, i), z = s[2 * NLEVELS + i], az = fabs(z);
        const double sd = model_side(dd, drift(k + NLEVELS, i), kinked && justCrossed == 2 * m);
        const double sz = model_side(z, k[2 * NLEVELS + i], kinked && justCrossed == 2 * m + 1);
        const double c = p->beta[i] * sd * sz + p->gamma[i];
        const double pz = w->d.exponent[i] == 2 ? az : w->d.exponent[i] == 1 ? 1.0 : pow(az, p->n[i] - 1.0);
        /* |z|^(n-1) taken where z gets to over the step: at z = 0 it is 0 for any n > 1 but 1 at n = 1,
         * and the step (so the response) is to stay continuous in n */
        const double reach = az + fabs(dd * (p->A[i] - c * pz * az)) * longest;
        const double pzReach =
            w->d.exponent[i] == 2 ? reach : w->d.exponent[i] == 1 ? 1.0 : pow(reach, p->n[i] - 1.0);
        const double rate = p->n[i] * fabs(c * dd) * pzReach;
        /* d z' / d z there: -n (beta |d'| + gamma d' sigma) |z|^(n-1) */
        const double jacobian = -p->n[i] * c * dd * sz * pzReach;
        /* by |lam| h of the step proposed (before the stability bound cuts it); a story whose hysteresis moves no
         * force (alpha = 1) has its z unwatched: there only its stability counts */
        double share = jacobian < 0.0 ? ramp(-jacobian * longest, EXPONENTIAL_NONE, EXPONENTIAL_FULL) : 0.0;
        if (kinked && share > 0.0) {
            /* by how far z is from where its linear part would take it, relative to z: the Newton step z'/(dz'/dz)
             * (none at z = 0, where that distance is all of z) */
            share = az > 0.0 ? share * ramp(fabs(k[2 * NLEVELS + i]) / (-jacobian * az), SATURATED_NONE, SATURATED_ALL)
                             : 0.0;
        }
        double stiff = rate;
        if (share > 0.0) {
            /* the step's |lam| h is held to EXPONENTIAL_MOST: the stages of DOP853 are not in time order, and a
             * stage before another in time takes it times exp(|lam| h dc), with round-off (the rate left is
             * then -jacobian - |lam|, which holds the step to that; the two meet where h = span) */
            const double span = (EXPONENTIAL_MOST + STABLE_H_LAMBDA) / -jacobian;
            const double lam = share * jacobian * smaller(1.0, EXPONENTIAL_MOST / (-jacobian * smaller(longest, span)));
            /* in the exponential coordinates (rk_step) the stiffness left is how far d z' / d z moves from lam
             * over the step: with z towards its reach and with the drift rate, at its acceleration */
            const double moves = p->n[i] * fabs(c) * (fabs(dd) * fabs(pzReach - pz) +
                                                      pzReach * fabs(drift(k + NLEVELS, i)) * longest);
            w->story[w->nExp] = i;
            w->lam[w->nExp++] = lam;
            if (kinked) {
                const double rough = share * ramp(-jacobian * longest, ROUGH_NONE, ROUGH_ALL);
                if (rough > w->rough) w->rough = rough;
            }
            stiff = rate + lam + share * moves;
        }
        if (stiff > lambda) lambda = stiff;
        w->controlled[2 * NLEVELS + i] = kinked; /* a z whose hysteresis acts: watched */
        w->nControlled += kinked;
        if (kinked) m++;
    }
    return lambda > 0.0 ? STABLE_H_LAMBDA / lambda : HUGE_VAL;
}

/* The state in the coordinates of the stories: drift, drift rate and z of each (what moves the story
 * forces, so the accelerations; x itself is mostly the isolator's motion, which every level shares). */
static void story_coordinates(const double *s, double *q) {
    int i;
    for (i = 0; i < NLEVELS; i++) {
        q[i] = drift(s, i);
        q[NLEVELS + i] = drift(s + NLEVELS, i);
        q[2 * NLEVELS + i] = s[2 * NLEVELS + i];
    }
}

/* RMS over the watched components of the error in story coordinates relative to tolerance times
 * each component's scale: the largest magnitude it has had (the step's end included), or FLOOR
 * times the largest of its kind (displacements: drifts and z; rates: drift rates), so that a story
 * that barely moves yet (the upper ones, as the motion starts) is not held to relative accuracy of
 * numbers at round-off. */
static double error_norm(const Stepper *w, const double *err, const double *s1, const double *scale) {
    double q[NX], sc[NX], largest[2] = {0.0, 0.0}, norm[2] = {0.0, 0.0}, smooth;
    int j, e;
    story_coordinates(s1, q);
    for (j = 0; j < NX; j++) {
        const int rate = j >= NLEVELS && j < 2 * NLEVELS;
        sc[j] = larger(scale[j], fabs(q[j]));
        largest[rate] = larger(largest[rate], sc[j]);
    }
    for (j = 0; j < NX; j++) sc[j] = larger(sc[j], FLOOR * largest[j >= NLEVELS && j < 2 * NLEVELS]);
    for (e = 0; e < ESTIMATES; e++) {
        double d[NX], sum = 0.0;
        story_coordinates(err + e * NX, d);
        for (j = 0; j < NX; j++) {
            const double r = sc[j] > 0.0 ? d[j] / sc[j] : 0.0;
            sum += w->controlled[j] * r * r;
        }
        norm[e] = sum / w->nControlled;
    }
    /* DOP853 (Hairer, Norsett & Wanner): the 5th-order estimate, corrected by the 3rd-order one to
     * behave as the 8th-order solution's error; where the solution is not that smooth (rough), the
     * 5th-order estimate itself */
    smooth = norm[0] > 0.0 ? norm[0] / sqrt(norm[0] + 0.01 * norm[1]) : 0.0;
    return ((1.0 - w->rough) * smooth + w->rough * sqrt(norm[0])) / w->p->tolerance;
}

/* The next proposal after a step of length `taken` out of the `nominal` the control chose (less when
 * cut at the end of the communication step or at a kink), whose error was `error`: the error
 * extrapolated to the whole nominal step sets the factor, applied in proportion to the share taken
 * (`anchor`: the proposal had the step not been taken at all). */
static double next_proposal(double anchor, double nominal, double taken, double error) {
    /* error ~ h^q, q = ESTIMATE_ORDER + 1: the factor for the nominal step is SAFETY (error (nominal/taken)^q)^-1/q */
    double factor = error > 0.0 ? SAFETY * (taken / nominal) * pow(error, -1.0 / (ESTIMATE_ORDER + 1)) : GROWTH_MAX;
    factor = factor > GROWTH_MAX ? GROWTH_MAX : factor >= GROWTH_MIN ? factor : GROWTH_MIN; /* NaN: the least */
    return anchor + taken / nominal * (nominal * factor - anchor);
}

/* What one internal step did. */
typedef struct {
    double nominal; /* the length the control chose, after any redo */
    double taken;   /* the length taken: less where cut at the end of the communication step or at a kink */
    double error;   /* its error relative to the tolerance */
    int kink;       /* the kink indicator it was cut at, or -1 */
    int reachedEnd; /* whether it ended the communication step */
} Step;

/* One internal step from (s, k) at tau of at most `nominal`, ending no later than tEnd and cut at the first
 * kink: the state to out, its rates to kOut. A step whose error passes the tolerance is taken again,
 * shorter by a factor that is 1 at an error of 1 and falls continuously with it: the step taken is a
 * continuous function of the state, never an accept/reject jump. */
static Step take_step(Stepper *w, const double *s, const double *k, double tau, double tEnd, double nominal,
                      int justCrossed, int findKinks, const double *scale, double *out, double *kOut) {
    double err[ESTIMATES * NX], theta, side = 0.0;
    Step step;
    int redo;
    for (redo = 0;; redo++) {
        const int last = nominal >= tEnd - tau;
        const double hTry = last ? tEnd - tau : nominal;
        double shorter;
        rk_step(w, s, k, tau, last ? tEnd : tau + hTry, out, kOut, err);
        step.kink = findKinks ? first_kink(w, s, k, out, kOut, hTry, justCrossed, &theta, &side) : -1;
        if (step.kink >= 0) {
            step.taken = step_to_kink(w, s, k, tau, hTry, step.kink, side, theta, out, kOut, err);
            if (step.taken == 0.0) { /* no crossing after all: the trial again */
                step.kink = -1;
                rk_step(w, s, k, tau, last ? tEnd : tau + hTry, out, kOut, err);
            }
        }
        if (step.kink < 0) step.taken = hTry;
        step.reachedEnd = last && step.kink < 0;
        step.nominal = nominal;
        step.error = error_norm(w, err, out, scale);
        /* a non-finite error (a trial step that ran away) counts as too large */
        shorter = step.error <= 1.0 ? 1.0
                  : larger(REDO_FACTOR_MIN, step.error < HUGE_VAL ? pow(step.error, -REDO_EXPONENT) : 0.0);
        if (shorter == 1.0 || redo == MAX_REDOS) return step;
        nominal = step.taken * shorter;
    }
}

/* A story at alpha = 1 whose column in alpha is asked for: its z moves no force, but the column is k (d - z) there,
 * so its z is integrated as a yielding story's is (watched by the error control, its kinks located). The steps,
 * and with them the response, then differ from a run without that column by the order of the tolerance. */
static void watch_alpha_columns(const Parameters *p, const Columns *cols, Derived *d) {
    int c, m;
    for (c = 0; c < cols->n; c++) {
        const int l = cols->level[c];
        if (cols->array[c] != P_ALPHA || d->hystK[l] != 0.0 || (p->beta[l] == 0.0 && p->gamma[l] == 0.0)) continue;
        m = 0;
        while (m < d->nKinked && d->kinked[m] < l) m++; /* its place in the sorted list */
        if (m < d->nKinked && d->kinked[m] == l) continue;
        memmove(d->kinked + m + 1, d->kinked + m, sizeof(int) * (size_t)(d->nKinked - m));
        d->kinked[m] = l;
        d->nKinked++;
    }
}

void integrator_start(ModelInstance *comp) {
    int j;
    comp->st.stepProposal = smaller(FIRST_STEP, comp->st.p.hmax);
    story_coordinates(comp->st.s, comp->st.scale);
    for (j = 0; j < NX; j++) comp->st.scale[j] = fabs(comp->st.scale[j]);
    comp->st.steps = 0.0;
    memset(comp->st.sens, 0, sizeof(comp->st.sens)); /* the initial state is given: it depends on no parameter */
    model_fix_columns(comp);
}

/* the refusal of a step that falls below what this integrator's time can resolve: Hairer's DOP853 test ("step
 * size too small", 0.1 h <= uround |x|) on the time within the communication step, tau <= h, which the steps
 * add to. There a step makes no progress, and the work limit would say so only after maxSteps steps, seconds
 * later. The solution runs away: z of a Bouc-Wen law with beta < gamma unloading from beyond
 * (A / (gamma - beta))^(1/n), or with beta + gamma < 0 loading, grows as |z|^n, to infinity in finite time for
 * n > 1 (beta = 0 with gamma > 0 gets beyond on round-off: loading saturates exactly there) */
static Status runs_away(ModelInstance *comp, double t, double h, const double *s) {
    int j, worst = 0;
    for (j = 1; j < NLEVELS; j++)
        if (fabs(s[2 * NLEVELS + j]) > fabs(s[2 * NLEVELS + worst])) worst = j;
    model_log(comp, StatusError, LOG_STATUS_ERROR,
              "doStep: the response runs away at t = %.9g s: the step falls to %g s, below what the time can resolve "
              "(the largest hysteretic variable is z[%d] = %g; a Bouc-Wen law whose z grows without bound does this: "
              "beta < gamma unloading, or beta + gamma < 0)",
              t, h, worst + 1, s[2 * NLEVELS + worst]);
    return StatusError;
}

/* the refusal of a simulation that reached maxSteps: where, and what held the step down */
static Status out_of_steps(ModelInstance *comp, double t, double h, double stable, double proposal) {
    const Parameters *p = &comp->st.p;
    model_log(comp, StatusError, LOG_STATUS_ERROR,
              "doStep: reaching tolerance %g takes more internal steps than maxSteps = %.0f (at t = %.9g s the step "
              "is %g s, held there by %s)",
              p->tolerance, p->maxSteps, t, h,
              stable <= smaller(proposal, p->hmax) ? "the stiffness of the Bouc-Wen law, n |beta +- gamma| |z|^(n-1) "
                                                     "|d'|, or of the damping"
                                                   : "the error control");
    return StatusError;
}

Status integrator_do_step(ModelInstance *comp, double currentTime, double h) {
    ModelState *st = &comp->st;
    const Parameters *p = &st->p;
    Stepper w;
    const Columns *cols = &comp->cols;
    double s[NX], k[NX], trial[NX], kTrial[NX], scale[NX], q[NX];
    double tau = 0.0, proposal = st->stepProposal, steps = st->steps;
    int j, justCrossed = -1, cuts = 0;
    if (!(isfinite(h) && h > 0)) {
        model_log(comp, StatusError, LOG_STATUS_ERROR, "doStep: communication step size %g must be > 0", h);
        return StatusError;
    }
    if (!isfinite(currentTime) || fabs(currentTime - st->time) > 1e-9 * (1.0 + fabs(st->time))) {
        model_log(comp, StatusError, LOG_STATUS_ERROR,
                  "doStep: currentCommunicationPoint %.17g differs from the FMU's time %.17g", currentTime, st->time);
        return StatusError;
    }
    if (h / p->hmax > p->maxSteps - steps) {
        model_log(comp, StatusError, LOG_STATUS_ERROR,
                  "doStep: step %g s needs at least %.3g internal steps of at most hmax = %g s, more than the %.0f "
                  "left of maxSteps = %.0f", h, ceil(h / p->hmax), p->hmax, p->maxSteps - steps, p->maxSteps);
        return StatusError;
    }
    w.p = p;
    w.a = st->ag;
    model_derive(p, &w.d);
    if (cols->n > 0) watch_alpha_columns(p, cols, &w.d);
    w.damping = 0.0;
    for (j = 0; j < NLEVELS; j++) {
        /* Gershgorin on M^-1 C: row j holds 2 (c_j + c_j+1) / m_j */
        const double rate = 2.0 * (p->c[j] + (j + 1 < NLEVELS ? p->c[j + 1] : 0.0)) * w.d.inverseM[j];
        if (rate > w.damping) w.damping = rate;
    }
    memcpy(s, st->s, sizeof(s));
    memcpy(scale, st->scale, sizeof(scale));
    w.record = cols->n > 0 ? &comp->record : NULL;
    w.pz = NULL;
    w.nExp = 0;
    w.ku = comp->expRates;
    if (cols->n > 0) model_gather(st, cols, comp->sensStep);
    rhs_at(&w, s, 0.0, k);
    for (;;) {
        const double stable = step_start(&w, s, k, justCrossed, smaller(proposal, p->hmax));
        const double nominal = smaller(smaller(proposal, p->hmax), stable);
        Step step;
        if (steps >= p->maxSteps) return out_of_steps(comp, currentTime + tau, nominal, stable, proposal);
        /* past MAX_CUTS cuts in a row (indicators that touch zero together) the step goes on as smooth */
        step = take_step(&w, s, k, tau, h, nominal, justCrossed, cuts < MAX_CUTS, scale, trial, kTrial);
        if (0.1 * step.nominal <= DBL_EPSILON * h)
            return runs_away(comp, currentTime + tau, step.nominal, s);
        if (cols->n > 0) sensitivity_step(comp, &w, cols, justCrossed, cuts < MAX_CUTS, comp->sensStep);
        proposal = next_proposal(proposal * step.nominal / nominal, step.nominal, step.taken, step.error);
        memcpy(s, trial, sizeof(s));
        memcpy(k, kTrial, sizeof(k));
        story_coordinates(s, q);
        for (j = 0; j < NX; j++) scale[j] = larger(scale[j], fabs(q[j]));
        steps += 1.0;
        justCrossed = step.kink;
        cuts = step.kink >= 0 ? cuts + 1 : 0;
        tau = step.reachedEnd ? h : tau + step.taken;
        if (!(tau < h)) break;
    }
    for (j = 0; j < NX; j++) {
        if (!isfinite(s[j])) {
            model_log(comp, StatusError, LOG_STATUS_ERROR,
                      "doStep: the response became non-finite in [%g, %g] s; state left at t = %g", currentTime,
                      currentTime + h, currentTime);
            return StatusError;
        }
    }
    memcpy(st->s, s, sizeof(s));
    memcpy(st->scale, scale, sizeof(scale));
    if (cols->n > 0) model_scatter(st, cols, comp->sensStep);
    st->stepProposal = proposal;
    st->steps = steps;
    st->time = currentTime + h;
    /* the input at the new time, by the same polynomial, until the importer sets another */
    st->ag[0] = input_at(w.a, h);
    st->ag[1] += h * (st->ag[2] + 0.5 * h * st->ag[3]);
    st->ag[2] += h * st->ag[3];
    /* the step's last right-hand side was at this state and input (tau = h, input_at(a, h) = ag[0]):
     * it is what model_update would compute again for the outputs read next */
    memcpy(comp->der, k, sizeof(comp->der));
    memcpy(comp->f, w.f, sizeof(comp->f));
    memcpy(comp->fs, w.fs, sizeof(comp->fs));
    comp->sensCached = 0;
    comp->cacheValid = 1;
    return StatusOK;
}
