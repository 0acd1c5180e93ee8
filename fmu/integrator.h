/* Co-simulation's integrator: advances an instance's state over one communication step. */
#ifndef HYSID_INTEGRATOR_H
#define HYSID_INTEGRATOR_H

#include "model.h"

/* Start the step control from the state at the end of initialization. */
void integrator_start(ModelInstance *comp);
/* Advance the state by one communication step [t, t+h] in internal steps that follow the tolerance
 * (no larger than hmax), each cut where a drift rate or a z of a hysteretic story changes sign.
 * Leaves the outputs of the new state cached.  On failure (a bad call, maxSteps reached, a
 * non-finite response) logs why and returns StatusError, the state left at t. */
Status integrator_do_step(ModelInstance *comp, double currentTime, double h);

#endif
