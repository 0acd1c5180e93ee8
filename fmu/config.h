/* Identity, size, value-reference layout and parameter domains of the IsolatedShearBuilding FMU.
 *
 * This header is the single source of the model identifier, the log categories, the value
 * references, the parameter domains and the numbers below: hysid/fmuconfig.py reads it, so that
 * C, the modelDescription and hysid's own checks cannot drift apart.
 */
#ifndef HYSID_CONFIG_H
#define HYSID_CONFIG_H

#include <math.h>

/* levels.h is written next to the sources for each build; it fixes the number of levels and
 * the instantiation token.  Without it (a plain compile of the repository) N = 5. */
#if defined(__has_include)
#if __has_include("levels.h")
#include "levels.h"
#endif
#endif

#ifndef NLEVELS
#define NLEVELS 5
#endif
#ifndef INSTANTIATION_TOKEN
#define INSTANTIATION_TOKEN "{hysid-IsolatedShearBuilding-N5}"
#endif

/* start values of the parameter arrays (written into levels.h with the modelDescription's, so that
 * the FMU's defaults are the XML's); without levels.h, the seed paper's 5-level building */
#ifndef START_M
#if NLEVELS != 5
#error "levels.h must define the START_* arrays for NLEVELS other than 5"
#endif
#define START_M {500.0, 500.0, 500.0, 500.0, 500.0}
#define START_K {200e3, 240e3, 240e3, 240e3, 240e3}
#define START_C {50.0, 100.0, 100.0, 100.0, 100.0}
#define START_ALPHA {0.2, 1.0, 1.0, 1.0, 1.0}
#define START_BETA {0.5, 0.5, 0.5, 0.5, 0.5}
#define START_GAMMA {0.5, 0.5, 0.5, 0.5, 0.5}
#define START_N {2.0, 2.0, 2.0, 2.0, 2.0}
#define START_A {1.0, 1.0, 1.0, 1.0, 1.0}
#endif

#define MODEL_IDENTIFIER IsolatedShearBuilding

/* log categories: X(index constant, name in the modelDescription) */
#define LOG_CATEGORIES(X)                     \
    X(LOG_EVENTS, "logEvents")                \
    X(LOG_STATUS_WARNING, "logStatusWarning") \
    X(LOG_STATUS_ERROR, "logStatusError")

#if NLEVELS < 1 || NLEVELS > 999
#error "NLEVELS must be between 1 and 999"
#endif

/* number of continuous states: x, v and z of every level */
#define NX (3 * NLEVELS)

/* the sensitivity columns one simulation can integrate: NSENS = min(8 NLEVELS, SENSITIVITY_COLUMNS), every
 * parameter of up to three levels, the paper's 14 and an 8-level building's k, c and two Bouc-Wen stories (24);
 * more take more runs. Each column declares 5 N variables: 40 made an FMU of 12 levels take 5 s to validate
 * (hysid.fmuconfig.sensitivity_columns says the same) */
#define SENSITIVITY_COLUMNS 24
#define NSENS (8 * NLEVELS < SENSITIVITY_COLUMNS ? 8 * NLEVELS : SENSITIVITY_COLUMNS)

/* value references: scalars below 1000, arrays in blocks of 1000 (element i at base + i - 1) */
#define VR_TIME 0
#define VR_AG 1
#define VR_DAG 2
#define VR_HMAX 3
#define VR_D2AG 4
#define VR_D3AG 5
#define VR_TOLERANCE 6
#define VR_MAX_STEPS 7
#define VR_STEPS 8
/* the parameter arrays' bases: PARAMETER_ARRAYS below (VR_M = 1000 .. VR_A = 8000) */
#define VR_ACC 11000
#define VR_X 12000
#define VR_V 13000
#define VR_Z 14000
#define VR_FS 15000
#define VR_DER_X 16000
#define VR_DER_V 17000
#define VR_DER_Z 18000
/* the parameters differentiated by: sensitivityParameter[j] (j = 1..NSENS) holds the value reference of
 * a parameter (m[i] .. A[i]) or 0 (column j off) */
#define VR_SENSITIVITY 9000
/* the sensitivities of the outputs (co-simulation integrates them with the state, integrator.c):
 * d a[i] / d sensitivityParameter[j] at VR_DA + 1000 (i - 1) + j - 1, and so on for x, v, z, fs */
#define VR_DA 1000000
#define VR_DX 2000000
#define VR_DV 3000000
#define VR_DZ 4000000
#define VR_DFS 5000000

/* The parameter arrays, one row each, in value-reference order: the one list of them that the
 * parameter struct, its start values, the value references and the checks are made from.
 *   X(array, ARRAY, vr, quantity, lower, lowerOpen, upper, rule, boundLower, boundLowerOpen)
 * Element i of `array` has value reference vr + i - 1 (the constant VR_<ARRAY>), its start values
 * are START_<ARRAY>.  The model refuses a value below `lower` (or equal to it when lowerOpen) or
 * above `upper`, and says "<quantity> <rule>".  boundLower/boundLowerOpen are identification's
 * default lower bound where it is tighter than the model's domain (beta >= 0; c > 0, since a scaled
 * damping of zero cannot be told from a vanishing one); the upper default bound is `upper`. */
#define PARAMETER_ARRAYS(X)                                                                \
    X(m, M, 1000, "mass", 0.0, 1, INFINITY, "must be > 0", 0.0, 1)                         \
    X(k, K, 2000, "stiffness", 0.0, 1, INFINITY, "must be > 0", 0.0, 1)                    \
    X(c, C, 3000, "damping", 0.0, 0, INFINITY, "must be >= 0", 0.0, 1)                     \
    X(alpha, ALPHA, 4000, "alpha", 0.0, 0, 1.0, "must lie in [0, 1]", 0.0, 0)              \
    X(beta, BETA, 5000, "beta", -INFINITY, 0, INFINITY, "must be finite", 0.0, 0)          \
    X(gamma, GAMMA, 6000, "gamma", -INFINITY, 0, INFINITY, "must be finite", -INFINITY, 0) \
    X(n, N, 7000, "exponent", 1.0, 0, INFINITY, "must be >= 1", 1.0, 0)                    \
    X(A, A, 8000, "A", -INFINITY, 0, INFINITY, "must be finite", -INFINITY, 0)

#define HYSID_PARAMETER_VR(array, ARRAY, vr, ...) VR_##ARRAY = vr,
enum { PARAMETER_ARRAYS(HYSID_PARAMETER_VR) };

/* co-simulation's step control (integrator.c): defaults of the parameters tolerance (the relative
 * error the step control aims at per internal step), hmax (the largest internal step [s]) and
 * maxSteps (the most internal steps from initialization on; a simulation that needs more is refused) */
#define DEFAULT_TOLERANCE 5e-8
#define DEFAULT_HMAX 0.02
#define DEFAULT_MAX_STEPS 1e7

/* nominal values of the states, also written into the modelDescription */
#define NOMINAL_X 1e-2 /* x and z [m] */
#define NOMINAL_V 1e-1 /* v [m/s] */

#endif
