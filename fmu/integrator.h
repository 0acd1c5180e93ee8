/* Co-simulation's integrator: advances an instance's state over one communication step. */
#ifndef HYSID_INTEGRATOR_H
#define HYSID_INTEGRATOR_H

#include "model.h"

/* Advance the state by one communication step [t, t+h]: RK4 in equal substeps no larger than hmax,
 * each split where a drift rate or a z of a hysteretic story changes sign.  Leaves the outputs of
 * the new state cached.  On failure logs why and returns StatusError, the state left at t. */
Status integrator_do_step(ModelInstance *comp, double currentTime, double h);

#endif
