/* The model core: equations, state, parameter checks and the instance shared by the FMI 2 and
 * FMI 3 wrappers.  Nothing here knows which FMI version calls it. */
#ifndef HYSID_MODEL_H
#define HYSID_MODEL_H

#include <stddef.h>
#include "config.h"

/* numbering shared by fmi2Status and fmi3Status */
typedef enum { StatusOK = 0, StatusWarning = 1, StatusDiscard = 2, StatusError = 3, StatusFatal = 4 } Status;

/* the states an instance can be in; each entry point names the mask of states it is legal in */
typedef enum {
    StartAndEnd = 1 << 0,
    Instantiated = 1 << 1,
    InitializationMode = 1 << 2,
    EventMode = 1 << 3,
    ContinuousTimeMode = 1 << 4,
    StepMode = 1 << 5,
    Terminated = 1 << 6,
    Failed = 1 << 7
} ModelMode;

typedef enum { ModelExchange, CoSimulation } InterfaceType;

/* the parameter arrays' indices in PARAMETER_ARRAYS order: P_M = 0 .. P_A = 7 */
#define HYSID_PARAMETER_INDEX(array, ARRAY, ...) P_##ARRAY,
enum { PARAMETER_ARRAYS(HYSID_PARAMETER_INDEX) N_PARAMETER_ARRAYS };

#define HYSID_PARAMETER_FIELD(array, ...) double array[NLEVELS];
typedef struct {
    PARAMETER_ARRAYS(HYSID_PARAMETER_FIELD) /* m[NLEVELS], k[NLEVELS], ... A[NLEVELS] */
    /* co-simulation's step control (integrator.c) */
    double tolerance; /* relative error aimed at per internal step */
    double hmax;      /* largest internal step [s] */
    double maxSteps;  /* most internal steps from initialization on */
    /* the parameters the sensitivities are integrated for: value references (0: column off) */
    double sensitivity[NSENS];
} Parameters;

/* number of derivatives of ag an importer may give (FMI 2 input derivatives of orders 1..3, the
 * FMI 3 inputs dag, d2ag, d3ag) */
#define INPUT_ORDER 3

/* Everything that defines where a simulation stands: plain data, copied whole by get/set and
 * serialize FMU state. */
typedef struct {
    double time;
    /* ag and its derivatives of orders 1..INPUT_ORDER at `time`: over a communication step the
     * ground acceleration is their Taylor polynomial (a cubic at most) [m/s2, m/s3, m/s4, m/s5] */
    double ag[INPUT_ORDER + 1];
    double s[NX]; /* x[0..N-1], v[0..N-1], z[0..N-1] */
    Parameters p;
    /* where co-simulation's step control stands (integrator.c) */
    double stepProposal; /* the step the error control proposes next [s] */
    double scale[NX];    /* the largest magnitude so far of each drift, drift rate and z: errors are relative to it */
    double steps;        /* internal steps taken since initialization */
    /* d s / d p of the parameter whose value reference is p.sensitivity[j] (0 for columns off) */
    double sens[NSENS][NX];
    int mode;
} ModelState;

/* the DOP853 stages of co-simulation's last internal step (integrator.c), kept for its sensitivities */
#define RECORDED_STAGES 12

/* What the tangent of the right-hand side needs at one state (model_linearize): the Jacobian of z'
 * in the drift rate and in z, and the values its partial derivatives in the parameters are made of. */
typedef struct {
    double dzdd[NLEVELS], dzdz[NLEVELS]; /* d z'_i / d d'_i, d z'_i / d z_i */
    double d[NLEVELS], dd[NLEVELS], z[NLEVELS];
    double zn[NLEVELS];  /* |z|^n */
    double zpz[NLEVELS]; /* z |z|^(n-1) */
    double gzn[NLEVELS]; /* the hysteretic part of z' = A d' - gzn: beta |d'| z |z|^(n-1) + gamma d' |z|^n */
    double acc[NLEVELS]; /* (f_i+1 - f_i) / m_i */
} Linearization;

/* The stages of one internal step: each one's state and rates, and |z|^(n-1) there (written by the
 * right-hand side: the costly pow is not taken twice). */
typedef struct {
    double arg[RECORDED_STAGES][NX];
    double rate[RECORDED_STAGES][NX];
    double pz[RECORDED_STAGES][NLEVELS];
    /* exp(lam c h) - 1 of each exponential z at stages 1 .. 11 and at the new state (integrator.c's rk_step) */
    double grow[RECORDED_STAGES + 1][NLEVELS];
    double tau, h; /* the step's start within the communication step, and its length */
} StageRecord;

/* The sensitivity columns asked for (p->sensitivity): n of them, which, and each one's parameter (the
 * index of its array in PARAMETER_ARRAYS and its level). */
typedef struct {
    int n;
    int column[NSENS], array[NSENS], level[NSENS];
} Columns;
struct ModelInstance;
typedef void (*LogFunction)(struct ModelInstance *comp, Status status, const char *category, const char *message);

#define HYSID_LOG_ENUM(constant, name) constant,
enum { LOG_CATEGORIES(HYSID_LOG_ENUM) N_LOG_CATEGORIES };
extern const char *const logCategoryNames[N_LOG_CATEGORIES];

