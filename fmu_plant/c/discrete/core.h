/* Generic discrete-time core of the block FMUs (Co-Simulation only), used by
 * the same generic FMI 2.0 / 3.0 wrappers as the plant (../fmi2_wrapper.c,
 * ../fmi3_wrapper.c) through the API of ../core_common.h (whose logic in
 * ../core_common.c it shares with the plant core).
 *
 * Never edited per model: everything model-specific comes from the generated
 * "model_data.h" (sizes, variable table, start values, status messages, the
 * block step MODEL_DT) and the CasADi-generated functions of
 * "model_functions.h":
 *   blk_init(p) -> x0                          initial discrete state
 *   blk_step(t, x, u, p) -> (y, x_next, status) outputs at t, state at t + dt,
 *                                              status 0 = ok, k > 0 = MODEL_STATUS_MESSAGES[k - 1]
 *
 * The outputs at a communication point t are y(t, x, u, p) (direct
 * feedthrough, as the Python block's step returns them); doStep(t, h) with
 * h = n dt applies n block steps with the inputs held. The FMU state is the
 * plain-data struct CoreState, so getting, setting and serializing it is a
 * memcpy.
 */
#ifndef TENTACLE_CORE_H
#define TENTACLE_CORE_H

#include "core_common.h"

/* The wrappers refuse Model Exchange instances of this core. */
#define CORE_CO_SIMULATION_ONLY 1
/* No continuous states: model_data.h defines MODEL_NX 0 (the Model Exchange entry points are never reached). */
#if MODEL_NX != 0
#error "a discrete-time block has no continuous states (MODEL_NX 0)"
#endif

#define STATE_MAGIC 0x54424c31u /* "TBL1" */

/* Most block steps one doStep may take (a longer step is refused before any work). */
#define CORE_MAX_BLOCK_STEPS 1000000.0

struct CoreState {
    unsigned int magic;
    unsigned int size;
    int phase;
    double time;        /* start + steps * MODEL_DT */
    double start;       /* start time of the experiment */
    double steps;       /* block steps taken since start (an integer) */
    double x[MODEL_NXD]; /* discrete state (MODEL_NXD >= 1; MODEL_NXD_USED are used) */
    double u[MODEL_NU];
    double p[MODEL_NP];
};

struct Core {
    CoreState s;
    /* Cache of blk_step at (s.time, s.x, s.u, s.p), invalidated on every change. */
    double y[MODEL_NY];
    double x_next[MODEL_NXD];
    double status;
    int y_valid;
    double xdot[1]; /* no continuous states: unused (core_derivatives refuses) */
    const double *arg[MODEL_SZ_ARG];
    double *res[MODEL_SZ_RES];
    long long int iw[MODEL_SZ_IW];
    double w[MODEL_SZ_W];
    CoreLogger logger;
    void *logger_env;
    int logging_on;
    char name[128];
    CoreStateNode *states;
};

extern const double MODEL_INPUT_START[MODEL_NU];
extern const char *const MODEL_STATUS_MESSAGES[MODEL_NSTATUS];

#endif
