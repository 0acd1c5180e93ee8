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

typedef struct {
    double m[NLEVELS], k[NLEVELS], c[NLEVELS], alpha[NLEVELS];
    double beta[NLEVELS], gamma[NLEVELS], n[NLEVELS], A[NLEVELS];
    double hmax;
} Parameters;

/* Everything that defines where a simulation stands: plain data, copied whole by get/set and
 * serialize FMU state. */
typedef struct {
    double time;
    double ag;  /* ground acceleration at `time` [m/s2] */
    double dag; /* its rate over the current communication step [m/s3] */
    double s[NX]; /* x[0..N-1], v[0..N-1], z[0..N-1] */
    Parameters p;
    int mode;
} ModelState;

struct ModelInstance;
typedef void (*LogFunction)(struct ModelInstance *comp, Status status, const char *category, const char *message);

#define LOG_EVENTS 0
#define LOG_STATUS_WARNING 1
#define LOG_STATUS_ERROR 2
#define N_LOG_CATEGORIES 3
extern const char *const logCategoryNames[N_LOG_CATEGORIES];

typedef struct ModelInstance {
    ModelState st;
    InterfaceType type;
    const char *instanceName; /* owned by the wrapper, copied at instantiation */
    void *environment;
    LogFunction log;
    void *logger; /* the importer's callback, called through `log` */
    int loggingOn;
    int logCategory[N_LOG_CATEGORIES];
    /* cached algebraic quantities for the current state and input */
    int cacheValid;
    double f[NLEVELS];  /* story force including the viscous part [N] */
    double fs[NLEVELS]; /* restoring force without it [N] */
    double der[NX];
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
} Derived;

void model_derive(const Parameters *p, Derived *d);
/* right-hand side of the equations of motion for state s and ground acceleration ag */
void model_rhs(const Parameters *p, const Derived *dp, const double *s, double ag, double *ds, double *f, double *fs);
/* Advance the state by one communication step [t, t+h] with ag linear over it (fixed-step RK4). */
Status model_do_step(ModelInstance *comp, double currentTime, double h);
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
/* Refuse a call made in the wrong state (returns nonzero and logs why). */
int model_invalid_state(ModelInstance *comp, const char *function, int allowed);
/* Refuse a NULL argument (returns nonzero and logs why). */
int model_null_pointer(ModelInstance *comp, const char *function, const char *arg, const void *p);

/* What the FMI 2 and FMI 3 entry points share; `function` names the caller in the log. */
Status model_set_debug_logging(ModelInstance *comp, int loggingOn, size_t nCategories, const char *const categories[],
                               const char *function);
/* Refuse a state vector of the wrong length (returns nonzero and logs why). */
int model_wrong_count(ModelInstance *comp, const char *function, size_t n);
Status model_set_states(ModelInstance *comp, const double *x, size_t nx, const char *function);
Status model_get_states(ModelInstance *comp, double *x, size_t nx, const char *function);
Status model_get_derivatives(ModelInstance *comp, double *dx, size_t nx, const char *function);
Status model_get_nominals(ModelInstance *comp, double *nominals, size_t nx, const char *function);
/* FMU state (a ModelState) to bytes and back, checked for size and origin */
Status model_serialize(ModelInstance *comp, const void *state, unsigned char *buffer, size_t size,
                       const char *function);
Status model_deserialize(ModelInstance *comp, const unsigned char *buffer, size_t size, ModelState *state,
                         const char *function);

/* plain-data FMU state: what get/set and (de)serialize copy */
#define SERIALIZED_MAGIC 0x48595344u /* "HYSD" */
typedef struct {
    unsigned magic;
    unsigned nlevels;
    ModelState st;
} SerializedState;

#endif
