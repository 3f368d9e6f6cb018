/* Generic discrete-time core of the block FMUs (Co-Simulation only), used by
 * the same generic FMI 2.0 / 3.0 wrappers as the plant (../fmi2_wrapper.c,
 * ../fmi3_wrapper.c): it offers the API of ../core.h.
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

#include <stddef.h>
#include "model_data.h"

/* The wrappers refuse Model Exchange instances of this core. */
#define CORE_CO_SIMULATION_ONLY 1
/* No continuous states (the Model Exchange entry points are never reached). */
#define MODEL_NX 0

typedef enum { CORE_OK = 0, CORE_WARNING = 1, CORE_DISCARD = 2, CORE_ERROR = 3, CORE_FATAL = 4 } CoreStatus;

typedef enum {
    KIND_STATE = 0, KIND_DERIVATIVE = 1, KIND_INPUT = 2, KIND_OUTPUT = 3, KIND_PARAMETER = 4
} VarKind;

typedef enum { VAR_CONTINUOUS = 0, VAR_TUNABLE = 1, VAR_FIXED = 2 } VarVariability;

typedef struct {
    unsigned char kind;
    unsigned char variability;
    int index;
} VarInfo;

typedef enum {
    PHASE_INSTANTIATED = 1 << 0,
    PHASE_INITIALIZATION = 1 << 1,
    PHASE_STEP = 1 << 2,
    PHASE_EVENT = 1 << 3,
    PHASE_CONTINUOUS = 1 << 4,
    PHASE_TERMINATED = 1 << 5,
    PHASE_ERROR = 1 << 6,
    PHASE_STEP_FAILED = 1 << 7
} Phase;

#define STATE_MAGIC 0x54424c31u /* "TBL1" */

/* Most block steps one doStep may take (a longer step is refused before any work). */
#define CORE_MAX_BLOCK_STEPS 1000000.0

typedef struct {
    unsigned int magic;
    unsigned int size;
    int phase;
    double time;        /* start + steps * MODEL_DT */
    double start;       /* start time of the experiment */
    double steps;       /* block steps taken since start (an integer) */
    double x[MODEL_NXD]; /* discrete state (MODEL_NXD >= 1; MODEL_NXD_USED are used) */
    double u[MODEL_NU];
    double p[MODEL_NP];
} CoreState;

typedef struct CoreStateNode CoreStateNode;

typedef void (*CoreLogger)(void *env, int status, const char *category, const char *message);

typedef struct {
    CoreState s;
    /* Cache of blk_step at (s.time, s.x, s.u, s.p), invalidated on every change. */
    double y[MODEL_NY];
    double x_next[MODEL_NXD];
    double status;
    int y_valid;
    double xdot[1]; /* no continuous states: unused */
    const double *arg[MODEL_SZ_ARG];
    double *res[MODEL_SZ_RES];
    long long int iw[MODEL_SZ_IW];
    double w[MODEL_SZ_W];
    CoreLogger logger;
    void *logger_env;
    int logging_on;
    char name[128];
    CoreStateNode *states;
} Core;

struct CoreStateNode {
    CoreState s;
    Core *owner;
    CoreStateNode *prev, *next;
};

extern const VarInfo MODEL_VARS[MODEL_NVARS];
extern const char *const MODEL_VAR_NAMES[MODEL_NVARS];
extern const double MODEL_INPUT_START[MODEL_NU];
extern const double MODEL_PARAM_START[MODEL_NP];
extern const double MODEL_PARAM_MIN[MODEL_NP];
extern const double MODEL_PARAM_MAX[MODEL_NP];
extern const char *const MODEL_STATUS_MESSAGES[MODEL_NSTATUS];

void core_reset(Core *c, const char *name, CoreLogger logger, void *env, int logging_on);
void core_restart(Core *c);
void core_log(Core *c, CoreStatus status, const char *category, const char *fmt, ...);
int core_phase_allowed(Core *c, int allowed, const char *function);
CoreStatus core_check_vrs(Core *c, const unsigned int *vr, size_t nvr, const void *values,
                          const char *function);
CoreStatus core_set_real(Core *c, unsigned int vr, double value);
CoreStatus core_get_real(Core *c, unsigned int vr, double *value);
CoreStatus core_initialize(Core *c);
CoreStatus core_check_step(Core *c, double t, double h, const char *function);
CoreStatus core_do_step(Core *c, double t, double h);
CoreStatus core_derivatives(Core *c);
CoreStatus core_outputs(Core *c);
CoreStatus core_set_states(Core *c, const double *x, size_t nx);
CoreStatus core_directional_derivative(Core *c, const unsigned int *unknowns, size_t n_unknown,
                                       const unsigned int *knowns, size_t n_known,
                                       const double *seed, double *sensitivity);
void core_invalidate(Core *c);
int core_finite(const double *v, size_t n);
const char *core_state_problem(const CoreState *s);
CoreState *core_state_new(Core *c);
int core_state_owned(const Core *c, const void *s);
int core_state_free(Core *c, void *s);
void core_free_states(Core *c);

#endif