typedef struct ModelInstance {
    ModelState st;
    InterfaceType type;
    int fmiVersion; /* 2 or 3: FMI 2 has input derivatives where FMI 3 has the inputs dag, d2ag, d3ag */
    const char *instanceName; /* owned by the wrapper, copied at instantiation */
    void *environment;
    LogFunction log;
    /* memory for FMU states: the importer's allocator in FMI 2, malloc in FMI 3 */
    void *(*allocate)(struct ModelInstance *comp, size_t size);
    void (*release)(struct ModelInstance *comp, void *p);
    int loggingOn;
    int logCategory[N_LOG_CATEGORIES];
    /* cached algebraic quantities for the current state and input */
    int cacheValid;
    double f[NLEVELS];  /* story force including the viscous part [N] */
    double fs[NLEVELS]; /* restoring force without it [N] */
    double der[NX];
    /* the sensitivities' scratch (integrator.c): the last internal step's stages, their linearizations */
    StageRecord record;
    Linearization lin[RECORDED_STAGES];
    /* the sensitivities of the columns asked for within a communication step, laid out as model_tangents
     * takes them, and the tangents at each stage (integrator.c) */
    double sensStep[NX * NSENS];
    double tangentStage[RECORDED_STAGES][NX * NSENS];
    double tangentSum[NX * NSENS];
    /* the rates of an exponential z's u at each stage (integrator.c's rk_step) and their tangents: [stage][e n + column] */
    double expRates[RECORDED_STAGES][NLEVELS];
    double tangentExp[RECORDED_STAGES][NLEVELS * NSENS];
    double tangentScratch[NLEVELS * NSENS];
    /* the outputs' sensitivities at the cached state: d a[i] of column c at [i n + c], d fs[i] at
     * [(NLEVELS + i) n + c] (n columns asked for; valid while sensCached) */
    double sensOut[2 * NLEVELS * NSENS];
    int sensCached;
    /* the columns asked for, fixed when initialization ends (integrator_start), and each column's place
     * among them (-1: off) */
    Columns cols;
    int columnIndex[NSENS];
    char message[512];
} ModelInstance;

/* the start values of the modelDescription (START_* of levels.h / config.h), at rest, time 0 */
void model_set_defaults(ModelInstance *comp);
/* Check every parameter; on failure logs the reason and returns StatusError. */
Status model_check_parameters(ModelInstance *comp);

/* products of parameters that the right-hand side needs at every evaluation, formed once per step */
typedef struct {
    double alphaK[NLEVELS];   /* alpha*k */
    double hystK[NLEVELS];    /* (1 - alpha)*k */
    double inverseM[NLEVELS]; /* 1/m */
    int exponent[NLEVELS];    /* 1 or 2 when n is exactly that (no pow needed), else 0 */
    /* the stories whose hysteresis acts (alpha < 1 and beta or gamma nonzero): their drift rate
     * and z kink the right-hand side where they change sign */
    int kinked[NLEVELS];
    int nKinked;
} Derived;

/* which side of its kink a Bouc-Wen indicator g (a drift rate, a z) is on at the start of a piece: the sign of
 * g, or of its rate dg when g is zero or was just crossed; 0 when neither says (in the header: the integrator's
 * inner loops call it) */
static inline double model_side(double g, double dg, int justCrossed) {
    if (!justCrossed && g != 0.0) return g > 0.0 ? 1.0 : -1.0;
    return dg > 0.0 ? 1.0 : dg < 0.0 ? -1.0 : 0.0;
}

void model_derive(const Parameters *p, Derived *d);
/* right-hand side of the equations of motion for state s and ground acceleration ag; pz (NULL: not
 * wanted) receives |z_i|^(n_i - 1) */
void model_rhs(const Parameters *p, const Derived *dp, const double *s, double ag, double *ds, double *f, double *fs,
               double *pz);
/* The linearization at state s (rates ds there under ground acceleration ag, pz as model_rhs gives it or NULL) on
 * the sides `side` of each story's drift rate and z (2 NLEVELS signs, d' first: the side a step
 * goes to where a value is at its kink). */
void model_linearize(const Parameters *p, const Derived *dp, const double *s, const double *ds, double ag,
                     const double *pz, const double *side, Linearization *lin);
void model_columns(const Parameters *p, Columns *cols);
/* comp->cols and columnIndex from the parameters (when initialization ends, or a state is set) */
void model_fix_columns(ModelInstance *comp);
/* The columns' sensitivities in st.sens gathered into t, laid out as model_tangents takes them, or
 * scattered back from t. */
void model_gather(const ModelState *st, const Columns *cols, double *t);
void model_scatter(ModelState *st, const Columns *cols, const double *t);
/* The tangents of the right-hand side for every column: dt = J t + d rhs / d p, t and dt laid out state
 * component by component, the columns within (t[j n + c], n = cols->n), so that each operation runs over
 * the columns at once; tfs (NULL: not wanted) receives the tangents of the restoring forces (tfs[i n + c]);
 * scratch holds NLEVELS n doubles. */
void model_tangents(const Parameters *p, const Derived *dp, const Linearization *lin, const Columns *cols,
                    const double *t, double *dt, double *tfs, double *scratch);
/* the index in PARAMETER_ARRAYS of the parameter behind value reference vr, its level to *level; -1 for none */
int model_parameter_of(unsigned vr, int *level);
/* the same for a value of sensitivityParameter[j]: -1 for 0 (off) or for any value that is no parameter's
 * value reference */
int model_selected(double v, int *level);
/* nominal value of continuous state j (x, v, z): sets the absolute tolerance of ME solvers */
double model_nominal(int j);
/* make f, fs and der current */
void model_update(ModelInstance *comp);

Status model_get_float64(ModelInstance *comp, unsigned vr, double *value);
Status model_set_float64(ModelInstance *comp, unsigned vr, double value);

/* Log `format` under `category` when that category is on (errors and warnings always). */
void model_log(ModelInstance *comp, Status status, int category, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;
/* Refuse a NULL argument (returns nonzero and logs why). */
int model_null_pointer(ModelInstance *comp, const char *function, const char *arg, const void *p);

#endif
