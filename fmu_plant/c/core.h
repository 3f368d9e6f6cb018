/* Generic continuous-time model core of the plant FMU, used by the generic
 * FMI 2.0 and FMI 3.0 wrappers through the API of core_common.h (whose
 * logic in core_common.c it shares with the discrete-time block core).
 *
 * Never edited per model: everything model-specific comes from the generated
 * "model_data.h" (sizes, variable table, start values) and the CasADi-generated
 * functions declared in "model_functions.h":
 *   tp_init(p) -> (x0, residual)          consistent initial state
 *   tp_rhs(x, u, p) -> xdot               state derivatives
 *   tp_out(x, u, p) -> y                  outputs
 *   tp_fwd(x, u, p, dx, du) -> (dxdot, dy)  forward directional derivative
 *   tp_rk4(x, u, p, h) -> x_next          one explicit RK4 step
 *   tp_radau(x, u, p, h) -> x_next        one implicit Radau IIA step
 *
 * The FMU state is the plain-data struct CoreState, so getting, setting and
 * serializing it is a memcpy.
 */
#ifndef TENTACLE_CORE_H
#define TENTACLE_CORE_H

#include "core_common.h"

#define STATE_MAGIC 0x54504c31u /* "TPL1" */

struct CoreState {
    unsigned int magic;
    unsigned int size;
    int phase;
    double time;
    double x[MODEL_NX];
    double u[MODEL_NU];
    double p[MODEL_NP];
};

/* Work bound of one doStep: at most this many internal steps of at most
 * solver.h each, by integration method (solver.method). A longer
 * communication step (h > cap * solver.h) is refused with a message before any
 * work, so one call takes at most ~1e6 RK4 or ~1e4 Radau IIA steps (a few
 * seconds for the 2x7 models). */
#define CORE_MAX_STEPS_EXPLICIT 1000000.0
#define CORE_MAX_STEPS_IMPLICIT 10000.0

struct Core {
    CoreState s;
    /* Caches derived from s (invalidated on every change). */
    double y[MODEL_NY];
    double xdot[MODEL_NX];
    int y_valid, xdot_valid;
    double seed[MODEL_NX + MODEL_NU];
    double sens[MODEL_NX + MODEL_NY];
    /* Work memory of the generated functions. */
    const double *arg[MODEL_SZ_ARG];
    double *res[MODEL_SZ_RES];
    long long int iw[MODEL_SZ_IW];
    double w[MODEL_SZ_W];
    double scratch[2 * MODEL_NX];
    /* Logging. */
    CoreLogger logger;
    void *logger_env;
    int logging_on;
    char name[128];
    /* FMU states allocated for this instance (freed at FreeInstance). */
    CoreStateNode *states;
};

#endif
